"""Cell configuration: the built-in cells are valid and reachable; bad files name the field."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from shared.cell import CanBusConfig, arm_kinematics, builtin_cells, load_cell, parse_cell
from shared.errors import ConfigError, NotFound
from shared.kinematics.chain import (
    arm_joints_from_instrument_pose,
    instrument_pose_from_arm_joints,
    nominal_shaft_direction,
    straight_instrument_pose,
)
from shared.kinematics.robots import MELFA_RV6SL
from shared.kinematics.transforms import rotation_angle_between


def _minimal() -> dict[str, object]:
    return {
        "name": "lab",
        "ports": [{"name": "p", "position": [0.0, 1.0, 0.0]}],
        "arms": [
            {
                "name": "a",
                "model": "melfa_rv6sl",
                "port": "p",
                "mount": {"position": [0.4, 2.0, 0.4], "euler_zyx_deg": [0, 45, 180]},
                "max_joint_velocity": [1.0] * 6,
                "max_joint_acceleration": [5.0] * 6,
                "controller": {"protocol": "melfa-mxt", "port": 10001},
                "instrument": {"kind": "grasper", "shaft_length": 0.45, "wrist_length": 0.009},
            }
        ],
    }


def test_builtin_cells_describe_the_thesis_cells() -> None:
    assert set(builtin_cells()) >= {"aramis", "endopar"}
    aramis = load_cell("aramis")
    assert [a.model for a in aramis.arms] == ["melfa_rv6sl"] * 4
    assert {a.role for a in aramis.arms} == {"instrument", "assistant", "camera"}
    assert len(aramis.masters) == 2 and all(m.upside_down for m in aramis.masters)
    endopar = load_cell("endopar")
    assert sorted(a.model for a in endopar.arms) == ["kuka_kr6_2", "kuka_kr6_2", "staubli_rx90"]
    assert not any(m.upside_down for m in endopar.masters)
    # Every controller has its own socket in the simulated cell.
    for cell in (aramis, endopar):
        ports = [(a.controller.host, a.controller.port) for a in cell.arms]
        assert len(set(ports)) == len(ports)


@pytest.mark.parametrize("name", ["aramis", "endopar"])
def test_every_instrument_arm_reaches_its_port(name: str) -> None:
    """A straight instrument 7 cm inside each port is reachable with the arm's default branch."""
    cell = load_cell(name)
    for arm in cell.arms:
        k = arm_kinematics(cell, arm.name)
        T_0_V = straight_instrument_pose(k, 0.07)
        # V lies 7 cm past the port along the shaft, the instrument straight along it.
        assert np.isclose(np.linalg.norm(T_0_V[:3, 3] - k.port), 0.07)
        np.testing.assert_allclose(T_0_V[:3, 0], nominal_shaft_direction(k), atol=1e-15)
        sol = arm_joints_from_instrument_pose(k, T_0_V)
        lo, hi = arm.robot.joint_limits.T
        assert np.all((sol.q >= lo) & (sol.q <= hi))
        back = instrument_pose_from_arm_joints(k, sol.q, sol.trocar.roll, sol.trocar.wrist, sol.trocar.yaw)
        assert np.linalg.norm(back[:3, 3] - T_0_V[:3, 3]) < 1e-9
        assert rotation_angle_between(back[:3, :3], T_0_V[:3, :3]) < 1e-9


def test_degrees_are_converted_and_both_forms_rejected() -> None:
    data = _minimal()
    arm = data["arms"][0]  # type: ignore[index]
    arm["joint_limits_deg"] = [[-90, 90]] * 6
    cell = parse_cell(data)
    np.testing.assert_allclose(cell.arms[0].robot.joint_limits, [[-math.pi / 2, math.pi / 2]] * 6)
    assert cell.arms[0].mount.euler_zyx == pytest.approx([0.0, math.pi / 4, math.pi])
    arm["joint_limits"] = [[-1, 1]] * 6
    with pytest.raises(ConfigError, match="either joint_limits or joint_limits_deg"):
        parse_cell(data)


def test_the_jerk_limit_defaults_from_the_acceleration_and_can_be_given() -> None:
    data = _minimal()
    arm = parse_cell(data).arms[0]
    # filled in as loaded, so that the configuration shown names the limit in force
    assert arm.max_joint_jerk == pytest.approx([5.0 / 0.05] * 6)
    data["arms"][0]["max_joint_jerk_deg"] = [3000.0] * 6  # type: ignore[index]
    assert parse_cell(data).arms[0].max_joint_jerk == pytest.approx([math.radians(3000.0)] * 6)


def test_configured_limits_and_branch_reach_the_model() -> None:
    data = _minimal()
    data["arms"][0]["default_branch"] = {"shoulder": -1, "elbow": 1, "wrist": -1}  # type: ignore[index]
    robot = parse_cell(data).arms[0].robot
    assert robot.default_branch == (-1, 1, -1)
    np.testing.assert_array_equal(robot.a, MELFA_RV6SL.a)


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["arms"][0]["instrument"].update(shaft_length=-0.1), "arms[0].instrument.shaft_length"),
        (lambda d: d["arms"][0]["instrument"].update(wrist_length=0.0), "arms[0].instrument.wrist_length"),
        (lambda d: d["arms"][0]["instrument"].update(jaw_limits=[-0.1, 1.0]), "arms[0].instrument"),
        (
            lambda d: d["arms"][0]["instrument"].update(force_sensor={"can_node": 17, "max_force": 0.0}),
            "arms[0].instrument.force_sensor.max_force",
        ),
        (
            lambda d: d["arms"][0]["instrument"].update(force_sensor={"can_node": 17, "max_force": float("inf")}),
            "arms[0].instrument.force_sensor.max_force",
        ),
        (lambda d: d["arms"][0].update(model="puma560"), "arms[0].model"),
        (lambda d: d["arms"][0].update(port="nowhere"), "<root>"),
        (lambda d: d["arms"][0]["controller"].update(port=70000), "arms[0].controller.port"),
        (lambda d: d["arms"][0].update(joint_limits=[[1, -1]] * 6), "arms[0].joint_limits"),
        (lambda d: d["arms"][0].update(max_joint_velocity=[1.0] * 5), "arms[0].max_joint_velocity"),
        (lambda d: d["arms"][0].update(max_joint_jerk=[100.0] * 5 + [0.0]), "arms[0].max_joint_jerk"),
        (lambda d: d["arms"][0]["mount"].update(position=[0, float("nan"), 0]), "arms[0].mount.position"),
        (lambda d: d["arms"][0].update(colour="red"), "arms[0].colour"),
        (lambda d: d["arms"].append(dict(d["arms"][0])), "<root>"),
    ],
)
def test_bad_cells_name_the_field(mutate: object, field: str) -> None:
    data = _minimal()
    mutate(data)  # type: ignore[operator]
    with pytest.raises(ConfigError) as info:
        parse_cell(data, source="lab.toml")
    assert info.value.field == field
    assert "lab.toml" in info.value.message


def test_the_force_limit_defaults_below_the_amplifier_range_and_can_be_switched_off() -> None:
    data = _minimal()
    data["arms"][0]["instrument"]["force_sensor"] = {"can_node": 17}  # type: ignore[index]
    sensor = parse_cell(data).arms[0].instrument.force_sensor  # type: ignore[union-attr]
    assert sensor is not None and sensor.max_force is not None
    # 16-bit counts (thesis 2.6) at the default gain: the limit must be a force the gauges can read.
    assert sensor.max_force < 32767 * min(sensor.gain)
    data["arms"][0]["instrument"]["force_sensor"] = {"can_node": 17, "max_force": None}  # type: ignore[index]
    assert parse_cell(data).arms[0].instrument.force_sensor.max_force is None  # type: ignore[union-attr]
    aramis = load_cell("aramis")
    assert {a.instrument.force_sensor.max_force for a in aramis.arms if a.instrument and a.instrument.force_sensor} == {
        sensor.max_force
    }


def test_unknown_references_are_not_found() -> None:
    cell = parse_cell(_minimal())
    with pytest.raises(NotFound, match="no arm 'b'"):
        cell.arm("b")
    with pytest.raises(NotFound, match="no port"):
        cell.port("q")


def test_files_that_are_not_cells(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no built-in cell"):
        load_cell("nosuchcell")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = 'x'\narms = [\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_cell(broken)
    with pytest.raises(ConfigError, match="cannot read"):
        load_cell(tmp_path / "missing.toml")


def test_can_nodes_must_be_unique_on_the_bus() -> None:
    data = _minimal()
    data["arms"][0]["instrument"].update(drive_node=5, force_sensor={"can_node": 5})  # type: ignore[index]
    with pytest.raises(ConfigError) as info:
        parse_cell(data, source="lab.toml")
    assert "arms[0].instrument.force_sensor.can_node" in info.value.message
    assert "drive_node" in info.value.message
    data["arms"][0]["instrument"]["force_sensor"] = {"can_node": 0x40}  # type: ignore[index]
    with pytest.raises(ConfigError, match=r"switches\.can_node"):
        parse_cell(data, source="lab.toml")


def test_can_bus_settings_reach_python_can() -> None:
    data = _minimal()
    data["can"] = {"interface": "socketcan", "channel": "can0", "bitrate": 500000, "options": {"fd": False}}
    cell = parse_cell(data)
    assert cell.can.bus_kwargs() == {"interface": "socketcan", "channel": "can0", "bitrate": 500000, "fd": False}
    # The built-in cells run on the multicast bus that crosses processes without a kernel module.
    aramis = load_cell("aramis")
    assert aramis.can.bus_kwargs()["interface"] == "udp_multicast"
    # ... whose frames stay on this machine unless the options say otherwise
    assert aramis.can.bus_kwargs()["hop_limit"] == 0
    assert CanBusConfig(options={"hop_limit": 1}).bus_kwargs()["hop_limit"] == 1
    nodes = [a.instrument.drive_node for a in aramis.arms if a.instrument and a.instrument.drive_node]
    assert nodes == [1, 2, 3]
