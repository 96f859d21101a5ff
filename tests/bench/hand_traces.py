"""Small hand-made traces for the needs and metrics tests (imported by them, not collected)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from heedful.bench.trace import Trace
from heedful.layouts import get_layout

CLASSES = ("person", "bottle", "cup")
K = 17  # coco17


def pose_in(box: Sequence[float], conf: float = 0.9, shift: Sequence[float] = (0.0, 0.0)) -> tuple[Any, Any]:
    """A fixed pose inside ``box`` (keypoints on a 17-point grid), moved by ``shift`` px."""
    x1, y1, x2, y2 = box
    rel = np.stack([np.linspace(0.2, 0.8, K), np.linspace(0.1, 0.9, K)], axis=1)
    xy = np.array([x1, y1]) + rel * np.array([x2 - x1, y2 - y1]) + np.asarray(shift, float)
    return xy, np.full(K, conf)


def make_trace(
    frames: list[dict[str, Any]], t: Sequence[float] | None = None, layout: str | None = "coco17"
) -> Trace:
    """``frames[k]`` = ``{"dets": [(xyxy, score, class name)], "crops": [(xyxy, track id, xy, conf)],
    "tracks": [(xyxy, track id, class name)]}``; tracks (the always-run tracker's, read by the
    relevance over the trace) default to none; ``t`` defaults to 10 FPS."""
    n = len(frames)
    times = np.arange(n) / 10.0 if t is None else np.asarray(t, float)
    dets = [d for f in frames for d in f.get("dets", [])]
    crops = [c for f in frames for c in f.get("crops", [])]
    tracks = [tr for f in frames for tr in f.get("tracks", [])]

    def offsets(key: str) -> np.ndarray:
        return np.concatenate([[0], np.cumsum([len(f.get(key, [])) for f in frames])]).astype(np.int64)

    cls = np.array([CLASSES.index(d[2]) for d in dets], dtype=np.int64)
    track_cls = np.array([CLASSES.index(tr[2]) for tr in tracks], dtype=np.int64)
    meta = {
        "class_names": list(CLASSES),
        "pose": None if layout is None else {"layout": layout, "keypoints": get_layout(layout).num_keypoints},
        "frames": n,
    }
    return Trace(
        meta=meta,
        t=times,
        frame_index=np.arange(n, dtype=np.int64),
        det_offsets=offsets("dets"),
        det_xyxy=np.array([d[0] for d in dets], dtype=np.float64).reshape(-1, 4),
        det_score=np.array([d[1] for d in dets], dtype=np.float64),
        det_class_id=cls.copy(),
        det_class=cls,
        det_ms=np.full(n, 10.0),
        crop_offsets=offsets("crops"),
        crop_xyxy=np.array([c[0] for c in crops], dtype=np.float64).reshape(-1, 4),
        crop_track_id=np.array([c[1] for c in crops], dtype=np.int64),
        pose_xy=np.array([c[2] for c in crops], dtype=np.float32).reshape(-1, K, 2),
        pose_conf=np.array([c[3] for c in crops], dtype=np.float32).reshape(-1, K),
        crop_ms=np.full(len(crops), 20.0),
        track_offsets=offsets("tracks"),
        track_xyxy=np.array([tr[0] for tr in tracks], dtype=np.float64).reshape(-1, 4),
        track_id=np.array([tr[1] for tr in tracks], dtype=np.int64),
        track_class_id=track_cls.copy(),
        track_class=track_cls,
        track_score=np.full(len(tracks), 0.9),
        track_observed=np.ones(len(tracks), dtype=bool),
    )
