"""Traces on disk: ``DIR/meta.json`` + ``DIR/arrays.npz`` (compressed, numeric arrays only, no pickle).

:func:`save_trace` checks the trace, writes both files into a hidden temporary folder beside ``DIR``
and renames it to ``DIR``, so an interrupted save never leaves a half trace under the final name.
:func:`load_trace` reads with ``allow_pickle=False`` and checks the format and version, every array's
presence, dtype and shape, and that the offsets start at 0, never decrease and end at the row count,
raising :class:`TraceError` naming what is wrong. :func:`cached_trace` records a clip once per
(clip bytes, module names, frame limit, trace format) and reloads it afterwards; a re-timed
trace (``fps``) is the clip's own-rate trace with its timestamps re-timed (:func:`retimed`):
re-timing changes when frames arrive, not what the models see, so it is never recorded twice.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import tempfile
import zipfile
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from heedful import __version__
from heedful.bench.trace import DTYPES, TRACE_FORMAT, TRACE_VERSION, Trace, file_sha256, record_trace
from heedful.layouts import get_layout
from heedful.tracking.tracker import TrackerParams

logger = logging.getLogger(__name__)

META, ARRAYS = "meta.json", "arrays.npz"
# name -> shape; F frames, F1 = F + 1, N detections, M crops, T track rows, K keypoints
SHAPES: dict[str, tuple[str | int, ...]] = {
    "t": ("F",),
    "frame_index": ("F",),
    "det_offsets": ("F1",),
    "det_xyxy": ("N", 4),
    "det_score": ("N",),
    "det_class_id": ("N",),
    "det_class": ("N",),
    "det_ms": ("F",),
    "crop_offsets": ("F1",),
    "crop_xyxy": ("M", 4),
    "crop_track_id": ("M",),
    "pose_xy": ("M", "K", 2),
    "pose_conf": ("M", "K"),
    "crop_ms": ("M",),
    "track_offsets": ("F1",),
    "track_xyxy": ("T", 4),
    "track_id": ("T",),
    "track_class_id": ("T",),
    "track_class": ("T",),
    "track_score": ("T",),
    "track_observed": ("T",),
}
# name -> (dtype kind, shape): the dtypes record_trace writes, kinds checked on load
SCHEMA: dict[str, tuple[str, tuple[str | int, ...]]] = {
    name: (np.dtype(DTYPES.get(name, np.int64)).kind, shape) for name, shape in SHAPES.items()
}
_ROWS = {"det_offsets": "N", "crop_offsets": "M", "track_offsets": "T"}


class TraceError(ValueError):
    """A trace folder is missing, damaged, of another format version or inconsistent."""


def _check_meta(meta: Any, where: str) -> dict[str, Any]:
    if not isinstance(meta, dict) or meta.get("format") != TRACE_FORMAT:
        raise TraceError(f"{where}: not a heedful trace (meta.format is not {TRACE_FORMAT!r})")
    if meta.get("version") != TRACE_VERSION:
        raise TraceError(
            f"{where}: trace format version {meta.get('version')!r}, this heedful reads version "
            f"{TRACE_VERSION}: record the trace again"
        )
    frames = meta.get("frames")
    if not isinstance(frames, int) or frames < 1:
        raise TraceError(f"{where}: meta.frames must be a positive integer, got {frames!r}")
    names = meta.get("class_names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise TraceError(f"{where}: meta.class_names must be a list of strings")
    pose = meta.get("pose")
    if pose is not None:
        try:
            layout = get_layout(pose.get("layout"))
        except (AttributeError, ValueError) as exc:
            raise TraceError(f"{where}: meta.pose.layout: {exc}") from None
        if pose.get("keypoints") != layout.num_keypoints:
            raise TraceError(
                f"{where}: meta.pose.keypoints is {pose.get('keypoints')!r} but layout {layout.name!r} "
                f"has {layout.num_keypoints}"
            )
    return meta


def validate_trace(trace: Trace, where: str = "trace") -> None:
    """Raise :class:`TraceError` naming the first inconsistency of ``trace`` (see the module docstring)."""
    meta = _check_meta(trace.meta, where)
    f = meta["frames"]
    dims: dict[str, int] = {"F": f, "F1": f + 1, "K": (meta["pose"] or {}).get("keypoints", 0)}
    for name, rows in _ROWS.items():
        off = getattr(trace, name)
        if isinstance(off, np.ndarray) and off.ndim == 1 and len(off):
            dims[rows] = int(off[-1])
    for name in _ROWS:  # the offsets first, so that an error names them rather than a row array
        off = getattr(trace, name)
        if not isinstance(off, np.ndarray) or off.dtype.kind != "i" or off.shape != (f + 1,):
            got = f"{off.dtype} {off.shape}" if isinstance(off, np.ndarray) else type(off).__name__
            raise TraceError(
                f"{where}: {name} must be integer offsets of shape (frames + 1,) = ({f + 1},), got {got}"
            )
        if off[0] != 0:
            raise TraceError(f"{where}: {name}[0] is {off[0]}, expected 0")
        if np.any(np.diff(off) < 0):
            bad = int(np.argmax(np.diff(off) < 0))
            raise TraceError(f"{where}: {name} decreases at frame {bad} ({off[bad]} -> {off[bad + 1]})")
    for name, (kind, shape) in SCHEMA.items():
        a = getattr(trace, name)
        if not isinstance(a, np.ndarray) or a.dtype.kind != kind:
            got = a.dtype if isinstance(a, np.ndarray) else type(a).__name__
            raise TraceError(f"{where}: {name} must be a {_KINDS[kind]} array, got {got}")
        want = tuple(d if isinstance(d, int) else dims[d] for d in shape)
        if a.shape != want:
            text = ", ".join(str(d) for d in shape)
            raise TraceError(f"{where}: {name} has shape {a.shape}, expected ({text}) = {want}")
    if not np.all(np.isfinite(trace.t)) or np.any(np.diff(trace.t) <= 0):
        raise TraceError(f"{where}: t must be finite and strictly increasing")
    n_names = len(meta["class_names"])
    for name in ("det_class", "track_class"):
        a = getattr(trace, name)
        if len(a) and (a.min() < 0 or a.max() >= n_names):
            raise TraceError(f"{where}: {name} indexes outside meta.class_names ({n_names} names)")


_KINDS = {"f": "float", "i": "integer", "b": "bool"}


def save_trace(trace: Trace, directory: str | os.PathLike[str]) -> Path:
    """Write ``trace`` to ``directory`` (replacing a previous trace there), atomically; returns it.
    Anything else at that path (a file, a folder holding other files) is refused, never deleted."""
    final = Path(directory)
    validate_trace(trace, str(final))
    check_trace_folder(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    try:
        with open(tmp / ARRAYS, "wb") as f:
            np.savez_compressed(f, **{name: getattr(trace, name) for name in SCHEMA})
            f.flush()
            os.fsync(f.fileno())
        from heedful.io.sinks import write_json_atomic

        write_json_atomic(tmp / META, trace.meta)
        os.chmod(tmp, 0o777 & ~_umask())
        old = None
        if final.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".old", dir=final.parent))
            os.replace(final, old / final.name)
        os.replace(tmp, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def check_trace_folder(directory: str | os.PathLike[str], replace: bool = True) -> None:
    """What :func:`save_trace` may write to: nothing yet, or a trace folder (meta.json and
    arrays.npz, replaced only when ``replace``); anything else is refused, never deleted."""
    final = Path(directory)
    keep = "give a new folder (heedful never deletes what it did not write)"
    if final.exists() and not final.is_dir():
        raise TraceError(f"{final} is a file, not a trace folder: {keep}")
    if final.is_dir():
        held = sorted(p.name for p in final.iterdir())
        foreign = [name for name in held if name not in (META, ARRAYS)]
        if foreign:
            raise TraceError(
                f"{final} holds files that are not a trace's ({', '.join(foreign[:5])}): heedful replaces "
                f"only a trace folder (meta.json, arrays.npz); {keep}"
            )
        if held and not replace:
            raise TraceError(f"{final} holds a trace: pass --exist-ok to replace it, or give a new folder")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def load_trace(directory: str | os.PathLike[str]) -> Trace:
    """Read and check a trace saved by :func:`save_trace`; :class:`TraceError` says what is wrong."""
    folder = Path(directory)
    for name in (META, ARRAYS):
        if not (folder / name).is_file():
            raise TraceError(f"{folder}: no {name} (not a trace folder, or an unfinished save)")
    try:
        meta = json.loads((folder / META).read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise TraceError(f"{folder / META}: not valid JSON ({exc})") from None
    _check_meta(meta, str(folder))
    try:
        with np.load(folder / ARRAYS, allow_pickle=False) as npz:
            missing = [name for name in SCHEMA if name not in npz.files]
            if missing:
                raise TraceError(f"{folder / ARRAYS}: missing arrays {missing}")
            arrays = {name: npz[name] for name in SCHEMA}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        if isinstance(exc, TraceError):
            raise
        raise TraceError(f"{folder / ARRAYS}: damaged or not a numeric npz ({exc})") from None
    trace = Trace(meta=meta, **arrays)
    validate_trace(trace, str(folder))
    return trace


@lru_cache(maxsize=256)
def _sha256_cached(path: str, size: int, mtime_ns: int) -> str:
    return file_sha256(path)


def clip_sha256(path: str | os.PathLike[str]) -> str:
    """sha256 of a clip's bytes, remembered per (path, size, mtime) within the process."""
    st = os.stat(path)
    return _sha256_cached(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)


def trace_cache_key(
    clip_path: str | os.PathLike[str],
    detector_name: str,
    pose_name: str,
    fps: float | None,
    max_frames: int | None,
    extra: dict[str, Any] | None = None,
) -> str:
    """sha256 (hex) of the clip's bytes and the settings that decide its trace.

    The module *names* enter the key, not the model files: replacing a model file in place under the
    same name needs the cache cleared (or ``extra`` carrying something that identifies it).
    """
    settings = {
        "clip_sha256": clip_sha256(clip_path),
        "detector": detector_name,
        "pose": pose_name,
        "fps": None if fps is None else float(fps),
        "max_frames": max_frames,
        "format": TRACE_FORMAT,
        "version": TRACE_VERSION,
        "heedful_version": __version__,
        "tracker": repr(TrackerParams()),  # the always tracker's rules decide the trace's tracks and crops
        "extra": extra or {},
    }
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode("utf-8")).hexdigest()


def retimed(trace: Trace, fps: float) -> Trace:
    """``trace`` played at ``fps`` frames per second, re-timed as :class:`FrameSource` re-times a
    file: timestamps scaled by ``source_fps / fps`` (``index / fps`` when the clip's rate is
    unknown). Every module output and measured time is kept; the frames are the same frames.

    One approximation: the crops the pose model ran on came from a tracker stepped at the
    original rate, whose boxes after a detector update differ from a re-timed tracker's by a
    fraction of the Kalman gain's change (docs/benchmark.md)."""
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number of frames per second, got {fps}")
    source_fps = (trace.meta.get("clip") or {}).get("source_fps")
    if trace.meta.get("fps") is not None:
        raise ValueError(f"trace is already re-timed to {trace.meta['fps']} FPS; re-time its own-rate trace")
    if source_fps:
        t = trace.t * (float(source_fps) / fps)
    else:
        t = trace.frame_index.astype(np.float64) / fps
    meta = {**trace.meta, "fps": float(fps), "retimed": {"from_fps": source_fps, "to_fps": float(fps)}}
    return dataclasses.replace(trace, meta=meta, t=t)


def cached_trace(
    cache_dir: str | os.PathLike[str],
    clip: str | os.PathLike[str],
    detector_name: str = "auto",
    pose_name: str = "wholebody",
    fps: float | None = None,
    max_frames: int | None = None,
    models_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
) -> Trace:
    """The trace of ``clip`` under ``cache_dir/<stem>-<key[:16]>``: loaded when present and valid,
    else recorded (modules built from their registry names) and saved there."""
    from heedful.modules.registry import build_detector, build_pose
    from heedful.paths import models_dir as default_models_dir

    if fps is not None:
        own = cached_trace(cache_dir, clip, detector_name, pose_name, None, max_frames, models_dir, progress)
        return retimed(own, fps)
    folder_models = Path(models_dir) if models_dir else default_models_dir()
    extra = {"models_dir": None if folder_models is None else str(folder_models.resolve())}
    key = trace_cache_key(clip, detector_name, pose_name, fps, max_frames, extra)
    folder = Path(cache_dir) / f"{Path(clip).stem}-{key[:16]}"
    if folder.exists():
        try:
            trace = load_trace(folder)
            if trace.meta.get("settings", {}).get("cache_key") == key:
                return trace
            logger.warning("%s: cache key differs; recording the trace again", folder)
        except TraceError as exc:
            logger.warning("%s; recording the trace again", exc)
    detector = build_detector(detector_name, folder_models)
    pose = build_pose(pose_name)
    settings = {
        "detector": detector_name,
        "pose": pose_name,
        "max_frames": max_frames,
        "cache_key": key,
        **extra,
    }
    trace = record_trace(
        Path(clip), detector, pose, fps=fps, progress=progress, max_frames=max_frames, settings=settings
    )
    save_trace(trace, folder)
    return trace
