"""What the live runtime records: per frame a :class:`LiveFrame` (the simulator's fields plus wall
times), per run :class:`LiveStats` (frames received / processed / dropped, end-to-end latency, CPU,
and per module its runs, measured inference time and share of the run's wall time it was busy).

Per-frame and per-run figures are kept as a :class:`Sample` (bounded memory), not a list: a robot's
run lasts days, and a list of every frame's latency grows without end (the soak test,
tests/test_soak.py, measures the memory of a one-hour stream)."""

from __future__ import annotations

import random
import resource
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from heedful.runtime.replay import SimFrame


@dataclass
class LiveFrame(SimFrame):
    """A processed frame (the simulator's fields, so ``bench.metrics`` scores it) plus its wall times."""

    arrival: float = 0.0  # runner clock
    ready: float = 0.0
    latency_ms: float = 0.0
    dropped_before: int = 0  # frames dropped since the previous processed frame
    wall0: float = 0.0  # epoch seconds at runner clock 0
    module_ms: dict[str, float] = field(default_factory=dict)  # measured, of the results fused here
    arrived_from: dict[str, int] = field(default_factory=dict)  # module -> frame its fused result came from
    image: np.ndarray | None = field(default=None, repr=False)  # the frame's image (set to None when used)

    def to_dict(self, log: str = "full") -> dict[str, Any]:
        """The frames.jsonl line: the pipeline's record (``log``: FrameRecord.to_dict) plus the
        live fields."""
        data = self.record.to_dict(log)
        data.update(
            ran=list(self.started),
            arrived=list(self.arrived),
            arrived_from=dict(self.arrived_from),
            module_ms={k: round(v, 3) for k, v in self.module_ms.items()},
            arrival_wall=round(self.wall0 + self.arrival, 6),
            ready_wall=round(self.wall0 + self.ready, 6),
            latency_ms=round(self.latency_ms, 3),
            age_ms={k: round(v, 3) for k, v in self.age_ms.items()},
            dropped_before=self.dropped_before,
        )
        return data


class Sample:
    """A stream of numbers in bounded memory: exact count, total and mean; percentiles from a
    uniform random sample of at most ``capacity`` values (every value until then, so short runs are
    exact; Vitter's reservoir algorithm R, seeded, so a run's figures are repeatable)."""

    def __init__(self, capacity: int = 4096, seed: int = 0) -> None:
        self.capacity = capacity
        self.count = 0
        self.total = 0.0
        self._kept: list[float] = []
        self._rng = random.Random(seed)

    def append(self, value: float) -> None:
        value = float(value)
        self.count += 1
        self.total += value
        if len(self._kept) < self.capacity:
            self._kept.append(value)
            return
        slot = self._rng.randrange(self.count)
        if slot < self.capacity:
            self._kept[slot] = value

    def __len__(self) -> int:
        return self.count

    def mean(self) -> float | None:
        return self.total / self.count if self.count else None

    def percentile(self, q: float) -> float | None:
        return float(np.percentile(self._kept, q)) if self._kept else None


def cpu_seconds() -> float:
    """User + system CPU time of this process (all its threads) and its finished children."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _stat(values: Sample, q: float | None = None) -> float | None:
    return values.percentile(q) if q is not None else values.mean()


@dataclass
class ModuleStats:
    started: int = 0
    ms: Sample = field(default_factory=Sample)  # measured inference per finished run
    busy_s: float = 0.0  # wall time its worker spent in runs
    items: int = 0  # crops for pose, runs for the detector, of the finished runs

    @property
    def ms_per_item(self) -> float | None:
        """Measured inference per crop (pose) or per run (detector)."""
        return self.ms.total / self.items if self.items else None


@dataclass
class LiveStats:
    clock: Callable[[], float] = time.perf_counter
    mode: str = "fast"
    received: int = 0
    frames: int = 0
    dropped: int = 0
    latency_ms: Sample = field(default_factory=Sample)
    modules: dict[str, ModuleStats] = field(default_factory=dict)
    t0: float | None = None
    t1: float | None = None
    cpu0: float = 0.0
    cpu1: float = 0.0

    def __post_init__(self) -> None:
        self._lock = threading.Lock()

    def start(self) -> None:
        self.t0, self.cpu0 = self.clock(), cpu_seconds()

    def stop(self) -> None:
        if self.t0 is not None and self.t1 is None:
            self.t1, self.cpu1 = self.clock(), cpu_seconds()

    def started(self, name: str) -> None:
        self.modules.setdefault(name, ModuleStats()).started += 1

    def ran(self, name: str, inference_ms: float, busy_s: float, items: int = 1) -> None:
        with self._lock:
            m = self.modules.setdefault(name, ModuleStats())
            m.ms.append(float(inference_ms))
            m.busy_s += max(float(busy_s), 0.0)
            m.items += items

    def processed(self, latency_ms: float) -> None:
        self.frames += 1
        self.latency_ms.append(float(latency_ms))

    @property
    def wall_s(self) -> float:
        if self.t0 is None:
            return 0.0
        return (self.t1 if self.t1 is not None else self.clock()) - self.t0

    def summary(self, names: list[str]) -> dict[str, Any]:
        """The summary.json keys (``modules`` per module name in ``names``)."""
        wall = self.wall_s
        cpu = (self.cpu1 if self.t1 is not None else cpu_seconds()) - self.cpu0
        mods = {}
        for name in names:
            m = self.modules.get(name, ModuleStats())
            mods[name] = {
                "runs": m.started,
                "inference_ms_mean": _stat(m.ms),
                "inference_ms_p95": _stat(m.ms, 95),
                "busy_share": m.busy_s / wall if wall > 0 else 0.0,
            }
        return {
            "mode": self.mode,
            "frames_received": self.received,
            "frames_processed": self.frames,
            "frames_dropped": self.dropped,
            "latency_ms_mean": _stat(self.latency_ms),
            "latency_ms_p95": _stat(self.latency_ms, 95),
            "cpu_percent": 100.0 * cpu / wall if wall > 0 else 0.0,
            "modules": mods,
        }
