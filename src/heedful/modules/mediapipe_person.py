"""Person detector: MediaPipe's BlazePose detector alone (no landmark model).

Runs the ``PoseDetectionCpu`` subgraph that ships, registered, in the mediapipe wheel
(``mediapipe/modules/pose_detection/pose_detection.tflite``, 224x224 letterboxed SSD, 2254 anchors,
score threshold then weighted NMS at IoU 0.3) through
:class:`mediapipe.python.solution_base.SolutionBase` with a three-line
``CalculatorGraphConfig``: input stream ``image``, one ``PoseDetectionCpu`` node, output stream
``detections``. No tracking state is kept between calls, so one instance serves any stream.

Each BlazePose detection holds a *face* box and four keypoints (all relative to the image):
0 mid-hip centre, 1 a point encoding full-body size and rotation, 2 mid-shoulder centre, 3 the
same for the upper body. The face box is not a person box, so the full-body box is derived
exactly as MediaPipe's own pose-landmark ROI is (``PoseDetectionToRoi`` inside
``pose_landmark_cpu.binarypb`` of mediapipe 0.10.21, read by expanding the graph with
``ValidatedGraphConfig``):

1. ``AlignmentPointsRectsCalculator`` (start keypoint 0, end keypoint 1, target angle 90°):
   centre ``c`` = keypoint 0 in pixels, ``d`` = pixel distance from keypoint 0 to keypoint 1,
   a square of side ``2 d`` (rotated so the hip->point-1 vector is vertical);
2. ``RectTransformationCalculator`` (``scale_x = scale_y = 1.25``, ``square_long``): side
   ``2 d * 1.25``.

Here the square is kept axis-aligned (the rotation is dropped: a square of side ``2.5 d`` centred
on the hips contains the circle of radius ``1.25 d`` that bounds the body whatever its rotation),
giving ``xyxy = (cx - 1.25 d, cy - 1.25 d, cx + 1.25 d, cy + 1.25 d)``, then clipped to the
image. The box is therefore a generous square ROI, not a tight person box: for an upright
person it is about as wide as tall. ``roi_scale`` changes the 1.25 factor.

The detector is trained on one dominant person per image (the pose solution uses only the first
detection); it can return several, but misses small people in crowded scenes.

``min_score`` defaults to 0.6, above MediaPipe's own 0.5: on the empty room of the shared clip
``one-by-one-person.mp4`` the detector scores a high table at 0.45-0.57 frame after frame, while
the people walking in score 0.66-0.98.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from heedful.modules.base import DetectorModule, mediapipe_files, require
from heedful.types import Detections

_GRAPH = """
input_stream: "image"
output_stream: "detections"
node {
  calculator: "PoseDetectionCpu"
  input_stream: "IMAGE:image"
  output_stream: "DETECTIONS:detections"
}
"""
# Node name of the score threshold inside the expanded PoseDetectionCpu subgraph.
_SCORE_OPTION = "posedetectioncpu__TensorsToDetectionsCalculator.min_score_thresh"
ROI_SCALE = 1.25  # RectTransformationCalculator scale in MediaPipe's PoseDetectionToRoi


def roi_box_from_keypoints(
    hip_xy: np.ndarray, scale_xy: np.ndarray, width: int, height: int, roi_scale: float = ROI_SCALE
) -> np.ndarray:
    """The axis-aligned full-body ``xyxy`` box from the two alignment points, in pixels.

    ``hip_xy`` (keypoint 0) and ``scale_xy`` (keypoint 1) are pixel coordinates; the square has
    side ``2 * |scale - hip| * roi_scale``, is centred at the hips and is clipped to the image.
    """
    hip = np.asarray(hip_xy, dtype=np.float64).reshape(2)
    half = float(np.hypot(*(np.asarray(scale_xy, dtype=np.float64).reshape(2) - hip))) * roi_scale
    box = np.array([hip[0] - half, hip[1] - half, hip[0] + half, hip[1] + half])
    box[[0, 2]] = np.clip(box[[0, 2]], 0.0, float(width))
    box[[1, 3]] = np.clip(box[[1, 3]], 0.0, float(height))
    return box


class MediaPipePersonDetector(DetectorModule):
    """BlazePose person detector (detector-only graph), one box per detected person.

    ``min_score`` is the detector's score threshold (MediaPipe's default is 0.5, ours 0.6);
    ``max_detections`` keeps the best ones (None keeps all the graph gives); ``min_box_px`` drops
    boxes whose clipped side is smaller than that many pixels.
    """

    name = "detector"
    backend = "mediapipe:blazepose-detector"

    def __init__(
        self,
        min_score: float = 0.6,
        roi_scale: float = ROI_SCALE,
        max_detections: int | None = None,
        min_box_px: float = 2.0,
        prior_ms: float = 20.0,
        warmup: int = 1,
    ) -> None:
        super().__init__(prior_ms=prior_ms, warmup=warmup)
        if not 0.0 <= min_score <= 1.0:
            raise ValueError(f"min_score must be in [0, 1], got {min_score}")
        if not roi_scale > 0:
            raise ValueError(f"roi_scale must be > 0, got {roi_scale}")
        if max_detections is not None and max_detections < 1:
            raise ValueError(f"max_detections must be >= 1 or None, got {max_detections}")
        require("mediapipe", "mediapipe")
        self.model_files = mediapipe_files("pose_detection/pose_detection.tflite")
        from google.protobuf import text_format
        from mediapipe.framework import calculator_pb2
        from mediapipe.python.solution_base import SolutionBase

        config = text_format.Parse(_GRAPH, calculator_pb2.CalculatorGraphConfig())
        self._graph: Any = SolutionBase(
            graph_config=config,
            calculator_params={_SCORE_OPTION: float(min_score)},
            outputs=["detections"],
        )
        self.min_score = float(min_score)
        self.roi_scale = float(roi_scale)
        self.max_detections = max_detections
        self.min_box_px = float(min_box_px)

    def raw_detections(self, image: np.ndarray) -> list[Any]:
        """The graph's ``mediapipe.Detection`` protos for an RGB uint8 image (may be empty)."""
        image = np.ascontiguousarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"image must be RGB uint8 (H, W, 3), got {image.dtype} {image.shape}")
        out = self._graph.process({"image": image})
        return list(out.detections or [])

    def _detect(self, image: np.ndarray) -> Detections:
        height, width = image.shape[:2]
        boxes, scores = [], []
        for det in self.raw_detections(image):
            kps = det.location_data.relative_keypoints
            if len(kps) < 2:
                continue
            hip = (kps[0].x * width, kps[0].y * height)
            point = (kps[1].x * width, kps[1].y * height)
            box = roi_box_from_keypoints(np.array(hip), np.array(point), width, height, self.roi_scale)
            if min(box[2] - box[0], box[3] - box[1]) < self.min_box_px:
                continue
            boxes.append(box)
            scores.append(float(det.score[0]) if len(det.score) else 0.0)
        if not boxes:
            return Detections.empty()
        order = np.argsort(-np.asarray(scores), kind="stable")
        if self.max_detections is not None:
            order = order[: self.max_detections]
        n = len(order)
        return Detections(
            np.asarray(boxes)[order],
            np.clip(np.asarray(scores)[order], 0.0, 1.0),
            np.zeros(n, dtype=np.int64),
            np.full(n, "person", dtype=object),
        )

    def close(self) -> None:
        """Release the MediaPipe graph (the detector cannot be used afterwards)."""
        if getattr(self, "_graph", None) is not None:
            self._graph.close()
            self._graph = None
