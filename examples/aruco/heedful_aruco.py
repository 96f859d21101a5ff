"""A fiducial-marker module for heedful, written outside it (docs/extending.md).

OpenCV's ArUco detector (``cv2.aruco``, in the OpenCV that mediapipe installs) reads the markers on
tagged objects: each one's box and id. Scheduled by heedful as the stage ``aruco``:

- a marker is known once read: its id never changes, so the only thing a run refreshes is where
  its box is; while the stage is skipped the boxes are predicted by a tracker of the stage's own
  (heedful's Kalman tracker, matching by marker id);
- its value of a run now is, in heedful's default unit (object-frames of box-AP credit, as the
  detector's): the credit the held marker boxes have lost (their predicted variance, scaled by the
  drift learned from its own readings' residuals, against a reading's noise) plus the markers expected to have come into view unread, at a rate learned
  online from its own runs (markers found per second of not looking), each over the frames it has
  been held;
- it adds ``outputs.aruco.markers`` to each frame's record: ``id``, ``xyxy``, ``measured`` (read on
  this frame) and ``age_ms`` (since the frame it was last read on).

Register it (``pyproject.toml`` of the distribution that ships this file)::

    [project.entry-points."heedful.modules"]
    aruco = "heedful_aruco:make_stage"

and run ``heedful run --source clip.mp4 --out out --modules detector,pose,aruco``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from heedful.modules.base import DetectorModule
from heedful.rewards import accuracy
from heedful.rewards.learned import DriftScale
from heedful.stages.base import Job, Stage, Value
from heedful.tracking import kalman
from heedful.tracking.tracker import Tracker, TrackerParams
from heedful.types import Detections

DICTIONARY = cv2.aruco.DICT_4X4_50
PRIOR_MARKERS = 0.5  # the arrival rate's prior: 0.5 markers in 5 s of not looking (0.1 per s) ...
PRIOR_SECONDS = 5.0  # ... which the stage's own runs overrule within seconds


class ArucoDetector(DetectorModule):
    """Frame -> one box per ArUco marker read (class id: the marker's id, class ``marker``)."""

    name = "aruco"
    backend = "opencv-aruco-4x4_50"

    def __init__(self, dictionary: int = DICTIONARY) -> None:
        super().__init__(prior_ms=5.0)
        self.dictionary = dictionary
        self._detector = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(dictionary), cv2.aruco.DetectorParameters()
        )

    def _detect(self, image: np.ndarray) -> Detections:
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None or not len(ids):
            return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, object))
        pts = np.stack([c.reshape(4, 2) for c in corners]).astype(np.float64)
        xyxy = np.concatenate([pts.min(axis=1), pts.max(axis=1)], axis=1)
        n = len(xyxy)
        return Detections(xyxy, np.ones(n), ids.reshape(-1).astype(np.int64), np.full(n, "marker", object))


@dataclass
class MarkerJob(Job):
    """An ArUco run started on frame ``index``, with the marker tracks as they were (a late
    result is fused at its own frame's time, then predicted to now)."""

    snapshot: dict[str, np.ndarray] | None
    unseen_s: float  # seconds of not looking the run ends (what its new markers are counted over)


class ArucoStage(Stage):
    """The ``aruco`` stage (module docstring)."""

    name = "aruco"
    runs_on = "frame"
    depends_on = ()

    def __init__(self, module: ArucoDetector | None = None) -> None:
        super().__init__(module or ArucoDetector())
        # markers are read, not guessed: a track is born from one reading and dropped after two
        # runs in a row that did not read it; a reading's corners are sub-pixel, so its noise
        # (and the filter's position noise with it) is a 120th of the marker's size, not a
        # DNN box's 20th
        kf = kalman.KalmanParams(std_weight_position=1.0 / 120)
        self.tracker = Tracker(TrackerParams(new_track_score=0.5, max_misses=2, kalman=kf))
        self.found, self.looked_s = PRIOR_MARKERS, PRIOR_SECONDS  # the arrival rate's counts
        # how far a carried box really drifts against its filter's variance, learned from the
        # residuals of its own readings (as heedful's detector value learns it)
        self.drift = DriftScale()
        self._last_start: float | None = None
        self._held_frames = 0

    # -- runs ---------------------------------------------------------------------------------
    def job(self, ctx: Any, targets: list[int], late: bool) -> MarkerJob:
        unseen = 0.0 if self._last_start is None else ctx.t - self._last_start
        self._last_start = ctx.t
        return MarkerJob(ctx.frame.index, ctx.t, self.tracker.snapshot() if late else None, unseen)

    def apply(self, ctx: Any, job: Job, output: Detections) -> None:
        assert isinstance(job, MarkerJob)
        tr = self.tracker
        size = (ctx.frame.height, ctx.frame.width)
        late = ctx.t - job.t
        if late > 0 and job.snapshot is not None:
            tr.restore(job.snapshot)
        had_tracks = len(tr) > 0 or job.unseen_s > 0
        result = tr.update(output, job.t, size)
        self.drift.observe(result.residuals)
        self.drift.forget(result.died)
        if had_tracks:  # the first run starts the tracks: what it finds is not an arrival
            self.found += len(result.born)
            self.looked_s += job.unseen_s
        if late > 0 and len(tr):
            observed = tr.observed.copy()
            tr.predict(late)
            tr.observed[:] = observed
        self._held_frames = 0

    # -- every frame --------------------------------------------------------------------------
    def begin(self, ctx: Any) -> None:
        if ctx.dt is not None and len(self.tracker):
            self.tracker.predict(ctx.dt)
        else:
            self.tracker.observed[:] = False
        self._held_frames += 1

    def value(self, ctx: Any) -> Value:
        if self._last_start is None:
            return Value(0.0, {}, True, "first frame")
        tr, params = self.tracker, self.tracker.params.kalman
        held = 0.0
        if len(tr):
            _, hph, r = kalman.project_blocks(tr.mean, tr.prior_blocks, params)
            hph = hph * self.drift.scales(tr.ids)[:, None]
            held = float(accuracy.track_loss(tr.mean[:, 2:4], hph, r, np.ones(len(tr))).sum())
        rate = self.found / self.looked_s  # markers per second of not looking, learned online
        unseen = rate * (ctx.t - self._last_start)  # expected unread markers in view, 1 credit each
        horizon = max(self._held_frames, 1)
        terms = {
            "markers": accuracy.held_value(horizon, held),
            "unseen": accuracy.held_value(horizon, unseen),
        }
        return Value(sum(terms.values()), terms)

    def outputs(self, ctx: Any) -> dict[str, Any]:
        tr = self.tracker
        age = np.maximum(ctx.t - tr.last_update_t, 0.0) * 1000.0
        return {
            "markers": [
                {"id": int(cid), "xyxy": box, "measured": bool(seen), "age_ms": round(float(a), 1)}
                for cid, box, seen, a in zip(tr.class_id, tr.xyxy.round(2).tolist(), tr.observed, age)
            ]
        }


def make_stage() -> ArucoStage:
    """The entry point heedful calls (``heedful.modules`` group)."""
    return ArucoStage()
