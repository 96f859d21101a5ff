"""Multi-object tracker: Kalman prediction every frame, ByteTrack's association when the detector runs.

Lifecycle rules (docs/tracking.md):
- a frame on which the detector did not run is *predicted only*: it is not a missed detection
  and never shortens a track's life (norfair#304);
- association in ByteTrack's stages (Zhang et al., ECCV 2022): the confident detections
  (``score >= high_score``) first, against the reported tracks and the lost ones, then the less
  confident ones against the reported tracks left, then the confident ones left against the
  tentative tracks; a match needs IoU >= ``match_iou`` (``low_match_iou`` in the second stage)
  and the same class; a detection left unmatched by all three may continue a track of another
  class left unmatched at IoU >= ``cross_class_iou`` (the detector renaming one object); with the
  frame's image, colour signatures veto unlike pairs and find lost tracks again (appearance.py);
- a track's class is voted over its life by its detections' scores (:func:`_vote`);
- a track is *reported* (in the arrays ``ids``, ``xyxy``, ... that every consumer reads) while it
  is confirmed and missed by fewer than ``max_misses`` consecutive detector runs, and not missed
  after going unobserved for ``miss_s`` seconds; a track missed more often, or that long, is *lost*: kept aside (:attr:`Tracker.lost_ids`), predicted, and given back its id
  when a confident detection matches it again, until ``lost_s`` seconds after it was last seen;
- unmatched confident detections with ``score >= new_track_score`` start tracks: reported at once
  on the first detector run (nothing to confirm against) or when ``score >= confirm_score``,
  *tentative* otherwise (kept aside until a second run matches them; a tentative track that a run
  misses is dropped). Track ids count per tracker instance, never on the class;
- :meth:`Tracker.compensate` moves every track with the camera (scene/camera.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from heedful.tracking import appearance, flow, kalman
from heedful.types import Detections, box_iou, xywh_center_to_xyxy, xyxy_to_xywh_center

_REPORTED, _LOST, _TENTATIVE = 0, 1, 2  # where a track is (module docstring)


@dataclass(frozen=True)
class TrackerParams:
    """Defaults chosen on the development split's labelled clip (PETS09-S2L1, detector on every
    frame; docs/tracking.md): ByteTrack's thresholds (high 0.5, birth 0.6, second stage at IoU 0.5),
    a track born below score 0.8 after the first run confirmed by a second run (0.8 to 1 scored
    the same there; 0.8 lets a clear newcomer be reported without waiting a detector period under
    a schedule), a track set aside after 3 missed runs, or after 1 once unobserved for 0.5 s (since
    2026-12-24: docs/tracking.md, "Ghost tracks"), and kept for 1 s to be found again."""

    match_iou: float = 0.3
    low_match_iou: float = 0.3
    high_score: float = 0.45
    new_track_score: float = 0.45
    confirm_score: float = 0.0
    max_misses: int = 3
    # ... or missed once it has gone unobserved for this long (s; None: by run count only): the
    # detector's period is the schedule's, a second or more under a sparse one, and 3 missed runs
    # kept a person who had left reported for seconds (a ghost: a false positive every frame)
    miss_s: float | None = 0.5
    lost_s: float = 1.0
    appearance: bool = True  # colour signatures (tracking/appearance.py) when update gets the image
    appearance_veto: float = 0.6  # a pair this far apart in appearance never matches
    reid_distance: float = 0.2  # a lost track is found again below it, at any IoU, ...
    reid_gate: float = 1.5  # ... within this many box heights of where it is predicted
    appearance_momentum: float = 0.9
    appearance_weight: float = 1.25  # a pair in the IoU gate scores at least 1 - weight * distance
    cross_class_iou: float = 0.7  # a detection of another class continues a track this overlapped
    # the association's boxes, track and detection, widened on each side by this many standard
    # deviations of the track's velocity times the time since it was last observed (0: plain IoU;
    # since 2026-12-24, chosen on the dev clip among 0.5-3: docs/tracking.md, "A buffer for
    # unknown motion")
    velocity_buffer: float = 1.5
    kalman: kalman.KalmanParams = field(default_factory=kalman.KalmanParams)

    def __post_init__(self) -> None:
        for name in (
            "match_iou", "low_match_iou", "high_score", "new_track_score", "confirm_score", "appearance_veto",
            "reid_distance", "appearance_momentum", "cross_class_iou",
        ):  # fmt: skip
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise ValueError(f"TrackerParams.{name} must be in [0, 1], got {value}")
        if not (np.isfinite(self.velocity_buffer) and self.velocity_buffer >= 0):
            raise ValueError(
                f"TrackerParams.velocity_buffer must be a finite number of standard deviations >= 0, got {self.velocity_buffer}"
            )
        if self.max_misses < 1:
            raise ValueError(f"TrackerParams.max_misses must be >= 1, got {self.max_misses}")
        if not (np.isfinite(self.appearance_weight) and self.appearance_weight >= 0):
            raise ValueError(
                f"TrackerParams.appearance_weight must be a finite number >= 0, got {self.appearance_weight}"
            )
        if not (np.isfinite(self.reid_gate) and self.reid_gate >= 0):
            raise ValueError(
                f"TrackerParams.reid_gate must be a finite number of box heights >= 0, got {self.reid_gate}"
            )
        if self.miss_s is not None and not (np.isfinite(self.miss_s) and self.miss_s > 0):
            raise ValueError(
                f"TrackerParams.miss_s must be a number of seconds > 0 (or None), got {self.miss_s}"
            )
        if not (np.isfinite(self.lost_s) and self.lost_s >= 0):
            raise ValueError(
                f"TrackerParams.lost_s must be a finite number of seconds >= 0, got {self.lost_s}"
            )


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
    (n, 8, 8) matrices as ``prior_cov`` and ``cov`` (built on each access).

    The arrays hold the *reported* tracks only; lost and tentative tracks (module docstring) are
    kept aside in the same fields, predicted with them, and seen by nothing but the association."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self._next_id = 1
        self.ids = np.zeros(0, dtype=np.int64)
        self.mean = np.zeros((0, 8))
        self.blocks = np.zeros((0, 3, 4))
        self.prior_blocks = np.zeros((0, 3, 4))
        # the filter's own covariance (BoT-SORT's noise: what the Kalman gain is computed from);
        # ``blocks`` / ``prior_blocks`` carry the motion-scaled noise the value model prices
        self.filter_blocks = np.zeros((0, 3, 4))
        self.class_id = np.zeros(0, dtype=np.int64)
        self.class_name = np.zeros(0, dtype=object)
        # the class vote (module docstring): the reigning class's summed scores, and a challenger's
        self.class_votes = np.zeros(0)
        self.rival_id = np.zeros(0, dtype=np.int64)
        self.rival_name = np.zeros(0, dtype=object)
        self.rival_votes = np.zeros(0)
        self.score = np.zeros(0)
        self.misses = np.zeros(0, dtype=np.int64)
        self.hits = np.zeros(0, dtype=np.int64)
        self.born_t = np.zeros(0)
        self.last_update_t = np.zeros(0)
        self.observed = np.zeros(0, dtype=bool)  # updated by a detection on the current frame
        self.det_xyxy = np.zeros((0, 4))  # the box of the detection that last updated each track
        self.signature = np.zeros((0, appearance.DIM), np.float32)  # colour signature (appearance.py)
        self.signed = np.zeros(0, dtype=bool)  # has a signature
        # the flow's trust, learned from detections (tracking/flow.py): the state of the last
        # detection and its age, the box the raw flow carried since, whether the flow measured it
        # since, and the trust (fused while >= 0); ``flow_prior``: a new track's trust
        self.anchor = np.zeros((0, 8))
        self.anchor_age = np.zeros(0)
        self.flow_box = np.zeros((0, 4))
        self.flowed = np.zeros(0, dtype=bool)
        self.flow_trust = np.zeros(0)
        self.flow_prior = 0.0
        self._aside: dict[str, np.ndarray] = {name: getattr(self, name)[:0].copy() for name in self._FIELDS}
        self._aside["state"] = np.zeros(0, dtype=np.int64)
        self._updated = False  # has a detector run been fused yet
        self._step: tuple[np.ndarray, float, np.ndarray] | None = None  # the last predict's start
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

    def position_var(self, rows: np.ndarray | None = None) -> np.ndarray:
        """(n,) each track's mean positional variance of (cx, cy), px^2 (``rows``: those only):
        the box variance the pose memory and its value carry a pose with."""
        pos = self.blocks[:, 0] if rows is None else self.blocks[rows, 0]
        return 0.5 * (pos[:, 0] + pos[:, 1])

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

    @property
    def lost_ids(self) -> np.ndarray:
        """Ids of the lost tracks (not reported; given back when a detection matches them)."""
        return self._aside["ids"][self._aside["state"] == _LOST].copy()

    @property
    def tentative_ids(self) -> np.ndarray:
        """Ids of the tentative tracks (born on one run, reported once a second run confirms them)."""
        return self._aside["ids"][self._aside["state"] == _TENTATIVE].copy()

    def index_of(self, track_id: int) -> int:
        hit = np.flatnonzero(self.ids == track_id)
        if not len(hit):
            raise KeyError(f"no track with id {track_id}")
        return int(hit[0])

    def predict(
        self, dt: float, noise_scale: np.ndarray | None = None, velocity_damping: np.ndarray | None = None
    ) -> None:
        """Advance every track by ``dt`` seconds (a frame without a detector run ends here);
        ``noise_scale`` and ``velocity_damping`` are per reported track (the tracks aside get
        neither: nothing observes their motion)."""
        self.observed[:] = False
        aside = self._aside
        # the counterfactual boxes (tracking/flow.py) move at their anchor's velocity
        for age, box, anchor in ((aside["anchor_age"], aside["flow_box"], aside["anchor"]),
                                 (self.anchor_age, self.flow_box, self.anchor)):  # fmt: skip
            age += dt
            box += anchor[:, 4:] * dt
        if len(aside["ids"]):
            _, aside["filter_blocks"] = kalman.predict_blocks(
                aside["mean"], aside["filter_blocks"], dt, self.params.kalman
            )
            aside["mean"], aside["blocks"] = kalman.predict_blocks(
                aside["mean"], aside["blocks"], dt, self.params.kalman
            )
            aside["prior_blocks"] = aside["blocks"].copy()
            aside["observed"][:] = False
        if not len(self):
            return
        # the step's start, for a measurement of the step itself (follow)
        self._step = (self.ids.copy(), float(dt), self.filter_blocks.copy())
        _, self.filter_blocks = kalman.predict_blocks(
            self.mean, self.filter_blocks, dt, self.params.kalman, None, velocity_damping
        )
        self.mean, self.blocks = kalman.predict_blocks(
            self.mean, self.blocks, dt, self.params.kalman, noise_scale, velocity_damping
        )
        self.prior_blocks = self.blocks.copy()

    def compensate(self, matrix: np.ndarray) -> None:
        """Move every track (reported and aside) by the camera's motion ``matrix``, a (2, 3)
        similarity in frame pixels from the previous frame to this one (scene/camera.py), as
        BoT-SORT's GMC does: box centres and their velocities through the matrix, sizes and size
        rates by its scale, covariances by the scale squared (a rotation's mixing of x and y is
        left out: the blocks keep coordinates apart, and a camera's roll between two frames is
        small)."""
        matrix = np.asarray(matrix, np.float64).reshape(2, 3)
        var_scale = abs(float(np.linalg.det(matrix[:, :2])))  # the scale squared
        self.mean = _moved(self.mean, matrix)
        self.anchor, self.flow_box = _moved(self.anchor, matrix), _moved_boxes(self.flow_box, matrix)
        self.blocks, self.prior_blocks = self.blocks * var_scale, self.prior_blocks * var_scale
        self.filter_blocks = self.filter_blocks * var_scale
        aside = self._aside
        aside["mean"] = _moved(aside["mean"], matrix)
        aside["anchor"], aside["flow_box"] = (
            _moved(aside["anchor"], matrix),
            _moved_boxes(aside["flow_box"], matrix),
        )
        aside["blocks"], aside["prior_blocks"], aside["filter_blocks"] = (
            aside["blocks"] * var_scale,
            aside["prior_blocks"] * var_scale,
            aside["filter_blocks"] * var_scale,
        )

    def follow(
        self, measured: flow.FlowMeasurement, rows: np.ndarray, before: np.ndarray, shadow: np.ndarray
    ) -> None:
        """Fuse the flow's measurement of how the reported tracks at ``rows`` moved over the last
        :meth:`predict` (tracking/flow.py: ``measured``, one entry per row) into the filter of
        those whose ``flow_trust`` is not negative (kalman.update_displacement_blocks), and carry
        every measured track's counterfactual flow box with it. ``before``: the rows' boxes at the
        step's start (``xyxy``, before the camera's motion: the flow measured the image), and
        ``shadow`` their flow boxes then (``flow_xyxy``). The covariances the value model prices
        (``blocks``, ``prior_blocks``) are left to the motion model: the flow's own variance
        under-states its error where it matters most (people crossing, half hidden), and a
        detector priced by it ran on 227 of the dev clip's 795 frames for IDF1 0.497, against 294
        and 0.588 priced by the motion model (docs/tracking.md, "Carried by flow"). Not a
        detection: nothing about the track's life (hits, misses, when it was last observed)
        changes. Needs the step it measures: a :meth:`predict` since the last change of the tracks."""
        rows = np.asarray(rows, np.int64).reshape(-1)
        if not len(rows):
            return
        step = self._step
        if step is None or not np.array_equal(step[0], self.ids):
            raise ValueError("Tracker.follow measures the last predict's step: predict before following")
        _, dt, filter_before = step
        self.flow_box[rows] = measured.boxes(shadow)[0]
        self.flowed[rows] = True
        trusted = self.flow_trust[rows] >= 0.0
        box, var = measured.boxes(before)
        fuse = rows[trusted]
        if len(fuse):
            self.mean[fuse], self.filter_blocks[fuse] = kalman.update_displacement_blocks(
                self.mean[fuse], self.filter_blocks[fuse], filter_before[fuse], dt, box[trusted], var[trusted]
            )

    @property
    def flow_xyxy(self) -> np.ndarray:
        """(n, 4) the boxes the raw flow carried since each track's last detection (a copy)."""
        return xywh_center_to_xyxy(self.flow_box)

    def update(
        self,
        detections: Detections,
        t: float,
        image_size: tuple[int, int] | None = None,
        image: np.ndarray | None = None,
    ) -> UpdateResult:
        """Associate a detector run with the tracks (module docstring), update, give birth, set
        aside and bury. ``born`` lists the tracks reported from now on (new, confirmed or found
        again), ``died`` those no longer reported (lost, or gone). ``image``: the RGB frame the
        detections were computed on, for the appearance cue (none without it)."""
        p = self.params
        first, self._updated = not self._updated, True
        self._step = None  # a measurement of the last step no longer applies to these tracks
        rows = self._merged()  # reported tracks first, then the ones aside
        state = rows["state"]
        boxes = xywh_center_to_xyxy(rows["mean"][:, :4]) if len(state) else np.zeros((0, 4))
        m = len(detections)
        det_xyxy = np.asarray(detections.xyxy, np.float64).reshape(-1, 4)
        det_score = np.asarray(detections.score, np.float64).reshape(-1)
        det_class = np.asarray(detections.class_id).reshape(-1)
        high = det_score >= p.high_score
        signed = p.appearance and image is not None
        det_sig = np.zeros((m, appearance.DIM), np.float32)
        if image is not None and signed and m:
            det_sig = appearance.signatures(image, det_xyxy)
        # appearance distances of every track and detection, once for all the stages (1: unknown)
        dist = appearance.distance(rows["signature"], det_sig) if signed and rows["signed"].any() else None
        buffer = self._buffers(rows, t)
        free_track = np.ones(len(state), dtype=bool)
        free_det = np.ones(m, dtype=bool)
        pairs: list[tuple[np.ndarray, np.ndarray]] = []
        stages = (  # (tracks, detections, least IoU, across classes)
            (state != _TENTATIVE, high, p.match_iou, False),
            (state == _REPORTED, ~high, p.low_match_iou, False),
            (state == _TENTATIVE, high, p.match_iou, False),
            # what is left of both: a detection no track of its class took, where a track of
            # another class lies (the detector renaming it); never one its own class claimed
            (state == _REPORTED, np.ones(m, dtype=bool), p.cross_class_iou, True),
        )
        for track_ok, det_ok, min_iou, across in stages:
            ti, di = np.flatnonzero(track_ok & free_track), np.flatnonzero(det_ok & free_det)
            if not (len(ti) and len(di)):
                continue
            iou = (
                box_iou(boxes[ti], det_xyxy[di])
                if buffer is None
                else _buffered_iou(boxes[ti], det_xyxy[di], buffer[ti])
            )
            if dist is not None:
                iou = self._with_appearance(
                    iou, rows, ti, boxes[ti], det_xyxy[di], dist[np.ix_(ti, di)], min_iou
                )
            same = rows["class_id"][ti, None] == det_class[None, di]
            iou *= ~same if across else same  # its class only; or, last, another class only
            r, c = _assign(iou)
            keep = iou[r, c] >= min_iou
            r, c = ti[r[keep]], di[c[keep]]
            free_track[r], free_det[c] = False, False
            pairs.append((r, c))
        r = np.concatenate([pr for pr, _ in pairs]) if pairs else np.zeros(0, dtype=np.int64)
        c = np.concatenate([pc for _, pc in pairs]) if pairs else np.zeros(0, dtype=np.int64)
        order = np.argsort(r, kind="stable")
        r, c = r[order], c[order]
        residuals = Residuals.empty()
        if len(r):
            z = xyxy_to_xywh_center(det_xyxy[c])
            known = state[r] == _REPORTED
            residuals = Residuals(
                rows["ids"][r[known]].copy(),
                (z[known] - rows["mean"][r[known], :4]) ** 2,
                rows["blocks"][r[known], 0].copy(),
                kalman.measurement_variances(rows["mean"][r[known]], p.kalman),
            )
            # the value model's covariance is updated as a filter with its noise would be (what the
            # rewards price); the estimate itself with the gain of the filter's own covariance
            # (BoT-SORT's noise: a track the scene analysis calls still is not made deaf to its
            # detections, docs/tracking.md)
            _, rows["blocks"][r] = kalman.update_blocks(rows["mean"][r], rows["blocks"][r], z, p.kalman)
            rows["mean"][r], rows["filter_blocks"][r] = kalman.update_blocks(
                rows["mean"][r], rows["filter_blocks"][r], z, p.kalman
            )
            self._learn_flow_trust(rows, r, det_xyxy[c], known)
            rows["score"][r] = det_score[c]
            rows["misses"][r] = 0
            rows["hits"][r] += 1
            rows["last_update_t"][r] = t
            rows["observed"][r] = True
            rows["det_xyxy"][r] = det_xyxy[c]
            _vote(rows, r, det_class[c], np.asarray(detections.class_name, dtype=object)[c], det_score[c])
            if signed:
                rows["signature"][r] = appearance.blend(
                    rows["signature"][r], det_sig[c], p.appearance_momentum, ~rows["signed"][r]
                )
                rows["signed"][r] = True
        matched = list(zip(rows["ids"][r].tolist(), c.tolist()))
        was_reported = state == _REPORTED
        rows["misses"][free_track] += 1
        keep = ~(free_track & (state == _TENTATIVE))  # a tentative track missed is dropped
        keep &= ~((state == _LOST) & (t - rows["last_update_t"] > p.lost_s))
        if image_size is not None and len(state):
            keep &= ~_outside(xywh_center_to_xyxy(rows["mean"][:, :4]), image_size)
        new_state = state.copy()
        new_state[~free_track] = _REPORTED  # matched: found again, confirmed or continued
        gone = rows["misses"] >= p.max_misses
        if p.miss_s is not None:  # missed, and unobserved for longer than miss_s (class docstring)
            gone |= (rows["misses"] >= 1) & (t - rows["last_update_t"] > p.miss_s)
        new_state[was_reported & gone] = _LOST
        died = rows["ids"][was_reported & ((new_state != _REPORTED) | ~keep)].tolist()
        born = rows["ids"][~was_reported & (new_state == _REPORTED) & keep].tolist()
        rows["state"] = new_state
        fresh = np.flatnonzero(free_det & (det_score >= p.new_track_score))
        new_rows = self._new_rows(detections[fresh], t, first) if len(fresh) else None
        if new_rows is not None and signed:
            new_rows["signature"], new_rows["signed"] = det_sig[fresh], np.ones(len(fresh), dtype=bool)
        self._split(rows, keep, new_rows)
        if new_rows is not None:
            born += new_rows["ids"][new_rows["state"] == _REPORTED].tolist()
        return UpdateResult(matched, [int(i) for i in born], [int(i) for i in died], residuals)

    def _buffers(self, rows: dict[str, np.ndarray], t: float) -> np.ndarray | None:
        """(n, 2) how far, in pixels, each track's centre may have moved in x and y since it was last
        observed by the motion its filter is unsure of: ``velocity_buffer`` standard deviations of
        its velocity times the time since (None when off)."""
        k = self.params.velocity_buffer
        if not k or not len(rows["ids"]):
            return None
        since = np.maximum(t - rows["last_update_t"], 0.0)
        return k * np.sqrt(np.maximum(rows["filter_blocks"][:, 2, :2], 0.0)) * since[:, None]

    def _with_appearance(
        self,
        iou: np.ndarray,
        rows: dict[str, np.ndarray],
        ti: np.ndarray,
        track_xyxy: np.ndarray,
        det_xyxy: np.ndarray,
        dist: np.ndarray,
        min_iou: float,
    ) -> np.ndarray:
        """The association's similarities with the appearance cue: a pair of tracks and detections
        whose signatures are ``appearance_veto`` apart never matches; a pair inside the IoU gate
        (``min_iou``) scores at least ``1 - appearance_weight * distance``; a lost track and a detection
        within ``reid_distance`` of each other, whose centres are within ``reid_gate`` of the
        track's box heights, match at ``min_iou`` at least (found again after an occlusion its
        predicted box no longer overlaps). ``dist``: the pairs' appearance distances."""
        p = self.params
        known = rows["signed"][ti]
        if not known.any():
            return iou
        dist = np.where(known[:, None], dist, 0.0)  # no signature: the cue says nothing
        out = np.where(dist > p.appearance_veto, 0.0, iou)
        # inside the IoU gate, as BoT-SORT fuses its embeddings: alike colours make a pair likelier
        # than its overlap alone says (the assignment then prefers the same person to a neighbour)
        out = np.where(out >= min_iou, np.maximum(out, 1.0 - p.appearance_weight * dist), out)
        lost = (rows["state"][ti] == _LOST) & known
        if lost.any():
            tc = 0.5 * (track_xyxy[:, :2] + track_xyxy[:, 2:])
            dc = 0.5 * (det_xyxy[:, :2] + det_xyxy[:, 2:])
            height = np.maximum(track_xyxy[:, 3] - track_xyxy[:, 1], 1.0)
            near = np.linalg.norm(tc[:, None] - dc[None], axis=2) <= p.reid_gate * height[:, None]
            again = lost[:, None] & near & (dist < p.reid_distance)
            out = np.where(again, np.maximum(out, min_iou), out)
        return out

    def drop_outside(self, image_size: tuple[int, int]) -> list[int]:
        """Remove tracks whose predicted box has left the image; returns the reported ones' ids."""
        aside = self._aside
        if len(aside["ids"]):
            out = _outside(xywh_center_to_xyxy(aside["mean"][:, :4]), image_size)
            if out.any():
                self._aside = {name: value[~out] for name, value in aside.items()}
        if not len(self):
            return []
        out = _outside(self.xyxy, image_size)
        died = [int(i) for i in self.ids[out]]
        self._keep(~out)
        return died

    def _new_rows(self, det: Detections, t: float, first: bool) -> dict[str, np.ndarray]:
        """Tracks for the detections ``det``: reported at once on the first run or when confident
        enough (``confirm_score``), tentative otherwise."""
        k = len(det)
        ids = np.arange(self._next_id, self._next_id + k)
        self._next_id += k
        rows = self.rows_for(det, ids, t)
        reported = first | (rows["score"] >= self.params.confirm_score)
        rows["state"] = np.where(reported, _REPORTED, _TENTATIVE)
        return rows

    def _learn_flow_trust(
        self, rows: dict[str, np.ndarray], r: np.ndarray, det_xyxy: np.ndarray, known: np.ndarray
    ) -> None:
        """The detections ``det_xyxy`` matched to ``rows`` at ``r`` judge the flow against the
        motion model on the tracks the flow measured since their last detection (tracking/flow.py,
        "which carries a box better"); every matched track's counterfactuals start again from its
        new state."""
        judged = np.flatnonzero(known & rows["flowed"][r])
        if len(judged):
            rj = r[judged]
            flow_xyxy = xywh_center_to_xyxy(rows["flow_box"][rj])
            motion_xyxy = xywh_center_to_xyxy(flow.motion_box(rows["anchor"][rj], rows["anchor_age"][rj]))
            det = det_xyxy[judged]
            flow_iou = np.diagonal(box_iou(flow_xyxy, det)).copy()
            motion_iou = np.diagonal(box_iou(motion_xyxy, det)).copy()
            rows["flow_trust"][rj] = flow.learn_trust(rows["flow_trust"][rj], flow_iou, motion_iou)
            self.flow_prior = float(
                flow.learn_trust(np.array([self.flow_prior]), flow_iou.mean(), motion_iou.mean())[0]
            )
        rows["anchor"][r] = rows["mean"][r]
        rows["anchor_age"][r] = 0.0
        rows["flow_box"][r] = rows["mean"][r, :4]
        rows["flowed"][r] = False

    def rows_for(self, det: Detections, ids: np.ndarray, t: float) -> dict[str, np.ndarray]:
        """Every field of new tracks ``ids`` started from the detections ``det`` at ``t``."""
        mean, blocks = kalman.initiate_blocks(xyxy_to_xywh_center(det.xyxy), self.params.kalman)
        k = len(det)
        score = np.asarray(det.score, np.float64)
        return {
            "ids": np.asarray(ids, np.int64), "mean": mean, "blocks": blocks, "prior_blocks": blocks.copy(),
            "filter_blocks": blocks.copy(),
            "class_id": np.asarray(det.class_id, np.int64), "class_name": np.asarray(det.class_name, dtype=object),
            "class_votes": score.copy(), "rival_id": np.full(k, -1, np.int64),
            "rival_name": np.full(k, "", dtype=object), "rival_votes": np.zeros(k),
            "score": score, "misses": np.zeros(k, dtype=np.int64), "hits": np.ones(k, dtype=np.int64),
            "born_t": np.full(k, t), "last_update_t": np.full(k, t), "observed": np.ones(k, dtype=bool),
            "det_xyxy": np.asarray(det.xyxy, np.float64).reshape(-1, 4),
            "signature": np.zeros((k, appearance.DIM), np.float32), "signed": np.zeros(k, dtype=bool),
            "anchor": mean.copy(), "anchor_age": np.zeros(k), "flow_box": mean[:, :4].copy(),
            "flowed": np.zeros(k, dtype=bool), "flow_trust": np.full(k, self.flow_prior),
        }  # fmt: skip

    def _merged(self) -> dict[str, np.ndarray]:
        """Every track's fields, the reported ones first, with their ``state``."""
        rows = {name: np.concatenate([getattr(self, name), self._aside[name]]) for name in self._FIELDS}
        rows["state"] = np.concatenate([np.zeros(len(self), dtype=np.int64), self._aside["state"]])
        return rows

    def _split(
        self, rows: dict[str, np.ndarray], keep: np.ndarray, new: dict[str, np.ndarray] | None
    ) -> None:
        """Store ``rows`` (those kept) and ``new`` back: the reported ones in the arrays, in the
        order they had (tracks found again and new ones after them), the rest aside."""
        if new is not None:
            rows = {name: np.concatenate([rows[name], new[name]]) for name in rows}
            keep = np.concatenate([keep, np.ones(len(new["ids"]), dtype=bool)])
        reported = keep & (rows["state"] == _REPORTED)
        aside = keep & (rows["state"] != _REPORTED)
        for name in self._FIELDS:
            setattr(self, name, rows[name][reported])
        self._aside = {name: rows[name][aside] for name in rows}

    _FIELDS = (
        "ids", "mean", "blocks", "prior_blocks", "filter_blocks", "class_id", "class_name", "class_votes", "rival_id",
        "rival_name", "rival_votes", "score", "misses", "hits",
        "born_t", "last_update_t", "observed", "det_xyxy", "signature", "signed",
        "anchor", "anchor_age", "flow_box", "flowed", "flow_trust",
    )  # fmt: skip

    def snapshot(self) -> dict[str, Any]:
        """A copy of every track's state (for fusing a detector result that arrives late)."""
        snap: dict[str, Any] = {name: getattr(self, name).copy() for name in self._FIELDS}
        snap["aside"] = {name: value.copy() for name, value in self._aside.items()}
        snap["updated"] = self._updated
        return snap

    def restore(self, snap: dict[str, Any]) -> None:
        """Go back to a :meth:`snapshot`; the id counter keeps counting (ids are never reused)."""
        for name in self._FIELDS:
            setattr(self, name, snap[name].copy())
        self._aside = {name: value.copy() for name, value in snap["aside"].items()}
        self._updated = snap["updated"]
        self._step = None

    def _keep(self, mask: np.ndarray) -> None:
        if mask.all():
            return
        for name in self._FIELDS:
            setattr(self, name, getattr(self, name)[mask])


def _vote(
    rows: dict[str, np.ndarray], r: np.ndarray, cls: np.ndarray, names: np.ndarray, score: np.ndarray
) -> None:
    """A run's matched detections vote for their class with their scores: the track's class is the
    one with the most votes so far, between it and one challenger (a weighted Boyer-Moore
    majority: a detector that calls shoes a skateboard on a frame or two does not rename them; one
    that has called them shoes less often than skateboard does)."""
    same = cls == rows["class_id"][r]
    rows["class_votes"][r[same]] += score[same]
    rival = ~same & (cls == rows["rival_id"][r])
    rows["rival_votes"][r[rival]] += score[rival]
    fresh = ~same & ~rival  # a new challenger replaces the old one
    rows["rival_id"][r[fresh]], rows["rival_name"][r[fresh]] = cls[fresh], names[fresh]
    rows["rival_votes"][r[fresh]] = score[fresh]
    flip = r[rows["rival_votes"][r] > rows["class_votes"][r]]
    for a, b in (("class_id", "rival_id"), ("class_name", "rival_name"), ("class_votes", "rival_votes")):
        rows[a][flip], rows[b][flip] = rows[b][flip].copy(), rows[a][flip].copy()


def _moved_boxes(box: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """(n, 4) ``(cx, cy, w, h)`` boxes moved by the camera's ``matrix`` (as :func:`_moved`)."""
    return _moved(np.concatenate([box, np.zeros_like(box)], axis=1), matrix)[:, :4]


def _moved(mean: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """(n, 8) states after the camera motion ``matrix`` (:meth:`Tracker.compensate`)."""
    linear, shift = matrix[:, :2], matrix[:, 2]
    scale = float(np.sqrt(abs(np.linalg.det(linear))))
    out = mean.copy()
    out[:, 0:2] = mean[:, 0:2] @ linear.T + shift
    out[:, 4:6] = mean[:, 4:6] @ linear.T
    out[:, 2:4] *= scale
    out[:, 6:8] *= scale
    return out


def _outside(boxes: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Boxes lying wholly outside the (h, w) image."""
    h, w = image_size
    return ((boxes[:, 2:] <= 0) | (boxes[:, :2] >= (w, h))).any(axis=1)


def _buffered_iou(tracks: np.ndarray, dets: np.ndarray, buffer: np.ndarray) -> np.ndarray:
    """(n, m) IoU of each track box and each detection, both widened on each side by the track's
    ``buffer`` (n, 2: x, y pixels), as C-BIoU buffers both boxes (Yang et al., WACV 2023): boxes
    that coincide still score 1, the score falls with their distance (the nearer of two detections
    is preferred), and a detection the track's unknown motion carried it to still overlaps.
    Without a buffer it is the plain IoU."""
    bx, by = buffer[:, 0, None], buffer[:, 1, None]
    tx1, ty1, tx2, ty2 = (tracks[:, i, None] for i in range(4))
    dx1, dy1, dx2, dy2 = (dets[None, :, i] for i in range(4))
    inter = np.maximum(np.minimum(tx2, dx2) - np.maximum(tx1, dx1) + 2 * bx, 0.0)
    inter *= np.maximum(np.minimum(ty2, dy2) - np.maximum(ty1, dy1) + 2 * by, 0.0)
    area_t = (tx2 - tx1 + 2 * bx) * (ty2 - ty1 + 2 * by)
    area_d = (dx2 - dx1 + 2 * bx) * (dy2 - dy1 + 2 * by)
    return inter / np.maximum(area_t + area_d - inter, 1e-12)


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
