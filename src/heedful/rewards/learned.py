"""What the value model learns online from the modules' own runs (docs/rewards.md, "Learned online").

Every detector run is a free label for the model that decided it: the residual between the
carried box and the new detection says how far boxes really drift while the detector sleeps, and
the tracks it starts say how often unseen objects really arrive. Two small estimators turn those
labels into scales on the detector's gain, so that the value of a run follows the clip instead of
constants fitted offline:

- :class:`DriftScale`: a per-track scale ``alpha`` on the predicted box variance ``H P H^T``, set
  so that the detections' normalised innovation squared, ``sum_i y_i^2 / (alpha hph_i + r_i)``,
  averages its expected value 4 (four measured coordinates): the classic consistency test of a
  Kalman filter (Bar-Shalom et al., *Estimation with Applications to Tracking*, sec. 5.4), turned
  into a stochastic-approximation step on ``log alpha``. A new track starts from the scale learned
  over every track so far (a global estimate updated by the same rule), so a clip's typical
  drift is learned once and each person's own (still, gesturing, walking) on top of it.
- :class:`ArrivalScale`: a Gamma-Poisson estimate of how many new tracks a run finds per
  arrival the prior model expected (``beta``), with exponential forgetting; the discovery term is
  scaled by it, so that a background that changes without bringing anything new (a pan, a
  window, compression) stops making the detector due.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from heedful.layouts import KeypointLayout
from heedful.tracking.tracker import Residuals

MEASURED_DIMS = 4  # cx, cy, w, h: the expected normalised innovation squared of a consistent filter


def _nis(residuals: Residuals, alpha: np.ndarray) -> np.ndarray:
    """(k,) each track's normalised innovation squared with its predicted variance scaled by alpha."""
    var = alpha[:, None] * residuals.predicted_var + residuals.measurement_var
    return np.sum(residuals.squared / np.maximum(var, 1e-12), axis=1)


@dataclass
class DriftScale:
    """Per-track scale on the predicted box variance, learned from the detections' residuals."""

    prior: float = 1.0
    rate: float = 0.25  # step of log alpha per unit of (NIS / 4 - 1), per run
    max_step: float = 1.0  # at most a factor e per run
    bounds: tuple[float, float] = (1.0 / 16.0, 16.0)
    global_scale: float = field(init=False)
    _tracks: dict[int, float] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        lo, hi = self.bounds
        if not (0 < lo <= self.prior <= hi and np.isfinite(hi)):
            raise ValueError(
                f"DriftScale needs 0 < bounds[0] <= prior <= bounds[1], got {self.bounds}, {self.prior}"
            )
        if not self.rate > 0 or not self.max_step > 0:
            raise ValueError(f"DriftScale.rate and max_step must be > 0, got {self.rate}, {self.max_step}")
        self.global_scale = float(self.prior)

    def scales(self, ids: np.ndarray) -> np.ndarray:
        """(n,) the scales of tracks ``ids`` (the global scale for a track not yet measured)."""
        g = self.global_scale
        return np.array([self._tracks.get(int(i), g) for i in np.asarray(ids).tolist()], dtype=float)

    def _step(self, scale: float, nis: float) -> float:
        step = float(np.clip(self.rate * (nis / MEASURED_DIMS - 1.0), -self.max_step, self.max_step))
        lo, hi = self.bounds
        return float(np.clip(scale * np.exp(step), lo, hi))

    def observe(self, residuals: Residuals) -> None:
        """One detector run's residuals: each matched track's scale, and the global one by their
        mean NIS, take one step toward consistency."""
        if not len(residuals.ids):
            return
        alpha = self.scales(residuals.ids)
        for tid, a, v in zip(residuals.ids.tolist(), alpha.tolist(), _nis(residuals, alpha).tolist()):
            self._tracks[int(tid)] = self._step(a, v)
        g = self.global_scale
        self.global_scale = self._step(g, float(np.mean(_nis(residuals, np.full(len(alpha), g)))))

    def forget(self, ids: list[int]) -> None:
        for tid in ids:
            self._tracks.pop(int(tid), None)


@dataclass
class ArrivalScale:
    """New tracks found per expected arrival: ``(a0 + found) / (a0 + expected)``, both sums
    forgotten by ``decay`` per run (a prior of ``a0`` arrivals found as expected)."""

    a0: float = 1.0
    decay: float = 0.95
    found: float = 0.0
    expected: float = 0.0

    def __post_init__(self) -> None:
        if not self.a0 > 0 or not 0 < self.decay <= 1:
            raise ValueError(f"ArrivalScale needs a0 > 0 and decay in (0, 1], got {self.a0}, {self.decay}")

    @property
    def scale(self) -> float:
        return float((self.a0 + self.found) / (self.a0 + self.expected))

    def observe(self, expected: float, found: int) -> None:
        """One detector run: the arrivals the prior model expected since the previous run, and
        the tracks this run started."""
        self.found = self.decay * self.found + max(int(found), 0)
        self.expected = self.decay * self.expected + max(float(expected), 0.0)


@dataclass
class RunGap:
    """The frames between a module's starts, an exponential moving average (``weight`` per new
    gap; None until the first gap): how long an estimate is held if the module does not run now,
    the horizon of the detector's value in accuracy (rewards/accuracy.py: held_value)."""

    weight: float = 0.2
    frames: float | None = None

    def __post_init__(self) -> None:
        if not 0 < self.weight <= 1:
            raise ValueError(f"RunGap.weight must be in (0, 1], got {self.weight}")

    def observe(self, frames: int) -> None:
        gap = float(max(frames, 1))
        self.frames = gap if self.frames is None else self.frames + self.weight * (gap - self.frames)


@dataclass
class KeypointDriftScale:
    """A keypoint stage's scale on the variance its carried keypoints gain (the box's positional
    variance grown since the run, the articulation drift of the ``pose.drift_*`` constants measured
    on body points, the reshape error), learned from its own runs: when a person is run on again,
    the residual between the keypoints carried to that frame and the fresh ones, per coordinate,
    over the variance the value model expected there (the carry's, scaled by ``scale``, plus the
    model's own noise both times), should average 1; each run takes one step of ``log scale``
    toward that, as :class:`DriftScale` does for boxes. A part carried well with its box (a face
    on a seated person) learns a small scale, one that moves on its own (hands) a large one."""

    prior: float = 1.0
    rate: float = 0.25
    max_step: float = 1.0
    bounds: tuple[float, float] = (1.0 / 256.0, 16.0)
    scale: float = field(init=False)
    runs: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        lo, hi = self.bounds
        if not (0 < lo <= self.prior <= hi and np.isfinite(hi)):
            raise ValueError(
                f"KeypointDriftScale needs 0 < bounds[0] <= prior <= bounds[1], got {self.bounds}"
            )
        self.scale = float(self.prior)

    def observe(self, squared: np.ndarray, carry_var: np.ndarray, own_var: np.ndarray) -> None:
        """One run's residuals: ``squared`` (m,) squared coordinate errors of the carried keypoints,
        ``carry_var`` (m,) the variance the carry was expected to add to each, ``own_var`` (m,)
        the model's own noise (both runs')."""
        squared = np.asarray(squared, float)
        if not squared.size:
            return
        var = self.scale * np.asarray(carry_var, float) + np.asarray(own_var, float)
        nis = float(np.mean(squared / np.maximum(var, 1e-12)))
        step = float(np.clip(self.rate * (nis - 1.0), -self.max_step, self.max_step))
        lo, hi = self.bounds
        self.scale = float(np.clip(self.scale * np.exp(step), lo, hi))
        self.runs += 1


@dataclass
class GroupDriftScales:
    """A keypoint stage's carry scales, one :class:`KeypointDriftScale` per group of its layout
    (``KeypointLayout.groups``; keypoints in no group form one more): the whole-body pose's face,
    hands and body are carried with one box but err very differently (on ``seated-webcam`` the
    parts stages learned body 0.31, face 0.08), and one scale over all 133 points would be the
    face's, whose 68 points outnumber the rest (docs/rewards.md, "Carry scale")."""

    names: tuple[str, ...]
    group_of: np.ndarray  # (K,) each keypoint's group
    scales: list[KeypointDriftScale]

    @classmethod
    def for_layout(cls, layout: KeypointLayout) -> GroupDriftScales:
        k = layout.num_keypoints
        names = [name for name, _ in layout.groups]
        group_of = np.full(k, len(names), dtype=np.int64)
        for g, (_, idx) in enumerate(layout.groups):
            group_of[list(idx)] = g
        if (group_of == len(names)).any():
            names.append("other")
        return cls(tuple(names), group_of, [KeypointDriftScale() for _ in names])

    @property
    def runs(self) -> int:
        """The runs that taught any group."""
        return max((scale.runs for scale in self.scales), default=0)

    def scale_of(self, group: str) -> float:
        return self.scales[self.names.index(group)].scale

    def per_keypoint(self) -> np.ndarray:
        """(K,) the scale of each keypoint's group."""
        return np.array([scale.scale for scale in self.scales])[self.group_of]

    def observe(
        self, squared: np.ndarray, carry_var: np.ndarray, own_var: np.ndarray, keypoint: np.ndarray
    ) -> None:
        """One run's residuals (as :meth:`KeypointDriftScale.observe`), ``keypoint`` (m,) the
        keypoint each residual is of: each group steps on its own residuals."""
        group = self.group_of[np.asarray(keypoint, dtype=np.int64)]
        for g in np.unique(group).tolist():
            rows = group == g
            self.scales[g].observe(
                np.asarray(squared)[rows], np.asarray(carry_var)[rows], np.asarray(own_var)[rows]
            )


@dataclass
class ChangeClock:
    """Per track, the seconds of movement its carried pose has been exposed to: each frame's
    ``dt`` weighted by how much the track's patch changed on it (the change ratio CR of Eq. 2)
    relative to the stream's typical moving patch, learned online as the mean CR of the patches
    above ``epsilon`` (the paper's moving threshold, Eq. 3; prior ``2 epsilon`` worth ``prior_n``
    patch-frames). A patch at the typical moving change ages a pose one second a second, a still
    one hardly at all, a gesture faster (capped at ``cap``): the pose's articulation drift is
    integrated over the frames since its run instead of read from the motion status of the
    frame it is valued on (docs/rewards.md, "A pose clock that runs with the change")."""

    epsilon: float
    prior_n: float = 30.0
    cap: float = 10.0
    _sum: float = field(init=False, default=0.0)
    _n: float = field(init=False, default=0.0)
    _clock: dict[int, float] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        if not self.epsilon > 0 or not self.prior_n > 0 or not self.cap > 0:
            raise ValueError(
                f"ChangeClock needs epsilon, prior_n and cap > 0, got {self.epsilon}, {self.prior_n}, {self.cap}"
            )

    @property
    def reference(self) -> float:
        """The typical moving patch's change ratio so far."""
        return (2.0 * self.epsilon * self.prior_n + self._sum) / (self.prior_n + self._n)

    def advance(self, ids: list[int], change_ratio: np.ndarray, dt: float, alive: set[int]) -> None:
        """One frame: ``change_ratio`` (n,) of the tracks ``ids`` over ``dt`` seconds; the clocks of
        tracks not in ``alive`` are forgotten."""
        cr = np.asarray(change_ratio, dtype=float)
        moving = cr > self.epsilon
        self._sum += float(cr[moving].sum())
        self._n += float(moving.sum())
        weight = np.minimum(cr / self.reference, self.cap) * dt
        clock = self._clock
        for tid, w in zip(ids, weight.tolist()):
            clock[tid] = clock.get(tid, 0.0) + w
        for tid in [tid for tid in clock if tid not in alive]:
            del clock[tid]

    def read(self, ids: list[int]) -> np.ndarray:
        """(n,) each track's clock (seconds of typical movement since it was first seen)."""
        return np.array([self._clock.get(tid, 0.0) for tid in ids], dtype=float)
