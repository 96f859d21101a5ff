"""What a module returned, checked before the loop trusts it (the module boundary's validator).

The containers in :mod:`heedful.types` check themselves on construction, but a backend can hand
back anything: another type, arrays edited after construction, NaN from a numerically broken
model, boxes past the image border, keypoints of another layout. One bad box fused into the
Kalman filter poisons a track for good (a NaN mean never leaves), so every output is checked here
and the verdict is one of three:

* **clean**: used as it is (``reason`` empty);
* **repaired**: some rows are bad and are dropped (NaN or infinite values, inverted boxes, boxes
  wholly outside the frame), boxes reaching past the frame are clipped into it, scores and
  confidences outside [0, 1] are clipped, keypoints more than ``FAR_FRAMES`` frame sizes outside the
  frame are marked not produced (confidence 0); the rest is used and ``reason`` says what was done. Rows are dropped
  rather than mended: a row that is half garbage says nothing trustworthy about its other half;
* **rejected**: the output is malformed as a whole (wrong type, shapes that do not fit, keypoints
  of another layout, another number of poses than crops asked for, or every row bad); ``output``
  is None and ``reason`` says why. A wholly bad output is rejected, not turned into an empty one:
  an empty detector result would count as a miss on every track and kill them.

:mod:`heedful.modules.guard` calls :func:`check_detections` / :func:`check_poses` on every run and
records the reason as a fault (docs/reliability.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from heedful.layouts import KeypointLayout
from heedful.types import Detections, Poses

# Keypoints further outside the frame than this many frame widths / heights are garbage (a wrong
# scale, an overflow). Not one frame: pose models extrapolate what the crop does not show, and
# MediaPipe puts the legs of a person seated at a webcam up to 2.2 frame heights below the image
# (measured on the shared clips seated-webcam, carphone-seated, one-by-one-person), with a
# confidence near, but above, 0.
FAR_FRAMES = 10.0


@dataclass
class Checked:
    """The verdict on one output: ``output`` is what the loop may use (None: rejected); ``keep`` the
    rows of the request that ``output`` holds, in order (poses: the crops asked for; None: all)."""

    output: Any
    reason: str = ""
    keep: np.ndarray | None = None

    @property
    def rejected(self) -> bool:
        return self.output is None

    @property
    def repaired(self) -> bool:
        return self.output is not None and bool(self.reason)


def _reject(reason: str) -> Checked:
    return Checked(None, reason)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}es" if word.endswith("x") else f"{n} {word}s"


def _bad_rows(n: int, what: str, problems: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
    """Rows free of every problem, and a description of the others (problems checked in order)."""
    bad = np.zeros(n, dtype=bool)
    parts = []
    for label, mask in problems.items():
        new = mask & ~bad
        if new.any():
            parts.append(f"{int(new.sum())} {label}")
        bad |= new
    if not bad.any():
        return ~bad, ""
    if bad.all():
        return (
            ~bad,
            f"{'its only ' + what + ' is' if n == 1 else 'all ' + _plural(n, what)} bad ({', '.join(parts)})",
        )
    return ~bad, f"dropped {int(bad.sum())} of {_plural(n, what)} ({', '.join(parts)})"


def _array(value: Any, dtype: Any = np.float64) -> np.ndarray:
    return np.asarray(value, dtype=dtype)


def _optional(value: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """``value`` as finite numbers of ``shape``, else None (an optional field left to its default)."""
    try:
        arr = _array(value)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == shape and np.isfinite(arr).all() else None


def _clean_boxes(xyxy: np.ndarray, score: np.ndarray, class_id: np.ndarray, width: int, height: int) -> bool:
    """The common case in a few reductions (every run is checked): nothing to drop or clip."""
    lo, hi = xyxy.min(axis=0), xyxy.max(axis=0)  # NaN propagates: not clean
    return bool(
        np.isfinite(lo).all() and np.isfinite(hi).all() and np.isfinite(class_id).all()
        and lo[0] >= 0 and lo[1] >= 0 and hi[2] <= width and hi[3] <= height
        and (xyxy[:, 2] >= xyxy[:, 0]).all() and (xyxy[:, 3] >= xyxy[:, 1]).all()
        and score.min() >= 0 and score.max() <= 1
    )  # fmt: skip


def _clean_keypoints(xy: np.ndarray, conf: np.ndarray, width: int, height: int) -> bool:
    """Likewise for keypoints (a NaN compares false: not clean)."""
    lo, hi = xy.min(axis=(0, 1)), xy.max(axis=(0, 1))
    c_lo, c_hi = conf.min(), conf.max()
    return bool(
        lo[0] >= -FAR_FRAMES * width and lo[1] >= -FAR_FRAMES * height
        and hi[0] <= (FAR_FRAMES + 1) * width and hi[1] <= (FAR_FRAMES + 1) * height
        and c_lo >= 0 and c_hi <= 1
    )  # fmt: skip


def check_detections(out: Any, width: int, height: int) -> Checked:
    """Check a detector's output for a ``width`` x ``height`` frame (see the module docstring)."""
    if not isinstance(out, Detections):
        return _reject(f"expected Detections, got {type(out).__name__}")
    try:
        xyxy = _array(out.xyxy)
        score = _array(out.score)
        class_id = _array(out.class_id)
        class_name = _array(out.class_name, object)
        track_id = _array(out.track_id)
    except (TypeError, ValueError) as exc:
        return _reject(f"arrays that are not numbers ({exc})")
    if xyxy.size == 0 and xyxy.ndim <= 2 and (xyxy.ndim < 2 or xyxy.shape[-1] in (0, 4)):
        xyxy = xyxy.reshape(0, 4)
    if xyxy.ndim != 2 or xyxy.shape[1] != 4:
        return _reject(f"boxes of shape {tuple(xyxy.shape)}, expected (n, 4)")
    n = len(xyxy)
    for name, arr in (("score", score), ("class_id", class_id), ("class_name", class_name), ("track_id", track_id)):  # fmt: skip
        if arr.shape != (n,):
            return _reject(f"{name} of shape {tuple(arr.shape)} for {_plural(n, 'box')}")
    if n == 0 or _clean_boxes(xyxy, score, class_id, width, height):
        return Checked(out)
    finite = np.isfinite(xyxy).all(axis=1) & np.isfinite(score) & np.isfinite(class_id)
    safe = np.where(finite[:, None], xyxy, 0.0)
    inverted = (safe[:, 2] < safe[:, 0]) | (safe[:, 3] < safe[:, 1])
    outside = (safe[:, 2] <= 0) | (safe[:, 3] <= 0) | (safe[:, 0] >= width) | (safe[:, 1] >= height)
    keep, reason = _bad_rows(
        n, "box", {"NaN or infinite": ~finite, "inverted": inverted, "wholly outside the frame": outside}
    )
    if not keep.any():
        return _reject(reason)
    notes = [reason] if reason else []
    boxes = xyxy[keep]
    clipped = np.clip(boxes, 0.0, [width, height, width, height])
    moved = int(np.any(clipped != boxes, axis=1).sum())
    if moved:
        notes.append(f"clipped {_plural(moved, 'box')} into the {width}x{height} frame")
    scores = score[keep]
    off = int(((scores < 0) | (scores > 1)).sum())
    if off:
        notes.append(f"clipped {_plural(off, 'score')} into [0, 1]")
    if not notes:
        return Checked(out)
    fixed = Detections(
        clipped, np.clip(scores, 0.0, 1.0), class_id[keep].astype(np.int64), class_name[keep], track_id[keep]
    )
    return Checked(fixed, "; ".join(notes), np.flatnonzero(keep))


def check_poses(out: Any, layout: KeypointLayout, crops: int, width: int, height: int) -> Checked:
    """Check a pose module's output for ``crops`` crops of a ``width`` x ``height`` frame: keypoints
    in ``layout`` (the module's own), one pose per crop, in the order asked."""
    if not isinstance(out, Poses):
        return _reject(f"expected Poses, got {type(out).__name__}")
    got = getattr(out, "layout", None)
    k = layout.num_keypoints
    if not isinstance(got, KeypointLayout) or got.name != layout.name:
        what = f"{got.name} ({got.num_keypoints} keypoints)" if isinstance(got, KeypointLayout) else repr(got)
        return _reject(f"keypoints in layout {what}, expected {layout.name} ({k} keypoints)")
    try:
        xy = _array(out.xy)
        conf = _array(out.confidence)
    except (TypeError, ValueError) as exc:
        return _reject(f"arrays that are not numbers ({exc})")
    if xy.shape != (crops, k, 2):
        return _reject(f"keypoints of shape {tuple(xy.shape)}, expected ({crops}, {k}, 2) for {_plural(crops, 'crop')}")  # fmt: skip
    if conf.shape != (crops, k):
        return _reject(f"confidences of shape {tuple(conf.shape)}, expected ({crops}, {k})")
    if crops == 0 or _clean_keypoints(xy, conf, width, height):
        return Checked(out)
    finite = np.isfinite(xy).all(axis=(1, 2)) & np.isfinite(conf).all(axis=1)
    keep, reason = _bad_rows(crops, "pose", {"NaN or infinite": ~finite})
    if not keep.any():
        return _reject(reason)
    notes = [reason] if reason else []
    xy, conf = xy[keep], conf[keep]
    off = int(((conf < 0) | (conf > 1)).sum())
    if off:
        notes.append(f"clipped {_plural(off, 'confidence')} into [0, 1]")
        conf = np.clip(conf, 0.0, 1.0)
    lo = np.array([-FAR_FRAMES * width, -FAR_FRAMES * height])
    hi = np.array([(FAR_FRAMES + 1) * width, (FAR_FRAMES + 1) * height])
    far = ((xy < lo) | (xy > hi)).any(axis=-1) & (conf > 0)
    if far.any():
        many = _plural(int(far.sum()), "keypoint")
        notes.append(f"{many} more than {FAR_FRAMES:g} frame sizes outside it set to not produced")
        conf = np.where(far, 0.0, conf)
        xy = np.clip(xy, lo, hi)
    if not notes:
        return Checked(out)
    track_id = _optional(out.track_id, (crops,))
    box = _optional(out.box, (crops, 4))
    fixed = Poses(xy, conf, layout)  # boxes around the keypoints, track ids -1: unless given
    if box is not None:
        fixed.box = box[keep]
    if track_id is not None:
        fixed.track_id = track_id[keep].astype(np.int64)
    return Checked(fixed, "; ".join(notes), np.flatnonzero(keep))
