"""Workers of the live runtime: one per module, at most one run in flight each, and the frame mailbox.

:class:`ModuleWorker` is a thread with a one-run input slot and a queue of finished runs. A call
into onnxruntime or MediaPipe releases the GIL for the inference, so module threads overlap each
other and the scheduling loop (measured in docs/benchmark.md, "Live runtime"). A module that holds
the GIL (``releases_gil = False``) is wrapped in a :class:`RemoteModule`: the twin built by its
``spawn_factory`` runs in a child process and the worker thread only waits on a pipe.

:class:`Mailbox` carries frames from the reader thread to the loop: with ``drop=True`` it holds
the newest frame only (a new frame overwrites an unread one, counted in ``dropped``); with
``drop=False`` it is a bounded queue whose writer waits (a file read as fast as possible).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

logger = logging.getLogger(__name__)


@dataclass
class RunResult:
    """A finished run: the job it was started with, its output (or error) and its wall times."""

    module: str
    job: Any
    output: Any
    start: float  # clock() when the worker started it
    end: float  # clock() when it finished
    inference_ms: float  # as the module measured it (sum over crops for pose)
    error: BaseException | None = None
    tag: Any = None  # what the submitter attached (the live frame it was started on)


class ModuleWorker:
    """A thread running ``call(*args)`` for one module, one run at a time.

    :meth:`submit` refuses a second run while one is in flight (nothing queues); finished runs are
    collected with :meth:`poll` (non-blocking) or :meth:`wait` (until the run in flight is done).
    ``measure()`` returns the module's own measured time of the run (ms). Workers given the same
    ``device`` lock run one at a time (a run submitted meanwhile waits for the device).
    """

    def __init__(
        self,
        name: str,
        call: Callable[..., Any],
        measure: Callable[[], float] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        on_done: Callable[[], None] | None = None,
        device: threading.Lock | None = None,
    ) -> None:
        self.name = name
        self._device = device  # shared with other workers: their runs queue behind each other
        self._call, self._measure, self._clock, self._on_done = call, measure, clock, on_done
        self._cv = threading.Condition()
        self._pending: tuple[Any, tuple[Any, ...], Any] | None = None
        self._done: deque[RunResult] = deque()
        self._busy = False
        self._stop = False
        self.runs = 0  # runs started
        self.in_flight_max = 0  # the most runs ever in flight at once (1 by construction)
        self._in_flight = 0
        self._running_since: float | None = None
        self._thread = threading.Thread(target=self._loop, name=f"heedful-{name}", daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        """A run is in flight or its result has not been collected yet."""
        with self._cv:
            return self._busy or bool(self._done)

    @property
    def running_since(self) -> float | None:
        """``clock()`` when the run in flight started running (None: idle, or waiting for the device);
        the live runtime's hang detection measures from here (modules/guard.py)."""
        return self._running_since

    def submit(self, job: Any, *args: Any, tag: Any = None) -> None:
        with self._cv:
            if self._busy or self._done:
                raise RuntimeError(f"{self.name}: a run is already in flight")
            self._busy = True
            self._pending = (job, args, tag)
            self.runs += 1
            self._cv.notify_all()

    def poll(self) -> RunResult | None:
        with self._cv:
            return self._done.popleft() if self._done else None

    def wait(self, timeout: float | None = None) -> RunResult | None:
        """The result of the run in flight, once it is done (None when idle or on timeout)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cv:
            while self._busy and not self._done:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cv.wait(0.1 if left is None else min(left, 0.1))
            return self._done.popleft() if self._done else None

    def close(self, timeout: float = 10.0) -> None:
        """Let the run in flight finish (up to ``timeout`` s), then stop the thread."""
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout)

    def _loop(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._stop:
                    self._cv.wait()
                if self._pending is None:
                    return
                job, args, tag = self._pending
                self._pending = None
                self._in_flight += 1
                self.in_flight_max = max(self.in_flight_max, self._in_flight)
            if self._device is not None:
                self._device.acquire()
            start = self._clock()
            self._running_since = start
            output: Any = None
            error: BaseException | None = None
            try:
                output = self._call(*args)
            except Exception as exc:  # reported by the loop, which owns the pipeline
                error = exc
            end = self._clock()
            if self._device is not None:
                self._device.release()
            ms = (end - start) * 1000.0
            if error is None and self._measure is not None:
                ms = self._measure()
            with self._cv:
                self._running_since = None
                self._in_flight -= 1
                self._done.append(RunResult(self.name, job, output, start, end, ms, error, tag))
                self._busy = False
                self._cv.notify_all()
            if self._on_done is not None:
                self._on_done()


class Mailbox:
    """Frames from the reader thread: the newest only (``drop=True``) or a bounded queue."""

    def __init__(self, drop: bool, capacity: int = 4) -> None:
        self.drop = drop
        self._capacity = 1 if drop else max(1, capacity)
        self._items: deque[Any] = deque()
        self._cv = threading.Condition()
        self.closed = False
        self.dropped = 0
        self.dropped_at_get = 0  # ``dropped`` when the last item was taken: the drops before it
        self.dropped_indices: deque[int] = deque(maxlen=10000)

    def put(self, item: Any, index: int = -1, stop: threading.Event | None = None) -> bool:
        """Hand over ``item`` (frame ``index``); False when the reader should stop."""
        with self._cv:
            if self.drop:
                if self._items:
                    old_index, _ = self._items.popleft()
                    self.dropped += 1
                    self.dropped_indices.append(old_index)
            else:
                while len(self._items) >= self._capacity:
                    if stop is not None and stop.is_set():
                        return False
                    self._cv.wait(0.1)
            self._items.append((index, item))
            self._cv.notify_all()
            return True

    def close(self) -> None:
        with self._cv:
            self.closed = True
            self._cv.notify_all()

    def get(self, timeout: float = 0.1) -> Any:
        """The next item, or None when closed and empty; raises TimeoutError after ``timeout``."""
        with self._cv:
            if not self._items and not self.closed:
                self._cv.wait(timeout)
            if self._items:
                _, item = self._items.popleft()
                self.dropped_at_get = self.dropped
                self._cv.notify_all()
                return item
            if self.closed:
                return None
            raise TimeoutError


def run_times(module: Any) -> list[float]:
    """The module's measured times of its last run (ms): the detector's one, the pose module's per crop."""
    return [module.last_ms] if module.kind == "detector" else list(module.last_crop_ms)


def record_times(module: Any, ms: list[float]) -> None:
    """Times measured by a twin of ``module`` elsewhere (a child process, a Ray actor), fed to its
    cost estimate and set as its last run's, so that the scheduler sees them."""
    for value in ms:
        module.cost.observe(value)
    if module.kind == "detector":
        module.last_ms = ms[0] if ms else float("nan")
    else:
        module.last_crop_ms = list(ms)


def _serve(factory: Callable[[], Any], conn: Any) -> None:  # pragma: no cover - child process
    module = factory()
    while True:
        args = conn.recv()
        if args is None:
            return
        try:
            out = module(*args)
            conn.send((True, out, run_times(module)))
        except Exception:
            conn.send((False, traceback.format_exc(), []))


class RemoteModule:
    """Calls a twin of ``module`` (built by ``module.spawn_factory()``) in a child process.

    The caller blocks on a pipe, without the GIL; the child's measured times are fed to the
    parent module's cost estimate (``last_ms`` / ``last_crop_ms`` too), so the scheduler sees them.
    """

    def __init__(self, module: Any) -> None:
        factory = module.spawn_factory()
        if factory is None:
            raise ValueError(f"{module.backend}: holds the GIL but has no spawn_factory")
        self.module = module
        ctx = mp.get_context("spawn")  # a fork would copy the parent's threads' locks
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(factory, child), daemon=True)
        self._proc.start()
        self._lock = threading.Lock()

    def __call__(self, *args: Any) -> Any:
        with self._lock:
            self._conn.send(args)
            ok, out, ms = self._conn.recv()
        if not ok:
            raise RuntimeError(f"{self.module.backend} failed in its worker process:\n{out}")
        record_times(self.module, ms)
        return out

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)
