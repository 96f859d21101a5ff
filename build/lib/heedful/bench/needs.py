"""Frames that need a module: where the ``always`` reference's output changes (paper V, "ground truth").

A frame *needs* a module when running it there would change the output the system holds, compared
with the output of the last frame that needed it (its *reference*). Module outputs jitter from frame
to frame even on a still scene (scores near the detector's threshold, boxes by a few pixels,
keypoints by a few pixels), so each test has a tolerance chosen on real traces to measure real change
(docs/benchmark.md, "Frames that need a module", for the definitions and the measurements).

- **Detector**: frame 0 always needs it. Frame ``k`` needs it when some *confident* detection
  (score >= ``score_hi``) of ``k`` or of the reference has no same-class detection (any score the
  trace holds, i.e. above the detector's threshold) in the other frame with IoU >= ``match_iou``
  (an object appeared or left), or its best such partner overlaps it by less than ``box_tol`` (it
  moved or changed size). The two thresholds are a hysteresis on the score: a detection hovering
  around the detector's threshold neither appears nor disappears.
- **Pose, frame level**: a person is a pose crop of the trace (a tracked person, by track id) whose
  pose has at least one keypoint with confidence > ``conf_min``; an empty pose (the model found
  nobody) is no person. Frame ``k`` needs pose when the set of people differs from the reference's,
  or some person's OKS against their pose at the reference is < ``oks_tol``. The first reference is
  "nobody", so a clip without people never needs pose.
- **Pose, per person**: each person has their own reference, the last pose that needed computing.
  A (frame, person) pair needs pose on the person's first frame with a pose, and when the OKS
  against their reference is < ``oks_tol``. Frames where their pose is empty neither need nor
  move the reference.

OKS: COCO's (:mod:`heedful.layouts`), with the layout's sigmas, area = the reference crop box's
area, over the keypoints with confidence > ``conf_min`` in both poses (0 when they share none).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from heedful.bench.trace import Trace
from heedful.types import box_iou

_EPS = np.spacing(1)


@dataclass(frozen=True)
class NeedParams:
    """Tolerances of the need tests (defaults measured on real traces: docs/benchmark.md)."""

    score_hi: float = 0.5  # detections below it never appear or disappear
    match_iou: float = 0.5  # same-class IoU for a detection to have a partner
    box_tol: float = 0.75  # a partner overlapping less than this has moved
    oks_tol: float = 0.75  # a pose with OKS below this (vs the reference) has changed
    conf_min: float = 0.3  # keypoints above this confidence count

    def __post_init__(self) -> None:
        for name in ("score_hi", "match_iou", "box_tol", "oks_tol", "conf_min"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not np.isfinite(value):
                raise ValueError(f"NeedParams.{name} must be a finite number, got {value!r}")
        if not 0.0 <= self.score_hi <= 1.0:
            raise ValueError(f"NeedParams.score_hi must be in [0, 1], got {self.score_hi}")
        if not 0.0 < self.match_iou <= 1.0:
            raise ValueError(f"NeedParams.match_iou must be in (0, 1], got {self.match_iou}")
        if not 0.0 <= self.box_tol <= 1.0:
            raise ValueError(f"NeedParams.box_tol must be in [0, 1], got {self.box_tol}")
        if not 0.0 <= self.oks_tol <= 1.0:
            raise ValueError(f"NeedParams.oks_tol must be in [0, 1], got {self.oks_tol}")
        if not 0.0 <= self.conf_min < 1.0:
            raise ValueError(f"NeedParams.conf_min must be in [0, 1), got {self.conf_min}")


@dataclass(frozen=True)
class Needs:
    """The three need sets of one trace, and the parameters they were computed with."""

    detector: np.ndarray  # (F,) bool
    pose: np.ndarray  # (F,) bool
    person: dict[int, set[int]]  # frame -> trace track ids needing a new pose
    params: NeedParams = field(default_factory=NeedParams)

    def frames(self, module: str) -> set[int]:
        """The frames that need ``module`` ("detector" or "pose")."""
        mask = {"detector": self.detector, "pose": self.pose}[module]
        return set(np.flatnonzero(mask).tolist())

    def oracle_sets(self) -> tuple[set[int], set[int]]:
        """``(detector frames, pose frames)``, the argument of :class:`~heedful.bench.policies.OraclePolicy`."""
        return self.frames("detector"), self.frames("pose")

    @property
    def person_pairs(self) -> int:
        return sum(len(ids) for ids in self.person.values())


def compute_needs(trace: Trace, params: NeedParams | None = None) -> Needs:
    """All three need sets of ``trace``."""
    p = params or NeedParams()
    return Needs(detector_needs(trace, p), pose_needs(trace, p), person_pose_needs(trace, p), p)


def pair_oks(
    xy: np.ndarray, xy_ref: np.ndarray, visible: np.ndarray, area: np.ndarray, sigmas: np.ndarray
) -> np.ndarray:
    """COCO OKS of ``xy[i]`` against ``xy_ref[i]`` for each row: (n, K, 2) x2, (n, K), (n,) -> (n,).

    The formula of :func:`heedful.layouts.oks_matrix` on the diagonal only; a row with no visible
    keypoint gives nan, a non-finite ``xy`` coordinate counts as a miss."""
    var = (2.0 * np.asarray(sigmas, dtype=np.float64)) ** 2
    d2 = np.sum((np.asarray(xy, np.float64) - np.asarray(xy_ref, np.float64)) ** 2, axis=-1)
    d2 = np.where(np.isfinite(d2), d2, np.inf)
    e = d2 / var / (np.asarray(area, np.float64)[:, None] + _EPS) / 2.0
    vis = np.asarray(visible, bool)
    count = vis.sum(axis=-1)
    score = np.where(vis, np.exp(-e), 0.0).sum(axis=-1)
    return np.divide(score, count, out=np.full(len(count), np.nan), where=count > 0)


def box_area(xyxy: np.ndarray) -> np.ndarray:
    xyxy = np.asarray(xyxy, np.float64).reshape(-1, 4)
    return np.prod(np.clip(xyxy[:, 2:] - xyxy[:, :2], 0, None), axis=1)


# -- detector ---------------------------------------------------------------------------------------


def _det_rows(trace: Trace, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = slice(int(trace.det_offsets[k]), int(trace.det_offsets[k + 1]))
    return trace.det_xyxy[s], trace.det_class[s], trace.det_score[s]


def _best_partner(iou: np.ndarray, axis: int, n: int) -> np.ndarray:
    """Best same-class IoU of each of ``n`` boxes with the other frame's (0 with none there)."""
    return iou.max(axis=axis) if iou.size else np.zeros(n)


def detections_differ(
    a: tuple[np.ndarray, np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray, np.ndarray], p: NeedParams
) -> bool:
    """Whether two frames' detections ``(xyxy, class, score)`` differ under ``p`` (module docstring)."""
    (xa, ca, sa), (xb, cb, sb) = a, b
    conf_a, conf_b = sa >= p.score_hi, sb >= p.score_hi
    if not conf_a.any() and not conf_b.any():
        return False
    iou = np.where(ca[:, None] == cb[None, :], box_iou(xa, xb), 0.0)
    best_a, best_b = _best_partner(iou, 1, len(xa))[conf_a], _best_partner(iou, 0, len(xb))[conf_b]
    if (best_a < p.match_iou).any() or (best_b < p.match_iou).any():
        return True  # appeared or left
    return bool((best_a < p.box_tol).any() or (best_b < p.box_tol).any())  # moved


def detector_needs(trace: Trace, p: NeedParams | None = None) -> np.ndarray:
    """(F,) bool: the frames that need the detector (module docstring)."""
    p = p or NeedParams()
    need = np.zeros(len(trace), dtype=bool)
    if not len(trace):
        return need
    need[0] = True
    ref = _det_rows(trace, 0)
    for k in range(1, len(trace)):
        cur = _det_rows(trace, k)
        if detections_differ(cur, ref, p):
            need[k] = True
            ref = cur
    return need


# -- pose -------------------------------------------------------------------------------------------


@dataclass
class PoseRows:
    """The trace's pose crops, with which of them hold a pose (a keypoint above ``conf_min``)."""

    trace: Trace
    conf_min: float

    def __post_init__(self) -> None:
        t = self.trace
        layout = t.layout
        self.sigmas = layout.sigma_array if layout is not None else np.zeros(0)
        self.visible = t.pose_conf > self.conf_min
        self.present = self.visible.any(axis=1) if len(t.pose_conf) else np.zeros(0, bool)
        self.area = box_area(t.crop_xyxy)

    def people(self, k: int) -> dict[int, int]:
        """Track id -> crop row of the people with a pose on frame ``k``."""
        lo, hi = int(self.trace.crop_offsets[k]), int(self.trace.crop_offsets[k + 1])
        rows = lo + np.flatnonzero(self.present[lo:hi])
        return dict(zip(self.trace.crop_track_id[rows].tolist(), rows.tolist()))

    def oks(self, rows: list[int], ref_rows: list[int]) -> np.ndarray:
        """OKS of each crop row against its reference row (0 with no keypoint visible in both)."""
        r, q = np.asarray(rows, int), np.asarray(ref_rows, int)
        t = self.trace
        vis = self.visible[r] & self.visible[q]
        o = pair_oks(t.pose_xy[r], t.pose_xy[q], vis, self.area[q], self.sigmas)
        return np.nan_to_num(o, nan=0.0)


def pose_needs(trace: Trace, p: NeedParams | None = None) -> np.ndarray:
    """(F,) bool: the frames that need the pose module (module docstring)."""
    p = p or NeedParams()
    need = np.zeros(len(trace), dtype=bool)
    if trace.layout is None:
        return need
    rows = PoseRows(trace, p.conf_min)
    ref: dict[int, int] = {}
    for k in range(len(trace)):
        cur = rows.people(k)
        if cur.keys() != ref.keys():
            changed = True
        elif cur:
            ids = list(cur)
            changed = bool((rows.oks([cur[i] for i in ids], [ref[i] for i in ids]) < p.oks_tol).any())
        else:
            changed = False
        if changed:
            need[k] = True
            ref = cur
    return need


def person_pose_needs(trace: Trace, p: NeedParams | None = None) -> dict[int, set[int]]:
    """Frame -> the trace track ids whose pose needs computing there (module docstring); frames
    where nobody needs one are left out."""
    p = p or NeedParams()
    out: dict[int, set[int]] = {}
    if trace.layout is None:
        return out
    rows = PoseRows(trace, p.conf_min)
    ref: dict[int, int] = {}
    for k in range(len(trace)):
        cur = rows.people(k)
        needing = {tid for tid in cur if tid not in ref}
        known = [tid for tid in cur if tid in ref]
        if known:
            o = rows.oks([cur[i] for i in known], [ref[i] for i in known])
            needing.update(tid for tid, v in zip(known, o.tolist()) if v < p.oks_tol)
        for tid in needing:
            ref[tid] = cur[tid]
        if needing:
            out[k] = needing
    return out
