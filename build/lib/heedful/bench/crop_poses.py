"""Real pose outputs in replay: the pose model run on the crop the policy actually passes.

A policy that skips the detector holds predicted boxes that drift from the person; a pose run
there gets what the model returns on that drifted crop, not the ``always`` trace's pose. So in
replay a pose run goes to the real (deterministic: static-image mode) pose model, on the frame's
image and the policy's box, and its cost is charged from the cost profile, never the wall clock.

Each box is *snapped* before the model sees it: its width and height to a geometric grid of ratio
``1 + step`` and its centre to a grid of ``step`` times the snapped size (default ``step`` 0.05:
the model sees a box whose size is within a factor 1.025 of the policy's and whose centre is within 2.6 % of its size of the policy's; measured on 16 crops of one-by-one-person, the pose on a box moved by 1.25, 2.5 and 5 % of its size per coordinate keeps a mean OKS of 0.995, 0.991 and 0.986 with the unmoved one). The model's outputs
on snapped boxes are kept in a persistent SQLite cache keyed by (frame, snapped box) under the
bench's cache folder, one file per clip content, pose module and step, so that policies, seeds,
rates (a re-timed trace shows the same frames) and later runs share them.
"""

from __future__ import annotations

import hashlib
import json
import math
import sqlite3
from collections.abc import Callable
from pathlib import Path

import numpy as np

from heedful.bench.trace import Trace
from heedful.bench.trace_modules import TracePose
from heedful.modules.base import PoseModule

SNAP_STEP = 0.05


def snap_box(box: np.ndarray, step: float = SNAP_STEP) -> tuple[tuple[int, int, int, int], np.ndarray]:
    """``(key, snapped xyxy)`` of ``box``: sizes on a geometric grid, centre on a grid of ``step``
    times the snapped size (module docstring). A box of size < 1 px is snapped as 1 px."""
    x1, y1, x2, y2 = (float(v) for v in np.asarray(box, np.float64).reshape(4))
    w, h = max(x2 - x1, 1.0), max(y2 - y1, 1.0)
    g = math.log1p(step)
    kw, kh = round(math.log(w) / g), round(math.log(h) / g)
    ws, hs = math.exp(kw * g), math.exp(kh * g)
    kx, ky = round((x1 + x2) / 2.0 / (step * ws)), round((y1 + y2) / 2.0 / (step * hs))
    cx, cy = kx * step * ws, ky * step * hs
    return (kw, kh, kx, ky), np.array([cx - ws / 2.0, cy - hs / 2.0, cx + ws / 2.0, cy + hs / 2.0])


class CropPoseCache:
    """Pose outputs ``(xy (K, 2) float32, conf (K,) float32)`` by (frame, snap key), in SQLite."""

    def __init__(self, path: str | Path, keypoints: int) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.k = keypoints
        # benches and a bench's workers share the file: write-ahead logging lets readers go on
        # while one writes, and each output is committed as it is stored, so that no writer holds
        # the lock for longer than one insert (heedful.bench.pool)
        self._db = sqlite3.connect(str(self.path), timeout=120.0)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS poses (frame INTEGER, kw INTEGER, kh INTEGER, kx INTEGER, "
            "ky INTEGER, xy BLOB, conf BLOB, PRIMARY KEY (frame, kw, kh, kx, ky))"
        )
        self._db.commit()
        self.hits = self.misses = 0

    def get(self, frame: int, key: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray] | None:
        row = self._db.execute(
            "SELECT xy, conf FROM poses WHERE frame=? AND kw=? AND kh=? AND kx=? AND ky=?", (frame, *key)
        ).fetchone()
        if row is None:
            self.misses += 1
            return None
        self.hits += 1
        xy = np.frombuffer(row[0], dtype=np.float32).reshape(self.k, 2)
        return xy.astype(np.float64), np.frombuffer(row[1], dtype=np.float32).astype(np.float64)

    def put(self, frame: int, key: tuple[int, int, int, int], xy: np.ndarray, conf: np.ndarray) -> None:
        self._db.execute(
            "INSERT OR REPLACE INTO poses VALUES (?, ?, ?, ?, ?, ?, ?)",
            (frame, *key, np.asarray(xy, np.float32).tobytes(), np.asarray(conf, np.float32).tobytes()),
        )
        self._db.commit()

    def commit(self) -> None:
        self._db.commit()

    def close(self) -> None:
        self._db.commit()
        self._db.close()


def cache_path(cache_dir: str | Path, trace: Trace, pose_name: str, step: float = SNAP_STEP) -> Path:
    """The cache file of ``trace``'s clip (by content) for ``pose_name`` and ``step``."""
    clip = trace.meta.get("clip") or {}
    layout = (trace.meta.get("pose") or {}).get("layout")
    ident = {"clip": clip.get("sha256"), "pose": pose_name, "step": step, "layout": layout}
    key = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]
    stem = Path(str(clip.get("path") or clip.get("name") or "frames")).stem
    return Path(cache_dir) / f"{stem}-poses-{key}.sqlite"


class ModelPose(TracePose):
    """A pose module for replay: the real model's output on each snapped crop (module docstring),
    from the cache or, on a miss, from ``model`` (built by ``factory`` on first need). Its cost is
    fixed: ``cost_ms`` per crop, the profile's (or the trace's median crop time). The trace's own
    poses are not used (only its layout, costs and clip)."""

    def __init__(
        self,
        trace: Trace,
        factory: Callable[[], PoseModule],
        cache: CropPoseCache,
        cost_ms: float | None = None,
        step: float = SNAP_STEP,
        model: PoseModule | None = None,
    ) -> None:
        super().__init__(trace, cost_ms=cost_ms)
        self.factory = factory
        self.cache = cache
        self.step = step
        self.model: PoseModule | None = model  # an already built model to reuse
        self.backend = f"model:{(trace.meta.get('pose') or {}).get('backend', 'pose')}"

    def run_ms(self, index: int, boxes: np.ndarray) -> float:
        """The charged time of a run on ``boxes``: the fixed cost per crop."""
        return float(self.cost.prior_ms * len(np.asarray(boxes).reshape(-1, 4)))

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key, snapped = snap_box(box, self.step)
        found = self.cache.get(self._k, key)
        if found is not None:
            return found
        if self.model is None:
            self.model = self.factory()
            if self.model.layout.name != self.layout.name:
                raise ValueError(
                    f"the pose model gives layout {self.model.layout.name!r}, the trace {self.layout.name!r}"
                )
        xy, conf = self.model._estimate_one(image, snapped)
        # stored and returned as float32, so that a first run and a cached one give the same bits
        xy32 = np.asarray(xy, np.float32)
        conf32 = np.clip(np.asarray(conf, np.float32), 0.0, 1.0)
        self.cache.put(self._k, key, xy32, conf32)
        return xy32.astype(np.float64), conf32.astype(np.float64)
