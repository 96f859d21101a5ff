"""Body pose: MediaPipe Pose (BlazePose, 33 landmarks) run on each person crop.

Each person box is padded by ``padding`` (default 0.2) of its width/height on every side, kept
inside the image, cropped, and given to ``mediapipe.solutions.pose.Pose``; the landmarks (relative
to the crop) are mapped back to image pixels. In the crop, everything further than ``mask_margin``
(default 0.05 of the box size) outside the box is painted mid-grey (128), so that MediaPipe's own
single-person detector inside the crop does not lock onto a neighbour: on the crowded PoseTrack18
frames this lifts the body OKS from about 0.42-0.50 to 0.60-0.64 at paddings 0.15-0.3, with
COCO-WholeBody unchanged or better (``mask_margin=None`` turns it off).

The 33 landmarks are reported as COCO-17 through :data:`heedful.layouts.MEDIAPIPE33_TO_COCO17`
(``layout="coco17"``, the default) or all kept (``layout="mediapipe33"``). Confidence is the landmark's ``visibility`` clipped to [0, 1]; where
MediaPipe finds no pose in the crop every keypoint has confidence 0 (and sits at the box centre).

Multi-person safety: MediaPipe Pose is a single-person *tracker* — outside static mode it derives
the next ROI from the previous landmarks and smooths them over time. One shared tracking instance
fed crops of different people in turn would carry one person's ROI and filter state into the next
person's crop and mix them up. So the default is ``static_image_mode=True`` (a fresh detection
in every crop, no state). ``per_track_instances=True`` instead keeps one *tracking* instance per
track id (an LRU of at most ``max_instances``, the least recently used one closed when full);
crops without a track id (-1) still go to the shared static instance. The tracked ROI is relative
to the previous crop, so it only helps while the box moves little between frames.

``model_complexity``: mediapipe 0.10.21 bundles only ``pose_landmark_full.tflite``
(complexity 1); complexity 0 (lite) and 2 (heavy) would be downloaded from the network at run time,
so they are refused with a ValueError.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np

from heedful.layouts import COCO17, MEDIAPIPE33, MEDIAPIPE33_TO_COCO17, KeypointLayout
from heedful.modules.base import PoseModule, mediapipe_files, require
from heedful.types import Frame, Poses

BUNDLED_MODEL_COMPLEXITY = 1
MASK_MARGIN = 0.05  # crop pixels further than this (fraction of the box) outside the box are greyed
MASK_FILL = 128
_COCO_INDEX = np.asarray(MEDIAPIPE33_TO_COCO17, dtype=np.int64)


def check_model_complexity(model_complexity: int) -> int:
    """Return ``model_complexity`` if its model ships in the wheel, else raise ValueError."""
    if model_complexity != BUNDLED_MODEL_COMPLEXITY:
        raise ValueError(
            f"model_complexity={model_complexity!r} is not available offline: mediapipe 0.10.21 bundles "
            "only the full pose landmark model (model_complexity=1, pose_landmark_full.tflite); "
            "complexity 0 (lite) and 2 (heavy) are downloaded from the network at run time, "
            "which heedful does not do. Use model_complexity=1."
        )
    return int(model_complexity)


def padded_crop_box(box: np.ndarray, width: int, height: int, padding: float) -> tuple[int, int, int, int]:
    """Integer ``(x0, y0, x1, y1)`` of ``box`` grown by ``padding`` of its size per side, in the image."""
    x1, y1, x2, y2 = (float(v) for v in np.asarray(box, dtype=np.float64).reshape(4))
    pw, ph = (x2 - x1) * padding, (y2 - y1) * padding
    x0 = int(np.clip(np.floor(x1 - pw), 0, width))
    y0 = int(np.clip(np.floor(y1 - ph), 0, height))
    xe = int(np.clip(np.ceil(x2 + pw), 0, width))
    ye = int(np.clip(np.ceil(y2 + ph), 0, height))
    return x0, y0, xe, ye


def landmarks_to_pixels(landmarks: Any, origin: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """(n, 2) image pixels of a ``NormalizedLandmarkList`` given relative to a crop.

    ``origin`` is the crop's top-left ``(x0, y0)`` and ``size`` its ``(width, height)``.
    """
    rel = np.array([(lm.x, lm.y) for lm in landmarks.landmark], dtype=np.float64).reshape(-1, 2)
    return rel * np.asarray(size, dtype=np.float64) + np.asarray(origin, dtype=np.float64)


def landmark_visibility(landmarks: Any) -> np.ndarray:
    """(n,) visibility of each landmark, clipped to [0, 1]."""
    vis = np.array([lm.visibility for lm in landmarks.landmark], dtype=np.float64)
    return np.clip(np.nan_to_num(vis, nan=0.0), 0.0, 1.0)


class CropRunner:
    """Crops a person box and runs MediaPipe solutions on it: shared static or per-track instances.

    ``factory(static_image_mode)`` builds a solution; ``process(image, box, track_id)`` returns the
    solution's result (None when the crop is empty) and the crop's origin and size.
    """

    def __init__(
        self,
        factory: Any,
        padding: float,
        static_image_mode: bool,
        per_track: bool,
        max_instances: int,
        mask_margin: float | None = MASK_MARGIN,
    ) -> None:
        if not 0.0 <= padding <= 2.0:
            raise ValueError(f"padding must be in [0, 2] (a fraction of the box size), got {padding}")
        if mask_margin is not None and not mask_margin >= 0.0:
            raise ValueError(
                f"mask_margin must be None or >= 0 (a fraction of the box size), got {mask_margin}"
            )
        self.mask_margin = mask_margin
        if max_instances < 1:
            raise ValueError(f"max_instances must be >= 1, got {max_instances}")
        self.factory = factory
        self.padding = float(padding)
        self.per_track = bool(per_track)
        self.max_instances = int(max_instances)
        self.shared = factory(bool(static_image_mode))
        self.tracks: OrderedDict[int, Any] = OrderedDict()

    def instance(self, track_id: int) -> Any:
        if not self.per_track or track_id < 0:
            return self.shared
        if track_id in self.tracks:
            self.tracks.move_to_end(track_id)
            return self.tracks[track_id]
        if len(self.tracks) >= self.max_instances:
            _, oldest = self.tracks.popitem(last=False)
            oldest.close()
        self.tracks[track_id] = inst = self.factory(False)
        return inst

    def process(self, image: np.ndarray, box: np.ndarray, track_id: int) -> tuple[Any, tuple, tuple]:
        height, width = image.shape[:2]
        x0, y0, x1, y1 = padded_crop_box(box, width, height, self.padding)
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None, (x0, y0), (max(x1 - x0, 1), max(y1 - y0, 1))
        crop = np.ascontiguousarray(image[y0:y1, x0:x1])
        if self.mask_margin is not None:
            crop = image[y0:y1, x0:x1].copy()  # never paint on the caller's frame
            bx0, by0, bx1, by1 = padded_crop_box(box, width, height, self.mask_margin)
            keep = np.zeros(crop.shape[:2], dtype=bool)
            keep[by0 - y0 : by1 - y0, bx0 - x0 : bx1 - x0] = True
            crop[~keep] = MASK_FILL
        return self.instance(int(track_id)).process(crop), (x0, y0), (x1 - x0, y1 - y0)

    def close(self) -> None:
        for inst in [self.shared, *self.tracks.values()]:
            inst.close()
        self.tracks.clear()


class TrackAwarePoseModule(PoseModule):
    """A pose module whose ``_estimate_one`` can read the track id of the crop in progress."""

    _current_ids: np.ndarray = np.zeros(0, dtype=np.int64)
    _current_pos: int = 0

    def __call__(self, frame: Frame, boxes: np.ndarray, track_ids: np.ndarray | None = None) -> Poses:
        n = len(np.asarray(boxes).reshape(-1, 4))
        ids = np.full(n, -1) if track_ids is None else np.asarray(track_ids, dtype=np.int64).reshape(-1)
        self._current_ids, self._current_pos = ids, 0
        return super().__call__(frame, boxes, track_ids)

    def _next_track_id(self) -> int:
        pos = self._current_pos
        self._current_pos += 1
        return int(self._current_ids[pos]) if pos < len(self._current_ids) else -1


class MediaPipePose(TrackAwarePoseModule):
    """MediaPipe Pose per person crop; COCO-17 (default) or all 33 MediaPipe landmarks.

    ``padding`` / ``mask_margin``: crop growth and greyed-out surround (fractions of the box);
    ``static_image_mode`` / ``per_track_instances`` / ``max_instances``: see the module docstring;
    ``min_detection_confidence`` / ``min_tracking_confidence`` are MediaPipe's own.
    """

    name = "pose"
    backend = "mediapipe:pose"

    def __init__(
        self,
        layout: str = "coco17",
        model_complexity: int = 1,
        padding: float = 0.2,
        mask_margin: float | None = MASK_MARGIN,
        static_image_mode: bool = True,
        per_track_instances: bool = False,
        max_instances: int = 16,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
        prior_ms: float = 40.0,
        warmup: int = 1,
    ) -> None:
        super().__init__(prior_ms=prior_ms, warmup=warmup)
        layouts: dict[str, KeypointLayout] = {"coco17": COCO17, "mediapipe33": MEDIAPIPE33}
        if layout not in layouts:
            raise ValueError(f"layout must be one of {sorted(layouts)}, got {layout!r}")
        self.layout = layouts[layout]
        self.model_complexity = check_model_complexity(model_complexity)
        require("mediapipe", "mediapipe")
        from mediapipe.python.solutions import pose as mp_pose

        def factory(static: bool) -> Any:
            return mp_pose.Pose(
                static_image_mode=static,
                model_complexity=self.model_complexity,
                smooth_landmarks=True,
                enable_segmentation=False,
                min_detection_confidence=min_detection_confidence,
                min_tracking_confidence=min_tracking_confidence,
            )

        self._runner = CropRunner(
            factory, padding, static_image_mode, per_track_instances, max_instances, mask_margin
        )
        self.model_files = mediapipe_files(
            "pose_detection/pose_detection.tflite", "pose_landmark/pose_landmark_full.tflite"
        )

    @property
    def padding(self) -> float:
        return self._runner.padding

    def estimate_33(
        self, image: np.ndarray, box: np.ndarray, track_id: int = -1
    ) -> tuple[np.ndarray, np.ndarray]:
        """All 33 landmarks of the person in ``box``: xy (33, 2) image pixels, visibility (33,)."""
        result, origin, size = self._runner.process(image, box, track_id)
        landmarks = None if result is None else result.pose_landmarks
        if landmarks is None or len(landmarks.landmark) != 33:
            b = np.asarray(box, dtype=np.float64).reshape(4)
            return np.tile((b[:2] + b[2:]) / 2, (33, 1)), np.zeros(33)
        return landmarks_to_pixels(landmarks, origin, size), landmark_visibility(landmarks)

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy, conf = self.estimate_33(image, box, self._next_track_id())
        if self.layout is COCO17:
            return xy[_COCO_INDEX], conf[_COCO_INDEX]
        return xy, conf

    @property
    def num_track_instances(self) -> int:
        """How many per-track tracking instances are alive."""
        return len(self._runner.tracks)

    def close(self) -> None:
        """Release every MediaPipe graph (the module cannot be used afterwards)."""
        self._runner.close()
