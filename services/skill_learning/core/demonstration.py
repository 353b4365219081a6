"""Generated demonstrations of the built-in knot-tying task, with their ground truth (thesis 5.6, 5.7).

:func:`knot_tying_demonstration` plays the task of
:func:`~services.skill_learning.core.builtin_tasks.knot_tying_task` through
three tracks (right = dominant, left = subordinate, assistant), sampled at the
gateway's 3 ms rate: tip positions in frame 0 (m), gripper states and the
forces at the shafts (N, frame 0). It is meant for tests and demos of the
pipeline of 5.7, so besides the samples it returns what a person annotating
the recording would write down: per track the true tasklet boundaries and the
true events (:class:`GroundTruth`).

Geometry (the ARAMIS cell, ``shared/cells/aramis.toml`` and the world model
defaults): the thread leaves the tissue (the plane y = 0.90 m, y up) at the
origin of x and z; the knot is tied in a few centimetres around the working
point :data:`WORK_POINT`, 3 cm above it. The right tip comes from +x, the left
from -x, the assistant holds the loose end on the +x, -z side.

The story, tasklet by tasklet (times follow the task's relations):

* Every track starts with a rest (the recording starts before the hands
  move): an *incidental* movement cluster at t = 0.
* left.1: a linear move to the winding position; the rest that follows is its
  movement cluster.
* right.1 + right.2: one continuous counter-clockwise spiral in the x-y plane
  (a vertical plane facing the surgeon) around the left tip, its radius
  decaying exponentially to 8 mm: right.1 sidesteps the left tip over the top
  and ends at the leftmost point, where the heading points straight down (the
  angle with the y-axis peaks: a turning point ``max``, thesis 5.7.1 "a
  maximum ... is reached after the first tasklet of the right hand"); right.2
  winds 1.25-1.4 turns and ends in a rest (movement cluster). The loop passes
  the heading extrema twice more (rightmost: min, leftmost: max), and the
  left tip, moving against the right one, has them with the kinds swapped:
  incidental turning points.
* left.2 follows the winding complementarily (the left tip moves by
  ``-SYNC_GAIN`` times the right tip's displacement) and ends with right.2.
* assistant.1 strains the thread by a linear pull; its force magnitude
  crosses :data:`~services.skill_learning.core.builtin_tasks.ASSISTANT_STRAIN_N`
  at the end of the tasklet, then relaxes below it.
* left.3 and right.3 move linearly at the same time (to the thread end, and
  compensating); assistant.2 delivers the thread; left.4 reaches for it and
  closes its gripper; right.3 ends with that close (synced event);
  assistant.3 opens its gripper.
* right.4 / left.5 pull apart (force rising along the thread to a peak of
  2-3 N), both grippers open within 10 ms of each other, and the same
  continuous move carries each hand back to its start (right.5 / left.6),
  ending in a rest; assistant.4 retreats towards its start (to a point 17 mm
  from it, so that the return is a move of its own and not part of the rest
  at the delivery).

Human variability on the hands (the assistant is pre-programmed: no tremor):
tremor (two sines of 8-12 Hz, 0.04-0.1 mm each per axis), a random duration
factor per move and a smooth random speed modulation within it, one or two
pauses (0.3-0.6 s rests) in tasklets that are not ended by a movement
cluster (right.1, right.3), 1-3 spurious gripper toggles of 15-60 ms, and
sensor noise (0.03 mm on positions, 0.02 N on forces). Moves follow a
minimum-jerk law along their path's arc length.

Ground truth, and how each entry is defined (from the noise-free path):

* A movement cluster is the thesis' "stayed within a radius of 1.5 mm for
  more than 0.2 secs" measured on the clean path around each rest: it starts
  at the earliest time from which the tip stays within ``cluster_radius`` of
  where it is ``cluster_min_duration`` later, and ends symmetrically (the
  approach is slow, so a cluster begins before the hand stops). Radius,
  duration and the incidental force threshold are parameters so that the
  truth matches the detector's settings.
* A turning point is the time where the clean heading's angle with the y-axis
  peaks (max) or dips (min).
* Gripper and force events are the switching and crossing times of the
  clean signals; spurious toggles are listed apart (:attr:`GroundTruth.toggles`).
* A tasklet runs from the end event of its predecessor (0 for the first) to
  its own end event; ``TrueEvent.tasklet`` names the tasklet an event ends,
  ``None`` for an incidental one.

Known consequences for decomposition (thesis 5.7.2): a track that waits
rests, and its rest is a movement cluster that starts at the event that ended
the previous tasklet (left after left.2, assistant after assistant.1) or at
t = 0; a decomposer that takes "the first cluster after the previous
boundary" must not take a cluster that contains that boundary.

Invalid variants (:class:`Variant`), for the rejection tests:

* ``missing_gripper_close``: the left gripper never closes (left.4), so there
  is no close, no tightening force on the left and no open at left.5;
* ``wrong_order``: the left hand closes its gripper right after the winding,
  before moving to the thread end, i.e. left.4's event comes before left.3's;
* ``not_planar``: the winding (right.2, and so left.2) leaves its plane by a
  6 mm sine normal to it, two periods per turn. The truth lists no incidental
  turning points in that winding (the out-of-plane wave moves the heading's
  extrema about; right.1's maximum, before the wave, stays).

Jaws' ends (``jaws``): the cell records an instrument's tip as V, the base of its jaws (``T_0_V``), while a
gripper holds the thread at its jaws' end, ``jaw_length`` further along the instrument. By default the story
above is laid out for the recorded tips themselves (the pipeline's tests were built on it). With ``jaws`` it is
laid out for the jaws' ends, and each recorded sample is the V of a straight instrument (wrist and yaw 0, as the
skills hold them) through its port: ``V = g - jaw_length (g - port) / |g - port|``. The truth is taken from
those recorded paths. Choice: straight, since the tracks carry no orientation (5.7.3). Two places change with
the layout: the right winds about the middle of the left's jaws, not their end (a loop about their end alone
cannot catch on them), and the left closes 1.5 mm beside the assistant's jaws, not 3 mm (within the world's
capture radius of the end those jaws hold). Decision 0029 says what the rope world does with it.

An optional rigid transform (``transform``, 4x4) moves the whole
demonstration (positions and force vectors), for the invariance tests of
feature extraction; note that turning points refer to the y-axis, so only a
rotation about y keeps them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from services.skill_learning.core.builtin_tasks import ASSISTANT_STRAIN_N
from services.skill_learning.core.events import TrackData
from services.skill_learning.core.tasks import EventType, Extremum
from shared.cell import CellConfig
from shared.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

SAMPLE_PERIOD = 0.003  # s, the gateway's cycle (docs/architecture.md: setpoints every 3 ms)
WORK_POINT = (0.0, 0.93, 0.0)  # m, frame 0: 3 cm above where the thread leaves the tissue
TRACKS = ("right", "left", "assistant")
SYNC_GAIN = 0.5  # left displacement per right displacement during the winding
WIND_RADIUS = 0.008  # m
TRUTH_FORMAT = "aramis-demo-truth/1"

_Path = Callable[[FloatArray], FloatArray]  # u in [0, 1], shape (M,) -> points (M, 3)


class Variant(StrEnum):
    VALID = "valid"
    MISSING_GRIPPER_CLOSE = "missing_gripper_close"
    WRONG_ORDER = "wrong_order"
    NOT_PLANAR = "not_planar"


@dataclass(frozen=True)
class TrueEvent:
    track: str
    kind: EventType
    t: float  # s; a movement cluster's start
    tasklet: str | None = None  # the tasklet this event ends; None: incidental
    t_end: float | None = None  # a movement cluster's end
    detail: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "track": self.track,
            "kind": self.kind.value,
            "t": self.t,
            "tasklet": self.tasklet,
            "t_end": self.t_end,
            "detail": self.detail,
        }


@dataclass(frozen=True)
class TrueTasklet:
    id: str
    track: str
    t_start: float
    t_end: float


@dataclass(frozen=True)
class Toggle:
    """A spurious gripper toggle: the state flips at ``t`` and flips back ``duration`` later."""

    track: str
    t: float
    duration: float


@dataclass
class GroundTruth:
    variant: Variant
    seed: int
    defect_tasklet: str | None  # where an invalid variant breaks the task
    tasklets: list[TrueTasklet]
    events: list[TrueEvent]
    toggles: list[Toggle]
    cluster_radius: float
    cluster_min_duration: float
    force_threshold: float

    def events_of(self, track: str, kind: EventType | None = None) -> list[TrueEvent]:
        return [e for e in self.events if e.track == track and (kind is None or e.kind == kind)]

    def to_json(self) -> dict[str, Any]:
        return {
            "format": TRUTH_FORMAT,
            "variant": self.variant.value,
            "seed": self.seed,
            "defect_tasklet": self.defect_tasklet,
            "cluster_radius": self.cluster_radius,
            "cluster_min_duration": self.cluster_min_duration,
            "force_threshold": self.force_threshold,
            "tasklets": [{"id": x.id, "track": x.track, "t_start": x.t_start, "t_end": x.t_end} for x in self.tasklets],
            "events": [e.to_json() for e in self.events],
            "toggles": [{"track": x.track, "t": x.t, "duration": x.duration} for x in self.toggles],
        }

    @classmethod
    def from_json(cls, data: Any) -> GroundTruth:
        if not isinstance(data, dict) or data.get("format") != TRUTH_FORMAT:
            raise InvalidInput(f"Expected ground truth of format {TRUTH_FORMAT!r}", field="truth.format")
        try:
            return cls(
                variant=Variant(data["variant"]),
                seed=int(data["seed"]),
                defect_tasklet=data["defect_tasklet"],
                tasklets=[
                    TrueTasklet(x["id"], x["track"], float(x["t_start"]), float(x["t_end"])) for x in data["tasklets"]
                ],
                events=[
                    TrueEvent(
                        track=e["track"],
                        kind=EventType(e["kind"]),
                        t=float(e["t"]),
                        tasklet=e["tasklet"],
                        t_end=None if e["t_end"] is None else float(e["t_end"]),
                        detail=dict(e["detail"]),
                    )
                    for e in data["events"]
                ],
                toggles=[Toggle(x["track"], float(x["t"]), float(x["duration"])) for x in data["toggles"]],
                cluster_radius=float(data["cluster_radius"]),
                cluster_min_duration=float(data["cluster_min_duration"]),
                force_threshold=float(data["force_threshold"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"Ground truth is malformed: {exc}", field="truth") from exc

    def dumps(self) -> str:
        return json.dumps(self.to_json(), separators=(",", ":"))


@dataclass
class TrackSamples:
    """One track: ``t`` (N,) s, ``xyz`` (N, 3) m, ``gripper`` (N,) closed, ``force`` (N, 3) N, all in frame 0."""

    name: str
    t: FloatArray
    xyz: FloatArray
    gripper: BoolArray
    force: FloatArray
    clean_xyz: FloatArray  # without tremor and noise, for tests of the truth itself


@dataclass
class Demonstration:
    tracks: dict[str, TrackSamples]
    truth: GroundTruth

    @property
    def duration(self) -> float:
        return float(next(iter(self.tracks.values())).t[-1])

    def track_data(self, force_thresholds: Mapping[str, float] | None = None) -> list[TrackData]:
        """The tracks as the pipeline takes them; ``force_thresholds`` (N) per manipulator, where given."""
        thr = force_thresholds or {}
        return [TrackData(k, s.t, s.xyz, s.gripper, s.force, thr.get(k)) for k, s in self.tracks.items()]


# --- building blocks -------------------------------------------------------------------------------------------------


def _minjerk(s: FloatArray) -> FloatArray:
    s = np.clip(s, 0.0, 1.0)
    out: FloatArray = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
    return out


def _line(a: FloatArray, b: FloatArray) -> _Path:
    def path(u: FloatArray) -> FloatArray:
        out: FloatArray = a[None, :] + u[:, None] * (b - a)[None, :]
        return out

    return path


@dataclass
class _Move:
    t0: float
    t1: float
    path: _Path
    warp: float  # amplitude of the speed modulation, |warp| < 0.5
    waves: int
    pause_u: float | None = None  # where on the path a pause is, as a fraction of the time
    pause: float = 0.0
    linear_time: bool = False  # u = (t - t0) / (t1 - t0): the path carries its own timing

    def u(self, t: FloatArray) -> FloatArray:
        """Path parameter at times ``t`` (in [t0, t1]); a pause splits the move into two rest-to-rest halves."""
        span = self.t1 - self.t0
        if self.linear_time:
            lin: FloatArray = np.clip((t - self.t0) / span, 0.0, 1.0)
            return lin
        if self.pause_u is None:
            s = (t - self.t0) / span
            w = s + self.warp * np.sin(2 * math.pi * self.waves * s) / (2 * math.pi * self.waves)
            return _minjerk(w)
        move = span - self.pause
        ta = self.t0 + self.pause_u * move
        tb = ta + self.pause
        u_p = float(_minjerk(np.array([self.pause_u]))[0])
        out = np.empty_like(t)
        first = t <= ta
        out[first] = u_p * _minjerk((t[first] - self.t0) / (ta - self.t0))
        rest = (t > ta) & (t < tb)
        out[rest] = u_p
        last = t >= tb
        out[last] = u_p + (1 - u_p) * _minjerk((t[last] - tb) / (self.t1 - tb))
        return out


class _Track:
    """A track's clean motion: rests between moves, then sampled on the common time base."""

    def __init__(self, name: str, start: FloatArray) -> None:
        self.name = name
        self.start = start
        self.moves: list[_Move] = []
        self.gripper_changes: list[tuple[float, bool]] = []

    def add(self, move: _Move) -> None:
        self.moves.append(move)

    def end_point(self) -> FloatArray:
        if not self.moves:
            return self.start
        end: FloatArray = self.moves[-1].path(np.array([1.0]))[0]
        return end

    def sample(self, t: FloatArray) -> FloatArray:
        xyz = np.repeat(self.start[None, :], t.shape[0], axis=0)
        for m in self.moves:
            inside = (t >= m.t0) & (t <= m.t1)
            xyz[inside] = m.path(m.u(t[inside]))
            after = t > m.t1
            xyz[after] = m.path(np.array([1.0]))[0]
        return xyz

    def gripper(self, t: FloatArray, closed0: bool) -> BoolArray:
        g = np.full(t.shape[0], closed0)
        for tc, state in sorted(self.gripper_changes):
            g[t >= tc] = state
        return g


def _spiral(center: FloatArray, r0: float, phi0: float, phi1: float, r1: float) -> _Path:
    """Counter-clockwise spiral in the x-y plane, the radius decaying from r0 to r1 with a 1 rad constant.

    The exponential decay keeps the heading turning one way: the inward part
    of the velocity shrinks more slowly than the tangent turns.
    """

    def path(u: FloatArray) -> FloatArray:
        phi = phi0 + u * (phi1 - phi0)
        r = r1 + (r0 - r1) * np.exp(-(phi - phi0))
        out = np.empty((u.shape[0], 3))
        out[:, 0] = center[0] + r * np.cos(phi)
        out[:, 1] = center[1] + r * np.sin(phi)
        out[:, 2] = center[2]
        return out

    return path


def _bend(p0: FloatArray, p1: FloatArray, p2: FloatArray) -> _Path:
    """Quadratic Bezier: leaves p0 towards p1, ends at p2 (a pull that turns into a return)."""

    def path(u: FloatArray) -> FloatArray:
        v = u[:, None]
        out: FloatArray = (1 - v) ** 2 * p0 + 2 * (1 - v) * v * p1 + v**2 * p2
        return out

    return path


def _by_length(path: _Path) -> tuple[_Path, Callable[[FloatArray], FloatArray]]:
    """``path`` re-parametrized by arc length (so that the timing law alone sets the speed), and new u -> old u."""
    grid = np.linspace(0.0, 1.0, 4001)
    pts = path(grid)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    s /= s[-1]

    def old(u: FloatArray) -> FloatArray:
        out: FloatArray = np.interp(u, s, grid)
        return out

    def new(u: FloatArray) -> FloatArray:
        return path(old(u))

    return new, old


def _crossing(t: FloatArray, f: FloatArray, level: float, t_from: float) -> float | None:
    """First upward crossing of ``level`` by ``f`` after ``t_from``, linearly interpolated."""
    idx = np.nonzero((f[1:] >= level) & (f[:-1] < level) & (t[1:] > t_from))[0]
    if idx.size == 0:
        return None
    i = int(idx[0])
    return float(t[i] + (level - f[i]) / (f[i + 1] - f[i]) * (t[i + 1] - t[i]))


def _rest_interval(
    t: FloatArray, clean: FloatArray, t_a: float, t_b: float, radius: float, hold: float
) -> tuple[float, float]:
    """The movement cluster around a rest [t_a, t_b] of the clean path (thesis 5.7.1: within ``radius`` for ``hold``).

    The clean approach and departure are monotone in the distance to the rest,
    so the farthest point of a window is its first (approach) or last
    (departure) one: the cluster starts at the earliest s with
    |p(s) - p(s + hold)| <= radius and ends at the latest e with
    |p(e) - p(e - hold)| <= radius, each reached from the rest without a gap.
    """
    n = clean.shape[0]
    h = round(hold / float(t[1] - t[0]))
    i = min(int(np.searchsorted(t, t_a)), n - 1)
    j = min(int(np.searchsorted(t, t_b)), n - 1)
    # the rest itself: where the clean tip does not move
    while i > 0 and np.array_equal(clean[i - 1], clean[i]):
        i -= 1
    while j + 1 < n and np.array_equal(clean[j + 1], clean[j]):
        j += 1
    while i > 0 and np.linalg.norm(clean[i - 1] - clean[min(i - 1 + h, n - 1)]) <= radius:
        i -= 1
    while j + 1 < n and np.linalg.norm(clean[j + 1] - clean[max(j + 1 - h, 0)]) <= radius:
        j += 1
    return float(t[i]), float(t[j])


def _heading_extremum(t: FloatArray, clean: FloatArray, t_lo: float, t_hi: float, kind: Extremum) -> float:
    """Time of the largest (max) / smallest (min) angle between the clean heading and the y-axis in [t_lo, t_hi]."""
    sel = np.nonzero((t >= t_lo) & (t <= t_hi))[0]
    v = np.gradient(clean[sel], t[sel], axis=0)
    speed = np.linalg.norm(v, axis=1)
    theta = np.arccos(np.clip(v[:, 1] / np.maximum(speed, 1e-12), -1.0, 1.0))
    k = int(np.argmax(theta) if kind is Extremum.MAX else np.argmin(theta))
    return float(t[sel[k]])


def cell_jaws(cell: CellConfig) -> dict[str, tuple[list[float], float]]:
    """Per track, the port and the jaw length of the instrument at the port of the track's name (the ARAMIS cell's
    ports are named right, left and assistant), for :func:`knot_tying_demonstration`'s ``jaws``."""
    out: dict[str, tuple[list[float], float]] = {}
    ports = {p.name: list(p.position) for p in cell.ports}
    for track in TRACKS:
        arm = next((a for a in cell.arms if a.port == track and a.instrument is not None), None)
        if arm is None or track not in ports:
            raise InvalidInput(f"cell {cell.name!r} has no instrument at a port named {track!r}", field="cell.ports")
        assert arm.instrument is not None
        out[track] = (ports[track], float(arm.instrument.jaw_length))
    return out


def _jaw_bases(
    jaws: Mapping[str, tuple[npt.ArrayLike, float]] | None,
) -> dict[str, Callable[[FloatArray], FloatArray]] | None:
    """Per track, the map from the jaws' end to V on a straight instrument through its port (module docstring)."""
    if jaws is None:
        return None
    missing = [k for k in TRACKS if k not in jaws]
    if missing:
        raise InvalidInput(f"jaws: no port and jaw length for {', '.join(missing)}", field="jaws")
    out: dict[str, Callable[[FloatArray], FloatArray]] = {}
    for k in TRACKS:
        port = np.asarray(jaws[k][0], dtype=np.float64)
        length = float(jaws[k][1])
        if port.shape != (3,) or not np.all(np.isfinite(port)):
            raise InvalidInput(f"jaws.{k}: the port must be 3 finite numbers", field=f"jaws.{k}")
        if not (math.isfinite(length) and length >= 0.0):
            raise InvalidInput(f"jaws.{k}: the jaw length must be >= 0, got {length}", field=f"jaws.{k}")

        def base(g: FloatArray, port: FloatArray = port, length: float = length) -> FloatArray:
            d = g - port[None, :]
            out: FloatArray = g - length * d / np.linalg.norm(d, axis=1, keepdims=True)
            return out

        out[k] = base
    return out


# --- the demonstration ---------------------------------------------------------------------------------------------


def knot_tying_demonstration(
    seed: int = 0,
    *,
    variant: Variant | str = Variant.VALID,
    cluster_radius: float = 1.5e-3,
    cluster_min_duration: float = 0.2,
    force_threshold: float = ASSISTANT_STRAIN_N,
    transform: npt.ArrayLike | None = None,
    hesitation: float = 1.0,
    jaws: Mapping[str, tuple[npt.ArrayLike, float]] | None = None,
) -> Demonstration:
    """A bimanual knot-tying demonstration of the built-in task (thesis 5.6) with its ground truth.

    seed            : same seed, same demonstration
    variant         : :class:`Variant`; the invalid ones break the task as the module docstring says
    cluster_radius  : m, the radius the truth's movement clusters are measured with
    cluster_min_duration : s, and their duration
    force_threshold : N, the level whose upward crossings on the hands are incidental force events
                      (the assistant's strain always ends at ASSISTANT_STRAIN_N)
    transform       : optional (4, 4) rigid transform applied to positions and forces
    hesitation      : >= 1, stretches every wait between moves (the reaction times, the initial and
                      final rests, the wait before the close) by this factor, e.g. for a minute-long
                      demonstration to time the pipeline on; the moves keep their speed, since moves
                      slowed to a few mm/s would themselves stay within a movement cluster's radius
    jaws            : per track, its instrument's port (m, frame 0) and jaw length (m), e.g.
                      :func:`cell_jaws`: the story is then laid out for the jaws' ends (where a
                      gripper holds the thread) and the recorded tip is V, the jaws' base, as the
                      cell records it (module docstring, "Jaws' ends")
    """
    try:
        variant = Variant(variant)
    except ValueError as exc:
        raise InvalidInput(
            f"Unknown variant {variant!r}; known: {', '.join(v.value for v in Variant)}", field="variant"
        ) from exc
    if not cluster_radius > 0:
        raise InvalidInput(f"Expected cluster_radius > 0, got {cluster_radius}", field="cluster_radius")
    if not cluster_min_duration > 0:
        raise InvalidInput(
            f"Expected cluster_min_duration > 0, got {cluster_min_duration}", field="cluster_min_duration"
        )
    if not force_threshold > 0:
        raise InvalidInput(f"Expected force_threshold > 0, got {force_threshold}", field="force_threshold")
    if not (math.isfinite(hesitation) and hesitation >= 1.0):
        raise InvalidInput(f"Expected hesitation >= 1 and finite, got {hesitation}", field="hesitation")
    bases = _jaw_bases(jaws)
    T: FloatArray | None = None
    if transform is not None:
        T = np.asarray(transform, dtype=np.float64)
        if T.shape != (4, 4):
            raise InvalidInput(f"Expected transform with shape (4, 4), got {T.shape}", field="transform")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise InvalidInput("Expected transform to be rigid (a rotation and a translation)", field="transform")

    rng = np.random.default_rng(seed)
    W = np.array(WORK_POINT)

    def dur(nominal: float) -> float:
        return nominal * float(rng.uniform(0.8, 1.25))

    def warp() -> tuple[float, int]:
        return float(rng.uniform(-0.3, 0.3)), int(rng.integers(1, 3))

    def reaction() -> float:
        return hesitation * float(rng.uniform(0.25, 0.45))

    right = _Track("right", W + np.array([0.028, -0.004, 0.0]) + rng.uniform(-0.002, 0.002, 3) * [1, 1, 0])
    left = _Track("left", W + np.array([-0.035, 0.002, 0.0]) + rng.uniform(-0.002, 0.002, 3) * [1, 1, 0])
    assistant = _Track("assistant", W + np.array([0.03, -0.015, -0.02]))
    tracks = {"right": right, "left": left, "assistant": assistant}
    boundaries: dict[str, float] = {}
    rests: list[tuple[str, float, float, str | None, str]] = []  # track, t_a, t_b, tasklet ended, reason
    pauses: list[tuple[str, _Move]] = []

    def maybe_pause(move: _Move, track: str, allowed: bool, lo: float = 0.25, hi: float = 0.6) -> _Move:
        if allowed:
            move.pause_u = float(rng.uniform(lo, hi))
            move.pause = float(rng.uniform(0.3, 0.6))
            move.t1 += move.pause
            pauses.append((track, move))
        return move

    # Which tasklets get a pause: one or two among those that no movement cluster ends.
    pausable = ["right.1", "right.3"]
    chosen = set(rng.choice(pausable, size=int(rng.integers(1, 3)), replace=False).tolist())

    # left.1: to the winding position.
    t_start = hesitation * float(rng.uniform(0.3, 0.5))
    center = W + np.array([-0.004, 0.0, 0.0]) + rng.uniform(-0.002, 0.002, 3) * [1, 1, 0]
    a, b = warp()
    m = _Move(t_start, t_start + dur(1.2), _line(left.start, center), a, b)
    left.add(m)
    rests.append(("left", m.t1, m.t1, "left.1", "arrival"))
    rests.append(("left", 0.0, t_start, None, "initial rest"))

    # right.1 + right.2: sidestep over the left tip, then wind about it.
    t_r = m.t1 + reaction()
    # The right winds about the left's jaws: where its jaws' end is, by default; laid out for the jaws' ends, about
    # their middle, so that the jaws pierce the loop and the thread wraps them instead of slipping off their end.
    wind_center = center
    if jaws is not None:
        port_l, length_l = np.asarray(jaws["left"][0], dtype=np.float64), float(jaws["left"][1])
        wind_center = center - 0.5 * length_l * (center - port_l) / np.linalg.norm(center - port_l)
    rel = right.start - wind_center
    r0 = float(np.hypot(rel[0], rel[1]))
    phi0 = math.atan2(rel[1], rel[0])
    turns = float(rng.uniform(1.25, 1.4))
    phi1 = math.pi + 2 * math.pi * turns
    flat = _spiral(wind_center, r0, phi0, phi1, WIND_RADIUS)

    def shaped(u: FloatArray) -> FloatArray:
        out = flat(u)
        if variant is Variant.NOT_PLANAR:
            phi = phi0 + u * (phi1 - phi0)
            out[:, 2] += np.where(phi > math.pi, 0.006 * np.sin(2 * (phi - math.pi)), 0.0)
        return out

    spiral, spiral_u = _by_length(shaped)

    a, b = warp()
    wind = _Move(t_r, t_r + dur(5.0), spiral, a, b)
    if "right.1" in chosen:
        # a pause early in the sidestep: u(t) of the whole move is then rest-to-rest on both halves
        wind = maybe_pause(wind, "right", True, 0.25, 0.3)
    right.add(wind)
    rests.append(("right", 0.0, t_r, None, "waiting for left.1"))
    t_grid = np.arange(0.0, 60.0 * hesitation, SAMPLE_PERIOD)  # long enough; cut at the end
    sel = (t_grid >= wind.t0) & (t_grid <= wind.t1)
    tw = t_grid[sel]
    u_w = wind.u(tw)
    phi_t = phi0 + spiral_u(u_w) * (phi1 - phi0)
    near_a = np.abs(phi_t - math.pi) < 0.4
    pw = spiral(u_w)
    t_max = _heading_extremum(tw[near_a], pw[near_a], -np.inf, np.inf, Extremum.MAX)
    boundaries["right.1"] = t_max
    rests.append(("right", wind.t1, wind.t1, "right.2", "end of winding"))

    # left.2: complementary motion while the right winds after the turning point.
    p_at_max = spiral(wind.u(np.array([t_max])))[0]

    def follow(u: FloatArray, wind: _Move = wind, p_at_max: FloatArray = p_at_max) -> FloatArray:
        # u here is time in [t_max, wind.t1] mapped to [0, 1]
        tt = t_max + u * (wind.t1 - t_max)
        out: FloatArray = center[None, :] - SYNC_GAIN * (spiral(wind.u(tt)) - p_at_max[None, :])
        return out

    left.add(_Move(t_max, wind.t1, follow, 0.0, 1, linear_time=True))

    # assistant.1: strain the thread.
    t_a1 = wind.t1 + reaction()
    a1 = _Move(
        t_a1, t_a1 + dur(1.4), _line(assistant.start, assistant.start + np.array([0.012, -0.002, -0.006])), 0.0, 1
    )
    assistant.add(a1)
    rests.append(("assistant", 0.0, t_a1, None, "initial rest"))

    # the force of the strain: rises with the pull, relaxes after the stop
    t_all = t_grid
    fa = np.zeros_like(t_all)
    s = np.clip((t_all - a1.t0) / (a1.t1 - a1.t0), 0, 1)
    f_top = float(rng.uniform(1.2, 1.4)) * ASSISTANT_STRAIN_N
    fa += np.where(t_all <= a1.t1, f_top * _minjerk(s), 0.0)
    relax = t_all > a1.t1
    fa[relax] = 0.6 * ASSISTANT_STRAIN_N + (f_top - 0.6 * ASSISTANT_STRAIN_N) * np.exp(-(t_all[relax] - a1.t1) / 0.1)
    t_strain = _crossing(t_all, fa, ASSISTANT_STRAIN_N, a1.t0)
    assert t_strain is not None
    boundaries["assistant.1"] = t_strain

    # left.3 and right.3: to the thread end, and compensating.
    t_3 = a1.t1 + reaction()
    thread_end = assistant.end_point() + np.array([-0.03, 0.006, 0.006])
    left_from = left.end_point()
    wrong = variant is Variant.WRONG_ORDER
    if wrong:
        t_close_wrong = wind.t1 + hesitation * float(rng.uniform(0.3, 0.5))
        left.gripper_changes.append((t_close_wrong, True))
    a, b = warp()
    l3 = _Move(t_3, t_3 + dur(1.3), _line(left_from, thread_end), a, b)
    left.add(l3)
    rests.append(("left", wind.t1, t_3, None, "waiting for assistant.1"))
    rests.append(("left", l3.t1, l3.t1, "left.3", "arrival"))
    a, b = warp()
    r_to = right.end_point() + np.array([0.016, 0.008, 0.006])
    r3 = _Move(t_3 + 0.1, t_3 + 0.1 + dur(1.2), _line(right.end_point(), r_to), a, b)
    r3 = maybe_pause(r3, "right", "right.3" in chosen, 0.45, 0.55)
    right.add(r3)
    rests.append(("right", r3.t1, r3.t1, None, "compensated, waiting for left.4"))
    # assistant.2: deliver the thread close to the left tip.
    t_a2 = l3.t1 + reaction()
    deliver = thread_end + np.array([0.014, -0.002, 0.0])
    a2 = _Move(t_a2, t_a2 + dur(1.0), _line(assistant.end_point(), deliver), 0.0, 1)
    assistant.add(a2)
    rests.append(("assistant", a1.t1, t_a2, None, "waiting for left.3"))
    rests.append(("assistant", a2.t1, a2.t1, "assistant.2", "delivered"))
    # left.4: reach and grab.
    t_l4 = a2.t1 + reaction()
    a, b = warp()
    # beside the assistant's jaws (laid out for the jaws' ends: closer, within the world's capture radius of the end
    # that those jaws hold)
    beside = np.array([-0.0015 if jaws is not None else -0.003, 0.0, 0.0])
    l4 = _Move(t_l4, t_l4 + dur(0.8), _line(left.end_point(), deliver + beside), a, b)
    left.add(l4)
    rests.append(("left", l4.t1, l4.t1, None, "reached the thread"))
    t_close = l4.t1 + hesitation * float(rng.uniform(0.15, 0.3))
    if variant is Variant.VALID or variant is Variant.NOT_PLANAR:
        left.gripper_changes.append((t_close, True))
    boundaries["left.4"] = t_close
    # assistant.3: release once the left holds the thread.
    t_release = t_close + reaction()
    assistant.gripper_changes.append((t_release, False))
    boundaries["assistant.3"] = t_release
    # right.4 / left.5 then right.5 / left.6: pull apart, open together, back.
    t_4 = t_release + reaction()
    d4 = dur(2.0)
    pull_dir = np.array([1.0, 0.25, 0.0]) / math.hypot(1.0, 0.25)
    r_from, l_from = right.end_point(), left.end_point()
    r_pull = r_from + 0.016 * pull_dir
    l_pull = l_from - 0.016 * pull_dir * [1, -1, 1]
    r_bend, r_bend_u = _by_length(_bend(r_from, r_pull, right.start))
    l_bend, _ = _by_length(_bend(l_from, l_pull, left.start))
    rp = _Move(t_4, t_4 + d4, r_bend, 0.0, 1)
    lp = _Move(t_4, t_4 + d4, l_bend, 0.0, 1)
    right.add(rp)
    left.add(lp)
    rests.append(("right", rp.t1, rp.t1, "right.5", "back"))
    rests.append(("left", lp.t1, lp.t1, "left.6", "back"))
    # the opening: near the far end of the pull (path parameter 0.35 of the bend)
    u_open = 0.35
    t_rp = t_grid[(t_grid >= rp.t0) & (t_grid <= rp.t1)]
    t_open_r = float(np.interp(u_open, r_bend_u(rp.u(t_rp)), t_rp))
    t_open_l = t_open_r + float(rng.uniform(-0.01, 0.01))
    right.gripper_changes.append((t_open_r, False))
    left_holds = variant is not Variant.MISSING_GRIPPER_CLOSE
    if left_holds:
        left.gripper_changes.append((t_open_l, False))
    boundaries["right.4"] = t_open_r
    boundaries["left.5"] = t_open_l
    # assistant.4: back.
    t_a4 = t_release + reaction()
    retreat = assistant.start + np.array([0.012, 0.0, -0.012])
    a4 = _Move(t_a4, t_a4 + dur(1.2), _line(assistant.end_point(), retreat), 0.0, 1)
    assistant.add(a4)
    rests.append(("assistant", a4.t1, a4.t1, "assistant.4", "back"))

    t_stop = max(rp.t1, lp.t1, a4.t1) + hesitation * float(rng.uniform(0.6, 0.9))
    t = t_grid[t_grid <= t_stop].copy()
    n = t.shape[0]
    clean = {k: tr.sample(t) for k, tr in tracks.items()}
    if bases is not None:
        clean = {k: bases[k](p) for k, p in clean.items()}
        # the turning point that ends right.1, on the recorded (V) path
        phi_v = phi0 + spiral_u(wind.u(t)) * (phi1 - phi0)
        near = (t >= wind.t0) & (t <= wind.t1) & (np.abs(phi_v - math.pi) < 0.4)
        t_max = _heading_extremum(t[near], clean["right"][near], -np.inf, np.inf, Extremum.MAX)
        boundaries["right.1"] = t_max

    # forces
    force = {k: np.zeros((n, 3)) for k in tracks}
    fa = fa[:n]
    a_dir = np.array([1.0, -0.2, -0.5]) / np.linalg.norm([1.0, -0.2, -0.5])
    slack = t > a2.t0  # delivering slackens the thread
    fa = np.where(slack, fa * np.exp(-np.maximum(t - a2.t0, 0) / 0.15), fa)
    force["assistant"] = fa[:, None] * a_dir[None, :]
    f_peak = float(rng.uniform(2.0, 3.0))
    t_taut = t_4 + 0.25 * (t_open_r - t_4)
    mag = {}
    for k, t_open, holds in (("right", t_open_r, True), ("left", t_open_l, left_holds)):
        s = np.clip((t - t_taut) / (t_open - t_taut), 0, 1)
        f = np.where(t <= t_open, f_peak * (3 * s**2 - 2 * s**3), f_peak * np.exp(-np.maximum(t - t_open, 0.0) / 0.015))
        if not holds:
            f = np.zeros(n)
        mag[k] = f
    to_other = clean["left"] - clean["right"]
    to_other /= np.maximum(np.linalg.norm(to_other, axis=1, keepdims=True), 1e-9)
    force["right"] = mag["right"][:, None] * to_other
    force["left"] = -mag["left"][:, None] * to_other

    # truth: events
    events: list[TrueEvent] = []
    for track, t_a, t_b, tasklet, reason in rests:
        s0, s1 = _rest_interval(t, clean[track], t_a, t_b, cluster_radius, cluster_min_duration)
        events.append(TrueEvent(track, EventType.MOVEMENT_CLUSTER, s0, tasklet, s1, {"reason": reason}))
        if tasklet is not None:
            boundaries[tasklet] = s0
    for track, mv in pauses:
        assert mv.pause_u is not None
        ta = mv.t0 + mv.pause_u * (mv.t1 - mv.t0 - mv.pause)
        s0, s1 = _rest_interval(t, clean[track], ta, ta + mv.pause, cluster_radius, cluster_min_duration)
        events.append(TrueEvent(track, EventType.MOVEMENT_CLUSTER, s0, None, s1, {"reason": "pause"}))
    boundaries["right.2"] = next(e.t for e in events if e.tasklet == "right.2")
    events.append(TrueEvent("right", EventType.TURNING_POINT, t_max, "right.1", None, {"extremum": "max"}))
    # the winding passes the heading extrema again: rightmost (min) and leftmost (max) points of the loop
    phi_w = phi0 + spiral_u(wind.u(t)) * (phi1 - phi0)
    half_turns = 1
    # (not in the bent winding, whose out-of-plane wave makes the angle with y wander: no truth claimed there)
    while variant is not Variant.NOT_PLANAR and math.pi + half_turns * math.pi < phi1 - 1.0:
        target = math.pi + half_turns * math.pi
        window = (t >= wind.t0) & (t <= wind.t1) & (np.abs(phi_w - target) < 0.4)
        ext = Extremum.MIN if half_turns % 2 == 1 else Extremum.MAX
        tk = _heading_extremum(t[window], clean["right"][window], -np.inf, np.inf, ext)
        events.append(TrueEvent("right", EventType.TURNING_POINT, tk, None, None, {"extremum": ext.value}))
        # the left tip moves against the right one: its heading is reversed, so the extremum flips
        flip = Extremum.MAX if ext is Extremum.MIN else Extremum.MIN
        tl = _heading_extremum(t[window], clean["left"][window], -np.inf, np.inf, flip)
        events.append(TrueEvent("left", EventType.TURNING_POINT, tl, None, None, {"extremum": flip.value}))
        half_turns += 1
    for k, tr in tracks.items():
        closed0 = k != "left"
        state = closed0
        for tc, st in sorted(tr.gripper_changes):
            if st == state:
                continue
            state = st
            kind = EventType.GRIPPER_CLOSED if st else EventType.GRIPPER_OPENED
            tasklet = None
            if k == "left" and st:
                tasklet = "left.4"
            elif k == "left" and not st:
                tasklet = "left.5"
            elif k == "right" and not st:
                tasklet = "right.4"
            elif k == "assistant" and not st:
                tasklet = "assistant.3"
            events.append(TrueEvent(k, kind, float(t[np.searchsorted(t, tc)]), tasklet))
    events.append(
        TrueEvent(
            "assistant", EventType.FORCE_THRESHOLD, t_strain, "assistant.1", None, {"threshold_n": ASSISTANT_STRAIN_N}
        )
    )
    for k in ("right", "left"):
        t_cross = _crossing(t, mag[k], force_threshold, 0.0)
        if t_cross is not None:
            threshold: dict[str, Any] = {"threshold_n": force_threshold}
            events.append(TrueEvent(k, EventType.FORCE_THRESHOLD, t_cross, None, None, threshold))
    # synced events: the end of right.2 on the left, the left close on the right
    for e in [e for e in events if e.track == "right" and e.kind == EventType.MOVEMENT_CLUSTER]:
        tasklet = "left.2" if e.tasklet == "right.2" else None
        events.append(
            TrueEvent("left", EventType.SYNCED, e.t, tasklet, None, {"ref": "right.2", "source_track": "right"})
        )
    if wrong:  # the close comes too early to end left.4
        events = [
            TrueEvent(e.track, e.kind, e.t, None, e.t_end, e.detail) if e.tasklet == "left.4" else e for e in events
        ]
    close = [e for e in events if e.track == "left" and e.kind == EventType.GRIPPER_CLOSED]
    for e in close:
        tasklet = "right.3" if e.tasklet == "left.4" else None
        detail = {"ref": "left.4", "source_track": "left"}
        events.append(TrueEvent("right", EventType.SYNCED, e.t, tasklet, None, detail))
    events.sort(key=lambda e: (e.t, e.track, e.kind.value))

    # spurious toggles on the hands, away from the true gripper events
    toggles: list[Toggle] = []
    g_clean = {k: tracks[k].gripper(t, k != "left") for k in tracks}
    true_switch = [e.t for e in events if e.kind in (EventType.GRIPPER_CLOSED, EventType.GRIPPER_OPENED)]
    want = int(rng.integers(1, 4))
    tries = 0
    while len(toggles) < want and tries < 100:
        tries += 1
        tk = float(rng.uniform(0.5, t[-1] - 0.5))
        if any(abs(tk - x) < 0.4 for x in true_switch) or any(abs(tk - x.t) < 0.4 for x in toggles):
            continue
        toggles.append(Toggle(str(rng.choice(["right", "left"])), tk, float(rng.uniform(0.015, 0.06))))
    grip = {k: g.copy() for k, g in g_clean.items()}
    for tg in toggles:
        span = (t >= tg.t) & (t < tg.t + tg.duration)
        grip[tg.track][span] = ~grip[tg.track][span]

    # tremor and noise
    samples: dict[str, TrackSamples] = {}
    for k in TRACKS:
        xyz = clean[k].copy()
        if k != "assistant":
            for _ in range(2):
                fq = rng.uniform(8.0, 12.0)
                amp = rng.uniform(0.04e-3, 0.1e-3, 3)
                ph = rng.uniform(0, 2 * math.pi, 3)
                xyz += amp[None, :] * np.sin(2 * math.pi * fq * t[:, None] + ph[None, :])
        xyz += rng.normal(0.0, 0.03e-3, xyz.shape)
        f = force[k] + rng.normal(0.0, 0.02, (n, 3))
        c = clean[k]
        if T is not None:
            xyz = xyz @ T[:3, :3].T + T[:3, 3]
            c = c @ T[:3, :3].T + T[:3, 3]
            f = f @ T[:3, :3].T
        samples[k] = TrackSamples(k, t, xyz, grip[k], f, c)

    # truth: tasklets, each from its predecessor's end to its own end event
    order = {
        "right": ["right.1", "right.2", "right.3", "right.4", "right.5"],
        "left": ["left.1", "left.2", "left.3", "left.4", "left.5", "left.6"],
        "assistant": ["assistant.1", "assistant.2", "assistant.3", "assistant.4"],
    }
    for e in events:  # the sampled event times; the schedule stays where an invalid variant lacks the event
        if e.tasklet is not None:
            boundaries[e.tasklet] = e.t
    boundaries.setdefault("right.3", boundaries["left.4"])
    tasklets: list[TrueTasklet] = []
    for track, ids in order.items():
        t_prev = 0.0
        for tid in ids:
            tasklets.append(TrueTasklet(tid, track, t_prev, boundaries[tid]))
            t_prev = boundaries[tid]
    defect = {
        Variant.VALID: None,
        Variant.MISSING_GRIPPER_CLOSE: "left.4",
        Variant.WRONG_ORDER: "left.4",
        Variant.NOT_PLANAR: "right.2",
    }[variant]
    truth = GroundTruth(
        variant, seed, defect, tasklets, events, toggles, cluster_radius, cluster_min_duration, force_threshold
    )
    return Demonstration(samples, truth)
