"""The scheduling loop: one :meth:`Pipeline.step` per frame.

Per frame (paper Fig. 1): scene analysis on the previous frame's tracks -> tracker predict
(process noise scaled by motion) -> relevance -> detector decision -> detector run and track
update -> pose decision (after the detector, so a person found on this frame is posed on it) ->
pose run on the selected people -> carried poses for the rest -> budget update -> a
:class:`FrameRecord` saying what ran and why.

The phases are public so that a streaming driver (the simulated clock of the benchmark, the live
runtime) can run modules asynchronously: :meth:`begin`, then :meth:`decide_and_start` (each
module's decision and, for those to run, a job, :meth:`detector_job` / :meth:`pose_job`, handed to
the driver's start) and, when a result arrives, possibly frames later, :meth:`apply_detections` /
:meth:`apply_poses`, which fuse it at the time of the frame it was computed on; :meth:`finish`
closes the frame. :meth:`step` is all of it, synchronously. Who decides is a
:class:`~heedful.policy.Policy` (heedful's by default).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from heedful.config import Config
from heedful.modules.base import DetectorModule, PoseModule
from heedful.modules.guard import Attempt, GuardedModule
from heedful.policy import HeedfulPolicy, Policy
from heedful.rewards import pose as pose_rewards
from heedful.scene.regions import SceneAnalysis, SceneAnalyzer
from heedful.scene.relevance import DEFAULT_THRESHOLD, RelevanceModel, SceneState, UniformRelevance
from heedful.scheduler import Decision
from heedful.timebase import TimeBase
from heedful.tracking import kalman
from heedful.tracking.pose_memory import PoseMemory
from heedful.tracking.tracker import Tracker
from heedful.types import KEYPOINT_MIN_CONF, Detections, Frame, Poses

LOG_LEVELS = ("compact", "full")  # what a frame's record holds (FrameRecord.to_dict)


@dataclass
class FrameRecord:
    """What happened on one frame; :meth:`to_dict` is the line written to frames.jsonl."""

    index: int
    t: float
    ran: list[str]
    decisions: dict[str, Decision]
    tracks: list[dict]
    poses: Poses | None
    scheduler_ms: float
    module_ms: dict[str, float] = field(default_factory=dict)
    pose_targets: list[int] = field(default_factory=list)
    scene: dict = field(default_factory=dict)
    faults: list[dict] = field(default_factory=list)  # module faults met on this frame (modules/guard.py)
    degraded: list[str] = field(default_factory=list)  # modules degraded on this frame
    # the unchanged output (xy, confidence) of the pose runs that arrived late on this frame
    pose_measurements: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def to_dict(self, log: str = "full") -> dict:
        """``log``: "full" (every decision's gain, terms and price, the scene's figures, each
        track's entropy) or "compact" (each decision's run and why; docs/output.md)."""
        if log not in LOG_LEVELS:
            raise ValueError(f"log must be one of {LOG_LEVELS}, got {log!r}")
        full = log == "full"
        poses = []
        if self.poses is not None:
            # a pose with no keypoint above KEYPOINT_MIN_CONF is nobody's: not written
            seen = (self.poses.confidence > KEYPOINT_MIN_CONF).any(axis=1)
            for i in np.flatnonzero(seen).tolist():
                tid = int(self.poses.track_id[i])
                pose = {
                    "track_id": tid,
                    "layout": self.poses.layout.name,
                    "keypoints": _keypoints(self.poses.xy[i], self.poses.confidence[i]),
                    "measured": not bool(self.poses.estimated[i]),
                    "age_ms": round(float(self.poses.age_ms[i]), 1),
                }
                if tid in self.pose_measurements:
                    pose["measured_keypoints"] = _keypoints(*self.pose_measurements[tid])
                poses.append(pose)
        out = {
            "index": self.index,
            "t": self.t,
            "ran": self.ran,
            "decisions": {k: d.to_dict() if full else d.to_compact_dict() for k, d in self.decisions.items()},
            "tracks": self.tracks
            if full
            else [{k: v for k, v in t.items() if k != "entropy"} for t in self.tracks],
            "poses": poses,
            "pose_targets": self.pose_targets,
            "scheduler_ms": self.scheduler_ms,
            "module_ms": self.module_ms,
            "faults": self.faults,
            "degraded": self.degraded,
        }
        if full:
            out["scene"] = self.scene
        return out


def _keypoints(xy: np.ndarray, confidence: np.ndarray) -> list:
    """[[x, y, confidence], ...] rounded to 0.01, as the frame record writes keypoints."""
    return np.round(np.concatenate([xy, confidence[:, None]], axis=1), 2).tolist()


@dataclass
class FrameContext:
    """What the loop knows about the frame being processed."""

    frame: Frame
    t: float
    dt: float | None
    analysis: SceneAnalysis
    moving: dict[int, bool]  # previous frame's tracks: patch moving?
    start: float  # clock() when the frame began
    born: list[int] = field(default_factory=list)
    died: list[int] = field(default_factory=list)
    decisions: dict[str, Decision] = field(default_factory=dict)
    module_ms: dict[str, float] = field(default_factory=dict)  # measured inference on this frame
    charged_ms: dict[str, float] = field(default_factory=dict)  # compute charged to budgets
    targets: list[int] = field(default_factory=list)  # people the pose module started on
    # poses measured on this frame: the model's output that arrived here (xy, confidence), and
    # the time of its source frame
    fresh: dict[int, tuple[np.ndarray, np.ndarray, float]] = field(default_factory=dict)
    faults: list[dict] = field(default_factory=list)  # module faults met on this frame


@dataclass
class DetectorJob:
    """A detector run started on frame ``index`` (time ``t``), with the tracks as they were."""

    index: int
    t: float
    snapshot: dict[str, np.ndarray] | None  # None: fused on the frame it was started on (no late result)


@dataclass
class PoseJob:
    """A pose run started on frame ``index`` on ``targets`` with their boxes then."""

    index: int
    t: float
    targets: list[int]
    boxes: np.ndarray  # (m, 4) xyxy
    sizes: np.ndarray  # (m, 2) w, h of the tracks' state
    box_var: np.ndarray  # (m,) positional variance of the boxes

    def subset(self, rows: np.ndarray) -> PoseJob:
        """The job on the people at ``rows`` only (a result whose other rows were rejected)."""
        rows = np.asarray(rows, dtype=int)
        targets = [self.targets[i] for i in rows.tolist()]
        return PoseJob(self.index, self.t, targets, self.boxes[rows], self.sizes[rows], self.box_var[rows])


@dataclass
class Launch:
    """What a frame's decisions asked for and what was started (:meth:`Pipeline.decide_and_start`)."""

    wanted: list[str] = field(default_factory=list)  # modules whose decision was to run
    started: list[str] = field(default_factory=list)  # of which started on this frame
    pose_wanted: list[int] = field(default_factory=list)  # the people the pose decision chose
    pose_started: list[int] = field(default_factory=list)  # those it was started on


class Pipeline:
    """Schedules a detector and (optionally) a pose module over a stream of frames."""

    def __init__(
        self,
        detector: DetectorModule,
        pose: PoseModule | None = None,
        config: Config | None = None,
        relevance: RelevanceModel | None = None,
        clock: Callable[[], float] = time.perf_counter,
        policy: Policy | None = None,
    ) -> None:
        self.config = config or Config()
        self.detector = detector
        self.pose = pose
        self.relevance_model: RelevanceModel = relevance or UniformRelevance()
        self.clock = clock
        self.tracker = Tracker(self.config.tracker)
        self.scene = SceneAnalyzer(self.config.scene)
        self.memory = PoseMemory()
        self.timebase = TimeBase()
        self.relevance: dict[int, float] = {}
        self.pose_pending: set[int] = set()  # people whose pose run is in flight
        self._last_poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._people: tuple[np.ndarray | None, np.ndarray] = (None, np.zeros(0, dtype=np.int64))
        self.policy = policy or HeedfulPolicy()
        self.policy.bind(self)
        # every run of a module goes through its guard (modules/guard.py)
        self.guards = {"detector": GuardedModule(detector, self.config.guard, "detector")}
        if pose is not None:
            self.guards["pose"] = GuardedModule(pose, self.config.guard, "pose")

    @property
    def lams(self) -> dict[str, float]:
        """The policy's current lambda per module (nats per ms)."""
        return self.policy.lams

    def relevance_of(self, ids: np.ndarray | list[int]) -> np.ndarray:
        """Relevance of the tracks ``ids`` (1 for a track the relevance model has not scored)."""
        get = self.relevance.get
        return np.array([get(i, 1.0) for i in (ids.tolist() if isinstance(ids, np.ndarray) else ids)], float)

    def person_index(self) -> np.ndarray:
        """Tracker rows of the people (several phases ask each frame: computed once per set of
        tracks; the tracker replaces its ``class_name`` array whenever tracks come or go)."""
        names = self.tracker.class_name
        if self._people[0] is not names:
            self._people = (names, np.flatnonzero(names == self.config.pose.person_class))
        return self._people[1]

    # -- synchronous loop ---------------------------------------------------------------------
    def step(self, frame: Frame) -> FrameRecord:
        """Decide, run and integrate every module on ``frame``, one after another."""
        ctx = self.begin(frame)

        def run(name: str, job: DetectorJob | PoseJob) -> None:
            guard = self.guards[name]
            t_run = self.clock()
            if isinstance(job, PoseJob):
                attempt = guard.call(ctx.t, frame, job.boxes, np.array(job.targets))
            else:
                attempt = guard.call(ctx.t, frame)
            ctx.module_ms[name] = (self.clock() - t_run) * 1000.0
            self.apply_attempt(ctx, job, attempt)  # fused now: the pose decision sees the detections

        self.decide_and_start(ctx, lambda name: self.guards[name].ready(ctx.t), run, late=False)
        return self.finish(ctx)

    def decide_and_start(
        self,
        ctx: FrameContext,
        may_start: Callable[[str], bool],
        start: Callable[[str, DetectorJob | PoseJob], None],
        late: bool = True,
    ) -> Launch:
        """The decisions of one frame, for every driver (:meth:`step`, the simulated clock, the live
        runtime): the detector's, then the pose module's (after the detector, so that a result
        ``start`` fuses at once is seen). A module whose decision is to run gets a job and is handed
        to ``start`` when ``may_start(name)`` allows (its guard is ready, no run of it in flight).
        ``late``: a detector result may arrive on a later frame (:meth:`detector_job`)."""
        out = Launch()
        det = self.policy.detector(ctx)
        ctx.decisions["detector"] = det
        if det.run:
            out.wanted.append("detector")
            if may_start("detector"):
                start("detector", self.detector_job(ctx, late))
                out.started.append("detector")
        if self.pose is not None:
            dec, targets = self.policy.pose(ctx)
            ctx.decisions["pose"] = dec
            out.pose_wanted = list(targets)
            if targets:
                out.wanted.append("pose")
                if may_start("pose"):
                    start("pose", self.pose_job(ctx, targets))
                    out.started.append("pose")
                    out.pose_started = list(targets)
        return out

    # -- phases ----------------------------------------------------------------------------------
    def begin(self, frame: Frame) -> FrameContext:
        """Time, scene analysis, relevance and the tracker's prediction for ``frame``."""
        start = self.clock()
        t, dt = self.timebase.advance(frame.t, frame.index)
        prev_ids = self.tracker.ids.copy()
        analysis = self.scene.analyze(frame.image, self.tracker.xyxy)
        moving = dict(zip(prev_ids.tolist(), analysis.moving.tolist()))
        state = self._scene_state(t, analysis.moving)
        if dt is not None and len(self.tracker):
            motion = self.config.motion.scales(
                analysis.moving, dt, analysis.patch_cr, self.config.scene.epsilon
            )
            self.tracker.predict(dt, *motion)
        else:
            self.tracker.observed[:] = False
        rel = np.asarray(self.relevance_model.relevance(state), float).reshape(-1)
        rel = np.minimum(np.maximum(rel, 0.0), 1.0)  # np.clip's numbers, without its Python overhead
        self.relevance = dict(zip(prev_ids.tolist(), rel.tolist())) if len(rel) == len(prev_ids) else {}
        ctx = FrameContext(frame, t, dt, analysis, moving, start)
        ctx.died = self.tracker.drop_outside((frame.height, frame.width))
        return ctx

    def detector_job(self, ctx: FrameContext, late: bool = True) -> DetectorJob:
        """Start the detector on this frame. ``late``: its result may arrive on a later frame, so
        the tracks are kept as they are now to fuse it at this frame's time (``False`` for a run
        fused before the frame closes, as :meth:`step`'s)."""
        hook = getattr(self.policy, "detector_submitted", None)
        if hook is not None:
            hook(ctx.t)
        ctx.charged_ms["detector"] = ctx.charged_ms.get("detector", 0.0) + self.detector.cost_ms
        return DetectorJob(ctx.frame.index, ctx.t, self.tracker.snapshot() if late else None)

    def apply_detections(self, ctx: FrameContext, job: DetectorJob, detections: Detections) -> None:
        """Fuse a detector result computed on ``job``'s frame: at that frame's time, then
        predicted forward to now when it arrives late (docs/streaming.md)."""
        tr, size = self.tracker, (ctx.frame.height, ctx.frame.width)
        late = ctx.t - job.t
        if late > 0:
            if job.snapshot is None:
                raise ValueError(
                    f"detector result of frame {job.index} arrived at t={ctx.t} (started at t={job.t}) but its "
                    "job kept no snapshot of the tracks: start a run that may land late with detector_job(ctx, late=True)"
                )
            tr.restore(job.snapshot)
            tr.observed[:] = False  # observed: by this run (not by one fused on the snapshot's frame)
        result = tr.update(detections, job.t, size)
        fused = getattr(self.policy, "detections_fused", None)
        if fused is not None:  # the run's residuals and births: what the value model learns from
            fused(result)
        if late > 0:
            moving = np.array([ctx.moving.get(int(i), True) for i in tr.ids], dtype=bool)
            if len(tr):
                observed = tr.observed.copy()
                tr.predict(late, *self.config.motion.scales(moving, late))
                tr.observed[:] = observed  # observed, on the frame it was computed on
            result.died += tr.drop_outside(size)
        ctx.born += result.born
        ctx.died += result.died
        for tid in result.born:
            self.relevance[tid] = self.config.detection.new_object_relevance

    def pose_job(self, ctx: FrameContext, targets: list[int]) -> PoseJob:
        """Start the pose module on ``targets`` (track ids) of this frame."""
        assert self.pose is not None
        tr = self.tracker
        row_of = {tid: row for row, tid in enumerate(tr.ids.tolist())}
        rows = np.array([row_of[tid] for tid in targets], dtype=int)
        sizes = np.maximum(tr.mean[rows, 2:4], 1.0)
        pos = tr.blocks[rows, 0]  # position variances
        box_var = 0.5 * (pos[:, 0] + pos[:, 1])  # mean positional variance of cx, cy
        hook = getattr(self.policy, "pose_submitted", None)
        if hook is not None:  # before the run is recorded: the policy reads the ages it ends
            hook(list(targets), ctx.t)
        self.pose_pending.update(targets)
        ctx.targets = list(targets)
        ctx.charged_ms["pose"] = ctx.charged_ms.get("pose", 0.0) + self.pose.cost_ms * len(targets)
        return PoseJob(ctx.frame.index, ctx.t, list(targets), tr.xyxy[rows], sizes, box_var)

    def apply_poses(self, ctx: FrameContext, job: PoseJob, out: Poses) -> None:
        """Store a pose result computed on ``job``'s frame; it is carried with each box from then."""
        assert self.pose is not None
        pp = self.config.pose
        self.pose_pending.difference_update(job.targets)
        live = set(self.tracker.ids.tolist())
        base = pose_rewards.sigma_base(self.pose.layout.sigma_array, job.sizes[:, 0], job.sizes[:, 1])
        s = np.minimum(np.maximum(out.confidence, pp.confidence_eps), 1 - pp.confidence_eps)
        if self.config.variant == "heedful":
            sigmas = pose_rewards.keypoint_sigma(s, base, pp.sigma_floor_px, pp.sigma_floor_fraction)
        else:
            sigmas = pose_rewards.keypoint_sigma(s, base)
        rows = [i for i, tid in enumerate(job.targets) if tid in live]
        ids = [job.targets[i] for i in rows]
        self.memory.record_many(
            ids, out.xy[rows], out.confidence[rows], job.boxes[rows], job.t, sigmas[rows], job.box_var[rows]
        )
        # measured on the frame it arrives on, carried with the box from then on (estimated)
        for i, tid in zip(rows, ids):
            ctx.fresh[tid] = (out.xy[i], out.confidence[i], job.t)
        hook = getattr(self.policy, "pose_completed", None)
        if hook is not None:
            hook(float(out.confidence.sum(axis=1).max(initial=0.0)))

    def apply_attempt(self, ctx: FrameContext, job: DetectorJob | PoseJob, attempt: Attempt) -> None:
        """Fuse a guarded run: its faults go to the frame's record; nothing usable is not fused (the
        tracks carry on, predicted, as on a frame without the module); a pose result with some rows
        rejected is fused for the others (modules/guard.py)."""
        ctx.faults += attempt.faults
        if isinstance(job, PoseJob):
            self.pose_pending.difference_update(job.targets)
        if attempt.output is None:
            return
        if isinstance(job, DetectorJob):
            self.apply_detections(ctx, job, attempt.output)
        else:
            self.apply_poses(ctx, job if attempt.keep is None else job.subset(attempt.keep), attempt.output)

    def finish(self, ctx: FrameContext) -> FrameRecord:
        """Carry the poses not refreshed, account compute, and record the frame."""
        poses = self._carried_poses(ctx) if self.pose is not None else None
        self.memory.prune(self.tracker.ids)
        self.pose_pending.intersection_update(self.tracker.ids.tolist())
        charged = self._charged_ms(ctx)
        self.policy.account(ctx, charged)
        ran: list[str] = [name for name in ("detector", "pose") if name in ctx.module_ms]
        sched_ms = (self.clock() - ctx.start) * 1000.0 - sum(ctx.module_ms.values())
        a = ctx.analysis
        return FrameRecord(
            index=ctx.frame.index,
            t=ctx.t,
            ran=ran,
            decisions=ctx.decisions,
            tracks=self._track_dicts(ctx.t),
            poses=poses,
            scheduler_ms=sched_ms,
            module_ms=ctx.module_ms,
            pose_targets=ctx.targets,
            scene={"bg_cr": a.bg_cr, "bg_hist": a.bg_hist, "bg_changed": a.bg_changed},
            faults=ctx.faults,
            degraded=[name for name, guard in self.guards.items() if guard.degraded],
            pose_measurements={tid: (xy, conf) for tid, (xy, conf, t) in ctx.fresh.items() if t != ctx.t},
        )

    # -- helpers ---------------------------------------------------------------------------------
    def _carried_poses(self, ctx: FrameContext) -> Poses:
        """Every person's pose on this frame, with its age (since its source frame): measured where a
        run on them arrived here, estimated (carried) elsewhere; people never posed have none. The
        keypoints are the run's own where it was computed on this frame, else the memo carried
        with the current box (a late run's too: its unchanged output is in the record's
        ``pose_measurements``, docs/output.md says why)."""
        assert self.pose is not None
        tr, pp, layout = self.tracker, self.config.pose, self.pose.layout
        rows = self.person_index()
        person_ids = tr.ids[rows].tolist()
        fresh = ctx.fresh
        slots = self.memory.slots(person_ids)
        is_fresh = (
            np.array([tid in fresh for tid in person_ids], dtype=bool) if fresh else np.zeros(len(rows), bool)
        )
        keep = is_fresh | (slots >= 0)
        if not keep.any():
            self._last_poses = {}
            return Poses.empty(layout)
        rows, slots, is_fresh = rows[keep], slots[keep], is_fresh[keep]
        ids = [tid for tid, kept in zip(person_ids, keep.tolist()) if kept]
        boxes = tr.xyxy[rows]
        on_frame = np.array([fresh[tid][2] == ctx.t if tid in fresh else False for tid in ids], dtype=bool)
        carried = np.flatnonzero(~on_frame)
        k = layout.num_keypoints
        xy, conf = np.empty((len(ids), k, 2)), np.empty((len(ids), k))
        source_t = np.empty(len(ids))
        if len(carried):  # poses of the people not run on, carried with their boxes in one batch
            xy[carried], conf[carried] = self.memory.carry(
                slots[carried], boxes[carried], ctx.t, pp.confidence_eps, self.config.horizon_s
            )
            table = self.memory.table
            assert table is not None  # people with a memo have a table row
            source_t[carried] = table.t_last[slots[carried]]
        for row in np.flatnonzero(on_frame).tolist():
            xy[row], conf[row], source_t[row] = fresh[ids[row]]
        age_ms = np.maximum(ctx.t - source_t, 0.0) * 1000.0
        poses = Poses.of_checked(xy, conf, layout, boxes, np.array(ids, dtype=np.int64), ~is_fresh, age_ms)
        self._last_poses = {tid: (xy[i], conf[i]) for i, tid in enumerate(ids)}
        return poses

    def _charged_ms(self, ctx: FrameContext) -> dict[str, float]:
        """Compute charged to the budgets on this frame: a module whose cost is fixed (simulated
        or profiled, ``cost.fixed``) is charged that cost per run (per crop for pose), as its
        reward prices it; any other module its measured time when it ran here, else its estimate."""
        charged = dict(ctx.charged_ms)
        for name, module in (("detector", self.detector), ("pose", self.pose)):
            cost = getattr(module, "cost", None)
            if name in ctx.module_ms and cost is not None and not cost.fixed:
                charged[name] = ctx.module_ms[name]
        return charged

    def _scene_state(self, t: float, moving: np.ndarray) -> SceneState:
        tr = self.tracker
        return SceneState(
            t=t,
            track_ids=tr.ids.copy(),
            xyxy=tr.xyxy.copy(),
            class_name=tr.class_name.copy(),
            moving=np.asarray(moving, bool),
            poses=dict(self._last_poses),
            layout_name=None if self.pose is None else self.pose.layout.name,
        )

    def _track_dicts(self, t: float) -> list[dict]:
        """The tracks of the frame at ``t``. ``xyxy`` is always the filter's box at ``t``; a track a
        detection updated on this frame is *measured*, and ``measured_xyxy`` holds that detection's
        box unchanged (as old as its source frame: a late one is predicted forward in ``xyxy``,
        docs/output.md says why). ``age_ms``: since the source frame of its last detection."""
        tr = self.tracker
        if not len(tr):
            return []
        ids = tr.ids.tolist()
        ent = kalman.entropy_blocks(tr.blocks).round(3).tolist()
        boxes = tr.xyxy.round(2).tolist()
        age_ms = (np.maximum(t - tr.last_update_t, 0.0) * 1000.0).round(1).tolist()
        threshold = float(getattr(self.relevance_model, "threshold", DEFAULT_THRESHOLD))
        rel = np.array([self.relevance.get(tid, 1.0) for tid in ids], dtype=float)
        # rounded as arrays, then listed: one numpy call per field, not one round() per track
        out = [
            {
                "id": tid,
                "xyxy": box,
                "class": str(name),
                "class_id": cid,
                "score": score,
                "relevance": r,
                "relevant": relevant,
                "measured": measured,
                "age_ms": age,
                "entropy": e,
            }
            for tid, box, name, cid, score, r, relevant, measured, age, e in zip(
                ids,
                boxes,
                tr.class_name,
                tr.class_id.tolist(),
                tr.score.round(4).tolist(),
                rel.round(4).tolist(),
                (rel > threshold).tolist(),
                tr.observed.tolist(),
                age_ms,
                ent,
            )  # fmt: skip
        ]
        for row in np.flatnonzero(tr.observed).tolist():
            out[row]["measured_xyxy"] = tr.det_xyxy[row].round(2).tolist()
        return out
