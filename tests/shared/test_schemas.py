import numpy as np
import pytest
from pydantic import ValidationError

from shared.kinematics.transforms import matrix_from_euler_zyx, transform_from
from shared.schemas import ArmState, JointState, OperatingState, Pose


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
