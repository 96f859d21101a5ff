"""Modules that answer from a trace instead of running a model.

:class:`TraceDetector` returns the detections the trace recorded on the frame it is given;
:class:`TracePose` returns, for each box it is asked about, the recorded pose of the best-matching
crop of that frame (the pose model's output does depend on the crop, so a crop overlapping the
recorded one below ``min_iou`` counts as a miss: confidence 0, docs/benchmark.md). Their costs
are the trace's measured times of that frame, or a fixed cost profile (e.g. a GPU's).
"""

from __future__ import annotations

import numpy as np

from heedful.bench.trace import Trace
from heedful.modules.base import DetectorModule, PoseModule
from heedful.types import Detections, Frame, Poses, box_iou


class TraceDetector(DetectorModule):
    def __init__(self, trace: Trace, cost_ms: float | None = None) -> None:
        nominal = float(np.median(trace.det_ms)) if len(trace.det_ms) else 20.0
        super().__init__(prior_ms=cost_ms or max(nominal, 1e-3), warmup=0)
        self.cost.fixed = True  # the reward prices the trace's typical cost, not our lookup time
        self.trace = trace
        self.fixed_ms = cost_ms
        self.backend = f"trace:{(trace.meta.get('detector') or {}).get('backend', 'detector')}"
        self._k = 0

    def run_ms(self, index: int) -> float:
        """The time this module takes on frame ``index`` (measured in the trace, or the profile)."""
        return float(self.fixed_ms if self.fixed_ms is not None else self.trace.det_ms[index])

    def __call__(self, frame: Frame) -> Detections:
        self._k = frame.index
        return super().__call__(frame)

    def _detect(self, image: np.ndarray) -> Detections:
        return self.trace.detections(self._k)


class TracePose(PoseModule):
    def __init__(self, trace: Trace, cost_ms: float | None = None, min_iou: float = 0.5) -> None:
        nominal = float(np.median(trace.crop_ms)) if len(trace.crop_ms) else 40.0
        super().__init__(prior_ms=cost_ms or max(nominal, 1e-3), warmup=0)
        self.cost.fixed = True
        layout = trace.layout
        if layout is None:
            raise ValueError("this trace has no pose module: record it with a pose module")
        self.layout = layout
        self.trace = trace
        self.fixed_ms = cost_ms
        self.min_iou = min_iou
        self.backend = f"trace:{(trace.meta.get('pose') or {}).get('backend', 'pose')}"
        self.misses = 0
        self._k = 0

    def run_ms(self, index: int, boxes: np.ndarray) -> float:
        """Time of a run on ``boxes`` of frame ``index``: the matched crops' measured times."""
        if self.fixed_ms is not None:
            return float(self.fixed_ms * len(boxes))
        crops, _ = self.trace.crops(index)
        lo = int(self.trace.crop_offsets[index])
        total = 0.0
        for box in np.asarray(boxes, float).reshape(-1, 4):
            if len(crops):
                j = int(np.argmax(box_iou(box[None], crops)[0]))
                total += float(self.trace.crop_ms[lo + j])
            else:
                total += self.cost.prior_ms
        return total

    def __call__(self, frame: Frame, boxes: np.ndarray, track_ids: np.ndarray | None = None) -> Poses:
        self._k = frame.index
        return super().__call__(frame, boxes, track_ids)

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        found = self.trace.pose_for_box(self._k, box, self.min_iou)
        if found is None:
            self.misses += 1
            k = self.layout.num_keypoints
            return np.zeros((k, 2)), np.zeros(k)
        xy, conf = found
        return np.asarray(xy, float), np.asarray(conf, float)
