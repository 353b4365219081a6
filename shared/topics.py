"""NATS subject names, in one place (docs/architecture.md, "Bus subjects").

Every subject a service publishes or subscribes to is built here, so a rename
is one edit and a typo is an ``AttributeError`` instead of a silent mismatch.
The hierarchy is::

    aramis.<service>.<entity>.<id>.<what>

``<service>`` is the service that owns (publishes) the subject, ``<entity>``
the kind of thing it describes (``arm``, ``master``, ``switch``), ``<id>`` the
instance from the cell file and ``<what>`` the CRTK-style quantity
(``measured_js``, ``measured_cp``, ``measured_cf``) or the message kind
(``state``, ``command``). Service-wide subjects drop the entity and id:
``aramis.health.<service>``, ``aramis.fluid.generalize``.

Choices made here:

* Ids are validated before they become a subject token: a ``.`` would add a
  level, ``*`` / ``>`` would turn a publish subject into a wildcard and
  whitespace breaks the protocol line. Such an id raises :class:`InvalidInput`
  naming the argument, at the call site rather than deep in nats-py.
* Wildcard patterns for "every arm" and so on are constants next to the
  builders (``ARM_MEASURED_JS_ALL``), so subscribers never assemble ``*`` by
  hand. :func:`subject_matches` implements the NATS matching rules for checks
  that must not need a server (a stream's subjects, a test).
* Forces rendered on a master are published by the haptics service that
  drives the device, so ``master_force`` lives under ``aramis.haptics`` with
  ``master_pose``; the foot switches are read by the gateway's HAL and live
  under ``aramis.gateway``.
* ``RECORDING_STREAM`` is the JetStream stream that keeps what a demonstration
  is made of (measured arm data and states, master poses and forces, switch
  states, gripper states) across a restart of the recorder. It captures the subjects the
  gateway and haptics publish anyway, so publishers do not know whether a
  recording runs; its retention is the recorder's decision, not a name.
"""

from __future__ import annotations

from typing import Final

from shared.errors import InvalidInput

PREFIX: Final = "aramis"

# Service tokens, the second level of every subject.
GATEWAY: Final = "gateway"
HAPTICS: Final = "haptics"
PLANNER: Final = "planner"
SKILL_LEARNING: Final = "skill_learning"
FLUID: Final = "fluid"
DEVICE_SIM: Final = "device_sim"

_FORBIDDEN = frozenset(".*>")


def validate_token(value: object, *, name: str) -> str:
    """Return ``value`` if it can be one subject token, else raise :class:`InvalidInput` naming ``name``.

    A token is a non-empty string without ``.``, ``*``, ``>`` or whitespace.
    """
    if not isinstance(value, str):
        raise InvalidInput(f"Expected {name} to be a string, got {type(value).__name__}", field=name, value=value)
    if not value:
        raise InvalidInput(f"Expected {name} to be a non-empty subject token, got ''", field=name, value=value)
    bad = sorted({c for c in value if c in _FORBIDDEN or c.isspace()})
    if bad:
        raise InvalidInput(
            f"Expected {name} without '.', '*', '>' or whitespace (one NATS subject token), got {value!r}",
            field=name,
            value=value,
            forbidden=[repr(c) for c in bad],
        )
    return value


def _subject(*tokens: str) -> str:
    return ".".join((PREFIX, *tokens))


# --- arms (robot_gateway) -------------------------------------------------------------------------------------------


def arm_state(arm: str) -> str:
    """Operating state of an arm (DISABLED / ENABLED / PAUSED / FAULT, is_homed, is_busy)."""
    return _subject(GATEWAY, "arm", validate_token(arm, name="arm"), "state")


def arm_command(arm: str) -> str:
    """Commands to an arm: enable / disable / pause / resume / home and motion commands."""
    return _subject(GATEWAY, "arm", validate_token(arm, name="arm"), "command")


def arm_measured_js(arm: str) -> str:
    """Measured joint state of an arm (positions in rad or m, velocities, efforts)."""
    return _subject(GATEWAY, "arm", validate_token(arm, name="arm"), "measured_js")


def arm_measured_cp(arm: str) -> str:
    """Measured Cartesian pose of an arm's tool."""
    return _subject(GATEWAY, "arm", validate_token(arm, name="arm"), "measured_cp")


def arm_measured_cf(arm: str) -> str:
    """Measured Cartesian force/torque at an arm's tool (N, N m)."""
    return _subject(GATEWAY, "arm", validate_token(arm, name="arm"), "measured_cf")


def arm_rejection(arm: str) -> str:
    """Setpoints and streamed commands of an arm the gateway refused (shared.schemas.state.CommandRejection)."""
    return _subject(GATEWAY, "arm", validate_token(arm, name="arm"), "rejection")


def arm_gripper(arm: str) -> str:
    """Gripper state of an arm's instrument (closed or open), published when it changes."""
    return _subject(GATEWAY, "arm", validate_token(arm, name="arm"), "gripper")


ARM_STATE_ALL: Final = _subject(GATEWAY, "arm", "*", "state")
ARM_COMMAND_ALL: Final = _subject(GATEWAY, "arm", "*", "command")
ARM_MEASURED_JS_ALL: Final = _subject(GATEWAY, "arm", "*", "measured_js")
ARM_MEASURED_CP_ALL: Final = _subject(GATEWAY, "arm", "*", "measured_cp")
ARM_MEASURED_CF_ALL: Final = _subject(GATEWAY, "arm", "*", "measured_cf")
ARM_GRIPPER_ALL: Final = _subject(GATEWAY, "arm", "*", "gripper")
ARM_REJECTION_ALL: Final = _subject(GATEWAY, "arm", "*", "rejection")
ARM_ALL: Final = _subject(GATEWAY, "arm", ">")

# --- masters (haptics) ----------------------------------------------------------------------------------------------


def master_pose(master: str) -> str:
    """Pose of a master device's stylus (PHANToM)."""
    return _subject(HAPTICS, "master", validate_token(master, name="master"), "pose")


def master_force(master: str) -> str:
    """Force rendered on a master device (N)."""
    return _subject(HAPTICS, "master", validate_token(master, name="master"), "force")


MASTER_POSE_ALL: Final = _subject(HAPTICS, "master", "*", "pose")
MASTER_FORCE_ALL: Final = _subject(HAPTICS, "master", "*", "force")

# --- foot switches (robot_gateway) ----------------------------------------------------------------------------------


def switch_state(switch: str) -> str:
    """State of a foot switch (pressed or released)."""
    return _subject(GATEWAY, "switch", validate_token(switch, name="switch"), "state")


SWITCH_STATE_ALL: Final = _subject(GATEWAY, "switch", "*", "state")

# --- health ---------------------------------------------------------------------------------------------------------


def health(service: str) -> str:
    """Periodic liveness report of one service."""
    return _subject("health", validate_token(service, name="service"))


HEALTH_ALL: Final = _subject("health", "*")

# --- fluid worker (request/reply behind a queue group) --------------------------------------------------------------

FLUID_GENERALIZE: Final = _subject(FLUID, "generalize")
FLUID_QUEUE: Final = "fluid-workers"

# --- recording (JetStream) ------------------------------------------------------------------------------------------

RECORDING_STREAM: Final = "ARAMIS_RECORDING"
RECORDING_SUBJECTS: Final[tuple[str, ...]] = (
    ARM_STATE_ALL,
    ARM_MEASURED_JS_ALL,
    ARM_MEASURED_CP_ALL,
    ARM_MEASURED_CF_ALL,
    ARM_GRIPPER_ALL,
    MASTER_POSE_ALL,
    MASTER_FORCE_ALL,
    SWITCH_STATE_ALL,
)

# Requests to the recorder (skill_learning). The gateway calls start when online control starts with "write data"
# and a data set name (thesis 3.4.1), and stop when it ends; the browser reaches the same functions over REST.
RECORDING_START: Final = _subject(SKILL_LEARNING, "recording", "start")
RECORDING_STOP: Final = _subject(SKILL_LEARNING, "recording", "stop")
RECORDING_STATUS: Final = _subject(SKILL_LEARNING, "recording", "status")
RECORDING_ACTIVITY: Final = _subject(SKILL_LEARNING, "recording", "activity")


def subject_matches(pattern: str, subject: str) -> bool:
    """Whether the concrete ``subject`` matches ``pattern`` under NATS rules.

    ``*`` matches exactly one token, ``>`` one or more trailing tokens; every
    other token must be equal.
    """
    p_tokens = pattern.split(".")
    s_tokens = subject.split(".")
    for i, p in enumerate(p_tokens):
        if p == ">":
            return i == len(p_tokens) - 1 and len(s_tokens) > i
        if i >= len(s_tokens):
            return False
        if p != "*" and p != s_tokens[i]:
            return False
    return len(p_tokens) == len(s_tokens)
