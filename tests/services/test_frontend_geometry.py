"""``GET /api/cell/geometry``: the numbers the 3-D view draws with are the kinematics' and the collision model's.

The page's forward kinematics on these numbers is held to :mod:`shared.kinematics` in
``tests/web/test_cell_view.py``; here the endpoint itself: served for the configured cell, every arm with
the robot model's DH table, the base pose of the cell file and the collision checker's boxes.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.frontend.main import create_app
from services.frontend.settings import FrontendSettings
from shared.cell import load_cell
from shared.collision.models import ArmCollisionModel


@pytest.fixture
def client(tmp_path: Path, nats_url: str) -> Iterator[TestClient]:
    settings = FrontendSettings(data_dir=tmp_path, nats_url=nats_url, cell="endopar")
    with TestClient(create_app(settings)) as c:
        yield c


def test_the_geometry_of_the_configured_cell_is_the_kinematics_and_collision_models(client: TestClient) -> None:
    body = client.get("/api/cell/geometry").json()
    cell = load_cell("endopar")
    assert body["cell"] == "endopar" and [a["name"] for a in body["arms"]] == [a.name for a in cell.arms]
    for got, arm in zip(body["arms"], cell.arms, strict=True):
        np.testing.assert_array_equal(got["T_0_R"], arm.T_0_R)
        for key in ("alpha", "a", "d", "joint_sign", "joint_offset"):
            np.testing.assert_array_equal(got["dh"][key], getattr(arm.robot, key))
        np.testing.assert_array_equal(got["joint_limits"], arm.robot.joint_limits)
        model = ArmCollisionModel.from_arm(arm)
        assert [(p["name"], p["frame"]) for p in got["parts"]] == [(p.name, p.frame) for p in model.parts]
        for p, want in zip(got["parts"], model.parts, strict=True):
            np.testing.assert_array_equal(p["lo"], want.lo)
            np.testing.assert_array_equal(p["hi"], want.hi)
        assert (got["instrument"] is None) == (arm.instrument is None)
    assert {p["name"] for p in body["ports"]} == {p.name for p in cell.ports}
    assert [m["name"] for m in body["masters"]] == [m.name for m in cell.masters]
