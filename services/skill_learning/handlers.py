"""NATS request handlers of the recorder: thin, pydantic payloads in and out.

The gateway calls ``topics.RECORDING_START`` when online control starts with
"Write Data" and a data set name (thesis 3.4.1) and ``RECORDING_STOP`` when
it ends. A refusal (a recording runs already, a name is taken) comes back as
``RecordingStatus(ok=False, error=...)`` rather than as silence, so the
caller can show the reason.
"""

from __future__ import annotations

from nats.aio.subscription import Subscription

from services.skill_learning.recorder import Recorder
from shared import topics
from shared.bus import Bus
from shared.errors import AramisError
from shared.schemas.samples import ActivityAnnotation, RecordingStart, RecordingStatus, RecordingStop


async def subscribe(bus: Bus, recorder: Recorder) -> list[Subscription]:
    async def start(req: RecordingStart) -> RecordingStatus:
        try:
            return await recorder.start_recording(req)
        except AramisError as exc:
            return recorder.status().model_copy(update={"ok": False, "error": exc.message})

    async def stop(req: RecordingStop) -> RecordingStatus:
        try:
            return await recorder.stop_recording(req.wait)
        except AramisError as exc:
            return recorder.status().model_copy(update={"ok": False, "error": exc.message})

    async def status(_req: RecordingStop) -> RecordingStatus:
        return recorder.status()

    async def activity(req: ActivityAnnotation) -> RecordingStatus:
        try:
            await recorder.annotate(req)
        except AramisError as exc:
            return recorder.status().model_copy(update={"ok": False, "error": exc.message})
        return recorder.status()

    return [
        await bus.subscribe_model(topics.RECORDING_START, RecordingStart, start),
        await bus.subscribe_model(topics.RECORDING_STOP, RecordingStop, stop),
        await bus.subscribe_model(topics.RECORDING_STATUS, RecordingStop, status),
        await bus.subscribe_model(topics.RECORDING_ACTIVITY, ActivityAnnotation, activity),
    ]
