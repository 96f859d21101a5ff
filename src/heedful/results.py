"""One frame's results as arrays: what :func:`heedful.track` yields.

A :class:`Result` is built from the frame's record, the line ``heedful run`` writes to
``frames.jsonl`` (docs/output.md), so that the Python API and the files say the same thing.
Boxes are ``xyxy`` float pixels; ``age_ms`` is the time since the source frame a value was
computed on; ``measured`` marks values a model result that arrived on this frame refreshed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from heedful.layouts import KeypointLayout, get_layout
from heedful.scheduler import Decision


@dataclass
class Boxes:
    """The frame's tracks, one row each (the array layout of ``supervision.Detections``):
    ``xyxy`` (n, 4) the filter's box at the frame's time, ``confidence`` the last detection's
    score, ``class_id`` / ``class_name``, ``tracker_id``, ``measured`` (a detection fused on this
    frame), ``measured_xyxy`` (n, 4: that detection's box unchanged, NaN on estimated rows),
    ``age_ms`` (since the last detection), ``relevance`` (to the human's task, in [0, 1]),
    ``velocity`` (n, 2: the box centre's, px/s), ``track_age_s`` (since the track was born) and
    ``hits`` (detections it was updated with). Records older than schema 1.2 carry none of the
    last three: NaN and 0 there."""

    xyxy: np.ndarray
    confidence: np.ndarray
    class_id: np.ndarray
    class_name: np.ndarray
    tracker_id: np.ndarray
    measured: np.ndarray
    measured_xyxy: np.ndarray
    age_ms: np.ndarray
    relevance: np.ndarray
    velocity: np.ndarray
    track_age_s: np.ndarray
    hits: np.ndarray

    @classmethod
    def from_records(cls, tracks: Sequence[dict[str, Any]]) -> Boxes:
        n = len(tracks)
        measured_xyxy = np.full((n, 4), np.nan)
        for i, t in enumerate(tracks):
            if t.get("measured_xyxy") is not None:
                measured_xyxy[i] = t["measured_xyxy"]
        return cls(
            np.array([t["xyxy"] for t in tracks], dtype=np.float64).reshape(n, 4),
            np.array([t["score"] for t in tracks], dtype=np.float64),
            np.array([t["class_id"] for t in tracks], dtype=np.int64),
            np.array([t["class"] for t in tracks], dtype=object),
            np.array([t["id"] for t in tracks], dtype=np.int64),
            np.array([t["measured"] for t in tracks], dtype=bool),
            measured_xyxy,
            np.array([t["age_ms"] for t in tracks], dtype=np.float64),
            np.array([t["relevance"] for t in tracks], dtype=np.float64),
            np.array([t.get("velocity", (np.nan, np.nan)) for t in tracks], dtype=np.float64).reshape(n, 2),
            np.array([t.get("track_age_s", np.nan) for t in tracks], dtype=np.float64),
            np.array([t.get("hits", 0) for t in tracks], dtype=np.int64),
        )

    def __len__(self) -> int:
        return len(self.xyxy)

    def __getitem__(self, index: np.ndarray | slice | list[int]) -> Boxes:
        return Boxes(*(getattr(self, f)[index] for f in self.__dataclass_fields__))


@dataclass
class KeyPoints:
    """The frame's poses, one row per person (the layout of ``supervision.KeyPoints``): ``xy``
    (n, k, 2) pixels and ``confidence`` (n, k) at the frame's time, ``tracker_id`` (the person's
    track), ``measured`` (a pose run on the person arrived on this frame), ``age_ms``, the
    keypoint ``layout`` (names and skeleton: :attr:`keypoint_names`, :attr:`skeleton`) and
    ``score`` (n,): how far to trust each pose, its mean keypoint confidence times, for a carried
    pose, the share of its keypoint-AP credit the carry is expected to have kept (records older
    than schema 1.3: the mean confidence)."""

    xy: np.ndarray
    confidence: np.ndarray
    tracker_id: np.ndarray
    measured: np.ndarray
    age_ms: np.ndarray
    layout: KeypointLayout | None = None
    score: np.ndarray = field(default=None)  # type: ignore[assignment,arg-type]

    def __post_init__(self) -> None:
        if self.score is None:
            n = len(self.xy)
            self.score = self.confidence.reshape(n, -1).mean(axis=1) if n else np.zeros(0)

    @classmethod
    def from_records(cls, poses: Sequence[dict[str, Any]]) -> KeyPoints:
        layout = get_layout(str(poses[0]["layout"])) if poses else None
        k = layout.num_keypoints if layout is not None else 0
        kp = np.array([p["keypoints"] for p in poses], dtype=np.float64).reshape(len(poses), k, 3)
        return cls(
            kp[:, :, :2],
            kp[:, :, 2],
            np.array([p["track_id"] for p in poses], dtype=np.int64),
            np.array([p["measured"] for p in poses], dtype=bool),
            np.array([p["age_ms"] for p in poses], dtype=np.float64),
            layout,
            np.array([p.get("score", _mean_confidence(p["keypoints"])) for p in poses], dtype=np.float64),
        )

    @property
    def keypoint_names(self) -> list[str]:
        return [] if self.layout is None else list(self.layout.names)

    @property
    def skeleton(self) -> list[tuple[int, int]]:
        """The keypoint index pairs drawn as limbs."""
        return [] if self.layout is None else list(self.layout.skeleton)

    def __len__(self) -> int:
        return len(self.xy)


@dataclass
class Result:
    """One processed frame: ``index`` and ``t`` (s, the source's time), ``image`` (RGB uint8),
    ``detections`` (:class:`Boxes`), ``poses`` (:class:`KeyPoints`), ``decisions`` (per module:
    run or not, why, gain, cost and price), and the frame's record (:meth:`to_dict`)."""

    index: int
    t: float
    image: np.ndarray | None
    detections: Boxes
    poses: KeyPoints
    decisions: dict[str, Decision]
    record: dict[str, Any]
    modules: list[str] = field(default_factory=list)  # the schedule strip's rows in plot()
    history: list[list[str]] = field(default_factory=list)  # the modules started on earlier frames

    def to_dict(self) -> dict[str, Any]:
        """The frame's record: the line ``heedful run`` writes to frames.jsonl (docs/output.md)."""
        return self.record

    def plot(self) -> np.ndarray:
        """The frame annotated as ``heedful run --video-out`` draws it (RGB uint8, taller: the
        schedule strip below)."""
        from heedful.io.annotate import annotate

        if self.image is None:
            raise ValueError("this result has no image to draw on (track(..., keep_images=False))")
        return annotate(
            self.image,
            self.record["tracks"],
            self.record["poses"],
            self.record["ran"],
            self.history,
            self.modules,
            lambda name: get_layout(name).skeleton,
            self.record.get("outputs"),
        )

    def to_supervision(self) -> tuple[Any, Any]:
        """``(supervision.Detections, supervision.KeyPoints)`` of this frame (``tracker_id``,
        ``class_name``, ``measured``, ``age_ms``, ``relevance``, ``velocity``, ``track_age_s`` and
        ``hits`` in their ``data``). Needs the
        ``supervision`` extra (``bash scripts/install-extras.sh supervision``)."""
        try:
            import supervision as sv
        except ImportError as exc:
            raise ImportError(
                "Result.to_supervision needs supervision: bash scripts/install-extras.sh supervision "
                "(or pip install 'supervision>=0.30,<0.31')"
            ) from exc
        d, p = self.detections, self.poses
        detections = sv.Detections(
            xyxy=d.xyxy.astype(np.float32).reshape(-1, 4),
            confidence=d.confidence.astype(np.float32),
            class_id=d.class_id.astype(int),
            tracker_id=d.tracker_id.astype(int),
            data={
                "class_name": d.class_name.astype(str),
                "measured": d.measured,
                "age_ms": d.age_ms,
                "relevance": d.relevance,
                "velocity": d.velocity,
                "track_age_s": d.track_age_s,
                "hits": d.hits,
            },
        )
        k = p.layout.num_keypoints if p.layout is not None else 0
        keypoints = sv.KeyPoints(
            xy=p.xy.astype(np.float32).reshape(len(p), k, 2),
            keypoint_confidence=p.confidence.astype(np.float32).reshape(len(p), k),
            class_id=np.zeros(len(p), dtype=int),
            data={"tracker_id": p.tracker_id, "measured": p.measured, "age_ms": p.age_ms, "score": p.score},
        )
        return detections, keypoints


def _mean_confidence(keypoints: Sequence[Any]) -> float:
    """A record's pose's score where the record has none (before schema 1.3): its keypoints' mean
    confidence (``keypoints``: [x, y, confidence] per keypoint)."""
    conf = np.asarray(keypoints, dtype=np.float64).reshape(-1, 3)[:, 2]
    return float(conf.mean()) if len(conf) else 0.0
