"""Outputs that survive a kill: per-frame JSONL, atomic file writes and the annotated video.

* :class:`JsonlWriter` appends one JSON object per line to ``DIR/frames.jsonl``; each line goes to the
  kernel in a single ``os.write`` on an ``O_APPEND`` descriptor, so a killed process leaves at most an
  unterminated last line, which :func:`read_jsonl` ignores (and a new writer trims on open).
* :func:`write_json_atomic` / :func:`write_bytes_atomic` write a temp file in the same folder, fsync it
  and ``os.replace`` it over the target: readers see the old or the new file, never a mix.
* :class:`VideoWriter` writes to a hidden ``.NAME.partial.EXT`` and renames it on :meth:`close`, so a
  half-written video never has the final name.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import logging
import math
import os
import tempfile
from collections.abc import Mapping
from fractions import Fraction
from pathlib import Path
from typing import Any

import cv2
import numpy as np

logger = logging.getLogger(__name__)


class JsonlError(ValueError):
    """A terminated JSONL line that is not a JSON object: the file was damaged or edited."""


def to_jsonable(obj: Any, where: str = "value") -> Any:
    """Plain JSON types from numpy scalars/arrays, tuples, sets, paths, enums and dataclasses.

    NaN and infinities become None (JSON null). Anything else raises TypeError naming where it is.
    """
    if obj is None or isinstance(obj, str | bool):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), where)
    if isinstance(obj, Mapping):
        out = {}
        for key, value in obj.items():
            if isinstance(key, np.generic):
                key = key.item()
            if not isinstance(key, str | int | float | bool) and key is not None:
                raise TypeError(f"{where}: cannot use a {type(key).__name__} as a JSON key ({key!r})")
            out[str(key)] = to_jsonable(value, f"{where}[{key!r}]")
        return out
    if isinstance(obj, list | tuple | set | frozenset):
        items = sorted(obj, key=repr) if isinstance(obj, set | frozenset) else obj
        return [to_jsonable(v, f"{where}[{i}]") for i, v in enumerate(items)]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, enum.Enum):
        return to_jsonable(obj.value, where)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
        return to_jsonable(fields, where)
    raise TypeError(f"{where}: cannot serialise a {type(obj).__name__} to JSON")


class _NotPlain(Exception):
    """Raised inside ``json.dumps`` for a value the C encoder cannot take as it is."""


def _plain(obj: Any) -> Any:
    """``json.dumps``'s ``default``: numpy scalars and arrays as plain values, anything else not plain."""
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.floating):
        return float(obj)  # a NaN raises in the encoder (allow_nan=False): the walk maps it to null
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise _NotPlain


def dumps(obj: Any, *, indent: int | None = None) -> str:
    """``json.dumps`` of :func:`to_jsonable` (strict: no NaN), compact unless ``indent`` is given.

    Plain data (dicts with string keys, lists, numbers, numpy scalars and arrays) goes straight to
    the C encoder; only what it refuses (NaN and infinities, numpy keys, paths, enums, sets,
    dataclasses, or an error to name) takes the Python walk. Same output, a few times faster on a
    frame record (a day at 30 FPS is 2.6 million of them). The one difference: a ``True`` /
    ``None`` dict key is written as JSON's ``"true"`` / ``"null"`` rather than ``"True"`` / ``"None"``.
    """
    separators = (",", ":") if indent is None else (",", ": ")
    options: dict[str, Any] = {"ensure_ascii": False, "indent": indent, "separators": separators}
    try:
        return json.dumps(obj, allow_nan=False, default=_plain, **options)
    except (_NotPlain, TypeError, ValueError):
        pass
    return json.dumps(to_jsonable(obj), allow_nan=False, **options)


class JsonlWriter:
    """Append-only JSON-lines writer for ``directory/name`` (default ``frames.jsonl``).

    On open, an unterminated last line left by a killed run is cut off (``dropped_bytes`` says how
    many bytes). ``fsync=True`` also syncs every line to disk (power loss); the default survives a
    killed process, since each line is handed to the kernel whole.
    """

    def __init__(self, directory: str | os.PathLike[str], name: str = "frames.jsonl", *, fsync: bool = False):
        self.path = Path(directory) / name
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fsync = fsync
        self._fd: int | None = os.open(
            self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o644
        )
        self.count = 0
        self.dropped_bytes = self._trim_partial_line()

    def _trim_partial_line(self) -> int:
        assert self._fd is not None
        size = os.fstat(self._fd).st_size
        if size == 0:
            return 0
        with open(self.path, "rb") as f:
            pos = size
            while pos > 0:
                start = max(0, pos - 65536)
                f.seek(start)
                chunk = f.read(pos - start)
                cut = chunk.rfind(b"\n")
                if cut >= 0:
                    pos = start + cut + 1
                    break
                pos = start
        if pos < size:
            os.ftruncate(self._fd, pos)
            logger.warning(
                "%s: removed an unterminated last line (%d bytes) left by an earlier run",
                self.path,
                size - pos,
            )
        return size - pos

    def write(self, record: Mapping[str, Any]) -> None:
        """Serialise ``record`` and append it as one line (raises TypeError before writing anything)."""
        if self._fd is None:
            raise ValueError(f"{self.path}: write() after close()")
        data = (dumps(record) + "\n").encode("utf-8")
        written = os.write(self._fd, data)
        while written < len(data):  # a short write only happens on a full disk or a signal
            written += os.write(self._fd, data[written:])
        if self._fsync:
            os.fsync(self._fd)
        self.count += 1

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> JsonlWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_jsonl(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """All whole records of a JSONL file; an unterminated last line (a killed writer) is ignored.

    Raises :class:`JsonlError` naming the file and line when a terminated line is not a JSON object.
    """
    lines = Path(path).read_bytes().split(b"\n")
    lines.pop()  # the bytes after the last newline: empty, or a partial record
    records = []
    for number, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw)
        except ValueError as exc:
            raise JsonlError(
                f"{path}:{number}: corrupted line, not valid JSON ({exc}): {raw[:80]!r}"
            ) from exc
        if not isinstance(record, dict):
            raise JsonlError(f"{path}:{number}: expected a JSON object, got {type(record).__name__}")
        records.append(record)
    return records


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` via a fsynced temp file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def write_json_atomic(path: str | os.PathLike[str], obj: Any, *, indent: int | None = 2) -> None:
    """Serialise ``obj`` (see :func:`to_jsonable`) first, then write it atomically; on a
    serialisation error nothing is written and any previous file stays as it was."""
    write_bytes_atomic(path, (dumps(obj, indent=indent) + "\n").encode("utf-8"))


class _H264:
    """H.264 (libx264, yuv420p, ``+faststart``: browsers play it) in an MP4, through PyAV."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]) -> None:
        import av  # a core dependency; an ImportError falls back to mp4v (VideoWriter._open)

        self._container = av.open(str(path), mode="w", format="mp4", options={"movflags": "+faststart"})
        try:
            stream = self._container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
            stream.width, stream.height = size
            stream.pix_fmt = "yuv420p"
            stream.options = {"crf": "23", "preset": "veryfast"}
        except Exception:
            self._container.close()
            raise
        self._stream = stream
        self._frame_type = av.VideoFrame

    def write_rgb(self, image: np.ndarray) -> None:
        frame = self._frame_type.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def release(self) -> None:
        for packet in self._stream.encode():  # flush the encoder
            self._container.mux(packet)
        self._container.close()


class _OpenCV:
    """OpenCV's writer (mp4v, MJPG), taking RGB."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int], fourcc: str) -> None:
        code = cv2.VideoWriter_fourcc(*fourcc)  # type: ignore[attr-defined]
        self._writer = cv2.VideoWriter(str(path), code, fps, size)
        if not self._writer.isOpened():
            self._writer.release()
            raise OSError(f"OpenCV could not open a {fourcc} writer for {path}")

    def write_rgb(self, image: np.ndarray) -> None:
        self._writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))

    def release(self) -> None:
        self._writer.release()


class VideoWriter:
    """Annotated-video writer taking RGB uint8 frames; ``size`` (w, h) or None to take the first frame's.

    ``.mp4`` is written as H.264 through PyAV (libx264, yuv420p, faststart: what browsers and
    Foxglove play); if that cannot be opened, with OpenCV's ``mp4v``, and then MJPG in ``.avi``
    (``codec``, ``path`` and ``note`` say which, and why; logged). Any other suffix but ``.avi``
    starts at ``mp4v``; ``.avi`` uses MJPG. H.264 and mp4v need even sizes: odd frames get one
    black row/column. The file is renamed into place on :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike[str], fps: float, size: tuple[int, int] | None = None):
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"VideoWriter fps must be positive, got {fps}")
        self.requested = Path(path)
        self.path = self.requested
        self.fps = float(fps)
        self.size: tuple[int, int] | None = None
        self.note: str | None = None
        self.codec: str | None = None
        self.frames = 0
        self._writer: Any = None
        self._tmp: Path | None = None
        self._pad = (0, 0)
        if size is not None:
            self._open((int(size[0]), int(size[1])))

    def _open(self, size: tuple[int, int]) -> None:
        w, h = size
        self.requested.parent.mkdir(parents=True, exist_ok=True)
        suffix = self.requested.suffix.lower()
        tries = [("MJPG", self.requested.with_suffix(".avi"))]
        if suffix != ".avi":
            tries.insert(0, ("mp4v", self.requested))
        if suffix == ".mp4":
            tries.insert(0, ("h264", self.requested))
        failed: list[str] = []
        for codec, final in tries:
            tmp = final.with_name(f".{final.stem}.partial{final.suffix}")
            pad = (w % 2, h % 2) if codec in ("h264", "mp4v") else (0, 0)
            padded = (w + pad[0], h + pad[1])
            try:
                writer: Any = (
                    _H264(tmp, self.fps, padded) if codec == "h264" else _OpenCV(tmp, self.fps, padded, codec)
                )
            except Exception as exc:  # a missing PyAV or encoder, a folder that refuses the file
                failed.append(f"{codec} ({type(exc).__name__}: {exc})")
                tmp.unlink(missing_ok=True)
                continue
            self._writer, self._tmp, self.path, self.size, self._pad = writer, tmp, final, size, pad
            self.codec = codec
            if failed:
                self.note = (
                    f"could not write {', '.join(failed)} for {self.requested}; writing {codec} to {final}"
                )
                logger.warning(self.note)
            return
        raise OSError(
            f"cannot open a video writer for {self.requested} (tried {'; '.join(failed)}); check the folder"
        )

    def write(self, image_rgb: np.ndarray) -> None:
        image = np.asarray(image_rgb)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"VideoWriter takes RGB uint8 (H, W, 3) frames, got {image.dtype} {image.shape}")
        if self._writer is None:
            if self._tmp is not None:
                raise ValueError(f"{self.path}: write() after close()")
            self._open((image.shape[1], image.shape[0]))
        if (image.shape[1], image.shape[0]) != self.size:
            raise ValueError(
                f"{self.path}: frame size {image.shape[1]}x{image.shape[0]} differs from the video's "
                f"{self.size[0]}x{self.size[1]}; create the writer with the final (annotated) size"  # type: ignore[index]
            )
        if self._pad != (0, 0):
            image = cv2.copyMakeBorder(
                image, 0, self._pad[1], 0, self._pad[0], cv2.BORDER_CONSTANT, value=(0, 0, 0)
            )
        self._writer.write_rgb(image)
        self.frames += 1

    def close(self) -> Path | None:
        """Finish the file and give it its final name; returns that path (None if no frame was written)."""
        if self._writer is None:
            return self.path if self.frames else None
        self._writer.release()
        self._writer = None
        assert self._tmp is not None
        if self.frames == 0:
            self._tmp.unlink(missing_ok=True)
            logger.warning("%s: no frames written; no video file made", self.path)
            return None
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Stop and delete the partial file (the final name is never created)."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
