"""A learned synchronization mapping, step 5 of the demonstration pipeline (thesis 1.3, 5.7.3, 6.2).

The thesis maps the partner's (right hand's) points onto the synchronized track's (left hand's) by an affine
map and offers a neural network as the alternative "if applied to multiple data sets": "Affine
transformations are only used as dependency functions as long as there are not enough demonstrations. If
the error produced by affine transformations exceeds the error of neural networks, the latter are put into
charge" (1.3); with six demonstrations its LSTM beat the affine map tenfold in MSE (6.2, fig. 6.2-6.3).

Choices (ours; the thesis gives no architecture beyond "LSTM", trained by Evolino for two hours):

* The network is a one-hidden-layer perceptron (tanh), not an LSTM. The pairs are already resampled at equal
  time steps over the common span (:func:`~services.skill_learning.core.features.extract_features`), so what
  an LSTM's memory would supply is where along the movement a point is: the *phase* ``s = i / (M - 1)`` is
  given as an input instead (``use_phase``). Inputs: the partner's point (3) and the phase; output: this
  track's point (3).
* Residual form. The network's output is the affine map of its training demonstrations plus the MLP's
  correction, ``y = A x + t + MLP(x, s)``, with the output layer initialised to zero: training starts at the
  affine map and only learns what the affine map leaves. With few demonstrations this is much more
  sample-efficient than learning the whole map, and the network can fall back to the affine map.
* Scaling. Inputs are centred on the training partner points and divided by one scalar, their RMS distance
  from the centroid (not per axis: the partner is planar, and a per-axis scale would blow its normal-direction
  noise up to unit size). The phase is mapped to [-1, 1]. The correction is learned in units of the affine
  residual's RMS (floored at 1 µm).
* Training: full-batch Adam (lr ``learning_rate``, β = 0.9, 0.999), ``epochs`` steps, L2 weight decay
  ``weight_decay`` on the weights, Glorot-uniform first layer drawn from ``seed``, so a seed gives the same
  network bit for bit. Cost: ``epochs × points × hidden`` multiply-adds, a few ms per training for a few
  demonstrations of 200 points.
* Held-out error. Leave-one-demonstration-out (``holdout="leave_one_out"``): for each demonstration, the
  affine map and the network are fitted on the others and evaluated on it; the error is the RMS point
  distance (m) over all held-out points pooled. ``holdout="last"`` holds out the last demonstration only
  (one training instead of n). The thesis compared MSE on the training data; a network always wins that.
* The choice. Below ``min_demos`` demonstrations no network is trained and the affine map is returned (1.3:
  "as long as there are not enough demonstrations"). Otherwise the network is chosen only when its
  held-out error is below ``margin`` times the affine map's (default 0.8: a clear 20 % gain, so noise in
  the held-out estimate does not flip the choice) and the affine map's is above ``noise_floor`` (an affine
  error at the noise level leaves nothing to learn). The returned affine map and network are then fitted
  on all demonstrations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from services.skill_learning.core.features import Affine, _mat, _vec, affine_transform
from shared.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]

SYNC_MAPPING_FORMAT = "aramis-sync-mapping/1"

Holdout = Literal["leave_one_out", "last"]


@dataclass(frozen=True)
class NetworkSettings:
    hidden: int = 32  # ours
    epochs: int = 400  # ours
    learning_rate: float = 1.0e-2  # ours, Adam
    weight_decay: float = 1.0e-4  # ours, L2 on the weights (per unit of the scaled loss)
    use_phase: bool = True  # ours: the phase along the common span as an input
    affine_rcond: float = 1.0e-2  # as FeatureSettings.affine_rcond

    def __post_init__(self) -> None:
        for name in ("hidden", "epochs"):
            if getattr(self, name) < 1:
                raise InvalidInput(f"Expected {name} >= 1, got {getattr(self, name)}", field=name)
        for name in ("learning_rate", "weight_decay", "affine_rcond"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInput(f"Expected {name} >= 0, got {value}", field=name)


def _phase(m: int) -> FloatArray:
    out: FloatArray = np.linspace(-1.0, 1.0, m) if m > 1 else np.zeros(1)
    return out


@dataclass(frozen=True)
class SyncNetwork:
    """``y = affine(x) + out_scale · (tanh(z W1 + b1) W2 + b2)`` with ``z = [(x - in_center) / in_scale, s]``."""

    affine: Affine
    in_center: FloatArray  # (3,) m
    in_scale: float  # m
    out_scale: float  # m
    use_phase: bool
    w1: FloatArray  # (3 or 4, H)
    b1: FloatArray  # (H,)
    w2: FloatArray  # (H, 3)
    b2: FloatArray  # (3,)

    def _inputs(self, points: FloatArray) -> FloatArray:
        z = (points - self.in_center) / self.in_scale
        if self.use_phase:
            z = np.column_stack([z, _phase(points.shape[0])])
        return z

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        """This track's points (M, 3) for the partner's ``points`` (M, 3), resampled at equal time steps over
        the common span (the phase is the row index)."""
        p = _points(points, "points")
        hidden = np.tanh(self._inputs(p) @ self.w1 + self.b1)
        out: FloatArray = self.affine.apply(p) + self.out_scale * (hidden @ self.w2 + self.b2)
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "affine": self.affine.to_json(),
            "in_center": _vec(self.in_center),
            "in_scale": self.in_scale,
            "out_scale": self.out_scale,
            "use_phase": self.use_phase,
            "w1": _mat(self.w1),
            "b1": _vec(self.b1),
            "w2": _mat(self.w2),
            "b2": _vec(self.b2),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SyncNetwork:
        try:
            aff = data["affine"]
            net = cls(
                affine=Affine(np.asarray(aff["matrix"], dtype=np.float64), float(aff["rms"])),
                in_center=np.asarray(data["in_center"], dtype=np.float64),
                in_scale=float(data["in_scale"]),
                out_scale=float(data["out_scale"]),
                use_phase=bool(data["use_phase"]),
                w1=np.asarray(data["w1"], dtype=np.float64),
                b1=np.asarray(data["b1"], dtype=np.float64),
                w2=np.asarray(data["w2"], dtype=np.float64),
                b2=np.asarray(data["b2"], dtype=np.float64),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"Malformed synchronization network: {exc}", field="network") from exc
        h = net.b1.shape[0] if net.b1.ndim == 1 else -1
        d_in = 4 if net.use_phase else 3
        if (
            net.affine.matrix.shape != (3, 4)
            or net.in_center.shape != (3,)
            or net.w1.shape != (d_in, h)
            or net.w2.shape != (h, 3)
            or net.b2.shape != (3,)
        ):
            raise InvalidInput("Synchronization network weights have inconsistent shapes", field="network")
        return net


@dataclass(frozen=True)
class SyncMappingChoice:
    """The mapping kept for a synchronized tasklet and why.

    ``affine`` and ``network`` are fitted on all demonstrations; ``network`` is None when none was trained
    (fewer than ``min_demos``); ``affine_error`` / ``network_error`` are the held-out RMS point distances (m),
    None without training.
    """

    kind: Literal["affine", "network"]
    affine: Affine
    network: SyncNetwork | None
    affine_error: float | None
    network_error: float | None
    demonstrations: int
    holdout: Holdout
    margin: float
    reason: str

    def apply(self, partner_points: npt.ArrayLike) -> FloatArray:
        if self.kind == "network" and self.network is not None:
            return self.network.apply(partner_points)
        return self.affine.apply(_points(partner_points, "partner_points"))

    def to_json(self) -> dict[str, Any]:
        return {
            "format": SYNC_MAPPING_FORMAT,
            "kind": self.kind,
            "affine": self.affine.to_json(),
            "network": None if self.network is None else self.network.to_json(),
            "affine_error": self.affine_error,
            "network_error": self.network_error,
            "demonstrations": self.demonstrations,
            "holdout": self.holdout,
            "margin": self.margin,
            "reason": self.reason,
        }


def _points(x: npt.ArrayLike, name: str) -> FloatArray:
    p = np.asarray(x, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2:
        raise InvalidInput(f"Expected {name} with shape (M, 3), M >= 2, got {p.shape}", field=name)
    if not np.all(np.isfinite(p)):
        raise InvalidInput(f"{name} hold NaN or infinite values", field=name)
    return p


def train_network(
    pairs: Sequence[tuple[FloatArray, FloatArray]], settings: NetworkSettings | None = None, *, seed: int = 0
) -> SyncNetwork:
    """The residual network of the module docstring, trained on ``pairs`` of (partner, follower) points."""
    s = settings or NetworkSettings()
    xs = [p for p, _ in pairs]
    ys = [q for _, q in pairs]
    x_all, y_all = np.concatenate(xs), np.concatenate(ys)
    aff = affine_transform(x_all, y_all, s.affine_rcond)
    center = x_all.mean(axis=0)
    in_scale = max(float(np.sqrt(np.mean(np.sum((x_all - center) ** 2, axis=1)))), 1e-9)
    resid = y_all - aff.apply(x_all)
    out_scale = max(float(np.sqrt(np.mean(np.sum(resid**2, axis=1)))), 1e-6)
    z = (x_all - center) / in_scale
    if s.use_phase:
        z = np.column_stack([z, np.concatenate([_phase(p.shape[0]) for p in xs])])
    target = resid / out_scale
    n, d_in = z.shape
    rng = np.random.default_rng(seed)
    lim = math.sqrt(6.0 / (d_in + s.hidden))
    params = [
        rng.uniform(-lim, lim, (d_in, s.hidden)),
        rng.uniform(-1.0, 1.0, s.hidden),  # spreads the tanh units over the input range
        np.zeros((s.hidden, 3)),  # start at the affine map
        np.zeros(3),
    ]
    m1 = [np.zeros_like(p) for p in params]
    m2 = [np.zeros_like(p) for p in params]
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    for step in range(1, s.epochs + 1):
        w1, b1, w2, b2 = params
        hidden = np.tanh(z @ w1 + b1)
        d_out = (2.0 / n) * (hidden @ w2 + b2 - target)
        d_hidden = (d_out @ w2.T) * (1.0 - hidden**2)
        grads = [
            z.T @ d_hidden + 2 * s.weight_decay * w1,
            d_hidden.sum(axis=0),
            hidden.T @ d_out + 2 * s.weight_decay * w2,
            d_out.sum(axis=0),
        ]
        c1, c2 = 1.0 - beta1**step, 1.0 - beta2**step
        for k, g in enumerate(grads):
            m1[k] = beta1 * m1[k] + (1 - beta1) * g
            m2[k] = beta2 * m2[k] + (1 - beta2) * g * g
            params[k] = params[k] - s.learning_rate * (m1[k] / c1) / (np.sqrt(m2[k] / c2) + eps)
    w1, b1, w2, b2 = params
    return SyncNetwork(aff, center, in_scale, out_scale, s.use_phase, w1, b1, w2, b2)


def _validated(pairs: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]]) -> list[tuple[FloatArray, FloatArray]]:
    if len(pairs) == 0:
        raise InvalidInput("Expected at least one (partner, follower) pair", field="pairs")
    out = []
    for k, pair in enumerate(pairs):
        if len(pair) != 2:
            raise InvalidInput(f"Expected pairs[{k}] to be (partner_points, follower_points)", field=f"pairs[{k}]")
        p = _points(pair[0], f"pairs[{k}].partner_points")
        q = _points(pair[1], f"pairs[{k}].follower_points")
        if p.shape != q.shape:
            raise InvalidInput(
                f"Expected pairs[{k}] partner and follower points of the same shape, got {p.shape} and {q.shape}",
                field=f"pairs[{k}]",
            )
        out.append((p, q))
    return out


def fit_sync_mapping(
    pairs: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]],
    *,
    min_demos: int = 3,
    holdout: Holdout = "leave_one_out",
    margin: float = 0.8,
    noise_floor: float = 0.2e-3,
    seed: int = 0,
    settings: NetworkSettings | None = None,
) -> SyncMappingChoice:
    """Affine map or network for one synchronized tasklet, from its demonstrations (see the module docstring).

    pairs       : per demonstration, (partner points (M, 3), this track's points (M, 3)) in m, resampled at
                  equal time steps over the common span (a
                  :class:`~services.skill_learning.core.features.SynchronizedFeatures`' ``partner_path`` and
                  ``track_path``); M may differ between them
    min_demos   : fewer demonstrations than this: the affine map, no training (at least 2: one to hold out)
    holdout     : ``"leave_one_out"`` or ``"last"``
    margin      : the network's held-out error must be below ``margin`` times the affine map's
    noise_floor : m, an affine held-out error below this keeps the affine map
    seed        : the network's initialisation (the same seed for every fold)
    """
    if min_demos < 2:
        raise InvalidInput(f"Expected min_demos >= 2, got {min_demos}", field="min_demos")
    if holdout not in ("leave_one_out", "last"):
        raise InvalidInput(f"Expected holdout 'leave_one_out' or 'last', got {holdout!r}", field="holdout")
    if not 0 < margin <= 1:
        raise InvalidInput(f"Expected 0 < margin <= 1, got {margin}", field="margin")
    if not (math.isfinite(noise_floor) and noise_floor >= 0):
        raise InvalidInput(f"Expected noise_floor >= 0, got {noise_floor}", field="noise_floor")
    s = settings or NetworkSettings()
    data = _validated(pairs)
    n = len(data)
    if n < min_demos:
        x_all = np.concatenate([p for p, _ in data])
        y_all = np.concatenate([q for _, q in data])
        return SyncMappingChoice(
            "affine",
            affine_transform(x_all, y_all, s.affine_rcond),
            None,
            None,
            None,
            n,
            holdout,
            margin,
            f"{n} demonstration(s), fewer than the {min_demos} to train on",
        )
    folds = range(n) if holdout == "leave_one_out" else [n - 1]
    sq_aff = sq_net = 0.0
    count = 0
    for k in folds:
        train = [d for i, d in enumerate(data) if i != k]
        p, q = data[k]
        net_k = train_network(train, s, seed=seed)
        aff_k = net_k.affine  # the affine map of the same training demonstrations
        sq_aff += float(np.sum((aff_k.apply(p) - q) ** 2))
        sq_net += float(np.sum((net_k.apply(p) - q) ** 2))
        count += p.shape[0]
    e_aff, e_net = math.sqrt(sq_aff / count), math.sqrt(sq_net / count)
    network = train_network(data, s, seed=seed)  # its affine map is the one fitted on all demonstrations

    def choice(kind: Literal["affine", "network"], reason: str) -> SyncMappingChoice:
        return SyncMappingChoice(kind, network.affine, network, e_aff, e_net, n, holdout, margin, reason)

    if not (math.isfinite(e_net) and e_net < margin * e_aff):
        return choice("affine", f"the network's held-out error is not below {margin} times the affine's")
    if e_aff <= noise_floor:
        return choice("affine", f"the affine held-out error is at the noise floor {noise_floor}")
    return choice("network", f"the network's held-out error is below {margin} times the affine's")


__all__ = [
    "SYNC_MAPPING_FORMAT",
    "NetworkSettings",
    "SyncMappingChoice",
    "SyncNetwork",
    "fit_sync_mapping",
    "train_network",
]
