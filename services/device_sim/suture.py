"""The suture as a chain of particles: stretch, bending, contact, self-contact, grasp and breaking (issue 18).

The knot oracle (:mod:`shared.knots`) judges a thread's curve; this module gives the simulated world a curve that
can actually be knotted: a thread that cannot pass through itself, through an instrument or through the tissue,
moves where the jaws that hold it move, and breaks when it is pulled too hard. Thesis 2.6 and 4 (fig. 2.8, the
breakage experiment with Prolene 6-0) measure the forces on a real thread; the knots of 5.8 and 6.2 are what it
must be able to form.

Method: extended position-based dynamics (XPBD; Macklin, Mueller and Chentanez 2016) with small steps (Macklin et
al. 2019: many substeps of one iteration each converge a stiff chain better than many iterations of one step).
Each substep of length ``h``:

1. **Predict.** ``v += h g``; ``v *= exp(-damping h)`` (a suture in air and fluid is overdamped); ``p = x + h v``.
   Grasped particles are kinematic (inverse mass 0): they are placed on the straight line from where they were to
   their targets, at the substep's fraction.
2. **Project**, in this order, each constraint once (Gauss-Seidel):

   * *bending*, particle ``i``: ``C = |p_i+1 - p_i-1| - 2 l``, compliance ``1 / bending`` (N/m), projected only
     while ``C < 0``: the distance of the neighbours, which only ever pushes towards straight (a suture's
     bending is weak; this stands in for the rod's curvature energy, to first order in the angle). As an
     equality it would shorten a stretched thread: a taut one buckled 1.5 mm sideways under it. Projected
     before the stretch, which it would otherwise leave strained at the end of the substep;
   * *stretch*, segment ``i``: ``C = |p_i+1 - p_i| - l``, compliance ``segment / EA`` (the thread's axial
     stiffness ``EA`` in N), swept from alternate ends in alternate substeps;
   * *self-contact*, segments ``a`` and ``b`` more than one apart (they share no particle): the closest points of
     the two segments must be ``2 r`` apart (``r`` the thread's radius), moved along their separation and shared
     by the four particles' inverse masses times their barycentric weights; where the segments already cross
     (distance below ``1e-12`` m) the direction comes from where they were at the substep's start, so a step
     never pushes one strand through the other;
   * *contact with a capsule* (an instrument's shaft or a jaw: an axis segment and a radius): a particle inside
     is moved out to ``R + r`` from the axis;
   * *contact with the tissue* (a plane with an outward normal): a particle below ``r`` is lifted to ``r``.
3. ``v = (p - x) / h``, ``x = p``. Choice: the velocity keeps what the projections did, contacts included. Capping
   it (0.5 m/s tried, against a contact's push that would throw the thread) let a taut thread sag 1.2 mm under
   its own weight at 2 N, where the physics says 0.1 um: the velocities the projections leave carry the support
   against gravity from substep to substep. The jaws move continuously (the gateway's speed limits), so a push
   stays small.

The *tension*: the thread between two held particles (the tissue's pin, a jaw) is a *span*; its tension is
``EA`` times its stretch (its length over its rest length, less one; 0 when slack), and every segment of the span
carries it; a segment between a held particle and a free end carries none. Choice: a frictionless thread at rest
carries one tension from hold to hold, whatever it wraps around, and the span's stretch is the geometry's, however
far the solver converged. Neither one segment's strain nor a constraint's multiplier would do: with one
projection per substep the residual of the last sweep sits unevenly along a taut chain (8 N next to the pin of a
thread pulled to 2 N), and the multipliers carry the particles' tiny inertia (a 64 mg/m thread). The jaws move at
most ``tension_resolution`` worth of strain per substep, so that a slack thread dragged along reads as slack.

The thread breaks when a span's tension exceeds ``breaking_force``: then the span's most strained segment breaks,
which is in the knot when there is one (a knotted suture breaks in its knot, which is why the USP gives a
knot-pull strength). A broken segment's stretch, the bending across it and its self-contact end, and the thread
is two threads from then on (:attr:`Suture.broken`).

Choices (and the numbers behind them):

* **Candidate pairs once per step.** The pairs of segments that can touch within a step are those whose bounding
  boxes, grown by ``2 r`` plus twice the step's largest particle motion and a margin, overlap: found once per
  :meth:`Suture.step` (``O(N^2)`` box tests, cheap) and projected in every substep. A pair outside the list is
  farther apart than anything in the step can close.
* **Substeps** are chosen per step so that no particle moves more than ``r / 2`` in one (a crossing in one
  substep cannot be seen, so the motion per substep must stay below the thread's thickness); at least
  ``substeps``.
* **At most ``max_substeps``** (512) for the particles' speed (the jaws' travel, bounded by the servo's speed
  limits, always gets its own). A thread squeezed between two capsules that overlap (two instruments in
  collision, which the planner's checks refuse but a perturbed world can still reach) is pushed both ways every
  substep; its particles then ran away (38 m/s after 10 steps, still rising), and the substeps that follow their
  speed made one lockstep run of 18 s take over 15 minutes. Beyond the cap crossings may go unseen, so each such
  step is counted (:attr:`Suture.capped_steps`); a lockstep run stops after
  :data:`~services.device_sim.lockstep.UNSTABLE_STEPS` of them, and the knot judge then takes no knot from it.
  The cap sits at what physics asks at the most: a thread that breaks at 3 % strain recoils at
  about 37 m/s (the strain times the wave speed ``sqrt(EA / density)``, 1250 m/s), about 500 substeps of a 1 ms
  step; the runaway reached 1000 of a 2 ms step.
* **Particles only against capsules.** A segment is shorter than an instrument's radius (1 mm against 2.5 mm and
  more), so a capsule cannot pass between two particles.
* **No friction.** A knot's topology does not need it: two strands that cannot pass each other keep the knot
  however it slides. A knot that holds its tightness after the pull ends would; the tension then relaxes
  (tested as such).
* Defaults: a 3-0 polypropylene suture (0.3 mm thick, ``EA`` about 100 N from E = 1.5 GPa, 64 mg/m), 10 N
  breaking force (USP's knot-pull minimum of a 3-0 synthetic suture is 9.6 N).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from shared.errors import InvalidInput
from shared.jit import njit
from shared.kinematics.transforms import FloatArray

__all__ = ["Suture", "SutureParams"]

_CROSSED = 1e-12  # m: closest points this close count as crossing; the direction comes from the substep's start


@dataclass(frozen=True)
class SutureParams:
    """The thread's material and the solver's settings (module docstring gives the defaults' sources)."""

    segment: float = 1e-3  # rest length of a segment, m
    radius: float = 0.15e-3  # half the thread's thickness, m
    axial_stiffness: float = 100.0  # EA, N
    bending: float = 0.5  # stiffness of the neighbours' distance, N/m
    linear_density: float = 6.4e-5  # kg/m
    damping: float = 20.0  # 1/s
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    breaking_force: float = 10.0  # N
    substeps: int = 8  # at least this many per step
    max_substeps: int = 512  # at most this many per step (module docstring: a thread gone unstable)
    tension_resolution: float = 0.05  # N: a jaw moves at most this much tension's strain per substep
    iterations: int = 1  # projections of every constraint per substep
    self_contact: bool = True

    def __post_init__(self) -> None:
        for name in (
            "segment",
            "radius",
            "axial_stiffness",
            "bending",
            "linear_density",
            "breaking_force",
            "tension_resolution",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidInput(f"{name} must be a positive number, got {value!r}", field=name)
        if not self.damping >= 0.0:
            raise InvalidInput(f"damping must be >= 0, got {self.damping!r}", field="damping")
        if self.iterations < 1:
            raise InvalidInput(f"iterations must be >= 1, got {self.iterations}", field="iterations")
        if self.substeps < 1:
            raise InvalidInput(f"substeps must be >= 1, got {self.substeps}", field="substeps")
        if self.max_substeps < self.substeps:
            raise InvalidInput(
                f"max_substeps must be >= substeps ({self.substeps}), got {self.max_substeps}", field="max_substeps"
            )
        if 2.0 * self.radius >= self.segment:
            # Segments two apart are one segment length apart on a straight thread; thicker than that, a straight
            # thread would push against itself.
            raise InvalidInput(
                f"the thread's thickness {2 * self.radius:g} m must be below its segment length {self.segment:g} m",
                field="radius",
            )


# -- the kernel (plain Python over arrays; compiled by numba where it imports) -------------------------------------


def _closest(x, i, y, j):  # type: ignore[no-untyped-def]
    """Parameters ``s, t`` in [0, 1] of the closest points of segments x[i]-x[i+1] and y[j]-y[j+1] (Ericson
    5.1.9), on scalars: the kernel calls it for every candidate pair of every substep."""
    d1x = x[i + 1, 0] - x[i, 0]
    d1y = x[i + 1, 1] - x[i, 1]
    d1z = x[i + 1, 2] - x[i, 2]
    d2x = y[j + 1, 0] - y[j, 0]
    d2y = y[j + 1, 1] - y[j, 1]
    d2z = y[j + 1, 2] - y[j, 2]
    rx = x[i, 0] - y[j, 0]
    ry = x[i, 1] - y[j, 1]
    rz = x[i, 2] - y[j, 2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    c = d1x * rx + d1y * ry + d1z * rz
    b = d1x * d2x + d1y * d2y + d1z * d2z
    if a <= 1e-30 and e <= 1e-30:
        return 0.0, 0.0
    if a <= 1e-30:
        return 0.0, min(max(f / e, 0.0), 1.0)
    if e <= 1e-30:
        return min(max(-c / a, 0.0), 1.0), 0.0
    denom = a * e - b * b
    s = 0.0
    if denom > 1e-30:
        s = min(max((b * f - c * e) / denom, 0.0), 1.0)
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t = 1.0
        s = min(max((b - c) / a, 0.0), 1.0)
    return s, t


_closest_jit = njit(_closest)


def _candidates(x, step_motion, reach, alive, out):  # type: ignore[no-untyped-def]
    """Pairs (a, b), b > a + 1, of live segments whose boxes grown by ``reach + 2 step_motion`` overlap, into
    ``out``; returns their count (at most ``len(out)``)."""
    m = x.shape[0] - 1
    grow = reach + 2.0 * step_motion
    lo = np.empty((m, 3))
    hi = np.empty((m, 3))
    for i in range(m):
        for k in range(3):
            lo[i, k] = min(x[i, k], x[i + 1, k]) - grow
            hi[i, k] = max(x[i, k], x[i + 1, k])
    count = 0
    for a in range(m):
        if not alive[a]:
            continue
        for b in range(a + 2, m):
            if not alive[b]:
                continue
            if (
                lo[a, 0] <= hi[b, 0]
                and lo[b, 0] <= hi[a, 0]
                and lo[a, 1] <= hi[b, 1]
                and lo[b, 1] <= hi[a, 1]
                and lo[a, 2] <= hi[b, 2]
                and lo[b, 2] <= hi[a, 2]
            ):
                if count < out.shape[0]:
                    out[count, 0] = a
                    out[count, 1] = b
                count += 1
    return min(count, out.shape[0])


def _substep(  # type: ignore[no-untyped-def]
    x,
    v,
    p,
    w,
    kin,
    kin_from,
    kin_to,
    frac,
    h,
    rest,
    alive,
    alpha_s,
    alpha_b,
    radius,
    damping,
    gravity,
    pairs,
    n_pairs,
    caps_a,
    caps_b,
    caps_r,
    plane_o,
    plane_n,
    has_plane,
    first_forward,
    iterations,
):
    """One substep (module docstring), in place on ``x`` and ``v``; ``p`` is scratch of x's shape."""
    n = x.shape[0]
    m = n - 1
    decay = math.exp(-damping * h)
    for i in range(n):
        if w[i] == 0.0:  # pinned (kinematic ones are placed below)
            for k in range(3):
                v[i, k] = 0.0
                p[i, k] = x[i, k]
            continue
        for k in range(3):
            v[i, k] = (v[i, k] + h * gravity[k]) * decay
            p[i, k] = x[i, k] + h * v[i, k]
    for j in range(kin.shape[0]):
        i = kin[j]
        for k in range(3):
            p[i, k] = kin_from[j, k] + frac * (kin_to[j, k] - kin_from[j, k])
    at_s = alpha_s / (h * h)
    at_b = alpha_b / (h * h)
    gap = 2.0 * radius
    for it in range(iterations):
        forward = (it % 2 == 0) == first_forward
        # bending (neighbours' distance), not across a broken segment; before the stretch, which it would
        # otherwise leave strained at the end of the substep
        for i in range(1, m):
            if not (alive[i - 1] and alive[i]):
                continue
            wi = w[i - 1] + w[i + 1]
            if wi == 0.0:
                continue
            dx = p[i + 1, 0] - p[i - 1, 0]
            dy = p[i + 1, 1] - p[i - 1, 1]
            dz = p[i + 1, 2] - p[i - 1, 2]
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            if length < 1e-15:
                continue
            c = length - (rest[i - 1] + rest[i])
            if c >= 0.0:
                continue  # straight (or stretched): bending has nothing to undo, and must not shorten it
            dl = -c / (wi + at_b) / length
            p[i - 1, 0] -= w[i - 1] * dl * dx
            p[i - 1, 1] -= w[i - 1] * dl * dy
            p[i - 1, 2] -= w[i - 1] * dl * dz
            p[i + 1, 0] += w[i + 1] * dl * dx
            p[i + 1, 1] += w[i + 1] * dl * dy
            p[i + 1, 2] += w[i + 1] * dl * dz
        # stretch, swept from alternate ends (a one-way sweep drags the chain towards its start)
        for jj in range(m):
            i = jj if forward else m - 1 - jj
            if not alive[i]:
                continue
            wi = w[i] + w[i + 1]
            if wi == 0.0:
                continue
            dx = p[i + 1, 0] - p[i, 0]
            dy = p[i + 1, 1] - p[i, 1]
            dz = p[i + 1, 2] - p[i, 2]
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            if length < 1e-15:
                continue
            dl = -(length - rest[i]) / (wi + at_s) / length
            p[i, 0] -= w[i] * dl * dx
            p[i, 1] -= w[i] * dl * dy
            p[i, 2] -= w[i] * dl * dz
            p[i + 1, 0] += w[i + 1] * dl * dx
            p[i + 1, 1] += w[i + 1] * dl * dy
            p[i + 1, 2] += w[i + 1] * dl * dz
        # self-contact
        for q in range(n_pairs):
            a = pairs[q, 0]
            b = pairs[q, 1]
            s, t = _closest_jit(p, a, p, b)
            dx = (p[a, 0] + s * (p[a + 1, 0] - p[a, 0])) - (p[b, 0] + t * (p[b + 1, 0] - p[b, 0]))
            dy = (p[a, 1] + s * (p[a + 1, 1] - p[a, 1])) - (p[b, 1] + t * (p[b + 1, 1] - p[b, 1]))
            dz = (p[a, 2] + s * (p[a + 1, 2] - p[a, 2])) - (p[b, 2] + t * (p[b + 1, 2] - p[b, 2]))
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            if dist >= gap:
                continue
            if dist < _CROSSED:
                # crossing already: separate them the way they were at the substep's start
                s0, t0 = _closest_jit(x, a, x, b)
                dx = (x[a, 0] + s0 * (x[a + 1, 0] - x[a, 0])) - (x[b, 0] + t0 * (x[b + 1, 0] - x[b, 0]))
                dy = (x[a, 1] + s0 * (x[a + 1, 1] - x[a, 1])) - (x[b, 1] + t0 * (x[b + 1, 1] - x[b, 1]))
                dz = (x[a, 2] + s0 * (x[a + 1, 2] - x[a, 2])) - (x[b, 2] + t0 * (x[b + 1, 2] - x[b, 2]))
                dist0 = math.sqrt(dx * dx + dy * dy + dz * dz)
                if dist0 < _CROSSED:
                    continue
                nx, ny, nz = dx / dist0, dy / dist0, dz / dist0
            else:
                nx, ny, nz = dx / dist, dy / dist, dz / dist
            wa0 = w[a] * (1.0 - s)
            wa1 = w[a + 1] * s
            wb0 = w[b] * (1.0 - t)
            wb1 = w[b + 1] * t
            wsum = wa0 * (1.0 - s) + wa1 * s + wb0 * (1.0 - t) + wb1 * t
            if wsum <= 0.0:
                continue
            dl = (gap - dist) / wsum
            p[a, 0] += wa0 * dl * nx
            p[a, 1] += wa0 * dl * ny
            p[a, 2] += wa0 * dl * nz
            p[a + 1, 0] += wa1 * dl * nx
            p[a + 1, 1] += wa1 * dl * ny
            p[a + 1, 2] += wa1 * dl * nz
            p[b, 0] -= wb0 * dl * nx
            p[b, 1] -= wb0 * dl * ny
            p[b, 2] -= wb0 * dl * nz
            p[b + 1, 0] -= wb1 * dl * nx
            p[b + 1, 1] -= wb1 * dl * ny
            p[b + 1, 2] -= wb1 * dl * nz
        # capsules (instruments' shafts and jaws)
        for c in range(caps_r.shape[0]):
            abx = caps_b[c, 0] - caps_a[c, 0]
            aby = caps_b[c, 1] - caps_a[c, 1]
            abz = caps_b[c, 2] - caps_a[c, 2]
            ab2 = abx * abx + aby * aby + abz * abz
            reach = caps_r[c] + radius
            for i in range(n):
                if w[i] == 0.0:
                    continue
                rx = p[i, 0] - caps_a[c, 0]
                ry = p[i, 1] - caps_a[c, 1]
                rz = p[i, 2] - caps_a[c, 2]
                u = 0.0
                if ab2 > 0.0:
                    u = min(max((rx * abx + ry * aby + rz * abz) / ab2, 0.0), 1.0)
                dx = rx - u * abx
                dy = ry - u * aby
                dz = rz - u * abz
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                if dist >= reach or dist < 1e-15:
                    continue
                push = (reach - dist) / dist
                p[i, 0] += push * dx
                p[i, 1] += push * dy
                p[i, 2] += push * dz
        # tissue
        if has_plane:
            for i in range(n):
                if w[i] == 0.0:
                    continue
                height = (
                    (p[i, 0] - plane_o[0]) * plane_n[0]
                    + (p[i, 1] - plane_o[1]) * plane_n[1]
                    + (p[i, 2] - plane_o[2]) * plane_n[2]
                )
                if height < radius:
                    for k in range(3):
                        p[i, k] += (radius - height) * plane_n[k]
    for i in range(n):
        for k in range(3):
            v[i, k] = (p[i, k] - x[i, k]) / h
            x[i, k] = p[i, k]


_candidates_jit = njit(_candidates)
_substep_jit = njit(_substep)


def _steps(  # type: ignore[no-untyped-def]
    x,
    v,
    w,
    kin,
    kin_from,
    kin_to,
    sub,
    h,
    rest,
    alive,
    alpha_s,
    alpha_b,
    radius,
    damping,
    gravity,
    pairs,
    n_pairs,
    caps_a,
    caps_b,
    caps_r,
    plane_o,
    plane_n,
    has_plane,
    iterations,
):
    """``sub`` substeps of ``h`` (one call from Python per step: a call costs more than a substep)."""
    p = np.empty_like(x)
    for j in range(sub):
        _substep_jit(
            x,
            v,
            p,
            w,
            kin,
            kin_from,
            kin_to,
            (j + 1) / sub,
            h,
            rest,
            alive,
            alpha_s,
            alpha_b,
            radius,
            damping,
            gravity,
            pairs,
            n_pairs,
            caps_a,
            caps_b,
            caps_r,
            plane_o,
            plane_n,
            has_plane,
            j % 2 == 0,
            iterations,
        )


_steps_jit = njit(_steps)


def _polyline(points: npt.ArrayLike, name: str) -> FloatArray:
    p = np.array(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2:
        raise InvalidInput(f"Expected {name} with shape (N >= 2, 3), got {p.shape}", field=name)
    if not np.all(np.isfinite(p)):
        raise InvalidInput(f"{name} holds a non-finite coordinate", field=name)
    return p


def _capsules(capsules: list[tuple[npt.ArrayLike, npt.ArrayLike, float]] | None) -> tuple[FloatArray, ...]:
    if not capsules:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    a = np.array([c[0] for c in capsules], dtype=np.float64).reshape(-1, 3)
    b = np.array([c[1] for c in capsules], dtype=np.float64).reshape(-1, 3)
    r = np.array([c[2] for c in capsules], dtype=np.float64)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(r)) and np.all(r >= 0.0)):
        raise InvalidInput("capsules need finite ends and radii >= 0", field="capsules")
    return a, b, r


class Suture:
    """One thread: particles ``points`` (N, 3) in m, stepped by :meth:`step` (module docstring).

    points : the thread's rest shape, resampled along its arc length to segments of ``params.segment``
    """

    def __init__(self, points: npt.ArrayLike, params: SutureParams | None = None) -> None:
        self.params = params or SutureParams()
        curve = _polyline(points, "points")
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])
        if not arc[-1] > 0.0:
            raise InvalidInput("the thread has zero length", field="points")
        n = max(round(arc[-1] / self.params.segment), 1) + 1
        s = np.linspace(0.0, arc[-1], n)
        self.x = np.column_stack([np.interp(s, arc, curve[:, k]) for k in range(3)])
        self.v = np.zeros_like(self.x)
        self.rest = np.linalg.norm(np.diff(self.x, axis=0), axis=1)
        mass = self.params.linear_density * float(arc[-1]) / n
        self._w_free = 1.0 / mass
        self.w = np.full(n, self._w_free)
        self.alive = np.ones(n - 1, dtype=np.bool_)
        #: Steps that needed more than ``max_substeps`` (a thread gone unstable; module docstring).
        self.capped_steps = 0
        #: Tension of each segment after the last step, N (module docstring).
        self.tension = np.zeros(n - 1)
        #: Strain of each segment after the last step (its length over its rest length, less one).
        self.strain = np.zeros(n - 1)
        self._grasp: dict[int, FloatArray] = {}  # particle -> where the jaw holds it now
        self._pinned: set[int] = set()
        self._pairs = np.zeros((max(4 * n, 64), 2), dtype=np.int64)
        self.t = 0.0

    # -- the thread as it is ---------------------------------------------------------------------------------------

    @property
    def points(self) -> FloatArray:
        return self.x.copy()

    @property
    def length(self) -> float:
        """The thread's rest length, m (broken segments included)."""
        return float(self.rest.sum())

    @property
    def broken(self) -> bool:
        return not bool(self.alive.all())

    def pull_tension(self) -> float:
        """The largest tension between two held particles (jaws or the tissue), N: the pull on the thread."""
        return float(self.tension.max(initial=0.0))

    def end_tension(self, particle: int) -> float:
        """The tension of the segment next to ``particle`` (at either end of it), N."""
        i = self._index(particle)
        if i == 0:
            return float(self.tension[0])
        if i == len(self.x) - 1:
            return float(self.tension[-1])
        return float(max(self.tension[i - 1], self.tension[i]))

    def min_self_distance(self) -> float:
        """The smallest distance between the axes of two segments that share no particle, m (``2 r`` or more
        when no strand presses into another; an O(N^2) check for tests)."""
        m = len(self.x) - 1
        best = math.inf
        for a in range(m):
            for b in range(a + 2, m):
                if not (self.alive[a] and self.alive[b]):
                    continue
                s, t = _closest_jit(self.x, a, self.x, b)
                ca = self.x[a] + s * (self.x[a + 1] - self.x[a])
                cb = self.x[b] + t * (self.x[b + 1] - self.x[b])
                best = min(best, float(np.linalg.norm(ca - cb)))
        return best

    def nearest(self, position: npt.ArrayLike) -> tuple[int, float]:
        """The particle nearest ``position`` and its distance, m."""
        d = np.linalg.norm(self.x - np.asarray(position, dtype=np.float64), axis=1)
        i = int(np.argmin(d))
        return i, float(d[i])

    # -- what holds it ---------------------------------------------------------------------------------------------

    def _index(self, particle: int) -> int:
        i = int(particle)
        if not 0 <= i < len(self.x):
            raise InvalidInput(f"particle {particle} is not one of 0..{len(self.x) - 1}", field="particle")
        return i

    def pin(self, particle: int) -> None:
        """Hold ``particle`` where it is for good (where the thread leaves the tissue)."""
        i = self._index(particle)
        self._pinned.add(i)
        self.w[i] = 0.0
        self.v[i] = 0.0

    def grasp(self, particle: int) -> None:
        """A jaw closes on ``particle``: it moves only where :meth:`step`'s ``grasped`` targets put it. A pinned
        particle cannot be grasped (the tissue holds it)."""
        i = self._index(particle)
        if i in self._pinned:
            raise InvalidInput(f"particle {particle} is pinned: it cannot be grasped", field="particle")
        self._grasp[i] = self.x[i].copy()
        self.w[i] = 0.0
        self.v[i] = 0.0

    def release(self, particle: int) -> None:
        i = self._index(particle)
        self._grasp.pop(i, None)
        if i not in self._pinned:
            self.w[i] = self._w_free

    @property
    def grasped(self) -> list[int]:
        return sorted(self._grasp)

    # -- time ------------------------------------------------------------------------------------------------------

    def step(
        self,
        dt: float,
        *,
        grasped: Mapping[int, npt.ArrayLike] | None = None,
        capsules: list[tuple[npt.ArrayLike, npt.ArrayLike, float]] | None = None,
        tissue: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
    ) -> None:
        """Advance ``dt`` s: grasped particles to their new targets, against ``capsules`` ((a, b, radius): axis
        ends in m and the radius) and the ``tissue`` plane (a point, the outward normal)."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise InvalidInput(f"dt must be a positive number, got {dt!r}", field="dt")
        prm = self.params
        targets = grasped or {}
        for particle in targets:
            if self._index(particle) not in self._grasp:
                raise InvalidInput(f"particle {particle} is not grasped", field="grasped")
        kin = np.array(sorted(self._grasp), dtype=np.int64)
        kin_from = np.array([self._grasp[i] for i in kin], dtype=np.float64).reshape(-1, 3)
        kin_to = np.array(
            [np.asarray(targets.get(int(i), self._grasp[int(i)]), dtype=np.float64) for i in kin]
        ).reshape(-1, 3)
        if not np.all(np.isfinite(kin_to)):
            raise InvalidInput("a grasp target is not finite", field="grasped")
        caps_a, caps_b, caps_r = _capsules(capsules)
        if tissue is not None:
            plane_o = np.asarray(tissue[0], dtype=np.float64).reshape(3)
            normal = np.asarray(tissue[1], dtype=np.float64).reshape(3)
            norm = float(np.linalg.norm(normal))
            if not norm > 0.0:
                raise InvalidInput("the tissue normal is zero", field="tissue")
            plane_n = normal / norm
        else:
            plane_o, plane_n = np.zeros(3), np.array([0.0, 0.0, 1.0])

        # The largest motion this step: the free particles' speed and the jaws' travel.
        speed = float(np.sqrt((self.v * self.v).sum(axis=1)).max()) * dt
        travel = float(np.linalg.norm(kin_to - kin_from, axis=1).max(initial=0.0))
        motion = max(speed, travel)
        # no crossing unseen (a free particle's motion), and the jaws' travel fine enough for the tension
        # (module docstring)
        per_substep = prm.tension_resolution * prm.segment / prm.axial_stiffness
        by_speed = math.ceil(speed / (0.5 * prm.radius))
        if by_speed > prm.max_substeps:  # the jaws' travel is bounded by the servo; the particles' speed is not
            self.capped_steps += 1
            by_speed = prm.max_substeps
        sub = max(prm.substeps, by_speed, math.ceil(travel / per_substep))
        h = dt / sub
        if prm.self_contact:
            n_pairs = self._find_pairs(motion)
        else:
            n_pairs = 0
        alpha_s = prm.segment / prm.axial_stiffness
        alpha_b = 1.0 / prm.bending
        gravity = np.asarray(prm.gravity, dtype=np.float64)
        _steps_jit(
            self.x,
            self.v,
            self.w,
            kin,
            kin_from,
            kin_to,
            sub,
            h,
            self.rest,
            self.alive,
            alpha_s,
            alpha_b,
            prm.radius,
            prm.damping,
            gravity,
            self._pairs,
            n_pairs,
            caps_a,
            caps_b,
            caps_r,
            plane_o,
            plane_n,
            tissue is not None,
            prm.iterations,
        )
        self._measure()
        for j, i in enumerate(kin):
            self._grasp[int(i)] = kin_to[j].copy()
            self.v[i] = 0.0
        if self.pull_tension() > prm.breaking_force:
            # where the span that pulls too hard is most strained (in its knot, if it has one)
            span = self.tension > prm.breaking_force
            worst = int(np.argmax(np.where(span, self.strain, -np.inf)))
            self.alive[worst] = False
            self._measure()
        self.t += dt

    def _measure(self) -> None:
        """Each segment's tension: that of its span between two held particles (module docstring)."""
        length = np.linalg.norm(np.diff(self.x, axis=0), axis=1)
        self.strain = length / self.rest - 1.0
        self.tension[:] = 0.0
        held = sorted({*self._grasp, *self._pinned})
        ea = self.params.axial_stiffness
        for i, j in itertools.pairwise(held):
            if j - i < 1 or not self.alive[i:j].all():
                continue  # a broken segment between them: neither end pulls on the other
            stretch = float(length[i:j].sum() - self.rest[i:j].sum()) / float(self.rest[i:j].sum())
            self.tension[i:j] = ea * max(stretch, 0.0)

    def _find_pairs(self, motion: float) -> int:
        reach = 2.0 * self.params.radius + 0.5 * self.params.segment
        count: int = _candidates_jit(self.x, motion, reach, self.alive, self._pairs)
        while count == len(self._pairs):  # the buffer was full: grow it and look again
            self._pairs = np.zeros((2 * len(self._pairs), 2), dtype=np.int64)
            count = _candidates_jit(self.x, motion, reach, self.alive, self._pairs)
        return count
