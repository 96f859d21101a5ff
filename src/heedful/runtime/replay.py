"""A simulated streaming clock over a trace (the sAP rule of streaming perception).

Frames arrive at their timestamps. A module started on frame k is busy for its cost (the trace's
measured time of that run, or a cost profile) and its output becomes available only when it
finishes; at each frame the system's state is whatever has arrived by then plus the tracker's
prediction, and a result that arrives late is fused at the time of the frame it was computed on
(the stage's ``apply``, ``stages/``). At most one run per module is in flight; a policy is asked every
frame (what it *wants* is recorded, for keyframe accuracy) but a busy module is not started.

Two device models:

- ``separate``: each module on its own worker, runs of different modules overlap;
- ``shared``: one device, runs queue behind each other (the honest model for CPU inference on two
  cores, where the models compete for the same cores).

The loop's own time on each frame is charged too: a run starts no earlier than the frame's arrival
plus the time the loop took to decide it. The benchmark charges a modelled loop cost
(``loop_ms``, from its cost profile: heedful.bench.costs), so that its figures do not depend on the
host's load; without one the loop's measured CPU time is charged (the live comparison's
simulation, heedful.runtime.compare). ``offline=True`` applies every result at once and charges
nothing (the ``always`` reference, run offline).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from heedful.pipeline import FrameRecord, Pipeline
from heedful.stages.base import Job
from heedful.stages.detector import DetectorJob
from heedful.stages.pose import PoseJob
from heedful.timebase import check_hold, hold_window, waits_for
from heedful.types import Frame

DEVICES = ("shared", "separate")


@dataclass
class SimFrame:
    """One frame of a simulated stream."""

    index: int
    t: float
    started: list[str]  # modules started on this frame
    wanted: list[str]  # modules the policy chose on this frame, free or not
    arrived: list[str]  # modules whose result was fused on this frame
    pose_started: list[int]  # people the pose module started on
    pose_wanted: list[int]  # people the policy chose
    sched_ms: float  # the loop's measured time on this frame (FrameRecord.scheduler_ms)
    run_ms: dict[str, float]  # simulated time of the runs started on this frame
    age_ms: dict[str, float]  # age of the output in use (now - time of the frame it came from)
    record: FrameRecord
    pose_age_ms: dict[int, float] = field(default_factory=dict)  # per person
    loop_ms: float = 0.0  # the loop time the clock charged on this frame (modelled, or sched_ms)
    # per run started on this frame: from the frame's arrival to its result (queue and run), ms
    run_latency_ms: dict[str, float] = field(default_factory=dict)
    # how long the frame waited for results past its arrival (``hold_s``), ms: its output's delay
    hold_ms: float = 0.0


@dataclass
class _InFlight:
    job: Any
    result: Any
    finish: float
    module: str


def _loop_clock() -> float:
    """The clock the scheduler's time is charged by: this thread's CPU time, not the wall clock,
    so that other processes on a shared machine (or the trace lookups' waits) do not count as
    the loop's work and a benchmark repeats its figures whatever the load (docs/streaming.md)."""
    return time.thread_time()


class StreamSimulator:
    """Drives a :class:`Pipeline` whose modules answer from a trace, against a simulated clock."""

    def __init__(
        self,
        pipeline: Pipeline,
        detector_ms: Callable[[int], float],
        pose_ms: Callable[[int, np.ndarray], float] | None = None,
        device: str = "shared",
        charge_scheduler: bool = True,
        offline: bool = False,
        loop_ms: float | None = None,
        flow_ms: float = 0.0,
        lanes: dict[str, float] | None = None,
        offset_s: float = 0.0,
        hold_s: float | str = 0.0,
    ) -> None:
        if device not in DEVICES:
            raise ValueError(f"device must be one of {DEVICES}, got {device!r}")
        self.hold_s = check_hold(hold_s)  # a frame waits this long for results (docs/streaming.md)
        self.pipe = pipeline
        self.detector_ms = detector_ms
        self.pose_ms = pose_ms
        self.device = device
        self.charge_scheduler = charge_scheduler and not offline
        self.offline = offline
        if loop_ms is not None and not (np.isfinite(loop_ms) and loop_ms >= 0):
            raise ValueError(f"loop_ms must be a number of ms >= 0, got {loop_ms}")
        self.loop_ms = loop_ms  # modelled loop cost per frame (None: the measured CPU time)
        if not (np.isfinite(flow_ms) and flow_ms >= 0):
            raise ValueError(f"flow_ms must be a number of ms >= 0, got {flow_ms}")
        self.flow_ms = flow_ms  # modelled, per box the optical flow worked on (with loop_ms)
        self._frame_loop_ms: float | None = loop_ms  # this frame's modelled loop cost
        self._flight: dict[str, _InFlight] = {}
        # when each lane (the device, or each module's worker) is free, on the clock of the
        # lanes: a dict shared by several simulators puts several streams on one device
        # (heedful.bench.multistream), their frame times moved onto that clock by ``offset_s``
        self._free_at: dict[str, float] = {} if lanes is None else lanes
        for name in ("device", *pipeline.stages):
            self._free_at.setdefault(name, -np.inf)
        self.offset_s = float(offset_s)
        self._latency: dict[str, float] = {}
        self._last_t: dict[str, float] = {}
        self._t0: float | None = None

    def run(self, frames: Iterable[Frame]) -> list[SimFrame]:
        return [self.step(frame) for frame in frames]

    def step(self, frame: Frame) -> SimFrame:
        pipe = self.pipe
        wall0 = _loop_clock()
        ctx = pipe.begin(frame)
        now = ctx.t
        if self.loop_ms is not None:  # the loop's own work and the flow's boxes (tracking/flow.py)
            self._frame_loop_ms = self.loop_ms + self.flow_ms * ctx.flow_boxes
        arrived = self._deliver(ctx, now)
        run_ms: dict[str, float] = {}
        self._latency = {}
        hold = hold_window(self.hold_s, pipe.timebase.mean_dt)
        # as the live loop: the frame waits only for a run it started (held for a frame, one whose
        # cost estimate lands it within the period), up to ``now + hold``; what else finished
        # meanwhile is fused with it at the end of the frame
        waited = 0.0  # s past the frame's time it waited

        def start(name: str, job: Job) -> None:
            nonlocal arrived, waited
            stage = pipe.stages[name]
            call0 = time.perf_counter()
            result: Any = stage.module(frame, *stage.args(job))
            ctx.module_ms[name] = (time.perf_counter() - call0) * 1000.0  # the lookup, not the model
            if isinstance(job, PoseJob):
                ms = self.pose_ms(frame.index, job.boxes) if self.pose_ms else stage.charge_ms(job)
            elif isinstance(job, DetectorJob):
                ms = self.detector_ms(frame.index)
            else:
                ms = stage.charge_ms(job)
            self._start(name, job, result, ms, now, wall0)
            run_ms[name] = ms
            by = now  # offline (finished at once) or not held for: fused now if it is done
            if not self.offline and waits_for(self.hold_s, hold, stage.charge_ms(job) / 1000.0):
                lands = max(self._flight[name].finish - self.offset_s - now, 0.0)
                waited = max(waited, min(lands, hold))
                by = np.inf if lands <= hold else now
            arrived += self._deliver(ctx, by, only=name)  # before the next stage's decision

        launch = pipe.decide_and_start(ctx, lambda name: name not in self._flight, start)
        started, wanted = launch.started, launch.wanted
        pose_started, pose_wanted = launch.pose_started, launch.pose_wanted
        arrived += self._deliver(ctx, now + waited)  # what finished while the frame waited
        record = pipe.finish(ctx)
        sched_ms = record.scheduler_ms
        age = {m: (now - t) * 1000.0 for m, t in self._last_t.items()}
        pose_age = {}
        if pipe.pose is not None:
            for tid in pipe.tracker.ids[pipe.person_index()].tolist():
                t_last = pipe.memory.last_run_time(tid)
                if t_last is not None:
                    pose_age[tid] = (now - t_last) * 1000.0
        if not self.charge_scheduler:
            charged = 0.0
        else:
            charged = self._frame_loop_ms if self._frame_loop_ms is not None else sched_ms
        return SimFrame(
            frame.index, now, started, wanted, arrived, pose_started, pose_wanted, sched_ms, run_ms, age, record,
            pose_age, charged, self._latency, waited * 1000.0,
        )  # fmt: skip

    # -- the clock ---------------------------------------------------------------------------
    def _start(self, module: str, job: Any, result: Any, ms: float, now: float, wall0: float) -> None:
        if self.offline:
            finish = now + self.offset_s
        else:
            if not self.charge_scheduler:
                loop_s = 0.0
            elif self._frame_loop_ms is not None:
                loop_s = self._frame_loop_ms / 1000.0  # modelled: the same whatever the host's load
            else:
                loop_s = _loop_clock() - wall0
            ready = now + self.offset_s + loop_s
            lane = "device" if self.device == "shared" else module
            start = max(ready, self._free_at[lane])
            finish = start + ms / 1000.0
            self._free_at[lane] = finish
        self._latency[module] = (finish - now - self.offset_s) * 1000.0
        self._flight[module] = _InFlight(job, result, finish, module)

    def _deliver(self, ctx: Any, now: float, only: str | None = None) -> list[str]:
        """Fuse every result finished by ``now`` (or ``only`` that module's), in the order they
        finished (past the frame's time: held for, ``hold_s``)."""
        clock = now + self.offset_s
        done = sorted(
            (f for f in self._flight.values() if f.finish <= clock and only in (None, f.module)),
            key=lambda f: f.finish,
        )
        for flight in done:
            del self._flight[flight.module]
            self.pipe.stages[flight.module].apply(ctx, flight.job, flight.result)
            self._last_t[flight.module] = flight.job.t
        return [f.module for f in done]
