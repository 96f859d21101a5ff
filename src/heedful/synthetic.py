"""Synthetic scenes whose truth is known, and deterministic modules that report that truth.

A :class:`SyntheticScene` draws checkerboard-textured rectangles (objects and people) moving at
constant velocity over a fixed textured background; :class:`TruthDetector` returns the true boxes of the
frame it is given and :class:`TruthPose` keypoints at fixed places in each person's true box.
They drive the tests of the scheduling loop without any model, and let users check their own
configuration on scenes where the right answer is known. :class:`SlowTruthDetector` and
:class:`SlowTruthPose` take a known time per run (per crop), for the live runtime's tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache, partial

import numpy as np

from heedful.layouts import COCO17, KeypointLayout
from heedful.modules.base import DetectorModule, PoseModule
from heedful.types import Detections, Frame, box_iou


@dataclass
class Actor:
    """A rectangle of ``size`` (w, h) px whose top-left is at ``start`` (px) at ``t_in`` and moves
    at ``velocity`` (px/s), plus ``path(s)`` px (``s`` seconds since ``t_in``: a motion that is not
    at constant velocity, as people's is); present from ``t_in`` to ``t_out`` seconds."""

    class_name: str
    start: tuple[float, float]
    size: tuple[float, float]
    velocity: tuple[float, float] = (0.0, 0.0)
    t_in: float = 0.0
    t_out: float = float("inf")
    color: tuple[int, int, int] = (200, 60, 60)
    class_id: int = 0
    path: Callable[[float], tuple[float, float]] | None = None

    def box(self, t: float) -> np.ndarray | None:
        if not self.t_in <= t < self.t_out:
            return None
        x = self.start[0] + self.velocity[0] * (t - self.t_in)
        y = self.start[1] + self.velocity[1] * (t - self.t_in)
        if self.path is not None:
            dx, dy = self.path(t - self.t_in)
            x, y = x + dx, y + dy
        return np.array([x, y, x + self.size[0], y + self.size[1]])


@dataclass
class SyntheticScene:
    width: int = 640
    height: int = 480
    fps: float = 30.0
    actors: list[Actor] = field(default_factory=list)
    seed: int = 0

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        base = rng.integers(60, 120, size=(self.height // 8 + 1, self.width // 8 + 1, 3), dtype=np.uint8)
        self.background = np.kron(base, np.ones((8, 8, 1), dtype=np.uint8))[: self.height, : self.width]

    def truth(self, t: float) -> Detections:
        boxes, ids, names = [], [], []
        for a in self.actors:
            b = a.box(t)
            if b is None:
                continue
            clipped = np.clip(b, [0, 0, 0, 0], [self.width, self.height, self.width, self.height])
            if clipped[2] - clipped[0] < 2 or clipped[3] - clipped[1] < 2:
                continue
            boxes.append(clipped)
            ids.append(a.class_id)
            names.append(a.class_name)
        if not boxes:
            return Detections.empty()
        return Detections(
            np.array(boxes), np.full(len(boxes), 0.9), np.array(ids), np.array(names, dtype=object)
        )

    def render(self, t: float) -> np.ndarray:
        image = self.background.copy()
        for a in self.actors:
            b = a.box(t)
            if b is None:
                continue
            bx, by, bx2, by2 = np.round(b).astype(int)
            x1, y1, x2, y2 = np.clip([bx, by, bx2, by2], 0, [self.width, self.height] * 2)
            if x2 <= x1 or y2 <= y1:
                continue
            # a checkerboard anchored to the actor, so that motion in any direction changes the
            # pixels inside its patch (frame differencing) while a still actor changes none
            cells = _checker(by2 - by, bx2 - bx)[y1 - by : y2 - by, x1 - bx : x2 - bx]
            color = np.array(a.color, dtype=np.uint8)
            image[y1:y2, x1:x2] = np.where(cells[..., None], _contrast(color), color)
        return image

    def frames(self, duration_s: float) -> Iterator[Frame]:
        for i in range(int(round(duration_s * self.fps))):
            t = i / self.fps
            yield Frame(i, t, self.render(t), "synthetic")


CHECKER_PX = 8  # side of the cells of an actor's checkerboard texture


@lru_cache(maxsize=256)
def _checker(h: int, w: int) -> np.ndarray:
    yy, xx = np.indices((max(h, 0), max(w, 0)))
    return ((yy // CHECKER_PX + xx // CHECKER_PX) % 2).astype(bool)


def _contrast(color: np.ndarray) -> np.ndarray:
    """The texture's second colour: darker for a light colour, lighter for a dark one, so that the
    cells differ by well over the default change threshold (zeta = 25 grey levels) in luminance."""
    luma = float(np.dot([0.299, 0.587, 0.114], color))
    if luma >= 100:
        return (color // 3).astype(np.uint8)
    return (255 - (255 - color.astype(int)) // 3).astype(np.uint8)


class TruthDetector(DetectorModule):
    """Returns the scene's true boxes at the frame's timestamp."""

    backend = "synthetic:truth"

    def __init__(self, scene: SyntheticScene, prior_ms: float = 20.0) -> None:
        super().__init__(prior_ms=prior_ms, warmup=0)
        self.cost.fixed = True
        self.scene = scene
        self.calls = 0
        self._t = 0.0

    def __call__(self, frame: Frame) -> Detections:
        self._t = frame.t
        self.calls += 1
        return super().__call__(frame)

    def _detect(self, image: np.ndarray) -> Detections:
        return self.scene.truth(self._t)


class TruthPose(PoseModule):
    """Keypoints at fixed relative places of the true box that best matches each crop."""

    backend = "synthetic:truth"

    def __init__(
        self, scene: SyntheticScene, layout: KeypointLayout = COCO17, prior_ms: float = 40.0
    ) -> None:
        super().__init__(prior_ms=prior_ms, warmup=0)
        self.cost.fixed = True
        self.scene = scene
        self.layout = layout
        rng = np.random.default_rng(1)
        self._rel = rng.uniform(0.1, 0.9, size=(layout.num_keypoints, 2))
        self.crops = 0
        self._t = 0.0

    def __call__(self, frame: Frame, boxes: np.ndarray, track_ids: np.ndarray | None = None):  # type: ignore[no-untyped-def]
        self._t = frame.t
        return super().__call__(frame, boxes, track_ids)

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.crops += 1
        truth = self.scene.truth(self._t)
        people = truth[truth.class_name == "person"]
        k = self.layout.num_keypoints
        if not len(people):
            return np.zeros((k, 2)), np.zeros(k)
        best = people.xyxy[int(np.argmax(box_iou(box[None], people.xyxy)[0]))]
        xy = best[:2] + self._rel * (best[2:] - best[:2])
        return xy, np.full(k, 0.9)


def _busy(ms: float, spin: bool) -> None:
    """Take ``ms``: sleeping (the GIL is free, like a model's inference) or spinning in Python (held)."""
    if ms <= 0:
        return
    if not spin:
        time.sleep(ms / 1000.0)
        return
    end = time.perf_counter() + ms / 1000.0
    while time.perf_counter() < end:
        pass


class SlowTruthDetector(TruthDetector):
    """A :class:`TruthDetector` that takes ``delay_ms`` per run: a module whose delay is known, for
    the live runtime's tests. ``spin=True`` holds the GIL meanwhile (``releases_gil = False``: the
    live runtime runs it in a child process, built by :meth:`spawn_factory`)."""

    def __init__(self, scene: SyntheticScene, delay_ms: float, spin: bool = False) -> None:
        super().__init__(scene, prior_ms=max(delay_ms, 1e-3))
        self.delay_ms, self.spin = delay_ms, spin
        self.releases_gil = not spin

    def spawn_factory(self) -> Callable[[], DetectorModule] | None:
        return partial(SlowTruthDetector, self.scene, self.delay_ms, self.spin) if self.spin else None

    def _detect(self, image: np.ndarray) -> Detections:
        _busy(self.delay_ms, self.spin)
        return super()._detect(image)


class SlowTruthPose(TruthPose):
    """A :class:`TruthPose` that takes ``delay_ms`` per crop (sleeping, or spinning with ``spin``)."""

    def __init__(self, scene: SyntheticScene, delay_ms: float, spin: bool = False) -> None:
        super().__init__(scene, prior_ms=max(delay_ms, 1e-3))
        self.delay_ms, self.spin = delay_ms, spin
        self.releases_gil = not spin

    def spawn_factory(self) -> Callable[[], PoseModule] | None:
        return partial(SlowTruthPose, self.scene, self.delay_ms, self.spin) if self.spin else None

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _busy(self.delay_ms, self.spin)
        return super()._estimate_one(image, box)
