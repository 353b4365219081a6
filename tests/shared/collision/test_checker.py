"""The compiled whole-cell check of the control loop gives the reference's answer (thesis 3.2).

The reference is :meth:`CellCollisionModel.check` (itself checked against
python-fcl in test_models); here both see the same random postures of the
ARAMIS cell, postures found by bisection within a micrometre of a contact,
and the pairs of one arm, which the checker tests alone.
"""

from __future__ import annotations

import numpy as np
import pytest

from shared.cell import CellConfig, home_postures, load_cell
from shared.collision.checker import CellChecker
from shared.collision.models import CellCollisionModel
from shared.errors import InvalidInput


@pytest.fixture(scope="module")
def cell() -> CellConfig:
    return load_cell("aramis")


@pytest.fixture(scope="module")
def model(cell: CellConfig) -> CellCollisionModel:
    return CellCollisionModel.from_cell(cell)


@pytest.fixture(scope="module")
def checker(model: CellCollisionModel) -> CellChecker:
    return CellChecker(model)


def _home(cell: CellConfig, checker: CellChecker) -> tuple[np.ndarray, np.ndarray]:
    homes = home_postures(cell)
    q = np.array([homes[n][0] for n in checker.arm_names])
    inst = np.array([homes[n][1][:2] for n in checker.arm_names])
    return q, inst


def _reference(model: CellCollisionModel, names: tuple[str, ...], q: np.ndarray, inst: np.ndarray) -> tuple:
    postures = {n: (q[k], np.array([inst[k, 0], inst[k, 1], 0.0])) for k, n in enumerate(names)}
    return model.check(postures).pairs


def _of_arm(pairs: tuple, arm: str) -> tuple:
    prefix = arm + "/"
    return tuple(p for p in pairs if p[0].startswith(prefix) or p[1].startswith(prefix))


def test_random_postures_give_the_reference_pairs(
    cell: CellConfig, model: CellCollisionModel, checker: CellChecker
) -> None:
    q0, i0 = _home(cell, checker)
    rng = np.random.default_rng(7)
    colliding = 0
    for _ in range(1500):
        q = q0 + rng.normal(0.0, 0.6, q0.shape)
        inst = i0 + rng.normal(0.0, 1.0, i0.shape)
        ref = _reference(model, checker.arm_names, q, inst)
        colliding += bool(ref)
        assert checker.check(q, inst) == ref
        for k, name in enumerate(checker.arm_names):
            assert checker.check(q, inst, k) == _of_arm(ref, name)
    # the sample must hold both answers in numbers that mean something
    assert 300 < colliding < 1200


def test_postures_a_micrometre_from_contact_give_the_reference_pairs(
    cell: CellConfig, model: CellCollisionModel, checker: CellChecker
) -> None:
    """Bisection between a free and a colliding posture of arm1 (the others at home) down to ~1 um of travel."""
    q0, i0 = _home(cell, checker)
    rng = np.random.default_rng(11)
    tested = 0
    for _ in range(400):
        q_hit = q0.copy()
        q_hit[0] = q0[0] + rng.normal(0.0, 0.8, 6)
        if not _reference(model, checker.arm_names, q_hit, i0):
            continue
        lo, hi = 0.0, 1.0  # lo free (home), hi colliding
        for _ in range(22):  # 2^-22 of a joint step of ~1 rad: a micrometre at a metre
            mid = 0.5 * (lo + hi)
            q = q0.copy()
            q[0] = q0[0] + mid * (q_hit[0] - q0[0])
            if _reference(model, checker.arm_names, q, i0):
                hi = mid
            else:
                lo = mid
        for s in (lo, hi):
            q = q0.copy()
            q[0] = q0[0] + s * (q_hit[0] - q0[0])
            assert checker.check(q, i0, 0) == _of_arm(_reference(model, checker.arm_names, q, i0), "arm1")
        tested += 1
        if tested == 40:
            break
    assert tested == 40


def test_without_the_compiled_kernel_the_reference_answers(
    cell: CellConfig, model: CellCollisionModel, checker: CellChecker
) -> None:
    q0, i0 = _home(cell, checker)
    slow = CellChecker(model)
    slow.compiled = False
    rng = np.random.default_rng(3)
    for _ in range(100):
        q = q0 + rng.normal(0.0, 0.6, q0.shape)
        assert slow.check(q, i0, 1) == checker.check(q, i0, 1)


def test_the_home_postures_are_free(cell: CellConfig, checker: CellChecker) -> None:
    q, inst = _home(cell, checker)
    assert checker.check(q, inst) == ()


@pytest.mark.parametrize(
    ("q_shape", "i_shape", "field"),
    [((3, 6), (4, 2), "q"), ((4, 6), (4, 3), "instrument"), ((4, 5), (4, 2), "q")],
)
def test_bad_shapes_are_refused_naming_the_input(
    checker: CellChecker, q_shape: tuple[int, int], i_shape: tuple[int, int], field: str
) -> None:
    with pytest.raises(InvalidInput) as info:
        checker.check(np.zeros(q_shape), np.zeros(i_shape))
    assert info.value.field == field


def test_nan_is_refused(checker: CellChecker) -> None:
    q = np.zeros((4, 6))
    q[2, 3] = np.nan
    with pytest.raises(InvalidInput, match="NaN"):
        checker.check(q, np.zeros((4, 2)))
