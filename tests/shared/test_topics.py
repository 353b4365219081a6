"""Subject names: the hierarchy, id validation, and wildcards against the NATS rules and a real server."""

from __future__ import annotations

from collections.abc import Callable

import nats
import pytest
from nats.js.api import StorageType
from nats.js.errors import NoStreamResponseError

from shared import topics
from shared.bus import EmbeddedNats, barrier
from shared.errors import InvalidInput

BUILDERS: list[tuple[Callable[[str], str], str, str]] = [
    (topics.arm_state, "arm", "aramis.gateway.arm.{}.state"),
    (topics.arm_command, "arm", "aramis.gateway.arm.{}.command"),
    (topics.arm_measured_js, "arm", "aramis.gateway.arm.{}.measured_js"),
    (topics.arm_measured_cp, "arm", "aramis.gateway.arm.{}.measured_cp"),
    (topics.arm_measured_cf, "arm", "aramis.gateway.arm.{}.measured_cf"),
    (topics.master_pose, "master", "aramis.haptics.master.{}.pose"),
    (topics.master_force, "master", "aramis.haptics.master.{}.force"),
    (topics.switch_state, "switch", "aramis.gateway.switch.{}.state"),
    (topics.health, "service", "aramis.health.{}"),
]
BUILDER_IDS = [b[0].__name__ for b in BUILDERS]


@pytest.mark.parametrize(("builder", "arg", "template"), BUILDERS, ids=BUILDER_IDS)
@pytest.mark.parametrize("ident", ["left", "melfa_1", "PSM-2", "kuka"])
def test_builders_follow_the_hierarchy(builder: Callable[[str], str], arg: str, template: str, ident: str) -> None:
    assert builder(ident) == template.format(ident)


def test_constants() -> None:
    assert topics.HEALTH_ALL == "aramis.health.*"
    assert topics.FLUID_GENERALIZE == "aramis.fluid.generalize"
    assert topics.FLUID_QUEUE == "fluid-workers"
    assert topics.RECORDING_STREAM == "ARAMIS_RECORDING"
    assert topics.ARM_MEASURED_JS_ALL == "aramis.gateway.arm.*.measured_js"
    assert topics.ARM_ALL == "aramis.gateway.arm.>"


BAD_IDS: list[object] = ["", "a.b", ".", "*", ">", "arm*", "a>", "a b", " left", "left\t", "l\neft", "\r", 3, None]


@pytest.mark.parametrize(("builder", "arg", "template"), BUILDERS, ids=BUILDER_IDS)
@pytest.mark.parametrize("bad", BAD_IDS, ids=repr)
def test_bad_ids_are_rejected_naming_the_argument(
    builder: Callable[[object], str], arg: str, template: str, bad: object
) -> None:
    with pytest.raises(InvalidInput) as info:
        builder(bad)
    assert info.value.field == arg
    assert arg in str(info.value)


def test_ids_with_nats_unfriendly_but_legal_characters_pass() -> None:
    # Only '.', '*', '>' and whitespace break a token; NATS accepts the rest.
    assert topics.arm_state("arm-1_ü") == "aramis.gateway.arm.arm-1_ü.state"


@pytest.mark.parametrize(
    ("pattern", "subject", "expected"),
    [
        ("a.b.c", "a.b.c", True),
        ("a.b.c", "a.b", False),
        ("a.b", "a.b.c", False),
        ("a.*.c", "a.x.c", True),
        ("a.*.c", "a.x.y.c", False),
        ("a.*", "a", False),
        ("a.>", "a.b", True),
        ("a.>", "a.b.c.d", True),
        ("a.>", "a", False),
        (">", "a", True),
        ("*", "a.b", False),
        ("*.*", "a.b", True),
        ("a.>.c", "a.b.c", False),  # '>' is only valid as the last token
    ],
)
def test_subject_matches_follows_the_nats_rules(pattern: str, subject: str, expected: bool) -> None:
    assert topics.subject_matches(pattern, subject) is expected


WILDCARDS: list[tuple[str, Callable[[str], str]]] = [
    (topics.ARM_STATE_ALL, topics.arm_state),
    (topics.ARM_COMMAND_ALL, topics.arm_command),
    (topics.ARM_MEASURED_JS_ALL, topics.arm_measured_js),
    (topics.ARM_MEASURED_CP_ALL, topics.arm_measured_cp),
    (topics.ARM_MEASURED_CF_ALL, topics.arm_measured_cf),
    (topics.MASTER_POSE_ALL, topics.master_pose),
    (topics.MASTER_FORCE_ALL, topics.master_force),
    (topics.SWITCH_STATE_ALL, topics.switch_state),
    (topics.HEALTH_ALL, topics.health),
]
ALL_BUILDERS = [b[0] for b in BUILDERS]


@pytest.mark.parametrize(("pattern", "builder"), WILDCARDS, ids=[w[0] for w in WILDCARDS])
def test_each_wildcard_matches_exactly_its_own_subjects(pattern: str, builder: Callable[[str], str]) -> None:
    for other in ALL_BUILDERS:
        for ident in ("left", "right"):
            assert topics.subject_matches(pattern, other(ident)) is (other is builder), (pattern, other(ident))


def test_arm_all_covers_every_arm_subject_and_nothing_else() -> None:
    for builder in ALL_BUILDERS:
        expected = builder.__name__.startswith("arm_")
        assert topics.subject_matches(topics.ARM_ALL, builder("left")) is expected


def test_recording_subjects_cover_measurements_not_commands() -> None:
    recorded = {
        topics.arm_state("left"),
        topics.arm_measured_js("left"),
        topics.arm_measured_cp("left"),
        topics.arm_measured_cf("left"),
        topics.master_pose("right"),
        topics.master_force("right"),
        topics.switch_state("clutch"),
    }
    not_recorded = {topics.arm_command("left"), topics.health("planner"), topics.FLUID_GENERALIZE}
    for subject in recorded:
        assert any(topics.subject_matches(p, subject) for p in topics.RECORDING_SUBJECTS), subject
    for subject in not_recorded:
        assert not any(topics.subject_matches(p, subject) for p in topics.RECORDING_SUBJECTS), subject


async def test_server_agrees_with_subject_matches(embedded_nats: EmbeddedNats) -> None:
    # An isolated server: on a shared one other traffic on aramis.> would reach these subscriptions.
    concrete = [builder(ident) for builder in ALL_BUILDERS for ident in ("left", "right")]
    concrete.append(topics.FLUID_GENERALIZE)
    patterns = [w[0] for w in WILDCARDS] + [topics.ARM_ALL]
    nc = await nats.connect(embedded_nats.url)
    try:
        subs = {p: await nc.subscribe(p) for p in patterns}
        for subject in concrete:
            await nc.publish(subject, subject.encode())
        # The server delivers to one connection in order, so once the barrier's own message is back every
        # message published before it has reached the subscriptions' queues.
        await barrier(nc)
        for pattern, sub in subs.items():
            received = set()
            while sub.pending_msgs:
                msg = await sub.next_msg(timeout=1)
                received.add(msg.subject)
            assert received == {s for s in concrete if topics.subject_matches(pattern, s)}, pattern
            assert received, pattern
    finally:
        await nc.close()


async def test_recording_stream_captures_its_subjects(embedded_nats: EmbeddedNats) -> None:
    nc = await nats.connect(embedded_nats.url)
    js = nc.jetstream()
    try:
        await js.add_stream(
            name=topics.RECORDING_STREAM, subjects=list(topics.RECORDING_SUBJECTS), storage=StorageType.MEMORY
        )
        try:
            await js.publish(topics.arm_measured_js("left"), b"js")
            with pytest.raises(NoStreamResponseError):  # no stream takes commands
                await js.publish(topics.arm_command("left"), b"not recorded")
            await js.publish(topics.switch_state("clutch"), b"sw")
            info = await js.stream_info(topics.RECORDING_STREAM)
            assert info.state.messages == 2
            first = await js.get_msg(topics.RECORDING_STREAM, 1)
            assert first.subject == "aramis.gateway.arm.left.measured_js"
        finally:
            await js.delete_stream(topics.RECORDING_STREAM)
    finally:
        await nc.close()
