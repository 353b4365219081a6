"""The skill-learning app's body limits: the data set import takes an NPZ export of megabytes, nothing else does."""

from __future__ import annotations

import io
import json

import numpy as np

from services.http import DEFAULT_BODY_LIMIT, ROUTE_BODY_LIMITS
from tests.services.skill_learning.conftest import Service


def _export(samples: int) -> bytes:
    """An export (``aramis-dataset-npz/1``) of one master's pose stream, uncompressed."""
    columns = ["x", "y", "z", "qw", "qx", "qy", "qz"]
    meta = {
        "format": "aramis-dataset-npz/1",
        "dataset": {"name": "big"},
        "streams": {"master.right.pose": {"columns": columns}},
    }
    values = np.random.default_rng(0).normal(size=(samples, len(columns)))
    arrays = {"master.right.pose/t": np.arange(float(samples)), "master.right.pose/values": values}
    out = io.BytesIO()
    np.savez(out, meta=np.array(json.dumps(meta)), **arrays)  # type: ignore[arg-type]
    return out.getvalue()


async def test_only_the_import_takes_a_body_over_a_mebibyte(service: Service) -> None:
    c = service.client
    assert ROUTE_BODY_LIMITS["skill_learning"]["/api/datasets/import"] > 3 * DEFAULT_BODY_LIMIT
    # 3 MiB that are not an export: past the body limit, refused by the import itself.
    r = await c.post("/api/datasets/import", params={"name": "junk"}, content=b"\x00" * (3 * DEFAULT_BODY_LIMIT))
    assert r.status_code == 422 and r.json()["field"] == "file"
    export = _export(50_000)
    assert len(export) > 3 * DEFAULT_BODY_LIMIT
    r = await c.post("/api/datasets/import", content=export)
    assert r.status_code == 201, r.text
    # Any other route: 413 from the declared length, before the app parses anything.
    r = await c.post("/api/recording/start", content=b"{" + b" " * DEFAULT_BODY_LIMIT + b"}")
    assert r.status_code == 413 and "1 MiB" in r.json()["message"]
