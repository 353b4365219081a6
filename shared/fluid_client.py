"""The requester's side of the fluid worker's protocol (described in :mod:`services.fluid_worker.handlers`).

``await request_generalize(bus, request, timeout=30)`` sends a
:class:`~shared.schemas.fluid.GeneralizeRequest` to the queue group, hands
each progress fraction to ``on_progress`` and returns the
:class:`~shared.schemas.fluid.FluidResult` (``t``, ``xy``, ``warnings``,
``to_json()`` as the core's ``GeneralizedPath``). An error reply is raised
again as the :mod:`shared.errors` class it names (``InvalidInput`` with its
``field`` for a bad request).

Choices made here:

* ``timeout`` bounds the whole call, from the first send to the result.
* "No responders" (every worker is full, or none runs) is answered by
  sending again after a back-off of 20 ms doubling to 100 ms, until the
  timeout: a full queue group is waited for, not failed.
* A request no worker acknowledged within ``accept_timeout`` is sent again
  (a worker stopping, a request lost between a subscription's ``SUB`` and
  its ``UNSUB 1``). Once a worker accepted, only that worker's messages count;
  a late second acceptance of a re-sent request is ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
from collections.abc import Awaitable, Callable
from typing import Any

import nats.errors
from nats.aio.client import Client
from pydantic import ValidationError

from shared import topics
from shared.bus import Bus
from shared.errors import AramisError, CommsTimeout, HardwareError, InvalidInput
from shared.schemas.fluid import (
    FLUID_REPLY,
    ErrorBody,
    FluidAccepted,
    FluidError,
    FluidProgress,
    FluidResult,
    GeneralizeRequest,
)

_NO_RESPONDERS = "503"
_BACKOFF_FIRST = 0.02
_BACKOFF_MAX = 0.1

ProgressCallback = Callable[[float], Awaitable[None] | None]


def _error_classes() -> dict[str, type[AramisError]]:
    found: dict[str, type[AramisError]] = {}
    todo: list[type[AramisError]] = [AramisError]
    while todo:
        cls = todo.pop()
        found.setdefault(cls.code, cls)
        todo.extend(cls.__subclasses__())
    return found


def error_from_body(body: ErrorBody) -> AramisError:
    """The :mod:`shared.errors` exception an error reply describes (:class:`AramisError` for an unknown code)."""
    cls = _error_classes().get(body.error, AramisError)
    details = {k: v for k, v in body.details.items() if k not in ("message", "field")}
    return cls(body.message, field=body.field, **details)


async def request_generalize(
    nc_or_bus: Bus | Client,
    request: GeneralizeRequest | dict[str, Any],
    *,
    timeout: float,
    on_progress: ProgressCallback | None = None,
    accept_timeout: float = 2.0,
    subject: str = topics.FLUID_GENERALIZE,
) -> FluidResult:
    """Generalize a 2-D primitive on a fluid worker (thesis 5.7.4 item 1).

    ``request`` is a :class:`GeneralizeRequest` or its JSON-like dict (checked
    here first: :class:`shared.errors.InvalidInput` naming the field).
    ``on_progress(fraction)`` may be a plain function or a coroutine function.
    ``subject`` is where the workers listen (``topics.FLUID_GENERALIZE``).
    Raises :class:`CommsTimeout` when no result came within ``timeout``
    seconds, the error class of an error reply, and :class:`HardwareError`
    for a reply that is not part of the protocol.
    """
    if not timeout > 0:
        raise InvalidInput(f"Expected a positive timeout, got {timeout}", field="timeout")
    if not isinstance(request, GeneralizeRequest):
        from shared.schemas.fluid import error_from_validation

        try:
            request = GeneralizeRequest.model_validate(request)
        except ValidationError as exc:
            raise error_from_body(error_from_validation(exc)) from None
    nc = nc_or_bus.nc if isinstance(nc_or_bus, Bus) else nc_or_bus
    payload = request.model_dump_json().encode()
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    inbox = nc.new_inbox()
    sub = await nc.subscribe(inbox)
    worker: str | None = None
    backoff = _BACKOFF_FIRST
    sends = 0
    sent_at = 0.0

    async def send() -> None:
        nonlocal sends, sent_at
        await nc.publish(subject, payload, reply=inbox)
        sends += 1
        sent_at = loop.time()

    try:
        await send()
        while True:
            now = loop.time()
            remaining = deadline - now
            if remaining <= 0:
                break
            wait = remaining if worker is not None else min(remaining, sent_at + accept_timeout - now)
            try:
                msg = await sub.next_msg(timeout=max(wait, 1e-3))
            except nats.errors.TimeoutError:
                if worker is None and loop.time() < deadline:
                    await send()
                continue
            if msg.headers and msg.headers.get("Status") == _NO_RESPONDERS:
                if worker is None:
                    await asyncio.sleep(min(backoff, max(deadline - loop.time(), 0.0)))
                    backoff = min(2 * backoff, _BACKOFF_MAX)
                    await send()
                continue
            try:
                reply = FLUID_REPLY.validate_json(msg.data)
            except ValidationError as exc:
                raise HardwareError(
                    f"A fluid worker sent a reply that is not part of the protocol: {exc}",
                    field="reply",
                    subject=subject,
                ) from exc
            if isinstance(reply, FluidAccepted):
                if worker is None:
                    worker = reply.worker
                continue
            if worker is not None and reply.worker not in (worker, ""):
                continue  # a second worker on a request sent twice
            if isinstance(reply, FluidProgress):
                if on_progress is not None:
                    outcome = on_progress(reply.fraction)
                    if inspect.isawaitable(outcome):
                        await outcome
            elif isinstance(reply, FluidResult):
                return reply
            elif isinstance(reply, FluidError):
                raise error_from_body(reply.error)
    finally:
        with contextlib.suppress(nats.errors.Error):
            await sub.unsubscribe()
    if worker is None:
        raise CommsTimeout(
            f"No fluid worker took the request on {subject} within {timeout:g} s "
            f"(sent {sends} time(s)); is a worker running?",
            field="timeout",
            subject=subject,
            timeout_s=timeout,
        )
    raise CommsTimeout(
        f"Fluid worker {worker} did not finish within {timeout:g} s",
        field="timeout",
        subject=subject,
        worker=worker,
        timeout_s=timeout,
    )


__all__ = ["ProgressCallback", "error_from_body", "request_generalize"]
