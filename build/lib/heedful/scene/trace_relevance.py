"""Task relevance over a benchmark trace, frame by frame (the reference relevant set of a clip).

:func:`relevance_over_trace` runs :class:`~heedful.scene.relevance.TaskRelevance` on the always-run
tracks and poses that a :class:`~heedful.bench.trace.Trace` holds: frame ``k``'s relevance is computed
from frame ``k``'s own tracks (after the detector's update) and the poses of its crops. A trace has no
patch motion flag, so a track counts as moving when its box centre moves faster than ``moving_speed``
box sizes (``sqrt(w * h)``) per second since the previous frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from heedful.scene.external import ExternalRelevance
from heedful.scene.objectives import Objective
from heedful.scene.relevance import RelevanceParams, SceneState, TaskRelevance

if TYPE_CHECKING:
    from heedful.bench.trace import Trace


@dataclass
class FrameRelevance:
    """One frame's relevance: per track id of the trace's tracks, and the relevant mask."""

    index: int
    t: float
    track_ids: np.ndarray
    relevance: np.ndarray
    relevant: np.ndarray  # bool, relevance > threshold

    @property
    def relevant_ids(self) -> set[int]:
        return {int(i) for i in self.track_ids[self.relevant]}

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "t": self.t,
            "relevance": {int(i): round(float(r), 4) for i, r in zip(self.track_ids, self.relevance)},
            "relevant": sorted(self.relevant_ids),
        }


def _moving(
    xyxy: np.ndarray, ids: np.ndarray, prev: dict[int, np.ndarray], dt: float, speed: float
) -> np.ndarray:
    out = np.zeros(len(ids), bool)
    if dt <= 0:
        return out
    for i, (tid, box) in enumerate(zip(ids.tolist(), xyxy)):
        before = prev.get(int(tid))
        if before is None:
            continue
        size = np.sqrt(max((box[2] - box[0]) * (box[3] - box[1]), 1.0))
        shift = np.hypot(*(0.5 * (box[:2] + box[2:]) - 0.5 * (before[:2] + before[2:])))
        out[i] = shift / dt > speed * size
    return out


def relevance_over_trace(
    trace: Trace,
    objective: Objective | str | None = "generic",
    params: RelevanceParams | None = None,
    external: ExternalRelevance | None = None,
    moving_speed: float = 0.25,
) -> list[FrameRelevance]:
    """Relevance and the relevant set of every frame of ``trace`` under ``objective``."""
    model = TaskRelevance(objective, params, external)
    layout = trace.layout
    prev: dict[int, np.ndarray] = {}
    prev_t: float | None = None
    frames: list[FrameRelevance] = []
    for k in range(len(trace)):
        t = float(trace.t[k])
        tracks = trace.tracks(k)
        ids = np.asarray(tracks.track_id, dtype=int)
        poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if layout is not None:
            p = trace.poses(k)
            poses = {int(tid): (p.xy[i], p.confidence[i]) for i, tid in enumerate(p.track_id)}
        dt = 0.0 if prev_t is None else t - prev_t
        state = SceneState(
            t=t,
            track_ids=ids,
            xyxy=tracks.xyxy,
            class_name=np.asarray(tracks.class_name, dtype=object),
            moving=_moving(tracks.xyxy, ids, prev, dt, moving_speed),
            poses=poses,
            layout_name=None if layout is None else layout.name,
        )
        r = model.relevance(state)
        frames.append(FrameRelevance(int(trace.frame_index[k]), t, ids, r, r > model.threshold))
        prev = {int(tid): box for tid, box in zip(ids.tolist(), tracks.xyxy)}
        prev_t = t
    return frames
