"""Poses carried with their track's box between pose runs (estimation while skipped).

For each track the last pose is stored relative to the box it was estimated in. While the pose
module is skipped, the pose follows the track's current box (translation and scale) and its
confidences are extrapolated from the last two runs (paper Eq. "s_hat"); such poses are flagged
``estimated``. The memory also keeps what the pose rewards need: the times of the last two runs,
the per-keypoint sigma of the last run and the box's positional variance at that time.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from heedful.rewards.pose import confidence_slope, extrapolate_confidence, extrapolate_with_slope


@dataclass
class PoseMemo:
    rel_xy: np.ndarray  # (k, 2) keypoints in box-normalised coordinates of the run's box
    conf_last: np.ndarray  # (k,)
    conf_prev: np.ndarray | None
    t_last: float
    t_prev: float | None
    sigma_last: np.ndarray  # (k,) pixel std of each keypoint at the last run
    box_var_at_run: float  # mean positional variance (px^2) of the track's box at the last run
    produced: np.ndarray  # (k,) bool: keypoints the backend produced at the last run
    box_wh: np.ndarray  # (2,) width, height (px) of the box the last run was on
    runs: int = 1  # pose runs on this track so far
    found: int = 1  # of which produced at least one keypoint

    # A memo is replaced, never changed, on each run: what is derived from it is computed once.
    @cached_property
    def slope(self) -> np.ndarray:
        """(k,) confidence change per second between the last two runs (:func:`confidence_slope`)."""
        return confidence_slope(self.conf_last, self.conf_prev, self.t_last, self.t_prev)

    @cached_property
    def empty(self) -> bool:
        """The last run found nobody in the crop."""
        return not bool(self.produced.any())

    @cached_property
    def confidence_sum(self) -> float:
        """Summed confidence of the last run: the keypoints it located (prices its next run)."""
        return float(self.conf_last.sum())

    @property
    def success_rate(self) -> float:
        """Laplace estimate of the chance that the next run finds the person: (found + 1) / (runs + 2)."""
        return (self.found + 1.0) / (self.runs + 2.0)


class PoseMemory:
    """Per-track pose memos; bounded by the live tracks (call :meth:`prune`)."""

    def __init__(self) -> None:
        self._memos: dict[int, PoseMemo] = {}
        # extrapolated confidences at one (t, eps, horizon): the rewards and the carried poses of a
        # frame ask for the same numbers; a new run of a track drops its entry
        self._at: tuple[float, float, float | None] | None = None
        self._conf_at: dict[int, np.ndarray] = {}

    def __contains__(self, track_id: int) -> bool:
        return track_id in self._memos

    def __len__(self) -> int:
        return len(self._memos)

    def get(self, track_id: int) -> PoseMemo | None:
        return self._memos.get(track_id)

    def record(
        self, track_id: int, xy: np.ndarray, conf: np.ndarray, box: np.ndarray, t: float, sigma: np.ndarray,
        box_var: float,
    ) -> None:  # fmt: skip
        x1, y1, x2, y2 = np.asarray(box, float)
        size = np.array([max(x2 - x1, 1e-6), max(y2 - y1, 1e-6)])
        rel = (np.asarray(xy, float) - [x1, y1]) / size
        old = self._memos.get(track_id)
        self._conf_at.pop(track_id, None)
        self._memos[track_id] = PoseMemo(
            rel_xy=rel,
            conf_last=np.asarray(conf, float).copy(),
            conf_prev=None if old is None else old.conf_last,
            t_last=float(t),
            t_prev=None if old is None else old.t_last,
            sigma_last=np.asarray(sigma, float).copy(),
            box_var_at_run=float(box_var),
            produced=np.asarray(conf, float) > 0,
            box_wh=size,
            runs=1 if old is None else old.runs + 1,
            found=int(np.any(np.asarray(conf) > 0)) + (0 if old is None else old.found),
        )

    def estimate(
        self, track_id: int, box: np.ndarray, t: float, eps: float, horizon_s: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints carried with ``box`` (xyxy) and confidences extrapolated to time ``t``."""
        memo = self._memos[track_id]
        x1, y1, x2, y2 = np.asarray(box, float)
        xy = memo.rel_xy * [x2 - x1, y2 - y1] + [x1, y1]
        conf = extrapolate_confidence(
            memo.conf_last, memo.conf_prev, memo.t_last, memo.t_prev, t, eps, horizon_s
        )
        return xy, np.where(memo.produced, conf, 0.0)

    def extrapolated_confidence(
        self, track_ids: list[int], t: float, eps: float, horizon_s: float | None = None
    ) -> np.ndarray:
        """(m, k) confidences of the memos of ``track_ids`` extrapolated to time ``t``, batched; the
        same numbers as :func:`extrapolate_confidence` memo by memo (no previous run: slope 0)."""
        key = (float(t), float(eps), horizon_s)
        if key != self._at:
            self._at, self._conf_at = key, {}
        todo = [tid for tid in track_ids if tid not in self._conf_at]
        if todo:
            memos = [self._memos[tid] for tid in todo]
            rows = extrapolate_with_slope(
                np.stack([m.conf_last for m in memos]),
                np.stack([m.slope for m in memos]),
                t - np.array([m.t_last for m in memos]),
                eps,
                horizon_s,
            )
            self._conf_at.update(zip(todo, rows))
        return np.stack([self._conf_at[tid] for tid in track_ids])

    def estimate_many(
        self, track_ids: list[int], boxes: np.ndarray, t: float, eps: float, horizon_s: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`estimate` for several tracks at once: (m, k, 2) keypoints and (m, k) confidences."""
        memos = [self._memos[tid] for tid in track_ids]
        boxes = np.asarray(boxes, float).reshape(-1, 4)
        rel = np.stack([m.rel_xy for m in memos])
        xy = rel * (boxes[:, 2:] - boxes[:, :2])[:, None, :] + boxes[:, None, :2]
        conf = self.extrapolated_confidence(track_ids, t, eps, horizon_s)
        produced = np.stack([m.produced for m in memos])
        return xy, np.where(produced, conf, 0.0)

    def prune(self, live_ids: np.ndarray) -> None:
        live = set(int(i) for i in live_ids)
        for tid in [k for k in self._memos if k not in live]:
            del self._memos[tid]
            self._conf_at.pop(tid, None)
