"""The module boundary: every run of a module goes through a :class:`GuardedModule`.

A perception backend is the least trustworthy part of the loop: it can raise, hang in native code,
slow down sharply (thermal throttling, a busy GPU), or return garbage. None of that may stop the
loop or reach the tracker. The pipeline builds a guard per module (``Pipeline.guards``) and the
synchronous loop, the live runtime and ``heedful run`` call modules only through it. A fault is
one of these kinds:

========== =============================================================== ==========================
kind       what happened                                                    the module
========== =============================================================== ==========================
error      the call raised                                                  degraded, backs off
timeout    no result within ``timeout_s`` wall seconds (per crop for pose)  degraded, backs off
invalid    the output was rejected as malformed (:mod:`~heedful.modules.    degraded, backs off
           validate`): wrong type, shape or layout, every row bad
repaired   some rows were bad and dropped, or boxes clipped into the frame   used (the rest)
slow       the call took over ``slow_factor`` times its cost estimate        used
========== =============================================================== ==========================

A failed run is not fused: the tracks carry on, predicted, and carried poses stay estimates, as on
a frame where the module was not chosen. The module is then *degraded* and not called again before
``backoff_s * backoff_factor ** (k - 1)`` seconds of stream time after its k-th consecutive
failure (at most ``backoff_max_s``); the first accepted output makes it healthy again. Stream
time, not wall time: a file read faster than real time retries at the same points of the video,
and a test can count frames. A slow or partly repaired run is recorded but does not back off (the first run is never judged
slow: it pays lazy initialisation, or a child process starting):
its output is good, and a lasting slowdown already raises the cost estimate (the median of recent
runs), which the rewards price.

A hung call cannot be killed from Python. It is *abandoned*: the loop stops waiting, and no other
call is started on the module until the hung one returns (its result is then discarded), even
after the backoff expires: backends are not reentrant (a MediaPipe graph or an onnxruntime
session called from two threads at once can crash), and a thread per retry would pile up without
bound behind a module that never returns.

Every fault becomes a dict (``module``, ``kind``, ``reason``, ``frame``, ``t`` and, when the
module backs off, ``retry_at``) in the ``faults`` list of the frame's record, and is counted in
:meth:`GuardedModule.summary` (summary.json ``faults``). docs/reliability.md lists each fault
and the test that shows what heedful does.
"""

from __future__ import annotations

import logging
import math
import time
import weakref
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from heedful.modules.validate import Checked, check_detections, check_poses
from heedful.runtime.workers import ModuleWorker, RunResult
from heedful.types import Frame

logger = logging.getLogger(__name__)

FAULT_KINDS = ("error", "timeout", "invalid", "repaired", "slow")
FAILURES = ("error", "timeout", "invalid")  # the kinds that degrade the module and back off
WARNINGS = 10  # stretches of failures logged as warnings per module; the rest at debug level


@dataclass(frozen=True)
class GuardParams:
    """How the module boundary treats faults (docs/reliability.md). Times: ``timeout_s`` and
    ``warmup_timeout_s`` in wall seconds (None: no deadline, the call runs in the loop's thread);
    the backoff in seconds of stream time."""

    timeout_s: float | None = 5.0  # a detector run, or one pose crop, taking longer has hung
    warmup_timeout_s: float | None = 60.0  # the warm-up run before the stream (lazy model loading)
    backoff_s: float = 0.5  # first wait after a failure
    backoff_factor: float = 2.0  # each consecutive failure multiplies the wait by this
    backoff_max_s: float = 30.0  # longest wait
    slow_factor: float = 5.0  # a run this many times over the module's cost estimate is slow ...
    slow_min_ms: float = 50.0  # ... and over this many ms (per crop for pose): timer noise is not

    def __post_init__(self) -> None:
        for name in ("timeout_s", "warmup_timeout_s"):
            value = getattr(self, name)
            if value is not None and not _finite(value, 0.0, strict=True):
                raise ValueError(f"GuardParams.{name} must be None or a finite number > 0 s, got {value!r}")
        for name in ("backoff_s", "backoff_max_s", "slow_min_ms"):
            if not _finite(getattr(self, name), 0.0, strict=False):
                raise ValueError(
                    f"GuardParams.{name} must be a finite number >= 0, got {getattr(self, name)!r}"
                )
        for name in ("backoff_factor", "slow_factor"):
            if not _finite(getattr(self, name), 1.0, strict=False):
                raise ValueError(
                    f"GuardParams.{name} must be a finite number >= 1, got {getattr(self, name)!r}"
                )
        if self.backoff_max_s < self.backoff_s:
            raise ValueError(
                f"GuardParams.backoff_max_s ({self.backoff_max_s!r}) must be >= backoff_s ({self.backoff_s!r})"
            )

    def backoff(self, failures: int) -> float:
        """Seconds of stream time to wait after the ``failures``-th consecutive failure."""
        if failures < 1:
            return 0.0
        first, factor, cap = self.backoff_s, self.backoff_factor, self.backoff_max_s
        if first == 0 or factor == 1 or first >= cap:
            return float(min(first, cap))
        if failures - 1 >= math.log(cap / first) / math.log(factor):  # capped: no power to overflow
            return float(cap)
        return float(min(first * factor ** (failures - 1), cap))


def _finite(value: Any, low: float, strict: bool) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return False
    return value > low if strict else value >= low


@dataclass
class Attempt:
    """One guarded run: ``output`` the checked output (None: nothing usable), ``keep`` the rows of
    the request it holds (pose crops; None: all), ``faults`` the fault dicts it raised."""

    output: Any = None
    keep: np.ndarray | None = None
    faults: list[dict[str, Any]] = field(default_factory=list)


class GuardedModule:
    """``module`` (a detector or pose module) behind the boundary described in the module docstring.

    The loop asks :meth:`ready` (backoff over, no abandoned call in flight), then either lets the
    guard run the call (:meth:`call`: in a worker thread with a deadline) or runs it itself (the
    live runtime's workers) and hands the outcome to :meth:`finish`, or :meth:`abandon` when it
    gave up waiting. ``name`` is the module's role in the loop (``detector`` / ``pose``).
    """

    def __init__(self, module: Any, params: GuardParams | None = None, name: str | None = None) -> None:
        self.module = module
        self.name = name or str(getattr(module, "name", module.kind))
        self.kind = str(module.kind)
        self.params = params or GuardParams()
        self.failures = 0  # consecutive
        self.retry_at = -math.inf  # stream time before which the module is not called
        self.degraded = False
        self.degraded_s = 0.0  # stream time spent degraded, closed stretches
        self._degraded_since: float | None = None
        self.counts = dict.fromkeys(FAULT_KINDS, 0)
        self.first: dict[str, Any] | None = None
        self.last: dict[str, Any] | None = None
        self.hung = False  # a call abandoned on its deadline is still running
        self.runs = 0  # runs judged by :meth:`finish`
        self.late_returns = 0  # abandoned calls that came back (their results discarded)
        self._worker: ModuleWorker | None = None
        self._last_ms: float | None = None  # wall ms per item of the last call (None: no call yet)
        self._t = 0.0  # the latest stream time seen
        self._warned = 0

    # -- state ----------------------------------------------------------------------------------
    def ready(self, t: float) -> bool:
        """Whether the module may be called at stream time ``t``."""
        self._t = max(self._t, t)
        if self.hung:
            self._reap()
        return not self.hung and t >= self.retry_at

    def deadline_s(self, items: int = 1) -> float | None:
        """Wall seconds a run on ``items`` crops (1 for a detector) may take before it has hung."""
        if self.params.timeout_s is None:
            return None
        return self.params.timeout_s * max(items, 1)

    # -- running ---------------------------------------------------------------------------------
    def call(self, t: float, frame: Frame, *args: Any) -> Attempt:
        """Run the module on ``frame`` (and, for pose, the boxes and track ids in ``args``) at stream
        time ``t``, within the deadline, and check its output. Never raises for the module's sake."""
        items = _items(self.kind, args)
        deadline = self.deadline_s(items)
        start = time.perf_counter()
        output: Any = None
        error: BaseException | None = None
        if deadline is None:
            try:
                output = self.module(frame, *args)
            except Exception as exc:  # the fault is the module's: recorded, not raised
                error = exc
        else:
            result = self._run(deadline, frame, *args)
            if result is None:
                self.hung, self._last_ms = True, None
                return Attempt(faults=[self.abandon(t, frame.index, time.perf_counter() - start, items)])
            output, error = result.output, result.error
        elapsed = time.perf_counter() - start
        self._last_ms = elapsed * 1000.0 / max(items, 1)
        return self.finish(t, frame.index, frame.width, frame.height, output, error, elapsed, items)

    def warm_up(self, frame: Frame, *args: Any) -> None:
        """One run before the stream (lazy initialisation), within ``warmup_timeout_s``. A failure
        is logged, not counted: the first frame's run meets the same fault and counts it."""
        timeout = self.params.warmup_timeout_s
        try:
            if timeout is None:
                self.module(frame, *args)
                return
            result = self._run(timeout, frame, *args)
        except Exception as exc:
            logger.warning("%s failed its warm-up run: %s: %s", self.name, type(exc).__name__, exc)
            return
        if result is None:
            self.hung = True
            logger.warning("%s: no result from its warm-up run after %.1f s; not called until it returns",
                           self.name, timeout)  # fmt: skip
        elif result.error is not None:
            err = result.error
            logger.warning("%s failed its warm-up run: %s: %s", self.name, type(err).__name__, err)

    def finish(
        self, t: float, index: int, width: int, height: int, output: Any, error: BaseException | None,
        elapsed_s: float, items: int = 1,
    ) -> Attempt:  # fmt: skip
        """Judge a finished run (started on frame ``index``, of a ``width`` x ``height`` frame, on
        ``items`` crops, ``elapsed_s`` wall seconds) at stream time ``t``."""
        self._t = max(self._t, t)
        self.runs += 1
        if error is not None:
            text = str(error).strip().splitlines()
            detail = f": {text[0][:200]}" if text else ""
            return Attempt(faults=[self._fail(t, index, "error", f"raised {type(error).__name__}{detail}")])
        checked = self._check(output, items, width, height)
        if checked.rejected:
            return Attempt(faults=[self._fail(t, index, "invalid", f"output rejected: {checked.reason}")])
        faults = []
        if checked.repaired:
            faults.append(self._fault(t, index, "repaired", checked.reason))
        slow = self._slow(elapsed_s, items) if self.runs > 1 else ""  # the first run includes start-up
        if slow:
            faults.append(self._fault(t, index, "slow", slow))
        self._recover(t)
        return Attempt(checked.output, checked.keep, faults)

    def abandon(self, t: float, index: int, waited_s: float, items: int = 1) -> dict[str, Any]:
        """The run started on frame ``index`` is past its deadline: stop waiting for it. (A runtime
        running the call itself keeps the module's worker busy until it returns; :meth:`call` marks
        the guard's own thread ``hung``.)"""
        deadline = self.deadline_s(items)
        limit = f" (limit {deadline:.2f} s)" if deadline is not None else ""
        reason = f"no result after {waited_s:.2f} s{limit}; call abandoned, result discarded when it returns"
        return self._fail(t, index, "timeout", reason)

    def returned_late(self) -> None:
        """An abandoned call came back (its result is discarded); the module may be called again."""
        self.hung = False
        self.late_returns += 1

    def close(self) -> None:
        """Stop the guard's worker thread (a hung call is left to finish on its own)."""
        if self._worker is not None:
            self._worker.close(timeout=0.0 if self.hung else 1.0)
            self._worker = None

    # -- figures ----------------------------------------------------------------------------------
    def summary(self, t_end: float | None = None) -> dict[str, Any]:
        """Counts per fault kind, stream seconds spent degraded (up to ``t_end``, default the latest
        time seen), whether it is degraded at the end, and its first and last fault."""
        end = self._t if t_end is None else max(t_end, self._t)
        open_s = end - self._degraded_since if self._degraded_since is not None else 0.0
        return {
            "total": sum(self.counts.values()),
            "counts": dict(self.counts),
            "degraded_s": round(self.degraded_s + max(open_s, 0.0), 6),
            "degraded_at_end": self.degraded,
            "late_returns": self.late_returns,
            "first": self.first,
            "last": self.last,
        }

    # -- internals --------------------------------------------------------------------------------
    def _check(self, output: Any, items: int, width: int, height: int) -> Checked:
        try:
            if self.kind == "pose":
                return check_poses(output, self.module.layout, items, width, height)
            return check_detections(output, width, height)
        except Exception as exc:  # a checker must not let garbage through by crashing on it
            return Checked(None, f"could not be checked ({type(exc).__name__}: {exc})")

    def _slow(self, elapsed_s: float, items: int) -> str:
        per_ms = elapsed_s * 1000.0 / max(items, 1)
        estimate = float(getattr(self.module, "cost_ms", 0.0) or 0.0)
        limit = max(self.params.slow_factor * estimate, self.params.slow_min_ms)
        if per_ms <= limit:
            return ""
        unit = " per crop" if self.kind == "pose" else ""
        times = f", {per_ms / estimate:.0f}x its {estimate:.0f} ms estimate" if estimate > 0 else ""
        return f"took {per_ms:.0f} ms{unit}{times} (slow above {limit:.0f} ms); output used"

    def _fault(self, t: float, index: int, kind: str, reason: str) -> dict[str, Any]:
        fault = {"module": self.name, "kind": kind, "reason": reason, "frame": int(index), "t": round(t, 6)}
        self.counts[kind] += 1
        if self.first is None:
            self.first = fault
        self.last = fault
        return fault

    def _fail(self, t: float, index: int, kind: str, reason: str) -> dict[str, Any]:
        self.failures += 1
        wait = self.params.backoff(self.failures)
        self.retry_at = t + wait
        if not self.degraded:
            self.degraded, self._degraded_since = True, t
        ordinal = f"failure {self.failures} in a row" if self.failures > 1 else "first failure"
        fault = self._fault(t, index, kind, f"{reason}; {ordinal}, retry after {wait:.2f} s")
        fault["retry_at"] = round(self.retry_at, 6)
        if self.failures == 1 and self._warned < WARNINGS:  # once per stretch of failures, a few times
            self._warned += 1
            more = "; further faults: frames.jsonl 'faults'" if self._warned == WARNINGS else ""
            logger.warning(
                "%s degraded on frame %d (%s): %s%s", self.name, index, kind, fault["reason"], more
            )
        else:
            logger.debug("%s fault on frame %d (%s): %s", self.name, index, kind, fault["reason"])
        return fault

    def _recover(self, t: float) -> None:
        self.failures = 0
        self.retry_at = -math.inf
        if self.degraded:
            since = self._degraded_since if self._degraded_since is not None else t
            self.degraded_s += max(t - since, 0.0)
            self.degraded, self._degraded_since = False, None

    def _run(self, timeout: float, *args: Any) -> RunResult | None:
        """``module(*args)`` on the guard's own thread; None when it is not back within ``timeout``."""
        if self._worker is None:
            self._worker = ModuleWorker(f"guard-{self.name}", self.module)
            weakref.finalize(self, self._worker.close, 0.0)  # the thread ends with its guard
        worker = self._worker
        worker.submit(None, *args)
        return worker.wait(timeout)

    def _reap(self) -> None:
        """Collect an abandoned call that came back."""
        worker = self._worker
        if worker is None:
            self.hung = False
            return
        if worker.poll() is not None or not worker.busy:
            self.returned_late()


def _items(kind: str, args: tuple[Any, ...]) -> int:
    """Crops of a pose call (its boxes), 1 for a detector call."""
    if kind == "pose" and args:
        return int(np.asarray(args[0]).reshape(-1, 4).shape[0])
    return 1


def fault_summary(guards: dict[str, GuardedModule], t_end: float | None = None) -> dict[str, Any]:
    """summary.json's ``faults``: :meth:`GuardedModule.summary` per module."""
    return {name: guard.summary(t_end) for name, guard in guards.items()}
