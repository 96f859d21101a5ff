"""A short guarded call runs on the loop's CPU (heedful.runtime.affinity, GuardedModule._run).

What is checked: after a first call that was quick, the guard's thread runs the next call pinned
to the CPU the calling thread is on, the calling thread gets its own CPU mask back after the
call, a slow call is followed by an unpinned one, and a hung call's thread is unpinned so that it
cannot share the loop's CPU while it hangs.
"""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from heedful.modules.guard import GuardedModule, GuardParams
from heedful.runtime import affinity
from heedful.types import Detections, Frame

pytestmark = pytest.mark.skipif(not affinity.SUPPORTED, reason="no thread CPU affinity on this platform")

FRAME = Frame(0, 0.0, np.zeros((8, 8, 3), np.uint8), "test")


class Recorder:
    """A detector that finds nothing and notes where each call ran (its thread's CPU mask)."""

    kind = "detector"
    name = "recorder"
    cost_ms = 20.0  # a simulated cost: what the rewards price, not how long the call takes

    def __init__(self, sleep_s: float = 0.0) -> None:
        self.sleep_s = sleep_s
        self.masks: list[set[int]] = []
        self.release = threading.Event()
        self.block = False

    def __call__(self, frame: Frame) -> Detections:
        self.masks.append(set(os.sched_getaffinity(0)))
        if self.block:
            self.release.wait(10.0)
        elif self.sleep_s:
            self.release.wait(self.sleep_s)
        return Detections.empty()


def test_a_quick_call_runs_pinned_to_the_callers_cpu_and_the_caller_gets_its_mask_back() -> None:
    own = set(os.sched_getaffinity(0))
    module = Recorder()
    # "quick" up to 1 s: an instant call stays under it on a loaded machine (the default 5 ms
    # wall limit is not, when CI shares the cores: the call then ran unpinned and this failed)
    guard = GuardedModule(module, GuardParams(colocate_max_ms=1000.0))
    try:
        for i in range(3):
            assert guard.call(i / 30, FRAME).output is not None
            assert set(os.sched_getaffinity(0)) == own  # given back after every call
        assert module.masks[0] == own  # the first call: nothing known of its time, not pinned
        assert all(len(m) == 1 and m <= own for m in module.masks[1:])
        assert guard._pinned_cpu is not None and {guard._pinned_cpu} == module.masks[-1]
    finally:
        guard.close()


def test_a_slow_call_is_followed_by_an_unpinned_one() -> None:
    own = set(os.sched_getaffinity(0))
    module = Recorder()
    # limits wide enough that an instant call is quick and a 400 ms one slow on a loaded machine
    guard = GuardedModule(module, GuardParams(colocate_max_ms=100.0))
    try:
        guard.call(0.0, FRAME)
        guard.call(0.1, FRAME)
        assert len(module.masks[1]) == 1  # quick before: pinned
        module.sleep_s = 0.4  # 400 ms: over the 100 ms limit
        guard.call(0.2, FRAME)
        module.sleep_s = 0.0
        guard.call(0.3, FRAME)
        assert module.masks[3] == own  # the slow call's time ruled the next one out
        assert guard._pinned_cpu is None
    finally:
        guard.close()


def test_no_colocation_when_disabled() -> None:
    own = set(os.sched_getaffinity(0))
    module = Recorder()
    guard = GuardedModule(module, GuardParams(colocate_max_ms=None))
    try:
        for i in range(3):
            guard.call(i / 30, FRAME)
        assert all(m == own for m in module.masks)
    finally:
        guard.close()


def test_a_hung_call_is_unpinned_so_it_does_not_share_the_loops_cpu() -> None:
    module = Recorder()
    guard = GuardedModule(
        module, GuardParams(timeout_s=0.2, colocate_max_ms=1000.0)
    )  # quick even when loaded
    try:
        guard.call(0.0, FRAME)
        module.block = True
        attempt = guard.call(0.1, FRAME)  # pinned when it starts, abandoned on its deadline
        assert attempt.output is None and attempt.faults[0]["kind"] == "timeout"
        assert len(module.masks[1]) == 1
        worker = guard._worker
        assert worker is not None and worker.native_id
        assert set(os.sched_getaffinity(worker.native_id)) == guard._worker_mask
        assert guard._pinned_cpu is None
    finally:
        module.release.set()
        guard.close()


def test_colocate_limit_is_validated() -> None:
    with pytest.raises(ValueError, match="colocate_max_ms"):
        GuardParams(colocate_max_ms=-1.0)
    with pytest.raises(ValueError, match="colocate_max_ms"):
        GuardParams(colocate_max_ms=float("nan"))
    assert GuardParams(colocate_max_ms=None).colocate_max_ms is None


def test_affinity_helpers_report_what_they_could_not_do() -> None:
    assert affinity.current_cpu() in affinity.mask()
    assert affinity.set_mask(0, affinity.mask() or set())
    assert not affinity.set_mask(0, {10_000})  # no such CPU: refused, not raised
