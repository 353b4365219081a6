"""The built-in task patterns: surgical knot tying (thesis 5.6, fig. 5.5 and 5.21).

Three tracks (thesis 5.6): the dominant right hand, the subordinate left hand
and the assistant gripper, whose behaviour is scaffolding and therefore
pre-programmed, not learned. Initial condition (thesis 5.6): the needle is
through the tissue; the right hand holds the needle (the proximal end of the
thread), the assistant holds the loose end, the left gripper is open.

The sequence, with the sentence of 5.6 / 5.7 each tasklet comes from:

==============  ============  ==================================================  =====================
id              type          what                                                 ends at
==============  ============  ==================================================  =====================
left.1          linear        to where the thread can be wrapped around it         movement cluster
right.1         2d            to the first tangential contact of thread and left   turning point (max)
                              gripper, sidestepping it (5.7.1: "a maximum ... is
                              reached after the first tasklet of the right hand")
right.2         2d            wind the thread about the left gripper               movement cluster
left.2          synchronized  follow the winding, bound to right.2                 synced: end of right.2
assistant.1     force         strain the thread (pre-programmed)                   force threshold
left.3          linear        towards the end of the thread                        movement cluster
right.3         linear        compensate the left hand's move                      synced: left.4 closes
assistant.2     linear        deliver the thread to the left gripper               movement cluster
left.4          linear        grab the thread                                      gripper closed
assistant.3     linear        release the thread                                   gripper opened
right.4/left.5  force         tighten in opposed directions, release together     gripper opened
right.5/left.6  linear        back towards the initial positions                   movement cluster
assistant.4     linear        back towards its initial position                    movement cluster
==============  ============  ==================================================  =====================

Relations: ``left.1 < right.1`` (5.7.6: the first 2-D movement of track 1
waits for the left gripper's linear movement); ``right.2 < assistant.1``
(strain after winding); ``assistant.1 < left.3`` ("Now, the left gripper can
perform a linear movement"); ``left.3 < assistant.2 < left.4 < assistant.3``
(deliver, grab, release); ``assistant.3 < right.4`` and ``assistant.3 <
left.5`` (tighten once released); ``right.4 = left.5`` (the two grippers pull
together and "the opening of the gripper has to be synchronized").

Where the text leaves a choice:

* The tightening tasklets end at gripper_opened, not at a force threshold:
  "the forces are not explicitly defined within the task, but generalized
  from the demonstrations" (5.6), and the thread is released once the force
  is exceeded, so the user's opening of the gripper ends the primitive and
  the force it reached is what feature extraction keeps (5.7.3).
* The assistant's strain is pre-programmed, so its force threshold must be in
  the task; the thesis gives no number, :data:`ASSISTANT_STRAIN_N` is ours.
* The right hand's compensating linear motion (5.6: "two independent linear
  motions") starts when the winding ends, as the left hand's does, and ends
  when the left gripper closes on the thread, the synced event of fig. 1.5
  ("until a synced event ... corresponds to the 'gripper state changed' event
  in track no. 2"); its end therefore waits for the delivery.
* Picking up the thread is its own short tasklet of the left hand (left.4),
  because the assistant delivers it between the left hand's arrival and the
  close; the release of the assistant (assistant.3) likewise.
* The assistant returning to its initial position (assistant.4) reads "the
  grippers are moved back toward their initial positions" as all three.
* Fig. 5.22 shows six primitives of the right hand; the text describes five
  movements of it, and no sixth is invented here.
"""

from __future__ import annotations

from services.skill_learning.core.tasks import (
    Event,
    EventType,
    Extremum,
    GripperState,
    ManipulatorCondition,
    Relation,
    RelationType,
    Role,
    Task,
    Tasklet,
    TaskletType,
    Track,
)

KNOT_KEY = "knot"
KNOT_NAME = "knot tying"
ASSISTANT_STRAIN_N = 1.0  # N; our choice, the thesis gives no value


def _t(tid: str, kind: TaskletType, label: str, event: Event, partner: str | None = None) -> Tasklet:
    return Tasklet(id=tid, type=kind, label=label, event=event, partner=partner)


def _ev(kind: EventType, **fields: object) -> Event:
    return Event.model_validate({"type": kind, **fields})


def knot_tying_task() -> Task:
    """The knot-tying task of thesis 5.6 (fig. 5.5, 5.21); a fresh object on every call."""
    cluster = EventType.MOVEMENT_CLUSTER
    opened = EventType.GRIPPER_OPENED
    right = Track(
        manipulator="right",
        role=Role.DOMINANT,
        tasklets=[
            _t(
                "right.1",
                TaskletType.PLANAR,
                "align the thread with the left gripper",
                _ev(EventType.TURNING_POINT, extremum=Extremum.MAX),
            ),
            _t("right.2", TaskletType.PLANAR, "wind the thread about the left gripper", _ev(cluster)),
            _t(
                "right.3",
                TaskletType.LINEAR,
                "compensate the left hand's move to the thread end",
                _ev(EventType.SYNCED, ref="left.4"),
            ),
            _t("right.4", TaskletType.FORCE, "tighten the knot", _ev(opened)),
            _t("right.5", TaskletType.LINEAR, "back to the initial position", _ev(cluster)),
        ],
    )
    left = Track(
        manipulator="left",
        role=Role.SUBORDINATE,
        tasklets=[
            _t("left.1", TaskletType.LINEAR, "move to the winding position", _ev(cluster)),
            _t(
                "left.2",
                TaskletType.SYNCHRONIZED,
                "follow the winding",
                _ev(EventType.SYNCED, ref="right.2"),
                partner="right.2",
            ),
            _t("left.3", TaskletType.LINEAR, "move towards the end of the thread", _ev(cluster)),
            _t("left.4", TaskletType.LINEAR, "grab the thread", _ev(EventType.GRIPPER_CLOSED)),
            _t("left.5", TaskletType.FORCE, "tighten the knot", _ev(opened)),
            _t("left.6", TaskletType.LINEAR, "back to the initial position", _ev(cluster)),
        ],
    )
    assistant = Track(
        manipulator="assistant",
        role=Role.ASSISTANT,
        pre_programmed=True,
        tasklets=[
            _t(
                "assistant.1",
                TaskletType.FORCE,
                "strain the thread",
                _ev(EventType.FORCE_THRESHOLD, threshold_n=ASSISTANT_STRAIN_N),
            ),
            _t("assistant.2", TaskletType.LINEAR, "deliver the thread to the left gripper", _ev(cluster)),
            _t("assistant.3", TaskletType.LINEAR, "release the thread", _ev(opened)),
            _t("assistant.4", TaskletType.LINEAR, "back to the initial position", _ev(cluster)),
        ],
    )
    before = RelationType.PRECEDENCE
    relations = [
        Relation(type=before, source="left.1", target="right.1"),
        Relation(type=before, source="right.2", target="assistant.1"),
        Relation(type=before, source="assistant.1", target="left.3"),
        Relation(type=before, source="left.3", target="assistant.2"),
        Relation(type=before, source="assistant.2", target="left.4"),
        Relation(type=before, source="left.4", target="assistant.3"),
        Relation(type=before, source="assistant.3", target="right.4"),
        Relation(type=before, source="assistant.3", target="left.5"),
        Relation(type=RelationType.SYNCHRONIZATION, source="right.4", target="left.5"),
    ]
    return Task(
        name=KNOT_NAME,
        description=(
            "Surgical knot tying (thesis 5.6): the needle is through the tissue; the right hand holds the needle, "
            "the assistant the loose end of the thread. The right hand winds the thread about the left gripper, "
            "which follows; the assistant strains the thread and delivers its end to the left gripper; both hands "
            "tighten the knot and release it together."
        ),
        initial_condition={
            "right": ManipulatorCondition(gripper=GripperState.CLOSED, holds="needle"),
            "left": ManipulatorCondition(gripper=GripperState.OPEN),
            "assistant": ManipulatorCondition(gripper=GripperState.CLOSED, holds="thread end"),
        },
        tracks=[right, left, assistant],
        relations=relations,
    )


def builtin_tasks() -> dict[str, Task]:
    """Key → built-in task (fresh objects)."""
    return {KNOT_KEY: knot_tying_task()}
