"""Setting up skills through a running system's REST API: the knot learned from generated demonstrations, the
assistant's track as a task of its own, the arms ready (for the skill tests of the services and of the web page)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import httpx
import numpy as np

from services.skill_learning.core.demonstration import knot_tying_demonstration
from services.skill_learning.demo_store import demonstration_npz

ARMS = ("arm1", "arm2", "arm3")  # right, left, assistant: the arms at the ports of those names


def learn_knot(
    api: httpx.Client, seeds: Sequence[int] = (0, 1), *, jaws: Mapping[str, tuple[Sequence[float], float]] | None = None
) -> int:
    """The built-in knot task with the generated demonstrations of ``seeds`` imported and accepted; its id.
    ``jaws``: laid out for the jaws' ends (:func:`~services.skill_learning.core.demonstration.cell_jaws`)."""
    tasks = api.get("/api/skill_learning/tasks").json()["data"]
    tid = next(t["id"] for t in tasks if t.get("builtin") == "knot")
    for seed in seeds:
        npz = demonstration_npz(knot_tying_demonstration(seed, jaws=jaws), name=f"knot {seed}")
        r = api.post("/api/skill_learning/datasets/import", content=npz, params={"name": f"knot {seed}"})
        assert r.status_code == 201, r.text
        r = api.post("/api/skill_learning/demonstrations", json={"task_id": tid, "dataset_id": r.json()["id"]})
        assert r.status_code == 201 and r.json()["status"] == "accepted", r.text
    return int(tid)


def learn_assistant_part(api: httpx.Client, knot_task: int) -> int:
    """The knot's pre-programmed assistant track as a task of its own, learned from the knot's data sets; its id."""
    body = api.get(f"/api/skill_learning/tasks/{knot_task}").json()
    one = {
        "name": "assistant's part of the knot",
        "description": "strain, deliver, release, back (thesis 5.6)",
        "initial_condition": {"assistant": body["initial_condition"]["assistant"]},
        "tracks": [t for t in body["tracks"] if t["manipulator"] == "assistant"],
        "relations": [],
    }
    r = api.post("/api/skill_learning/tasks", json=one)
    assert r.status_code == 201, r.text
    tid = int(r.json()["id"])
    sets = [d for d in api.get("/api/skill_learning/datasets").json()["data"] if d["name"].startswith("knot ")]
    assert sets
    for ds in sets:
        r = api.post("/api/skill_learning/demonstrations", json={"task_id": tid, "dataset_id": ds["id"]})
        assert r.status_code == 201 and r.json()["status"] == "accepted", r.text
    return tid


def learned_starts(api: httpx.Client, task_id: int) -> dict[str, list[float]]:
    """Where demonstration 0's tracks started: the knot's initial condition at the learned place."""
    kb = api.get(f"/api/skill_learning/tasks/{task_id}/knowledge").json()["tasklets"]
    right = kb["right.1"]["instances"][0]["features"]
    plane = right["plane"]
    x, y = right["path"][0]
    start = np.asarray(plane["point"]) + x * np.asarray(plane["u"]) + y * np.asarray(plane["v"])
    return {
        "right": start.tolist(),
        "left": kb["left.1"]["instances"][0]["features"]["start_position"],
        "assistant": kb["assistant.1"]["instances"][0]["features"]["start_position"],
    }
