"""The live runtime: the pipeline's phases driven against the real clock, modules in their own workers.

A reader thread pulls frames from the source into a :class:`~heedful.runtime.workers.Mailbox`.
Live (a camera, a URL, or a file played with ``realtime``) the mailbox holds the newest frame only:
the loop always decides on the newest frame and a frame it had no time for is dropped, counted.
Read as fast as possible (a file without ``realtime``) nothing is dropped: every decoded frame is
processed, and a module the policy wants while it is busy is waited for (a file has no deadline,
so no decision is lost), while the modules still run concurrently with each other and the loop;
a run a camera at the file's rate would have back by a frame is waited for before that frame is
decided (``_await_due``). With every module's cost fixed (``costs``: a profile) and the modules
on separate devices, a file read as fast as possible is *paced* by the source's clock instead: a
run lands on the first frame at or after its frame's time plus its cost, held if it came back
sooner and waited for if later, and a module is busy until then, as on the benchmark's simulated
clock (runtime/replay.py); so the decisions do not depend on the machine's speed or load.

Per frame, as :class:`~heedful.runtime.replay.StreamSimulator` does against simulated time:
``begin`` -> fuse every finished result (``Pipeline.apply_attempt``: the stage's ``apply`` at the
time of the frame it was computed on) -> ask the policy per stage; a module that is free and
chosen is given its job (``stage.job``) -> ``finish``. At most one run per module is in flight;
``device="shared"`` also makes the modules' runs execute one at a time, queued behind each other
(the simulator's shared-device model, e.g. for one GPU). The ``always`` policy
is the naive synchronous loop instead (``synchronous``): ``Pipeline.step`` per frame, every module
one after another, so live it falls behind and drops frames.

Module faults (docs/reliability.md): every result goes through the module's guard
(``Pipeline.guards``, :mod:`heedful.modules.guard`) before it is fused; a run past its deadline
(``running_since`` of its worker) is abandoned, so the loop never waits on a hung module, even read
as fast as possible; a module backing off or with an abandoned run in flight is not started.

Times: ``arrival`` is when the reader got the frame, ``ready`` when its state was finished;
latency = ready - arrival. The age of a module output in use is ``ready`` minus the arrival of the
frame it was computed on (wall clock: a synchronous run's outputs are as old as its latency).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from heedful.io.frame_source import FrameSource
from heedful.pipeline import FrameContext, Pipeline
from heedful.runtime.live_stats import LiveFrame, LiveStats, Sample
from heedful.runtime.workers import Mailbox, ModuleWorker, RemoteModule, RunResult
from heedful.stages.base import Job
from heedful.timebase import check_hold, hold_window, waits_for
from heedful.types import Frame

__all__ = ["DEVICES", "LiveFrame", "LiveRunner", "is_synchronous", "warm_up"]

DEVICES = ("separate", "shared")
logger = logging.getLogger(__name__)


def warm_up(pipeline: Pipeline, width: int, height: int) -> None:
    """One run of each module on a grey frame of the stream's size, before the clock starts, so the
    first live frames do not pay lazy initialisation (the cost estimates skip their first runs).
    Through the guards: a module failing or hanging here is logged and the stream starts anyway."""
    frame = Frame(0, 0.0, np.full((height, width, 3), 114, np.uint8), "warm-up")
    for name, stage in pipeline.stages.items():
        pipeline.guards[name].warm_up(frame, *stage.warm_up_args(width, height))


_EPS_S = 1e-9  # a paced result due within this of a frame's time lands on that frame


def is_synchronous(policy: Any) -> bool:
    """The ``always`` policy runs as the naive synchronous loop (``parallel`` is its async twin)."""
    from heedful.bench.policies import AlwaysPolicy, ParallelPolicy

    return isinstance(policy, AlwaysPolicy) and not isinstance(policy, ParallelPolicy)


class LiveRunner:
    """Drives ``pipeline`` over a source against the real clock; see the module docstring.

    ``drop``: None decides from the source (live or realtime: drop; else never). ``synchronous``:
    None decides from the policy (:func:`is_synchronous`); ``device_lock``: with ``device="shared"``,
    the lock of a device other runners share (default: this runner's own); ``calls``: per stage, the
    callable that makes its runs instead of its module (Ray's model actors). :meth:`frames` yields a
    :class:`LiveFrame` per processed frame; :attr:`stats` holds the run's live figures.
    """

    def __init__(
        self,
        pipeline: Pipeline,
        *,
        device: str = "separate",
        drop: bool | None = None,
        synchronous: bool | None = None,
        clock: Callable[[], float] = time.perf_counter,
        device_lock: threading.Lock | None = None,
        calls: dict[str, Callable[..., Any]] | None = None,
        hold_s: float | str = 0.0,
    ) -> None:
        if device not in DEVICES:
            raise ValueError(f"device must be one of {DEVICES}, got {device!r}")
        # a frame waits up to this long past its arrival for the runs it started, so that its
        # output holds them (fresher, later: docs/streaming.md, "Holding a frame"); 0: never
        self.hold_s = check_hold(hold_s)
        self._by: float | None = None  # paced, while holding: the source time results land by
        self.pipe, self.device, self.drop, self.clock = pipeline, device, drop, clock
        self.synchronous = is_synchronous(pipeline.policy) if synchronous is None else synchronous
        self.wall0 = time.time() - clock()
        self.stats = LiveStats(clock)
        self.workers: dict[str, ModuleWorker] = {}
        self._remote: list[RemoteModule] = []
        self._stop = threading.Event()
        # the shared device: one lock the modules' runs take in turn; ``device_lock``, one shared
        # with other streams' runners (runtime/streams.py: several streams on one device)
        self._device_lock = (device_lock or threading.Lock()) if device == "shared" else None
        self._calls = dict(calls or {})  # a stage's runs made elsewhere (heedful.scale: Ray's model actors)
        self._reader: threading.Thread | None = None
        self._reader_error: BaseException | None = None
        self.mailbox: Mailbox | None = None
        self.stopped_by = "end of source"
        self._out_arrival: dict[str, float] = {}  # module -> arrival of the frame of its output in use
        self._arrival_at: dict[float, float] = {}  # frame time -> its arrival, for frames run on
        self._dropped_seen = 0
        self.scheduler_ms = Sample()  # the loop's own time per processed frame
        self.pose_crops = 0
        self._jobs: dict[str, Any] = {}  # module -> the job of its run in flight
        self._submitted: dict[str, float] = {}  # module -> clock() when its run in flight was submitted
        # read as fast as possible with every module's cost fixed, results land on the source's
        # clock (``_paced``): a result back before its frame time plus its cost waits in ``_held``
        self._paced = False
        self._held: dict[str, RunResult] = {}
        self._abandoned: set[str] = set()  # modules whose run in flight is past its deadline

    # -- workers --------------------------------------------------------------------------------
    def _worker(self, name: str) -> ModuleWorker:
        stage = self.pipe.stages[name]
        module = stage.module
        call: Callable[..., Any] = module
        if name in self._calls:
            call = self._calls[name]
        elif not getattr(module, "releases_gil", True):
            if module.spawn_factory() is None:
                logger.warning(
                    "%s holds the GIL but has no spawn_factory: it runs in a thread", module.backend
                )
            else:
                remote = RemoteModule(module)
                self._remote.append(remote)
                call = remote
        return ModuleWorker(name, call, stage.measured_ms, self.clock, device=self._device_lock)

    def _free(self, name: str, ctx: FrameContext, arrived: dict[str, RunResult]) -> bool:
        """Whether ``name`` can start now (a result that came in since the last look is fused first)."""
        result = self.workers[name].poll()
        if result is not None:
            self._land(ctx, result, arrived)
        return not self.workers[name].busy and name not in self._held

    # -- the stream -----------------------------------------------------------------------------
    def frames(self, source: FrameSource, max_frames: int | None = None) -> Iterator[LiveFrame]:
        """Process ``source`` (at most ``max_frames`` frames read from it); one LiveFrame per frame."""
        drop = (source.realtime or source.live) if self.drop is None else self.drop
        self.mailbox = box = Mailbox(drop)
        self.stats.mode = "realtime" if drop else "fast"
        self._paced = (
            not drop
            and not self.synchronous
            and self.device == "separate"
            and all(stage.module.cost.fixed for stage in self.pipe.stages.values())
        )
        if not self.synchronous:
            self.workers = {name: self._worker(name) for name in self.pipe.stages}
        self.stats.start()
        self._reader = threading.Thread(target=self._read, args=(source, box, max_frames), daemon=True)
        self._reader.start()
        try:
            while True:
                try:
                    item = box.get(0.1)
                except TimeoutError:
                    continue
                if item is None:
                    break
                frame, arrival = item
                yield self._sync(frame, arrival) if self.synchronous else self._async(frame, arrival)
            if self._reader_error is not None:
                raise self._reader_error
        finally:
            self.close()

    def _read(self, source: FrameSource, box: Mailbox, max_frames: int | None) -> None:
        try:
            for frame in source:
                arrival = self.clock()
                self.stats.received += 1
                if not box.put((frame, arrival), frame.index, self._stop) or self._stop.is_set():
                    break
                if max_frames is not None and self.stats.received >= max_frames:
                    self.stopped_by = "max frames"
                    break
        except Exception as exc:  # raised in the loop's thread
            self._reader_error = exc
        finally:
            box.close()

    def close(self) -> None:
        """Stop reading, let runs in flight finish (their results are not fused), stop the workers."""
        self._stop.set()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(5.0)
        for name, worker in self.workers.items():  # a hung run (and, on a shared device, all) is left
            hung = name in self._abandoned or (self._device_lock is not None and bool(self._abandoned))
            worker.close(0.0 if hung else 10.0)
            while (res := worker.poll()) is not None:
                self.stats.ran(res.module, res.inference_ms, res.end - res.start, res.job.items)
        for res in self._held.values():  # paced results the source ended before
            self.stats.ran(res.module, res.inference_ms, res.end - res.start, res.job.items)
        self._held = {}
        for remote in self._remote:
            remote.close()
        self._remote = []
        if self.mailbox is not None:
            self.stats.dropped = self.mailbox.dropped
        self.stats.stop()

    # -- one frame ------------------------------------------------------------------------------
    def _sync(self, frame: Frame, arrival: float) -> LiveFrame:
        pipe = self.pipe
        record = pipe.step(frame)
        ready = self.clock()
        for name in record.ran:
            ms = record.module_ms.get(name, 0.0)
            self.stats.started(name)
            self.stats.ran(name, ms, ms / 1000.0, len(record.pose_targets) if name == "pose" else 1)
            self._out_arrival[name] = arrival
        if pipe.pose is not None and "pose" in record.ran:
            self._arrival_at[record.t] = arrival
        wanted = [m for m, d in record.decisions.items() if d.run]
        return self._frame(frame, record, arrival, ready, list(record.ran), wanted, list(record.ran),
                           record.pose_targets, record.pose_targets, dict(record.module_ms),
                           dict(record.module_ms), record.scheduler_ms, {m: frame.index for m in record.ran})  # fmt: skip

    def _async(self, frame: Frame, arrival: float) -> LiveFrame:
        pipe = self.pipe
        ctx = pipe.begin(frame)
        arrived: dict[str, RunResult] = {}
        run_ms: dict[str, float] = {}  # filled in by the runs started here when they finish
        self._watch(ctx)
        waited = self._collect(ctx, arrived)
        waited += self._await_due(ctx, arrived)

        def may_start(name: str) -> bool:
            nonlocal waited
            waited += self._make_free(name, ctx, arrived)
            return self._free(name, ctx, arrived) and pipe.guards[name].ready(ctx.t)

        def start(name: str, job: Job) -> None:
            nonlocal waited
            self._submit(name, job, (frame, *pipe.stages[name].args(job)), arrival, run_ms, ctx)
            waited += self._hold(name, ctx, arrived, arrival)  # fused before the next decision

        launch = pipe.decide_and_start(ctx, may_start, start)
        started, wanted = launch.started, launch.wanted
        pose_started, pose_wanted = launch.pose_started, launch.pose_wanted
        waited += self._collect(ctx, arrived)
        record = pipe.finish(ctx)
        ready = self.clock()
        sched_ms = record.scheduler_ms - waited * 1000.0
        return self._frame(frame, record, arrival, ready, started, wanted, list(arrived), pose_started,
                           pose_wanted, run_ms, {m: r.inference_ms for m, r in arrived.items()}, sched_ms,
                           {m: r.job.index for m, r in arrived.items()})  # fmt: skip

    def _submit(
        self, name: str, job: Any, args: tuple, arrival: float, run_ms: dict[str, float], ctx: FrameContext
    ) -> None:
        self._arrival_at[ctx.t] = arrival
        self._jobs[name] = job
        self._submitted[name] = self.clock()
        self.workers[name].submit(job, *args, tag=(arrival, run_ms))
        self.stats.started(name)

    def _hold(self, name: str, ctx: FrameContext, arrived: dict[str, RunResult], arrival: float) -> float:
        """``hold_s``: wait for the run of ``name`` just started until the frame's ``arrival`` plus
        the hold, at most a frame period (heedful.timebase.hold_window; read fast: its start plus
        the hold; paced: when its fixed cost lands it by the frame's time plus the hold, however
        long that takes), and fuse it on this frame; a run not back by then lands on a later frame
        as any other. Held for a frame (``"frame"``), a run whose cost estimate does not land it
        within the frame period is not waited for. Seconds waited."""
        hold = hold_window(self.hold_s, self.pipe.timebase.mean_dt)
        if hold <= 0:  # no hold (or held for a frame, before the frame period is known)
            return 0.0
        start = self.clock()
        job = self._jobs.get(name)
        if self._paced:
            if job is None or not self._is_due(name, job, ctx.t + hold):
                return 0.0
            self._by = ctx.t + hold
            try:
                self._wait_for(name, ctx, arrived)
                self._land_held(ctx, arrived)
            finally:
                self._by = None
        else:  # live, from the frame's arrival; read fast, from the run's start (as a camera would)
            estimate = self.pipe.stages[name].charge_ms(job) / 1000.0 if job is not None else 0.0
            if not waits_for(self.hold_s, hold, estimate):  # held for a frame: only if it fits
                return 0.0
            live = self.mailbox is not None and self.mailbox.drop
            since = arrival if live else self._submitted.get(name, start)
            self._wait_for(name, ctx, arrived, since + hold)
        return self.clock() - start

    def _await_due(self, ctx: FrameContext, arrived: dict[str, RunResult]) -> float:
        """Read as fast as possible: wait for each run in flight that a camera at the source's rate
        would have back by this frame, that is while its wall time since submission is under the
        source time since the frame it was started on (``ctx.t - job.t``), up to its deadline; so
        that a file's results land on the frames they would live, however fast the loop outruns
        the modules (without this, a loop with nothing else to do fuses a 20 ms detection several
        frames late: docs/streaming.md). Paced (every cost fixed), a run is due when its frame's
        time plus its cost has passed, and is waited for then however long it takes. Seconds
        waited."""
        if self.mailbox is None or self.mailbox.drop:
            return 0.0
        start = self.clock()  # (the held results due by now were landed by _collect, just before)
        for name in self.workers:
            job, since = self._jobs.get(name), self._submitted.get(name)
            if job is None or since is None or name in self._abandoned:
                continue
            if self._paced:  # due by the source's clock: wait as long as it takes (its deadline)
                if not self._is_due(name, job, ctx.t):
                    continue
                until = np.inf
            else:
                until = since + max(ctx.t - job.t, 0.0)  # clock() by which, live, this frame arrives
            self._wait_for(name, ctx, arrived, until)
        return self.clock() - start

    def _make_free(self, name: str, ctx: FrameContext, arrived: dict[str, RunResult]) -> float:
        """Read as fast as possible: wait for the run keeping ``name`` from starting, up to its
        deadline (a hung run is abandoned, not waited for); seconds waited."""
        if self.mailbox is None or self.mailbox.drop or self._paced:
            return 0.0  # paced: a run not due by the source's clock keeps its module busy, as live
        if name in self._abandoned or not self.pipe.guards[name].ready(ctx.t):
            return 0.0
        start = self.clock()
        self._wait_for(name, ctx, arrived)
        return self.clock() - start

    def _wait_for(
        self, name: str, ctx: FrameContext, arrived: dict[str, RunResult], until: float = np.inf
    ) -> None:
        """Wait for ``name``'s run in flight, until ``clock()`` reaches ``until`` at most, and land
        its result; stops early when the run is abandoned past its deadline, or queued behind one
        that was on the shared device."""
        worker = self.workers[name]
        while worker.busy and (left := until - self.clock()) > 0:
            result = worker.wait(min(left, 0.05))
            if result is not None:
                self._land(ctx, result, arrived)
                return
            self._watch(ctx)
            if name in self._abandoned or (self._device_lock is not None and self._abandoned):
                return  # hung, or queued behind a hung run on the shared device

    def _watch(self, ctx: FrameContext) -> None:
        """Abandon every run past its deadline (its fault is recorded on this frame)."""
        now = self.clock()
        for name, worker in self.workers.items():
            since, job = worker.running_since, self._jobs.get(name)
            if name in self._abandoned or since is None or job is None:
                continue
            guard = self.pipe.guards[name]
            deadline = guard.deadline_s(job.items)
            if deadline is not None and now - since > deadline:
                self._abandoned.add(name)
                ctx.faults.append(guard.abandon(ctx.t, job.index, now - since, job.items))
                self.pipe.stages[name].settle(job)

    def _collect(self, ctx: FrameContext, arrived: dict[str, RunResult]) -> float:
        """Fuse every finished result, in the order they finished."""
        start = self.clock()
        done = [r for w in self.workers.values() if (r := w.poll()) is not None]
        for result in sorted(done, key=lambda r: r.end):
            self._land(ctx, result, arrived)
        if self._paced:
            self._land_held(ctx, arrived)
        return self.clock() - start if done else 0.0

    def _due_t(self, name: str, job: Any) -> float:
        """Paced: the source time a run of ``name`` on ``job`` lands at (its frame's time plus its
        fixed cost, as on the simulated clock, runtime/replay.py)."""
        return float(job.t) + self.pipe.stages[name].charge_ms(job) / 1000.0

    def _due_by(self, ctx: FrameContext) -> float:
        """Paced: the source time the results landing now are due by (the frame's, or while
        holding it, the frame's plus the hold)."""
        return ctx.t if self._by is None else self._by

    def _is_due(self, name: str, job: Any, t: float) -> bool:
        """Paced: whether a run of ``name`` on ``job`` lands by source time ``t``."""
        return self._due_t(name, job) <= t + _EPS_S

    def _land(self, ctx: FrameContext, result: RunResult, arrived: dict[str, RunResult]) -> None:
        """A finished run: fused now, or paced and not yet due, held until its time."""
        if self._paced and result.module not in self._abandoned:
            if not self._is_due(result.module, result.job, self._due_by(ctx)):
                self._held[result.module] = result
                return
        self._fuse(ctx, result, arrived)

    def _land_held(self, ctx: FrameContext, arrived: dict[str, RunResult]) -> None:
        """Paced: fuse the held results due by this frame, in the order they fall due."""
        by = self._due_by(ctx)
        due = [r for r in self._held.values() if self._is_due(r.module, r.job, by)]
        for result in sorted(due, key=lambda r: self._due_t(r.module, r.job)):
            del self._held[result.module]
            self._fuse(ctx, result, arrived)

    def _fuse(self, ctx: FrameContext, result: RunResult, arrived: dict[str, RunResult]) -> None:
        """Judge a finished run at its guard and fuse what it accepts (an abandoned run's result
        is discarded)."""
        self._jobs.pop(result.module, None)
        self._submitted.pop(result.module, None)
        arrival, run_ms = result.tag
        run_ms[result.module] = result.inference_ms
        self.stats.ran(result.module, result.inference_ms, result.end - result.start, result.job.items)
        guard = self.pipe.guards[result.module]
        if result.module in self._abandoned:
            self._abandoned.discard(result.module)
            guard.returned_late()
            return
        frame = ctx.frame
        attempt = guard.finish(
            ctx.t, result.job.index, frame.width, frame.height, result.output, result.error,
            result.end - result.start, result.job.items,
        )  # fmt: skip
        self.pipe.apply_attempt(ctx, result.job, attempt, result.module)
        if attempt.output is None:
            return
        self._out_arrival[result.module] = arrival
        arrived[result.module] = result

    def _frame(
        self, frame: Frame, record: Any, arrival: float, ready: float, started: list[str], wanted: list[str],
        arrived: list[str], pose_started: list[int], pose_wanted: list[int], run_ms: dict[str, float],
        module_ms: dict[str, float], sched_ms: float, arrived_from: dict[str, int],
    ) -> LiveFrame:  # fmt: skip
        pipe = self.pipe
        age = {m: (ready - a) * 1000.0 for m, a in self._out_arrival.items()}
        pose_age: dict[int, float] = {}
        if pipe.pose is not None:
            for tid in pipe.tracker.ids[pipe.person_index()].tolist():
                t_last = pipe.memory.last_run_time(tid)
                if t_last is not None:
                    seen = self._arrival_at.get(t_last, arrival - (record.t - t_last))
                    pose_age[tid] = (ready - seen) * 1000.0
        if frame.index % 256 == 0:
            self._prune()
        # the drops before this frame was taken (read after processing, the drops since would be
        # counted on the wrong frame)
        dropped = (self.mailbox.dropped_at_get if self.mailbox else 0) - self._dropped_seen
        self._dropped_seen += dropped
        latency = (ready - arrival) * 1000.0
        self.stats.processed(latency)
        self.scheduler_ms.append(sched_ms)
        self.pose_crops += len(pose_started)
        return LiveFrame(
            frame.index, record.t, started, wanted, arrived, pose_started, pose_wanted, sched_ms, run_ms, age,
            record, pose_age, arrival=arrival, ready=ready, latency_ms=latency, dropped_before=dropped,
            wall0=self.wall0, module_ms=module_ms, arrived_from=arrived_from, image=frame.image,
        )  # fmt: skip

    def _prune(self) -> None:
        """Forget the arrival of frames no output in use comes from."""
        pipe = self.pipe
        keep = {t for tid in pipe.tracker.ids.tolist() if (t := pipe.memory.last_run_time(tid)) is not None}
        keep |= set(list(self._arrival_at)[-8:])  # runs possibly in flight
        self._arrival_at = {t: a for t, a in self._arrival_at.items() if t in keep}
