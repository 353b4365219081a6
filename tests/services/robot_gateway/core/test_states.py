"""ArmStateMachine: the CRTK operating states of one arm, their transitions and refusals."""

from __future__ import annotations

import pytest

from services.robot_gateway.core.states import ArmStateMachine
from shared.errors import InvalidInput, StateConflict
from shared.schemas.state import ArmState, OperatingState

DISABLED, ENABLED, PAUSED, FAULT = (
    OperatingState.DISABLED,
    OperatingState.ENABLED,
    OperatingState.PAUSED,
    OperatingState.FAULT,
)


def machine_in(state: OperatingState, *, homed: bool = True) -> ArmStateMachine:
    arm = ArmStateMachine("psm1")
    arm.set_homed(homed)
    if state is FAULT:
        arm.to_fault("drive 3 overcurrent")
        return arm
    if state is not DISABLED:
        arm.enable()
    if state is PAUSED:
        arm.pause()
    assert arm.state is state
    return arm


def test_starts_disabled_not_homed_not_busy() -> None:
    arm = ArmStateMachine("psm1")
    assert arm.arm == "psm1"
    assert arm.state is DISABLED
    assert (arm.is_homed, arm.is_busy, arm.fault) == (False, False, None)


def test_an_arm_needs_a_name() -> None:
    with pytest.raises(InvalidInput):
        ArmStateMachine("")


def test_enable_disable_round_trip() -> None:
    arm = ArmStateMachine("psm1")
    arm.enable()
    assert arm.state is ENABLED
    arm.enable()  # no-op
    assert arm.state is ENABLED
    arm.set_busy(True)
    arm.disable()
    assert arm.state is DISABLED
    assert not arm.is_busy
    arm.disable()  # no-op
    assert arm.state is DISABLED


def test_pause_and_resume() -> None:
    arm = machine_in(ENABLED)
    arm.set_busy(True)
    arm.pause()
    assert arm.state is PAUSED
    assert arm.is_busy  # the suspended motion is still there to resume
    arm.resume()
    assert arm.state is ENABLED
    assert arm.is_busy


def test_disable_from_paused_ends_the_motion() -> None:
    arm = machine_in(ENABLED)
    arm.set_busy(True)
    arm.pause()
    arm.disable()
    assert arm.state is DISABLED
    assert not arm.is_busy


@pytest.mark.parametrize(
    ("state", "command"),
    [
        (PAUSED, "enable"),
        (FAULT, "enable"),
        (DISABLED, "pause"),
        (PAUSED, "pause"),
        (FAULT, "pause"),
        (DISABLED, "resume"),
        (ENABLED, "resume"),
        (FAULT, "resume"),
        (DISABLED, "reset"),
        (ENABLED, "reset"),
        (PAUSED, "reset"),
    ],
)
def test_conflicts_name_arm_command_and_state(state: OperatingState, command: str) -> None:
    arm = machine_in(state)
    with pytest.raises(StateConflict) as info:
        getattr(arm, command)()
    message = str(info.value)
    assert "psm1" in message
    assert command in message
    assert state.value in message
    assert arm.state is state  # a refused command changes nothing


def test_enable_in_fault_says_reset_first() -> None:
    arm = machine_in(FAULT)
    with pytest.raises(StateConflict, match="reset first"):
        arm.enable()


@pytest.mark.parametrize("state", [DISABLED, ENABLED, PAUSED])
def test_any_state_can_fault(state: OperatingState) -> None:
    arm = machine_in(state)
    if state is not DISABLED:
        arm.set_busy(True)
    arm.to_fault("following error on j2")
    assert arm.state is FAULT
    assert arm.fault == "following error on j2"
    assert not arm.is_busy


def test_the_fault_is_latched_with_its_first_reason() -> None:
    arm = machine_in(FAULT)
    arm.to_fault("bus off")
    assert arm.fault == "drive 3 overcurrent"
    arm.disable()  # allowed, and keeps the fault
    assert arm.state is FAULT
    assert arm.fault == "drive 3 overcurrent"


def test_reset_goes_to_disabled_never_enabled() -> None:
    arm = machine_in(ENABLED)
    arm.to_fault("estop")
    arm.reset()
    assert arm.state is DISABLED
    assert arm.fault is None
    assert arm.motion_refusal() is not None
    arm.enable()
    assert arm.motion_refusal() is None


def test_homing_survives_a_fault() -> None:
    arm = machine_in(ENABLED)
    arm.to_fault("estop")
    arm.reset()
    assert arm.is_homed
    arm.set_homed(False)
    assert not arm.is_homed


@pytest.mark.parametrize("state", [DISABLED, FAULT])
def test_busy_is_refused_where_no_motion_can_run(state: OperatingState) -> None:
    arm = machine_in(state)
    with pytest.raises(StateConflict):
        arm.set_busy(True)
    assert not arm.is_busy
    arm.set_busy(False)  # always allowed


def test_motion_needs_enabled_and_homed() -> None:
    assert machine_in(ENABLED).motion_refusal() is None

    not_homed = machine_in(ENABLED, homed=False).motion_refusal()
    assert not_homed is not None
    assert (not_homed.code, not_homed.field) == ("state", "state")
    assert "not homed" in not_homed.reason

    for state in (DISABLED, PAUSED):
        refusal = machine_in(state).motion_refusal()
        assert refusal is not None
        assert (refusal.code, refusal.field) == ("state", "state")
        assert state.value in refusal.reason
        assert "psm1" in refusal.reason

    fault = machine_in(FAULT).motion_refusal()
    assert fault is not None
    assert "FAULT" in fault.reason
    assert "drive 3 overcurrent" in fault.reason


def test_snapshot() -> None:
    arm = machine_in(ENABLED)
    arm.set_busy(True)
    assert arm.snapshot(12.5) == ArmState(
        arm="psm1", state=ENABLED, is_homed=True, is_busy=True, fault=None, stamp=12.5
    )
    arm.to_fault("estop")
    snap = arm.snapshot(13.0)
    assert (snap.state, snap.fault, snap.is_busy) == (FAULT, "estop", False)


@pytest.mark.parametrize("stamp", [-1.0, float("nan"), float("inf")])
def test_snapshot_needs_a_valid_stamp(stamp: float) -> None:
    with pytest.raises(InvalidInput):
        ArmStateMachine("psm1").snapshot(stamp)
