"""Traces: every module run on every frame of a clip once, with its outputs and measured times.

A trace is the offline "run everything" reference (the paper's *always* policy) and the input of
every scheduling policy in the benchmark, so that a policy is evaluated without re-running models.
:func:`record_trace` decodes every frame (``fps=F`` re-times the clip by timestamps and keeps every
frame), runs the detector on every frame, updates a :class:`~heedful.tracking.tracker.Tracker` with
those detections (predicted first by the real ``dt`` between timestamps, default process noise) and
runs the pose module on every tracked ``person`` box after the update, as the pipeline does.

Per-frame variable-length data is stored flat, with ``*_offsets`` of length ``F + 1``: the rows of
frame ``k`` are ``offsets[k]:offsets[k + 1]``.

* detections: ``det_xyxy`` (N, 4), ``det_score``, ``det_class_id`` (the detector's own id) and
  ``det_class`` (an index into ``meta["class_names"]``, the vocabulary stored once), ``det_ms`` (F,)
  the detector's measured time per frame;
* pose crops: ``crop_xyxy`` (M, 4) the box the pose model ran on (the tracked box), ``crop_track_id``,
  ``pose_xy`` (M, K, 2) / ``pose_conf`` (M, K) float32, ``crop_ms`` (M,) the measured time per crop;
* tracks after each frame's update: ``track_xyxy``, ``track_id``, ``track_class_id``, ``track_class``
  (index into ``meta["class_names"]``), ``track_score``, ``track_observed`` (matched or born on the frame).

Saving and loading (``meta.json`` + ``arrays.npz``, no pickle) live in :mod:`heedful.bench.trace_io`.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from heedful import __version__
from heedful.layouts import KeypointLayout, get_layout
from heedful.modules.base import DetectorModule, PoseModule
from heedful.types import Detections, Frame, Poses, box_iou


class TraceInterrupted(RuntimeError):
    """A module raised while tracing: ``trace`` holds every frame traced before that one (its
    ``meta["truncated"]`` is true and ``meta["stopped"]`` says why), so nothing done is lost."""

    def __init__(self, message: str, trace: Trace) -> None:
        super().__init__(message)
        self.trace = trace


TRACE_FORMAT = "heedful-trace"
TRACE_VERSION = 1
PERSON = "person"
# the stored arrays other than the offsets, with their dtypes; the first three have one value per frame
DTYPES: dict[str, Any] = {
    "t": np.float64,
    "frame_index": np.int64,
    "det_ms": np.float64,
    "det_xyxy": np.float64,
    "det_score": np.float64,
    "det_class_id": np.int64,
    "det_class": np.int64,
    "crop_xyxy": np.float64,
    "crop_track_id": np.int64,
    "pose_xy": np.float32,
    "pose_conf": np.float32,
    "crop_ms": np.float64,
    "track_xyxy": np.float64,
    "track_id": np.int64,
    "track_class_id": np.int64,
    "track_class": np.int64,
    "track_score": np.float64,
    "track_observed": np.bool_,
}
_PER_FRAME = ("t", "frame_index", "det_ms")


@dataclass
class Trace:
    """One clip's every-module-every-frame record; see the module docstring for the arrays."""

    meta: dict[str, Any]
    t: np.ndarray
    frame_index: np.ndarray
    det_offsets: np.ndarray
    det_xyxy: np.ndarray
    det_score: np.ndarray
    det_class_id: np.ndarray
    det_class: np.ndarray
    det_ms: np.ndarray
    crop_offsets: np.ndarray
    crop_xyxy: np.ndarray
    crop_track_id: np.ndarray
    pose_xy: np.ndarray
    pose_conf: np.ndarray
    crop_ms: np.ndarray
    track_offsets: np.ndarray
    track_xyxy: np.ndarray
    track_id: np.ndarray
    track_class_id: np.ndarray
    track_class: np.ndarray
    track_score: np.ndarray
    track_observed: np.ndarray
    _layout: KeypointLayout | None = field(default=None, init=False, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def class_names(self) -> np.ndarray:
        return np.array(self.meta["class_names"], dtype=object)

    @property
    def layout(self) -> KeypointLayout | None:
        """The pose keypoint layout (from ``meta["pose"]["layout"]``), None for a trace without pose."""
        name = (self.meta.get("pose") or {}).get("layout")
        if name is None:
            return None
        if self._layout is None or self._layout.name != name:
            self._layout = get_layout(name)
        return self._layout

    def _rows(self, offsets: np.ndarray, k: int) -> slice:
        if not -len(self) <= k < len(self):
            raise IndexError(f"frame {k} out of range for a trace of {len(self)} frames")
        k %= len(self)
        return slice(int(offsets[k]), int(offsets[k + 1]))

    def detections(self, k: int) -> Detections:
        """The detector's output on frame ``k`` (no track ids). Accessors return copies, never views."""
        s = self._rows(self.det_offsets, k)
        names = self.class_names[self.det_class[s]] if s.stop > s.start else np.zeros(0, dtype=object)
        return Detections(
            self.det_xyxy[s].copy(), self.det_score[s].copy(), self.det_class_id[s].copy(), names
        )

    def tracks(self, k: int) -> Detections:
        """The always-run tracker's boxes after frame ``k``'s update, with their track ids."""
        s = self._rows(self.track_offsets, k)
        names = self.class_names[self.track_class[s]] if s.stop > s.start else np.zeros(0, dtype=object)
        return Detections(
            self.track_xyxy[s].copy(),
            self.track_score[s].copy(),
            self.track_class_id[s].copy(),
            names,
            self.track_id[s].copy(),
        )

    def crops(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The boxes (xyxy) the pose model ran on in frame ``k`` and their track ids."""
        s = self._rows(self.crop_offsets, k)
        return self.crop_xyxy[s].copy(), self.crop_track_id[s].copy()

    def crop_rows_by_track(self) -> dict[int, dict[int, int]]:
        """Every track's pose crops: track id -> {frame index: crop row}."""
        out: dict[int, dict[int, int]] = {}
        for k in range(len(self)):
            for j in range(int(self.crop_offsets[k]), int(self.crop_offsets[k + 1])):
                out.setdefault(int(self.crop_track_id[j]), {})[k] = j
        return out

    def poses(self, k: int) -> Poses:
        """The pose model's output on frame ``k`` (one pose per crop)."""
        layout = self.layout
        if layout is None:
            raise ValueError("this trace was recorded without a pose module (--pose none)")
        s = self._rows(self.crop_offsets, k)
        return Poses(
            self.pose_xy[s], self.pose_conf[s], layout, box=self.crop_xyxy[s], track_id=self.crop_track_id[s]
        )

    def pose_for_box(
        self, k: int, box_xyxy: np.ndarray, min_iou: float = 0.5
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The recorded pose ``(xy (K, 2), conf (K,))`` of frame ``k`` whose crop best overlaps ``box_xyxy``.

        None when no crop of frame ``k`` reaches ``min_iou``. This is an approximation: a policy that
        runs pose on its *own* box (e.g. a track predicted through frames without a detector run) would
        get the model's output on that crop, which the trace does not have; it gets the output on the
        always-run tracker's box instead. Pose models are crop-dependent, so the closer the boxes (the
        higher ``min_iou``), the closer the approximation; below it the policy's crop is treated as
        containing no recorded person.
        """
        xyxy, _ = self.crops(k)
        if not len(xyxy):
            return None
        iou = box_iou(np.asarray(box_xyxy, dtype=np.float64).reshape(1, 4), xyxy)[0]
        best = int(np.argmax(iou))
        if iou[best] < min_iou:
            return None
        row = int(self.crop_offsets[k % len(self)]) + best
        return self.pose_xy[row].copy(), self.pose_conf[row].copy()


class _Vocab:
    """Class names -> stable indices, seeded with the detector's own list when it has one."""

    def __init__(self, seed: Iterable[str] = ()) -> None:
        self.names: list[str] = []
        self._index: dict[str, int] = {}
        for name in seed:
            self.add(str(name))

    def add(self, name: str) -> int:
        if name not in self._index:
            self._index[name] = len(self.names)
            self.names.append(name)
        return self._index[name]

    def indices(self, names: np.ndarray) -> np.ndarray:
        return np.array([self.add(str(n)) for n in names], dtype=np.int64)


def _flat(parts: list[Any], shape: tuple[int, ...], dtype: Any, per_frame: bool) -> np.ndarray:
    if per_frame:
        return np.asarray(parts, dtype=dtype)
    return np.concatenate(parts).astype(dtype) if parts else np.zeros((0, *shape), dtype=dtype)


def _offsets(counts: list[int]) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).astype(np.int64)


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """The sha256 of a file's bytes (hex)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _open(source: Any, fps: float | None) -> tuple[Iterable[Frame], dict[str, Any]]:
    """The frames to record and what is known about where they come from."""
    from heedful.io.frame_source import ArraySource, FrameSource
    from heedful.io.sources import open_source

    info: dict[str, Any] = {"path": None, "sha256": None, "name": "frames", "source_fps": None}
    if isinstance(source, str | Path | int):
        path = Path(str(source)).expanduser()
        if path.is_file():
            info.update(path=str(path.resolve()), sha256=file_sha256(path), name=path.stem)
        else:
            info.update(path=str(source), name=str(source))
        src: Iterable[Frame] = open_source(source, fps=fps)
    elif isinstance(source, FrameSource):
        if fps is not None and source.target_fps != fps:
            raise ValueError(f"re-time a FrameSource when opening it (fps={fps}), not in record_trace")
        src = source
    elif fps is not None:  # plain frames: re-time them through the same path as a file
        src = ArraySource(((f.t, f.image) for f in source), fps=fps)
    else:
        src = source
    if isinstance(src, FrameSource):
        info.update(name=info["name"] if info["path"] else src.name, source_fps=src.fps)
    return src, info


def _raised(module: str, frame: Frame, exc: Exception) -> str:
    return f"{module} raised {type(exc).__name__} on frame {frame.index} (t={frame.t:.3f} s): {exc}"


def record_trace(
    source: str | Path | int | Iterable[Frame],
    detector: DetectorModule,
    pose: PoseModule | None,
    fps: float | None = None,
    progress: bool = True,
    max_frames: int | None = None,
    settings: dict[str, Any] | None = None,
) -> Trace:
    """Run ``detector`` and ``pose`` on every frame of ``source`` (a path / URL / camera, or an
    iterable of :class:`Frame`) and record it all; ``settings`` (e.g. the module names asked for)
    are stored in ``meta["settings"]``. See the module docstring."""
    from tqdm import tqdm

    from heedful.tracking.tracker import Tracker

    if pose is not None:
        get_layout(pose.layout.name)  # fail before decoding when the layout cannot be reloaded
    frames, info = _open(source, fps)
    tracker = Tracker()
    vocab = _Vocab(getattr(detector, "class_names", ()))
    rows: dict[str, list[Any]] = {name: [] for name in DTYPES}
    counts: dict[str, list[int]] = {"det_offsets": [], "crop_offsets": [], "track_offsets": []}
    size: tuple[int, int] | None = None
    total = getattr(frames, "frame_count", None)
    if max_frames is not None:
        total = max_frames if total is None else min(total, max_frames)
    start = time.perf_counter()
    bar = tqdm(total=total, disable=not progress, unit="frame", desc=f"trace {info['name']}")

    def add(**values: Any) -> None:
        for name, value in values.items():
            rows[name].append(value)

    stopped: str | None = None
    try:
        for frame in frames:
            if max_frames is not None and len(rows["t"]) >= max_frames:
                break
            size = size or (frame.width, frame.height)
            if rows["t"]:
                tracker.predict(frame.t - rows["t"][-1])
            # both modules run before anything of the frame is stored: a module that raises stops
            # the trace after the last whole frame (TraceInterrupted keeps them)
            try:
                d = detector(frame)
            except Exception as exc:
                stopped = _raised("the detector", frame, exc)
                break
            tracker.update(d, frame.t, (frame.height, frame.width), frame.image)
            xyxy = tracker.xyxy
            people = np.flatnonzero(tracker.class_name == PERSON) if pose is not None else np.zeros(0, int)
            out: Poses | None = None
            if pose is not None and len(people):
                try:
                    out = pose(frame, xyxy[people], tracker.ids[people])
                except Exception as exc:
                    stopped = _raised("the pose module", frame, exc)
                    break
            add(t=frame.t, frame_index=frame.index, det_ms=detector.last_ms, det_xyxy=d.xyxy)
            add(det_score=d.score, det_class_id=d.class_id, det_class=vocab.indices(d.class_name))
            add(track_xyxy=xyxy, track_id=tracker.ids.copy(), track_class_id=tracker.class_id.copy())
            add(track_class=vocab.indices(tracker.class_name), track_score=tracker.score.copy())
            add(track_observed=tracker.observed.copy())
            if out is not None:
                assert pose is not None
                add(crop_xyxy=out.box, crop_track_id=out.track_id, pose_xy=out.xy, pose_conf=out.confidence)
                add(crop_ms=np.asarray(pose.last_crop_ms))
            counts["det_offsets"].append(len(d))
            counts["crop_offsets"].append(0 if out is None else len(out))
            counts["track_offsets"].append(len(xyxy))
            bar.update(1)
    finally:
        bar.close()
        close = getattr(frames, "close", None)
        if callable(close):
            close()
    if not rows["t"]:
        if stopped is not None:
            raise ValueError(f"nothing traced in {info['path'] or info['name']}: {stopped}")
        raise ValueError(f"no frames to trace in {info['path'] or info['name']}")
    k = pose.layout.num_keypoints if pose is not None else 0
    meta: dict[str, Any] = {
        "format": TRACE_FORMAT,
        "version": TRACE_VERSION,
        "heedful_version": __version__,
        "clip": info,
        "frames": len(rows["t"]),
        "width": size[0] if size else None,
        "height": size[1] if size else None,
        "fps": fps,
        "truncated": bool(getattr(frames, "truncated", False)) or stopped is not None,
        "stopped": stopped,  # why tracing ended before the source did (a module raised), else None
        # the file ended before the frame count its header declares (not truncated: docs/benchmark.md)
        "short_of_header": bool(getattr(frames, "short_of_header", False)),
        "frames_declared": getattr(frames, "frame_count", None),
        "timestamp_repairs": int(getattr(frames, "repair_count", 0)),
        "detector": {"name": detector.name, "backend": detector.backend},
        "pose": None
        if pose is None
        else {"name": pose.name, "backend": pose.backend, "layout": pose.layout.name, "keypoints": k},
        "class_names": vocab.names,
        "tracker": tracker.params,
        "settings": dict(settings or {}),
        "record_s": time.perf_counter() - start,
    }
    from heedful.io.sinks import to_jsonable

    k_shape = {"pose_xy": (k, 2), "pose_conf": (k,), "det_xyxy": (4,), "crop_xyxy": (4,), "track_xyxy": (4,)}
    arrays = {
        name: _flat(rows[name], k_shape.get(name, ()), dtype, per_frame=name in _PER_FRAME)
        for name, dtype in DTYPES.items()
    }
    trace = Trace(meta=to_jsonable(meta), **arrays, **{name: _offsets(n) for name, n in counts.items()})
    if stopped is not None:
        raise TraceInterrupted(f"{stopped}; the {len(rows['t'])} frames before it are kept", trace)
    return trace
