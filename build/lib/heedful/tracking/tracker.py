"""Multi-object tracker: Kalman prediction every frame, IoU association when the detector runs.

Lifecycle rules (docs/tracking.md):
- a frame on which the detector did not run is *predicted only*: it is not a missed detection
  and never shortens a track's life (norfair#304);
- a track dies after ``max_misses`` consecutive detector runs without a match, or when its
  predicted box has left the image;
- association is class-consistent: a detection can only continue a track of its own class;
- unmatched detections with ``score >= new_track_score`` start tracks; track ids count per
  tracker instance, never on the class.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from heedful.tracking import kalman
from heedful.types import Detections, box_iou, xywh_center_to_xyxy, xyxy_to_xywh_center


@dataclass(frozen=True)
class TrackerParams:
    match_iou: float = 0.3
    new_track_score: float = 0.45
    max_misses: int = 3
    kalman: kalman.KalmanParams = field(default_factory=kalman.KalmanParams)

    def __post_init__(self) -> None:
        for name in ("match_iou", "new_track_score"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise ValueError(f"TrackerParams.{name} must be in [0, 1], got {value}")
        if self.max_misses < 1:
            raise ValueError(f"TrackerParams.max_misses must be >= 1, got {self.max_misses}")


@dataclass
class Residuals:
    """The matched tracks' innovations of one detector run, per (cx, cy, w, h): the squared
    residual of the detection against the predicted box, the prediction's variance (H P H^T's
    diagonal) and the detector's (R's diagonal). A free label for anything that models how far a
    carried box drifts (heedful.policy learns its drift scale from them, docs/rewards.md)."""

    ids: np.ndarray  # (k,) track ids
    squared: np.ndarray  # (k, 4)
    predicted_var: np.ndarray  # (k, 4)
    measurement_var: np.ndarray  # (k, 4)

    @classmethod
    def empty(cls) -> Residuals:
        return cls(np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 4)))


@dataclass
class UpdateResult:
    """What one detector run did to the tracks."""

    matched: list[tuple[int, int]]  # (track id, detection index)
    born: list[int]
    died: list[int]
    residuals: Residuals = field(default_factory=Residuals.empty)


class Tracker:
    """Tracks as parallel arrays; prior and posterior covariances kept side by side, in the
    filter's (n, 3, 4) block form (``prior_blocks``, ``blocks``; kalman.py), with the full
    (n, 8, 8) matrices as ``prior_cov`` and ``cov`` (built on each access)."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self._next_id = 1
        self.ids = np.zeros(0, dtype=np.int64)
        self.mean = np.zeros((0, 8))
        self.blocks = np.zeros((0, 3, 4))
        self.prior_blocks = np.zeros((0, 3, 4))
        self.class_id = np.zeros(0, dtype=np.int64)
        self.class_name = np.zeros(0, dtype=object)
        self.score = np.zeros(0)
        self.misses = np.zeros(0, dtype=np.int64)
        self.hits = np.zeros(0, dtype=np.int64)
        self.born_t = np.zeros(0)
        self.last_update_t = np.zeros(0)
        self.observed = np.zeros(0, dtype=bool)  # updated by a detection on the current frame
        self.det_xyxy = np.zeros((0, 4))  # the box of the detection that last updated each track
        self._xyxy_key: bytes | None = None
        self._xyxy = np.zeros((0, 4))

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def cov(self) -> np.ndarray:
        """(n, 8, 8) posterior covariances (a new array: write through ``blocks``)."""
        return kalman.blocks_to_cov(self.blocks)

    @property
    def prior_cov(self) -> np.ndarray:
        """(n, 8, 8) prior covariances of the last prediction (a new array)."""
        return kalman.blocks_to_cov(self.prior_blocks)

    @property
    def xyxy(self) -> np.ndarray:
        """(n, 4) boxes of the current state, read-only: several phases of a frame ask for them
        between two changes of the state, so they are kept until ``mean``'s boxes change (compared
        by value, so that a write into ``mean`` is seen too)."""
        key = self.mean[:, :4].tobytes()
        if key != self._xyxy_key:
            boxes = xywh_center_to_xyxy(self.mean[:, :4])
            boxes.flags.writeable = False
            self._xyxy_key, self._xyxy = key, boxes
        return self._xyxy

    def index_of(self, track_id: int) -> int:
        hit = np.flatnonzero(self.ids == track_id)
        if not len(hit):
            raise KeyError(f"no track with id {track_id}")
        return int(hit[0])

    def predict(
        self, dt: float, noise_scale: np.ndarray | None = None, velocity_damping: np.ndarray | None = None
    ) -> None:
        """Advance every track by ``dt`` seconds (a frame without a detector run ends here)."""
        self.observed[:] = False
        if not len(self):
            return
        self.mean, self.blocks = kalman.predict_blocks(
            self.mean, self.blocks, dt, self.params.kalman, noise_scale, velocity_damping
        )
        self.prior_blocks = self.blocks.copy()

    def update(
        self, detections: Detections, t: float, image_size: tuple[int, int] | None = None
    ) -> UpdateResult:
        """Associate a detector run with the tracks, update, give birth and bury."""
        p = self.params
        n, m = len(self), len(detections)
        iou = box_iou(self.xyxy, detections.xyxy) if n and m else np.zeros((n, m))
        if n and m:
            iou *= self.class_id[:, None] == detections.class_id[None, :]  # 0 across classes
        matched: list[tuple[int, int]] = []
        residuals = Residuals.empty()  # unless tracks are matched below
        if n and m:
            rows, cols = _assign(iou)
            keep = iou[rows, cols] >= p.match_iou
            rows, cols = rows[keep], cols[keep]
            if len(rows):
                z = xyxy_to_xywh_center(detections.xyxy[cols])
                residuals = Residuals(
                    self.ids[rows].copy(),
                    (z - self.mean[rows, :4]) ** 2,
                    self.blocks[rows, 0].copy(),
                    kalman.measurement_variances(self.mean[rows], p.kalman),
                )
                if len(rows) == n:  # every track matched: rows is 0..n-1 (sorted), no gather
                    self.mean, self.blocks = kalman.update_blocks(self.mean, self.blocks, z, p.kalman)
                else:
                    self.mean[rows], self.blocks[rows] = kalman.update_blocks(
                        self.mean[rows], self.blocks[rows], z, p.kalman
                    )
                self.score[rows] = detections.score[cols]
                self.misses[rows] = 0
                self.hits[rows] += 1
                self.last_update_t[rows] = t
                self.observed[rows] = True
                self.det_xyxy[rows] = detections.xyxy[cols]
            matched = list(zip(self.ids[rows].tolist(), cols.tolist()))
        else:
            rows = cols = np.zeros(0, dtype=np.int64)
        unmatched_tracks = np.ones(n, dtype=bool)
        unmatched_tracks[rows] = False
        self.misses[unmatched_tracks] += 1
        dead = self.misses >= p.max_misses
        if image_size is not None and n:
            dead |= self._outside(image_size)
        died = [int(i) for i in self.ids[dead]]
        if died:
            self._keep(~dead)
        unmatched_dets = np.ones(m, dtype=bool)
        unmatched_dets[cols] = False
        fresh = np.flatnonzero(unmatched_dets & (detections.score >= p.new_track_score))
        born = self._birth(detections[fresh], t) if len(fresh) else []
        return UpdateResult(matched, born, died, residuals)

    def drop_outside(self, image_size: tuple[int, int]) -> list[int]:
        """Remove tracks whose predicted box has left the image; returns their ids."""
        if not len(self):
            return []
        out = self._outside(image_size)
        died = [int(i) for i in self.ids[out]]
        self._keep(~out)
        return died

    def _outside(self, image_size: tuple[int, int]) -> np.ndarray:
        """Tracks whose box lies wholly outside the (h, w) image."""
        h, w = image_size
        b = self.xyxy
        return ((b[:, 2:] <= 0) | (b[:, :2] >= (w, h))).any(axis=1)

    def _birth(self, det: Detections, t: float) -> list[int]:
        mean, blocks = kalman.initiate_blocks(xyxy_to_xywh_center(det.xyxy), self.params.kalman)
        ids = np.arange(self._next_id, self._next_id + len(det))
        self._next_id += len(det)
        k = len(det)
        self.ids = np.concatenate([self.ids, ids])
        self.mean = np.concatenate([self.mean, mean])
        self.blocks = np.concatenate([self.blocks, blocks])
        self.prior_blocks = np.concatenate([self.prior_blocks, blocks])
        self.class_id = np.concatenate([self.class_id, det.class_id])
        self.class_name = np.concatenate([self.class_name, det.class_name])
        self.score = np.concatenate([self.score, det.score])
        self.misses = np.concatenate([self.misses, np.zeros(k, dtype=np.int64)])
        self.hits = np.concatenate([self.hits, np.ones(k, dtype=np.int64)])
        self.born_t = np.concatenate([self.born_t, np.full(k, t)])
        self.last_update_t = np.concatenate([self.last_update_t, np.full(k, t)])
        self.observed = np.concatenate([self.observed, np.ones(k, dtype=bool)])
        self.det_xyxy = np.concatenate([self.det_xyxy, np.asarray(det.xyxy, np.float64).reshape(-1, 4)])
        return [int(i) for i in ids]

    _FIELDS = (
        "ids", "mean", "blocks", "prior_blocks", "class_id", "class_name", "score", "misses", "hits",
        "born_t", "last_update_t", "observed", "det_xyxy",
    )  # fmt: skip

    def snapshot(self) -> dict[str, np.ndarray]:
        """A copy of every track's state (for fusing a detector result that arrives late)."""
        return {name: getattr(self, name).copy() for name in self._FIELDS}

    def restore(self, snap: dict[str, np.ndarray]) -> None:
        """Go back to a :meth:`snapshot`; the id counter keeps counting (ids are never reused)."""
        for name in self._FIELDS:
            setattr(self, name, snap[name].copy())

    def _keep(self, mask: np.ndarray) -> None:
        if mask.all():
            return
        for name in self._FIELDS:
            setattr(self, name, getattr(self, name)[mask])


def _assign(iou: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the assignment maximising the summed IoU (``linear_sum_assignment``
    of 1 - IoU). When no track overlaps two detections and no detection two tracks (objects apart,
    the usual case), every overlapping pair is in the optimum and the rest pair at IoU 0, below
    any match threshold: the overlapping pairs are returned without the solver."""
    rows, cols = np.nonzero(iou > 0)
    row_list, col_list = rows.tolist(), cols.tolist()
    if len(set(row_list)) == len(row_list) == len(set(col_list)):  # no row or column twice
        return rows, cols
    return linear_sum_assignment(1.0 - iou)
