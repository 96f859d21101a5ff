"""The frame-source base: timestamp repair, re-timing, pacing and image normalisation.

See :mod:`heedful.io.sources` for the behaviour (documented there, where sources are opened).
:class:`ArraySource` feeds frames from memory through the same path, for tests and synthetic scenes.
"""

from __future__ import annotations

import math
import re
import statistics
import time
from collections.abc import Iterable, Iterator
from typing import Any

import cv2
import numpy as np

from heedful.types import Frame

MAX_RECORDS = 1000
RESET_S = 1.0  # a raw clock this far behind the timeline, then advancing, is a reset
_URL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*://")


class SourceError(Exception):
    """A source cannot be opened or read; the message names the source and suggests a fix."""


def _sane_fps(value: float | None) -> float | None:
    return float(value) if value is not None and math.isfinite(value) and 0 < value < 1000 else None


def to_rgb_uint8(image: np.ndarray, *, bgr: bool) -> tuple[np.ndarray, list[str]]:
    """Convert grey / 4-channel / uint16 / float images to RGB uint8; returns (image, conversion kinds)."""
    image = np.asarray(image)
    kinds: list[str] = []
    if image.dtype == np.uint16:
        image, kinds = (image >> 8).astype(np.uint8), kinds + ["uint16"]
    elif np.issubdtype(image.dtype, np.floating):
        scale = 255.0 if image.size and np.nanmax(image) <= 1.0 else 1.0
        image = np.clip(np.nan_to_num(image) * scale, 0, 255).astype(np.uint8)
        kinds.append(f"float{'*255' if scale > 1 else ''}")
    elif image.dtype != np.uint8:
        image, kinds = np.clip(image, 0, 255).astype(np.uint8), kinds + [f"dtype {image.dtype}"]
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_GRAY2RGB), kinds + ["grey"]
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise SourceError(
            f"cannot use an image of shape {image.shape}: expected (H, W), (H, W, 3) or (H, W, 4)"
        )
    if image.shape[2] == 4:
        kinds.append("alpha dropped")
        if not bgr:
            return np.ascontiguousarray(image[:, :, :3]), kinds
        return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGRA2RGB), kinds
    if bgr:
        return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2RGB), kinds
    return np.ascontiguousarray(image), kinds


class FrameSource:
    """Iterator of :class:`Frame` (single pass); a context manager. Subclasses implement ``_read``.

    ``_read()`` returns ``(raw_t_seconds or None, image)`` or None at the end of the stream.
    """

    _bgr = True

    def __init__(
        self,
        name: str,
        *,
        fps: float | None = None,
        realtime: bool = False,
        source_id: str | None = None,
        nominal_fps: float | None = None,
        frame_count: int | None = None,
        live: bool = False,
    ) -> None:
        if fps is not None and not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number of frames per second, got {fps}")
        self.name = name
        self.source_id = "0" if source_id is None else str(source_id)
        self.target_fps = fps
        self.realtime = realtime and not live
        self.live = live
        self._fps = _sane_fps(nominal_fps)
        self._frame_count = frame_count if frame_count and frame_count > 0 else None
        self._size: tuple[int, int] | None = None
        self.repairs: list[dict[str, Any]] = []
        self.repair_count = 0
        self.conversions: list[dict[str, Any]] = []
        self._kinds_seen: set[str] = set()
        self.truncated = False
        self.last_index = -1
        self.clock = "source"
        self._closed = False
        self._prev_raw: float | None = None
        self._prev_t: float | None = None
        self._offset: float | None = None
        self._steps: list[float] = []
        self._wall_start: float | None = None

    # --- properties -------------------------------------------------------------------------
    @property
    def fps(self) -> float | None:
        """Nominal frame rate from the container (None when unknown); not changed by ``fps=``."""
        return self._fps

    @property
    def frame_count(self) -> int | None:
        return self._frame_count

    @property
    def width(self) -> int | None:
        return self._size[0] if self._size else None

    @property
    def height(self) -> int | None:
        return self._size[1] if self._size else None

    # --- iteration --------------------------------------------------------------------------
    def _read(self) -> tuple[float | None, np.ndarray] | None:
        raise NotImplementedError

    def _release(self) -> None:
        pass

    def __iter__(self) -> Iterator[Frame]:
        return self

    def __next__(self) -> Frame:
        if self._closed:
            raise StopIteration
        item = self._read()
        if item is None:
            self.close()
            raise StopIteration
        raw_t, image = item
        index = self.last_index + 1
        image = self._normalise(index, image)
        t = self._retime(index, self._repair(index, raw_t))
        if self.realtime:
            now = time.monotonic()
            if self._wall_start is None:
                self._wall_start = now - t
            delay = self._wall_start + t - now
            if delay > 0:
                time.sleep(delay)
        self.last_index = index
        return Frame(index=index, t=t, image=image, source_id=self.source_id)

    def _normalise(self, index: int, image: np.ndarray) -> np.ndarray:
        image, kinds = to_rgb_uint8(image, bgr=self._bgr)
        for kind in kinds:
            if kind not in self._kinds_seen:
                self._kinds_seen.add(kind)
                self._note({"index": index, "kind": kind, "shape": list(np.shape(image))})
        size = (int(image.shape[1]), int(image.shape[0]))
        if self._size is not None and size != self._size and self.last_index >= 0:
            self._note({"index": index, "kind": "size change", "from": list(self._size), "to": list(size)})
        self._size = size
        return image

    def _note(self, record: dict[str, Any]) -> None:
        if len(self.conversions) < 100:
            self.conversions.append(record)

    def _period(self) -> float:
        if self._fps:
            return 1.0 / self._fps
        if self._steps:
            return float(statistics.median(self._steps[-100:]))
        return 1.0 / 30.0

    def _repair(self, index: int, raw: float | None) -> float:
        """Source time (s) of frame ``index`` from its raw timestamp; see :mod:`heedful.io.sources`."""
        r = float(raw) if raw is not None else math.nan
        valid = math.isfinite(r) and (r > 0 or (r == 0 and index == 0))
        if self._prev_t is None:
            self._offset = r if valid else 0.0
            self._prev_raw, self._prev_t = (r if valid else None), 0.0
            return 0.0
        prev_t, prev_raw, offset = self._prev_t, self._prev_raw, float(self._offset or 0.0)
        reason = None
        if valid and r - offset > prev_t:
            t = r - offset
        elif valid and prev_raw is not None and r > prev_raw and prev_t - (r - offset) > RESET_S:
            t = prev_t + (r - prev_raw)
            self._offset = r - t
            reason = "clock reset: re-based on the raw clock"
        else:
            t = prev_t + self._period()
            reason = "missing" if not valid else ("repeated" if r == prev_raw else "backward")
        if reason is not None:
            self.repair_count += 1
            if len(self.repairs) < MAX_RECORDS:
                self.repairs.append({"index": index, "raw_t": raw, "repaired_t": t, "reason": reason})
        if reason is None or reason.startswith("clock reset"):
            self._steps.append(t - prev_t)
            if len(self._steps) > 200:
                del self._steps[:100]
        self._prev_raw, self._prev_t = (r if valid else prev_raw), t
        return t

    def _retime(self, index: int, t: float) -> float:
        if self.target_fps is None:
            return t
        if self._fps:
            return t * (self._fps / self.target_fps)
        return index / self.target_fps

    # --- lifetime ---------------------------------------------------------------------------
    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._release()

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, fps={self.fps}, frames={self.frame_count})"


class ArraySource(FrameSource):
    """Frames from memory: an iterable of images (then ``source_fps`` is required) or ``(t, image)`` pairs.

    Images are RGB (``bgr=True`` if they are BGR); they pass through the same normalisation, timestamp
    repair, re-timing (``fps``) and pacing (``realtime``) as a file.
    """

    def __init__(
        self,
        frames: Iterable[np.ndarray] | Iterable[tuple[float, np.ndarray]],
        source_fps: float | None = None,
        *,
        fps: float | None = None,
        realtime: bool = False,
        source_id: str | None = None,
        name: str = "array",
        bgr: bool = False,
    ) -> None:
        count = len(frames) if hasattr(frames, "__len__") else None  # type: ignore[arg-type]
        super().__init__(
            name, fps=fps, realtime=realtime, source_id=source_id, nominal_fps=source_fps, frame_count=count
        )
        self._it = iter(frames)
        self._bgr = bgr
        self._n = 0

    def _read(self) -> tuple[float | None, np.ndarray] | None:
        try:
            item = next(self._it)
        except StopIteration:
            return None
        self._n += 1
        if isinstance(item, tuple):
            t, image = item
            return (None if t is None else float(t)), image
        if self._fps is None:
            raise ValueError(
                "ArraySource got bare images without source_fps: pass source_fps or (t, image) pairs"
            )
        return (self._n - 1) / self._fps, np.asarray(item)
