"""The publisher's messages from the control process's sample parts (services.robot_gateway.publisher)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.robot_gateway.publisher import Publisher, fast_payload, message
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


def _random_sample(kind: str, rng: np.random.Generator) -> tuple[object, ...]:
    arm = f"arm{rng.integers(1, 5)}"
    stamp = float(1.7e9 + rng.uniform(0, 1e6))
    if kind == "js":
        n = int(rng.integers(1, 8))
        inst = rng.normal(size=4) if rng.random() < 0.7 else None
        tick = int(rng.integers(0, 10**9)) if rng.random() < 0.7 else None
        return (arm, stamp, rng.normal(size=n), rng.normal(size=n), inst, tick)
    if kind == "cp":
        Ts = []
        for _ in range(2):
            axis = rng.normal(size=3)
            T = transform_from(rot_z(rng.uniform(-np.pi, np.pi)), rng.normal(size=3))
            # a general rotation: about z, then about a random axis (Rodrigues)
            a = axis / np.linalg.norm(axis)
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            th = rng.uniform(-np.pi, np.pi)
            T[:3, :3] = (np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K) @ T[:3, :3]
            Ts.append(T)
        return (arm, stamp, Ts[0], Ts[1])
    m = int(rng.integers(1, 6))
    return (arm, stamp + np.arange(m) * 8e-4, rng.normal(size=(m, 3)))


@pytest.mark.parametrize("kind", ["js", "cp", "cf"])
def test_the_full_rate_samples_json_is_the_models(kind: str) -> None:
    """The payload written without the model (fast_payload) carries what the model's JSON does, field by field."""
    rng = np.random.default_rng({"js": 1, "cp": 2, "cf": 3}[kind])
    for _ in range(200):
        args = _random_sample(kind, rng)
        for given in (args, _as_lists(args)):
            fast = fast_payload(kind, given)
            assert fast is not None, given
            subject, model = message(kind, given)
            assert fast[0] == subject
            assert json.loads(fast[1]) == json.loads(model.model_dump_json())
            # and it is a valid message of the schema, as a subscriber reads it
            assert type(model).model_validate_json(fast[1]) == model


def test_a_full_rate_sample_that_fails_a_check_goes_to_its_model() -> None:
    """Each check of the schema the fast path makes: the sample is left to the model, which refuses it."""
    q = np.zeros(6)
    nan = q.copy()
    nan[3] = np.nan
    inf_inst = np.array([0.0, np.inf, 0.0, 0.1])
    skew = T_0_V.copy()
    skew[0, 1] += 1e-3
    bad = [
        ("js", ("arm1", -1.0, q, q, None)),  # a negative stamp
        ("js", ("arm1", float("nan"), q, q, None)),
        ("js", ("arm1", 1.0, nan, q, None)),
        ("js", ("arm1", 1.0, q, nan.tolist(), None)),
        ("js", ("arm1", 1.0, q, np.zeros(5), None)),  # lengths differ
        ("js", ("arm1", 1.0, np.zeros(0), np.zeros(0), None)),
        ("js", ("arm1", 1.0, q, q, inf_inst)),
        ("js", ("arm1", 1.0, q, q, None, -3)),
        ("js", ("", 1.0, q, q, None)),
        ("js", ("arm.1", 1.0, q, q, None)),
        ("cp", ("arm1", 1.0, skew, T_0_F)),
        ("cp", ("arm1", -2.0, T_0_V, T_0_F)),
        ("cf", ("arm1", [1.0, 2.0], np.zeros((1, 3)))),
        ("cf", ("arm1", [1.0], [[0.0, float("inf"), 0.0]])),
        ("cf", ("arm1", [1.0], [[0.0, 0.0]])),
        ("cf", ("arm1", [-1.0], np.zeros((1, 3)))),
        ("cf", ("arm1", [], np.zeros((0, 3)))),
    ]
    publisher = Publisher(None)  # type: ignore[arg-type]
    for kind, args in bad:
        assert fast_payload(kind, args) is None, (kind, args)
        assert publisher.build(kind, args) is None, (kind, args)
    assert publisher.unpublishable == len(bad)
