import json

import numpy as np
import pytest
from pydantic import ValidationError

from shared.kinematics.transforms import matrix_from_euler_zyx, transform_from
from shared.schemas import ArmState, JointState, OperatingState, Pose
from shared.schemas.fluid import ErrorBody, GeneralizeRequest, request_from_json
from shared.schemas.samples import ActivityAnnotation, ArmJointSample, RecordingStop


def test_pose_round_trips_a_transform() -> None:
    T = transform_from(matrix_from_euler_zyx(0.3, -1.1, 2.0), [0.1, 1.2, -0.3])
    pose = Pose.from_matrix(T, frame="0", child="arm1/tip")
    back = Pose.model_validate_json(pose.model_dump_json()).to_matrix()
    np.testing.assert_allclose(back, T, atol=1e-12)


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"frame": "0", "position": [0, 0]}, "position"),
        ({"frame": "0", "position": [0, 0, float("nan")]}, "position"),
        ({"frame": "0", "position": [0, 0, 0], "orientation": [2, 0, 0, 0]}, "unit quaternion"),
        ({"frame": "", "position": [0, 0, 0]}, "frame"),
        ({"frame": "0", "position": [0, 0, 0], "extra": 1}, "extra"),
    ],
)
def test_pose_rejects_bad_input_naming_it(body: dict[str, object], field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        Pose.model_validate(body)


def test_joint_state_lengths_must_match() -> None:
    JointState(name=["j1", "j2"], position=[0.0, 1.0], stamp=1.0)
    with pytest.raises(ValidationError, match="velocity has 1 values for 2 joint names"):
        JointState(name=["j1", "j2"], position=[0.0, 1.0], velocity=[0.0], stamp=1.0)


def test_arm_state_uses_crtk_names() -> None:
    s = ArmState(arm="arm1", state="FAULT", fault="controller silent", stamp=1.0)
    assert s.state is OperatingState.FAULT
    assert {m.value for m in OperatingState} == {"DISABLED", "ENABLED", "PAUSED", "FAULT"}
    with pytest.raises(ValidationError, match="state"):
        ArmState(arm="arm1", state="RUNNING", stamp=1.0)


# --- numbers that are numbers (shared.schemas.numbers) ------------------------------------------------------------


def _locs(exc: pytest.ExceptionInfo[ValidationError]) -> set[tuple[int | str, ...]]:
    return {tuple(e["loc"]) for e in exc.value.errors()}


@pytest.mark.parametrize("bad", [True, False, "0.1", "1", None])
def test_a_pose_holds_numbers_not_bools_or_strings(bad: object) -> None:
    with pytest.raises(ValidationError) as exc:
        Pose.model_validate({"frame": "0", "position": [0.1, bad, 0.2]})
    assert _locs(exc) == {("position", 1)}
    with pytest.raises(ValidationError) as exc:
        Pose.model_validate_json(json.dumps({"frame": "0", "position": [0.1, bad, 0.2]}))
    assert _locs(exc) == {("position", 1)}


def test_a_pose_takes_integers_and_numpy_floats() -> None:
    assert Pose.model_validate_json('{"frame": "0", "position": [0, 1, 2]}').position == [0.0, 1.0, 2.0]
    # what the gateway and the feeds build their samples from
    p = Pose(frame="0", position=np.array([0.1, 0.2, 0.3]), orientation=[np.float64(1.0), 0, 0, 0])  # type: ignore[arg-type]
    assert p.position == pytest.approx([0.1, 0.2, 0.3]) and all(type(v) is float for v in p.position)
    p32 = Pose(frame="0", position=list(np.array([0.1, 0.2, 0.3], dtype=np.float32)))
    assert p32.position == pytest.approx([0.1, 0.2, 0.3])
    s = ArmJointSample(arm="arm1", stamp=np.float64(1.0), setpoint=np.zeros(6).tolist(), measured=list(np.zeros(6)))
    assert s.measured == [0.0] * 6 and type(s.stamp) is float


def test_recording_requests_hold_numbers_in_range() -> None:
    for bad in (2**63, 2**31, True, "1"):
        with pytest.raises(ValidationError) as exc:
            ActivityAnnotation.model_validate_json(json.dumps({"code": bad}))
        assert _locs(exc) == {("code",)}
    with pytest.raises(ValidationError) as exc:
        RecordingStop.model_validate_json('{"wait": "5"}')
    assert _locs(exc) == {("wait",)}
    assert RecordingStop.model_validate_json('{"wait": 5}').wait == 5.0


def _fluid_request(**changes: object) -> str:
    body: dict[str, object] = {"t": [0.0, 0.5, 1.0], "xy": [[0, 0], [0.5, 0.1], [1, 0]], "start": [0, 0.05]}
    return json.dumps({**body, **changes})


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"grid": True}, "grid"),
        ({"grid": "100"}, "grid"),
        ({"grid": 2**63}, "grid"),
        ({"t": [0.0, "0.5", 1.0]}, "t.1"),
        ({"xy": [[0, 0], [False, 0.1], [1, 0]]}, "xy.1.0"),
        ({"start": ["0", 0.05]}, "start.0"),
        ({"rate": True}, "rate"),
        ({"obstacles": [{"kind": "circle", "x": 0.5, "y": 0.5, "r": "0.1"}]}, "obstacles.0.r"),
    ],
)
def test_a_fluid_request_holds_numbers_in_range(changes: dict[str, object], field: str) -> None:
    body = request_from_json(_fluid_request(**changes))
    assert isinstance(body, ErrorBody) and body.field == field, body


def test_a_fluid_request_takes_integers_for_floats() -> None:
    request = request_from_json(_fluid_request(grid=64, rate=100, settings={"sink_cells": 3, "reynolds": 60}))
    assert isinstance(request, GeneralizeRequest), request
    assert (
        request.xy[2] == (1.0, 0.0) and request.rate == 100.0 and request.settings == {"sink_cells": 3, "reynolds": 60}
    )
