"""A maintained ByteTrack in heedful's tracker interface: the benchmark's tracking yardstick.

:class:`ByteTrackTracker` runs ``supervision.ByteTrack`` (supervision 0.30.x: later releases
removed it; the ``supervision`` extra pins it) on every detector run and exposes its output as a
:class:`~heedful.tracking.tracker.Tracker`'s reported tracks, so that the pipeline, the records
and the benchmark's metrics read it as they read heedful's own tracker (policy
``always-bytetrack`` in heedful.bench.run). What it reports on a run are ByteTrack's activated
tracks matched on that run, at their detection's box (``update_with_detections``'s output);
between runs its boxes hold still (ByteTrack predicts only inside its update). Its covariances are
the filter's initial ones: the yardstick is judged on its boxes and ids, never valued.

Settings (chosen on the development split's labelled clip, docs/tracking.md):
``track_activation_threshold`` 0.5 (the original ByteTrack's ``track_thresh``; supervision's
default 0.25 scored lower on PETS09-S2L1), ``lost_track_buffer`` 30 frames at the clip's
``frame_rate``, ``minimum_matching_threshold`` 0.8 and ``minimum_consecutive_frames`` 1
(supervision's defaults). Association is class-agnostic, as supervision's is.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from heedful.tracking.tracker import Tracker, TrackerParams, UpdateResult
from heedful.types import Detections


def _supervision() -> Any:
    try:
        import supervision as sv
    except ImportError as exc:
        raise ImportError(
            "the ByteTrack yardstick needs supervision 0.30.x: bash scripts/install-extras.sh supervision "
            "(or pip install 'supervision>=0.30,<0.31')"
        ) from exc
    if not hasattr(sv, "ByteTrack"):
        raise ImportError(
            f"supervision {getattr(sv, '__version__', '?')} has no ByteTrack (removed in 0.31): "
            "pip install 'supervision>=0.30,<0.31'"
        )
    return sv


class ByteTrackTracker(Tracker):
    """supervision's ByteTrack behind :class:`Tracker`'s arrays (module docstring)."""

    def __init__(
        self,
        frame_rate: float,
        track_activation_threshold: float = 0.5,
        lost_track_buffer: int = 30,
        params: TrackerParams | None = None,
    ) -> None:
        super().__init__(params)
        if not (np.isfinite(frame_rate) and frame_rate > 0):
            raise ValueError(
                f"ByteTrackTracker: frame_rate must be a positive number of frames a second, got {frame_rate}"
            )
        sv = _supervision()
        import warnings

        with warnings.catch_warnings():  # its deprecation notice, once per tracker
            warnings.simplefilter("ignore", FutureWarning)
            self._bt = sv.ByteTrack(
                track_activation_threshold=track_activation_threshold,
                lost_track_buffer=lost_track_buffer,
                frame_rate=frame_rate,
            )
        self._sv = sv

    def update(
        self,
        detections: Detections,
        t: float,
        image_size: tuple[int, int] | None = None,
        image: np.ndarray | None = None,
    ) -> UpdateResult:
        """One ByteTrack update with ``detections`` (``image_size`` and ``image`` are not used:
        ByteTrack has neither an image boundary rule nor an appearance cue)."""
        sv = self._sv
        xyxy = np.asarray(detections.xyxy, np.float32).reshape(-1, 4)
        given = sv.Detections(
            xyxy=xyxy,
            confidence=np.asarray(detections.score, np.float32).reshape(-1),
            class_id=np.asarray(detections.class_id, int).reshape(-1),
            data={"index": np.arange(len(xyxy))},
        )
        out = self._bt.update_with_detections(given)
        before = set(self.ids.tolist())
        ids = np.asarray(out.tracker_id, np.int64).reshape(-1)
        # (supervision returns no data at all when nothing is tracked)
        index = np.asarray(out.data.get("index", np.zeros(0)), np.int64).reshape(-1)
        boxes = np.asarray(out.xyxy, np.float64).reshape(-1, 4)
        keep_hits = dict(zip(self.ids.tolist(), self.hits.tolist()))
        keep_born = dict(zip(self.ids.tolist(), self.born_t.tolist()))
        rows = self.rows_for(detections[index], ids, t)
        rows["det_xyxy"] = boxes.copy()
        rows["hits"] = np.array([keep_hits.get(i, 0) + 1 for i in ids.tolist()], np.int64)
        rows["born_t"] = np.array([keep_born.get(i, t) for i in ids.tolist()], np.float64)
        for name in self._FIELDS:
            setattr(self, name, rows[name])
        now = set(ids.tolist())
        matched = [(i, int(j)) for i, j in zip(ids.tolist(), index.tolist()) if i in before]
        born = [i for i in ids.tolist() if i not in before]
        died = sorted(before - now)
        return UpdateResult(matched, born, died)

    def snapshot(self) -> dict[str, Any]:
        snap = super().snapshot()
        snap["bytetrack"] = copy.deepcopy(self._bt)
        return snap

    def restore(self, snap: dict[str, Any]) -> None:
        super().restore(snap)
        self._bt = copy.deepcopy(snap["bytetrack"])
