"""Every integer a service takes as input is bounded within 64 bits, as its OpenAPI document states.

Each service's app is built with its ``create_app`` (the lifespan is not run:
nothing is started) and its ``app.openapi()`` walked: every parameter and
every request body, with ``$ref`` resolved into the components. An integer
schema without a ``minimum`` and a ``maximum`` within int64 is a value the
store's drivers can overflow on (a 500 instead of a 422), so it fails the
test. The fluid worker has no HTTP API; its request schema is walked the same
way.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated, Any

import pytest
from fastapi import FastAPI, Query
from pydantic import BaseModel

from services.device_sim.main import create_app as device_sim_app
from services.frontend.main import create_app as frontend_app
from services.robot_gateway.main import create_app as robot_gateway_app
from services.skill_learning.main import create_app as skill_learning_app
from shared.schemas.fluid import GeneralizeRequest
from shared.schemas.numbers import INT64_MAX, INT64_MIN

APPS: dict[str, Callable[[], FastAPI]] = {
    "skill_learning": skill_learning_app,
    "robot_gateway": robot_gateway_app,
    "device_sim": device_sim_app,
    "frontend": frontend_app,
}

_COMPOSITES = ("anyOf", "oneOf", "allOf", "prefixItems")
_NESTED = ("items", "additionalProperties", "not", "contains")


def _resolve(root: dict[str, Any], ref: str) -> dict[str, Any]:
    node: Any = root
    for part in ref.removeprefix("#/").split("/"):
        node = node[part]
    assert isinstance(node, dict), ref
    return node


def integer_schemas(root: dict[str, Any], schema: Any, where: str, seen: set[str]) -> Iterator[tuple[str, Any]]:
    """``(where, schema)`` of every integer schema reachable from ``schema``; each ``$ref`` followed once."""
    if not isinstance(schema, dict):
        return
    ref = schema.get("$ref")
    if isinstance(ref, str):
        if ref not in seen:
            seen.add(ref)
            yield from integer_schemas(root, _resolve(root, ref), f"{where} -> {ref.rsplit('/', 1)[-1]}", seen)
        return
    kind = schema.get("type")
    if kind == "integer" or (isinstance(kind, list) and "integer" in kind):
        yield where, schema
    for name, sub in (schema.get("properties") or {}).items():
        yield from integer_schemas(root, sub, f"{where}.{name}", seen)
    for key in _COMPOSITES:
        for i, sub in enumerate(schema.get(key) or []):
            yield from integer_schemas(root, sub, f"{where}[{key} {i}]", seen)
    for key in _NESTED:
        yield from integer_schemas(root, schema.get(key), f"{where}[{key}]", seen)


def openapi_inputs(doc: dict[str, Any]) -> Iterator[tuple[str, Any]]:
    """``(where, schema)`` of every parameter and request body of an OpenAPI document."""
    for path, item in doc.get("paths", {}).items():
        for method, op in item.items():
            if not isinstance(op, dict):
                continue
            for param in op.get("parameters", []):
                yield f"{method.upper()} {path} {param['in']} {param['name']}", param.get("schema")
            for media, content in (op.get("requestBody") or {}).get("content", {}).items():
                yield f"{method.upper()} {path} body ({media})", content.get("schema")


def unbounded(root: dict[str, Any], inputs: Iterator[tuple[str, Any]]) -> tuple[list[str], int]:
    """The integer inputs without both bounds within int64, and how many integer schemas were looked at."""
    bad, checked = [], 0
    for where, schema in inputs:
        # one walk per input: a component used by two routes is checked for each
        for spot, integer in integer_schemas(root, schema, where, set()):
            checked += 1
            low = integer.get("minimum", integer.get("exclusiveMinimum"))
            high = integer.get("maximum", integer.get("exclusiveMaximum"))
            if low is None or high is None or not INT64_MIN <= low <= high <= INT64_MAX:
                bad.append(f"{spot}: minimum {low}, maximum {high}")
    return bad, checked


def openapi(service: str) -> dict[str, Any]:
    doc: dict[str, Any] = APPS[service]().openapi()
    return doc


@pytest.mark.parametrize("service", sorted(APPS))
def test_every_integer_input_of_a_service_is_bounded(service: str) -> None:
    doc = openapi(service)
    bad, _checked = unbounded(doc, openapi_inputs(doc))
    assert bad == [], f"{service}: integer inputs without int64 bounds:\n" + "\n".join(bad)


def test_the_walk_sees_the_integers() -> None:
    # Not vacuous: the ids, offsets and codes of the skill-learning service and the simulated cell's
    # fault counters are integers it checks.
    for service, at_least in (("skill_learning", 15), ("device_sim", 2)):
        doc = openapi(service)
        _bad, checked = unbounded(doc, openapi_inputs(doc))
        assert checked >= at_least, service


def test_every_integer_of_a_fluid_request_is_bounded() -> None:
    schema = GeneralizeRequest.model_json_schema()
    bad, checked = unbounded(schema, iter([("GeneralizeRequest", schema)]))
    assert bad == [] and checked >= 2  # grid and the integer settings


class Body(BaseModel):
    count: int
    nested: list[dict[str, int]]


def test_the_walk_finds_an_unbounded_integer() -> None:
    app = FastAPI()

    @app.post("/things/{thing_id}")
    async def post(thing_id: int, body: Body, page: Annotated[int, Query(ge=0)] = 0) -> None:
        return None

    doc = app.openapi()
    bad, _checked = unbounded(doc, openapi_inputs(doc))
    assert [b.split(":")[0] for b in bad] == [
        "POST /things/{thing_id} path thing_id",
        "POST /things/{thing_id} query page",
        "POST /things/{thing_id} body (application/json) -> Body.count",
        "POST /things/{thing_id} body (application/json) -> Body.nested[items][additionalProperties]",
    ]
