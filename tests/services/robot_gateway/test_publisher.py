"""The publisher's messages from the control process's sample parts (services.robot_gateway.publisher)."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_gateway.publisher import Publisher, message
from shared import topics
from shared.kinematics.transforms import rot_z, transform_from

RNG = np.random.default_rng(5)
T_0_V = transform_from(rot_z(0.4), np.array([0.1, 0.2, 0.3]))
T_0_F = transform_from(rot_z(-1.1), np.array([0.4, -0.2, 0.5]))
SAMPLES = [
    ("js", ("arm1", 1.7e9, RNG.normal(size=6), RNG.normal(size=6), RNG.normal(size=4))),
    ("js", ("arm4", 1.7e9, RNG.normal(size=6), RNG.normal(size=6), None)),
    ("cf", ("arm2", 1.7e9 + np.arange(4) * 8e-4, RNG.normal(size=(4, 3)))),
]


def _as_lists(args: tuple[object, ...]) -> tuple[object, ...]:
    return tuple(a.tolist() if isinstance(a, np.ndarray) else a for a in args)


@pytest.mark.parametrize(("kind", "args"), SAMPLES, ids=[f"{k}-{a[0]}" for k, a in SAMPLES])
def test_lists_make_the_message_arrays_make(kind: str, args: tuple[object, ...]) -> None:
    subject, model = message(kind, args)
    subject_l, model_l = message(kind, _as_lists(args))
    assert subject_l == subject
    assert model_l.model_dump_json() == model.model_dump_json()


def test_the_subjects_are_the_topics_ones() -> None:
    assert message(*SAMPLES[0])[0] == topics.arm_measured_js("arm1")
    assert message("cp", ("arm3", 1.7e9, T_0_V, T_0_F))[0] == topics.arm_measured_cp("arm3")
    assert message(*SAMPLES[2])[0] == topics.arm_measured_cf("arm2")


def test_a_bad_arm_name_or_value_is_not_published() -> None:
    publisher = Publisher(None)  # type: ignore[arg-type]
    assert publisher.build("js", ("arm.1", 1.0, np.zeros(6), np.zeros(6), None)) is None
    assert publisher.build("js", ("arm.1", 1.0, np.zeros(6), np.zeros(6), None)) is None  # not cached
    bad = np.zeros(6)
    bad[2] = np.nan
    assert publisher.build("js", ("arm1", 1.0, bad.tolist(), np.zeros(6), None)) is None
    assert publisher.unpublishable == 3
    assert publisher.build("js", ("arm1", 1.0, np.zeros(6), np.zeros(6), None)) is not None
