"""The module protocol: anything with a name, a cost estimate in ms and a call.

Two kinds of module are scheduled: a *detector* (frame -> :class:`Detections`) and a *pose*
module (frame + person boxes -> :class:`Poses`, one run per crop). Every module times its own
runs (the first ``warmup`` runs are excluded) and keeps a running cost estimate in ms that the
rewards use. The paper's two modules are named exactly ``detector`` and ``pose`` whatever
backend serves them; the backend is recorded beside.

The live runtime (:mod:`heedful.runtime.live`) calls each module from its own worker thread. A
backend whose inference holds the GIL (pure Python) sets ``releases_gil = False`` and returns from
:meth:`spawn_factory` a picklable callable that builds a twin of it; it then runs in a child
process instead (:class:`heedful.runtime.workers.RemoteModule`).
"""

from __future__ import annotations

import statistics
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from heedful.layouts import KeypointLayout
from heedful.types import Detections, Frame, Poses


class MissingDependencyError(ImportError):
    """An optional backend is not installed; the message gives the exact command to fix it."""


def require(module: str, extra: str, command: str | None = None) -> None:
    """Import ``module`` or raise a :class:`MissingDependencyError` naming the pip extra.

    ``command`` replaces the default ``pip install 'heedful[EXTRA]'`` in the message, for extras
    that a plain pip install cannot set up (``bash scripts/install-extras.sh yolo``).
    """
    import importlib

    try:
        importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        fix = command or f"pip install 'heedful[{extra}]'"
        raise MissingDependencyError(f"this backend needs the '{module}' package: {fix}") from exc


@dataclass
class CostEstimate:
    """Running estimate of a module's inference time in ms: the median of the last ``window``
    measured runs, the first ``warmup`` runs excluded (they include lazy initialisation).

    ``prior_ms`` is used until the first counted measurement, and always when ``fixed`` (simulated
    or profiled costs). A median, not a mean: one run slowed by a busy machine must not make the
    module look expensive, since an expensive-looking module runs less and so corrects it less.
    """

    prior_ms: float
    window: int = 15
    warmup: int = 2
    fixed: bool = False
    count: int = 0
    seen: int = 0

    def __post_init__(self) -> None:
        if not (self.prior_ms > 0 and np.isfinite(self.prior_ms)):
            raise ValueError(f"CostEstimate.prior_ms must be a positive number of ms, got {self.prior_ms}")
        if self.window < 1:
            raise ValueError(f"CostEstimate.window must be >= 1, got {self.window}")
        self._recent: deque[float] = deque(maxlen=self.window)
        self._all: deque[float] = deque(maxlen=1000)

    @property
    def ms(self) -> float:
        if self.fixed or not self._recent:
            return self.prior_ms
        # a snapshot (a worker thread may append); statistics.median: np.median's value, cheaper
        return float(statistics.median(tuple(self._recent)))

    def observe(self, ms: float) -> None:
        self.seen += 1
        if self.seen <= self.warmup or not np.isfinite(ms) or ms < 0:
            return
        self._recent.append(ms)
        self._all.append(ms)
        self.count += 1

    @property
    def recent(self) -> list[float]:
        """Up to the last 1000 counted measurements (ms)."""
        return list(self._all)


def mediapipe_files(*names: str) -> tuple[Path, ...]:
    """The model files a MediaPipe solution loads, under the installed package's ``modules/``
    (e.g. ``pose_landmark/pose_landmark_full.tflite``), for provenance."""
    import mediapipe

    root = Path(mediapipe.__file__).parent / "modules"
    return tuple(root / name for name in names)


class DetectorModule(ABC):
    """Frame -> detections. Subclasses implement :meth:`_detect` on an RGB uint8 image."""

    kind = "detector"
    name = "detector"
    backend = "abstract"
    releases_gil = True  # onnxruntime, MediaPipe, torch: inference runs without the GIL
    # the model files the module runs (hashed into summary.json's provenance)
    model_files: tuple[Path, ...] = ()
    device = "cpu"  # the accelerator it runs on (heedful.modules.accel)
    device_note = ""  # why it is not on the one asked for, if it is not
    choice_note = ""  # why this detector, when it was not the one named (``auto``'s fallback)

    def spawn_factory(self) -> Callable[[], DetectorModule] | None:
        """A picklable callable building a twin of this module in a child process (or None)."""
        return None

    def __init__(self, prior_ms: float = 20.0, warmup: int = 2) -> None:
        self.cost = CostEstimate(prior_ms=prior_ms, warmup=warmup)
        self.last_ms = float("nan")

    @property
    def cost_ms(self) -> float:
        return self.cost.ms

    @abstractmethod
    def _detect(self, image: np.ndarray) -> Detections: ...

    def __call__(self, frame: Frame) -> Detections:
        start = time.perf_counter()
        out = self._detect(frame.image)
        self.last_ms = (time.perf_counter() - start) * 1000.0
        self.cost.observe(self.last_ms)
        return out


class PoseModule(ABC):
    """Frame + person boxes -> poses, one model run per crop.

    ``cost`` estimates the time of one crop; the cost of a run on ``m`` people is ``m`` times it.
    ``last_crop_ms`` holds the measured time of each crop of the last call.
    """

    kind = "pose"
    name = "pose"
    backend = "abstract"
    layout: KeypointLayout
    releases_gil = True
    model_files: tuple[Path, ...] = ()  # the model files the module runs (provenance)
    device = "cpu"  # the accelerator it runs on (MediaPipe's solutions: always the CPU)
    device_note = ""

    def spawn_factory(self) -> Callable[[], PoseModule] | None:
        """A picklable callable building a twin of this module in a child process (or None)."""
        return None

    def __init__(self, prior_ms: float = 40.0, warmup: int = 2) -> None:
        self.cost = CostEstimate(prior_ms=prior_ms, warmup=warmup)
        self.last_crop_ms: list[float] = []

    @property
    def cost_ms(self) -> float:
        """Estimated cost of one crop in ms."""
        return self.cost.ms

    @abstractmethod
    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints of the person in ``box`` (xyxy): ``xy`` (k, 2) in image pixels, confidence (k,)."""

    def __call__(self, frame: Frame, boxes: np.ndarray, track_ids: np.ndarray | None = None) -> Poses:
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        k = self.layout.num_keypoints
        xy = np.zeros((len(boxes), k, 2))
        conf = np.zeros((len(boxes), k))
        self.last_crop_ms = []
        for i, box in enumerate(boxes):
            start = time.perf_counter()
            xy[i], conf[i] = self._estimate_one(frame.image, box)
            ms = (time.perf_counter() - start) * 1000.0
            self.last_crop_ms.append(ms)
            self.cost.observe(ms)
        ids = np.full(len(boxes), -1) if track_ids is None else np.asarray(track_ids)
        return Poses(xy, np.clip(conf, 0.0, 1.0), self.layout, box=boxes, track_id=ids)
