"""Core data types: frames, detections and poses.

Boxes are ``xyxy`` float pixels at every boundary; time is seconds from the source.
Containers hold parallel numpy arrays and check their shapes on construction, naming the
expected and the actual shape when something is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from heedful.layouts import KeypointLayout


def _check_shape(name: str, array: np.ndarray, expected: tuple[int | None, ...]) -> None:
    shape = array.shape
    if len(shape) == len(expected):
        for e, a in zip(expected, shape):  # a plain loop: this runs on every container built
            if e is not None and e != a:
                break
        else:
            return
    want = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
    raise ValueError(f"{name} must have shape {want}, got {tuple(shape)}")


@dataclass(frozen=True)
class Frame:
    """One decoded frame: ``image`` is RGB uint8 (H, W, 3); ``t`` is seconds from the source."""

    index: int
    t: float
    image: np.ndarray
    source_id: str = "0"

    def __post_init__(self) -> None:
        if not isinstance(self.image, np.ndarray):
            raise TypeError(f"Frame.image must be a numpy array, got {type(self.image).__name__}")
        _check_shape("Frame.image", self.image, (None, None, 3))
        if self.image.dtype != np.uint8:
            raise ValueError(f"Frame.image must be uint8 RGB, got dtype {self.image.dtype}")
        if not np.isfinite(self.t):
            raise ValueError(f"Frame.t must be a finite number of seconds, got {self.t}")

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])


@dataclass
class Detections:
    """Boxes in ``xyxy`` float pixels with score, class and (optional) track id.

    ``track_id`` is -1 where no track is assigned.
    """

    xyxy: np.ndarray
    score: np.ndarray
    class_id: np.ndarray
    class_name: np.ndarray = field(default=None)  # type: ignore[assignment,arg-type]
    track_id: np.ndarray = field(default=None)  # type: ignore[assignment,arg-type]

    def __post_init__(self) -> None:
        self.xyxy = np.asarray(self.xyxy, dtype=np.float64)
        if self.xyxy.size == 0:
            self.xyxy = self.xyxy.reshape(0, 4)
        _check_shape("Detections.xyxy", self.xyxy, (None, 4))
        n = len(self.xyxy)
        self.score = np.asarray(self.score, dtype=np.float64).reshape(-1)
        self.class_id = np.asarray(self.class_id, dtype=np.int64).reshape(-1)
        if self.class_name is None:
            self.class_name = np.array([str(c) for c in self.class_id], dtype=object)
        self.class_name = np.asarray(self.class_name, dtype=object).reshape(-1)
        if self.track_id is None:
            self.track_id = np.full(n, -1, dtype=np.int64)
        self.track_id = np.asarray(self.track_id, dtype=np.int64).reshape(-1)
        for name in ("score", "class_id", "class_name", "track_id"):
            _check_shape(f"Detections.{name}", getattr(self, name), (n,))
        if not np.all(np.isfinite(self.xyxy)):
            raise ValueError("Detections.xyxy contains NaN or infinite values")
        if n and np.any(self.xyxy[:, 2:] < self.xyxy[:, :2]):
            bad = int(np.argmax(np.any(self.xyxy[:, 2:] < self.xyxy[:, :2], axis=1)))
            raise ValueError(f"Detections.xyxy row {bad} is inverted (x2 < x1 or y2 < y1): {self.xyxy[bad]}")
        if not np.all(np.isfinite(self.score)):
            raise ValueError("Detections.score contains NaN or infinite values")

    @classmethod
    def empty(cls) -> Detections:
        return cls(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=object))

    def __len__(self) -> int:
        return len(self.xyxy)

    def __getitem__(self, index: np.ndarray | slice | list[int]) -> Detections:
        return Detections(
            self.xyxy[index],
            self.score[index],
            self.class_id[index],
            self.class_name[index],
            self.track_id[index],
        )

    @staticmethod
    def concatenate(parts: list[Detections]) -> Detections:
        if not parts:
            return Detections.empty()
        return Detections(
            np.concatenate([p.xyxy for p in parts]),
            np.concatenate([p.score for p in parts]),
            np.concatenate([p.class_id for p in parts]),
            np.concatenate([p.class_name for p in parts]),
            np.concatenate([p.track_id for p in parts]),
        )


# a keypoint is "seen" above this confidence: drawn (io/annotate.py), and a pose with none is not
# written to the frame records
KEYPOINT_MIN_CONF = 0.3


@dataclass
class Poses:
    """Keypoints of ``n`` people: ``xy`` (n, k, 2) float pixels, ``confidence`` (n, k) in [0, 1].

    ``box`` (n, 4) is the ``xyxy`` crop each pose was estimated in (or carried with), ``track_id``
    the track it belongs to (-1 if none), ``estimated`` whether it was moved by prediction or
    carried (else it is *measured*: the model's output unchanged, however late it arrived) and
    ``age_ms`` the time since the source frame the keypoints were computed on (0 for a run on
    this frame). A keypoint the backend did not produce has confidence 0. ``score`` (n,) in
    [0, 1] is how far to trust each pose as a whole: its mean keypoint confidence (the default),
    times, for a carried pose, the share of its keypoint-AP credit the carry is expected to have
    kept (stages/pose.py: the loop's poses; docs/output.md).
    """

    xy: np.ndarray
    confidence: np.ndarray
    layout: KeypointLayout
    box: np.ndarray = field(default=None)  # type: ignore[assignment,arg-type]
    track_id: np.ndarray = field(default=None)  # type: ignore[assignment,arg-type]
    estimated: np.ndarray = field(default=None)  # type: ignore[assignment,arg-type]
    age_ms: np.ndarray = field(default=None)  # type: ignore[assignment,arg-type]
    score: np.ndarray = field(default=None)  # type: ignore[assignment,arg-type]

    def __post_init__(self) -> None:
        k = self.layout.num_keypoints
        self.xy = np.asarray(self.xy, dtype=np.float64)
        if self.xy.size == 0:
            self.xy = self.xy.reshape(0, k, 2)
        _check_shape("Poses.xy", self.xy, (None, k, 2))
        n = len(self.xy)
        self.confidence = (
            np.asarray(self.confidence, dtype=np.float64).reshape(n, -1) if n else np.zeros((0, k))
        )
        _check_shape("Poses.confidence", self.confidence, (n, k))
        if self.box is None:
            self.box = _boxes_around(self.xy, self.confidence)
        self.box = np.asarray(self.box, dtype=np.float64).reshape(-1, 4)
        _check_shape("Poses.box", self.box, (n, 4))
        if self.track_id is None:
            self.track_id = np.full(n, -1, dtype=np.int64)
        self.track_id = np.asarray(self.track_id, dtype=np.int64).reshape(-1)
        _check_shape("Poses.track_id", self.track_id, (n,))
        if self.estimated is None:
            self.estimated = np.zeros(n, dtype=bool)
        self.estimated = np.asarray(self.estimated, dtype=bool).reshape(-1)
        _check_shape("Poses.estimated", self.estimated, (n,))
        if self.age_ms is None:
            self.age_ms = np.zeros(n)
        self.age_ms = np.asarray(self.age_ms, dtype=np.float64).reshape(-1)
        _check_shape("Poses.age_ms", self.age_ms, (n,))
        if not (self.age_ms >= 0).all():  # NaN fails too
            raise ValueError("Poses.age_ms must be >= 0 (ms since the source frame)")
        if not np.isfinite(self.xy).all():
            raise ValueError("Poses.xy contains NaN or infinite values")
        # min and max carry a NaN through and fail both comparisons, so this also rejects NaN and inf
        if self.confidence.size and not (self.confidence.min() >= 0 and self.confidence.max() <= 1):
            raise ValueError("Poses.confidence must be finite and within [0, 1]")
        if self.score is None:
            self.score = self.confidence.mean(axis=1) if n else np.zeros(0)
        self.score = np.asarray(self.score, dtype=np.float64).reshape(-1)
        _check_shape("Poses.score", self.score, (n,))
        if n and not (self.score.min() >= 0 and self.score.max() <= 1):
            raise ValueError("Poses.score must be finite and within [0, 1]")

    @classmethod
    def empty(cls, layout: KeypointLayout) -> Poses:
        k = layout.num_keypoints
        return cls(np.zeros((0, k, 2)), np.zeros((0, k)), layout)

    @classmethod
    def of_checked(
        cls, xy: np.ndarray, confidence: np.ndarray, layout: KeypointLayout, box: np.ndarray,
        track_id: np.ndarray, estimated: np.ndarray, age_ms: np.ndarray, score: np.ndarray | None = None,
    ) -> Poses:  # fmt: skip
        """Poses from arrays that already are what the constructor would make of them (float64
        (n, k, 2) / (n, k) / (n, 4), int64, bool and float64 (n,)) and hold checked values: the
        loop's poses of a frame, each row a validated run or a carry of one; the checks are not
        repeated (``score`` None: the mean confidences)."""
        poses = cls.__new__(cls)
        poses.xy, poses.confidence, poses.layout = xy, confidence, layout
        poses.box, poses.track_id, poses.estimated, poses.age_ms = box, track_id, estimated, age_ms
        poses.score = confidence.mean(axis=1) if score is None else score
        return poses

    @property
    def measured(self) -> np.ndarray:
        """(n,) bool: the model's output unchanged (not moved by prediction or carried)."""
        return ~self.estimated

    def __len__(self) -> int:
        return len(self.xy)

    def __getitem__(self, index: np.ndarray | slice | list[int]) -> Poses:
        return Poses(
            self.xy[index],
            self.confidence[index],
            self.layout,
            self.box[index],
            self.track_id[index],
            self.estimated[index],
            self.age_ms[index],
            self.score[index],
        )

    @staticmethod
    def concatenate(parts: list[Poses], layout: KeypointLayout) -> Poses:
        if not parts:
            return Poses.empty(layout)
        for p in parts:
            if p.layout.name != layout.name:
                raise ValueError(f"cannot concatenate poses of layout {p.layout.name!r} into {layout.name!r}")
        return Poses(
            np.concatenate([p.xy for p in parts]),
            np.concatenate([p.confidence for p in parts]),
            layout,
            np.concatenate([p.box for p in parts]),
            np.concatenate([p.track_id for p in parts]),
            np.concatenate([p.estimated for p in parts]),
            np.concatenate([p.age_ms for p in parts]),
            np.concatenate([p.score for p in parts]),
        )


def _boxes_around(xy: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """Tight ``xyxy`` boxes around the keypoints with confidence > 0 (zeros where none)."""
    out = np.zeros((len(xy), 4))
    for i in range(len(xy)):
        seen = confidence[i] > 0
        if np.any(seen):
            pts = xy[i][seen]
            out[i] = [pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max()]
    return out


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of ``xyxy`` boxes: (n, 4) x (m, 4) -> (n, m)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    # columns of a against rows of b, broadcast to (n, m); np.maximum, not np.clip (hot path)
    ax1, ay1, ax2, ay2 = a.T[:, :, None]
    bx1, by1, bx2, by2 = b.T
    inter = np.maximum(np.minimum(ax2, bx2) - np.maximum(ax1, bx1), 0.0)
    inter *= np.maximum(np.minimum(ay2, by2) - np.maximum(ay1, by1), 0.0)
    size_a, size_b = np.maximum(a[:, 2:] - a[:, :2], 0.0), np.maximum(b[:, 2:] - b[:, :2], 0.0)
    union = (size_a[:, 0] * size_a[:, 1])[:, None] + size_b[:, 0] * size_b[:, 1] - inter
    # the union is 0 only where both boxes are empty, and so is their intersection: 0 / 1e-12
    return np.divide(inter, np.maximum(union, 1e-12, out=union), out=inter)


def xyxy_to_xywh_center(xyxy: np.ndarray) -> np.ndarray:
    """``xyxy`` -> (cx, cy, w, h)."""
    xyxy = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    wh = xyxy[:, 2:] - xyxy[:, :2]
    return np.concatenate([xyxy[:, :2] + wh / 2, wh], axis=1)


# (cx, cy, w, h) @ _CENTER_TO_CORNERS = (cx - w/2, cy - h/2, cx + w/2, cy + h/2); every product
# is exact (by 0, 1 or 1/2) and each output sums one nonzero pair, so the one matrix product gives
# the subtraction's and the addition's numbers bit for bit (for finite boxes), in one numpy call
_CENTER_TO_CORNERS = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [-0.5, 0, 0.5, 0], [0, -0.5, 0, 0.5]], float)


def xywh_center_to_xyxy(xywh: np.ndarray) -> np.ndarray:
    """(cx, cy, w, h) -> ``xyxy`` (finite boxes)."""
    return np.asarray(xywh, dtype=np.float64).reshape(-1, 4) @ _CENTER_TO_CORNERS
