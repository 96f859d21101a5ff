"""The scheduling loop: one :meth:`Pipeline.step` per frame.

Per frame (paper Fig. 1): scene analysis on the previous frame's tracks (and the camera's own
motion, which moves the tracks with the view) -> tracker predict (process noise scaled by motion) -> relevance -> detector decision -> detector run and track
update -> pose decision (after the detector, so a person found on this frame is posed on it) ->
pose run on the selected people -> carried poses for the rest -> budget update -> a
:class:`FrameRecord` saying what ran and why.

The modules are :class:`~heedful.stages.base.Stage` s (the module contract: the detector, the pose
module and any others declared, in dependency order); the loop names none of them. The phases are
public so that a streaming driver (the simulated clock of the benchmark, the live runtime) can run
modules asynchronously: :meth:`begin`, then :meth:`decide_and_start` (each stage's decision and,
for those to run, a job (``stage.job``) handed to the driver's start) and, when a result arrives,
possibly frames later, :meth:`apply_attempt`, which fuses it at the time of the frame it was
computed on (``stage.apply``); :meth:`finish` closes the frame. :meth:`step` is all of it,
synchronously. Who decides is a :class:`~heedful.policy.Policy` (heedful's by default).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from heedful.config import Config
from heedful.context import FrameContext, Launch
from heedful.layouts import COCO_WHOLEBODY133, KeypointLayout
from heedful.modules.base import DetectorModule, PoseModule
from heedful.modules.guard import Attempt, GuardedModule
from heedful.policy import HeedfulPolicy, Policy
from heedful.scene.camera import compose
from heedful.scene.regions import SceneAnalyzer
from heedful.scene.relevance import DEFAULT_THRESHOLD, RelevanceModel, SceneState, UniformRelevance
from heedful.scheduler import Decision
from heedful.stages.base import Job, Stage, in_dependency_order
from heedful.stages.detector import DetectorStage
from heedful.stages.parts import PARTS, merge_wholebody
from heedful.stages.pose import PoseStage
from heedful.timebase import TimeBase
from heedful.tracking import kalman
from heedful.tracking.bytetrack import ByteTrackTracker
from heedful.tracking.flow import FlowMeasurement, box_flow
from heedful.tracking.pose_memory import PoseMemory
from heedful.tracking.tracker import Tracker
from heedful.types import KEYPOINT_MIN_CONF, Frame, Poses

CAMERA_LOG_FRAMES = 300  # frames of camera motion (and flow) kept for late detector results


def _trim(log: dict, index: int) -> None:
    """Forget a per-frame log's entries older than :data:`CAMERA_LOG_FRAMES` before ``index``."""
    if len(log) > CAMERA_LOG_FRAMES:
        for old in [i for i in log if i < index - CAMERA_LOG_FRAMES]:
            del log[old]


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
    outputs: dict[str, object] = field(default_factory=dict)  # per declared stage beyond detector and pose
    flow_boxes: int = 0  # boxes the optical flow worked on (tracking/flow.py): its cost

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
                    "score": round(float(self.poses.score[i]), 4),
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
        if self.outputs:
            out["outputs"] = self.outputs
        if full:
            out["scene"] = self.scene
        return out


def _keypoints(xy: np.ndarray, confidence: np.ndarray) -> list:
    """[[x, y, confidence], ...] rounded to 0.01, as the frame record writes keypoints."""
    return np.round(np.concatenate([xy, confidence[:, None]], axis=1), 2).tolist()


class Pipeline:
    """Schedules a detector, (optionally) a pose module and any other declared stages over a stream
    of frames."""

    def __init__(
        self,
        detector: DetectorModule,
        pose: PoseModule | None = None,
        config: Config | None = None,
        relevance: RelevanceModel | None = None,
        clock: Callable[[], float] = time.perf_counter,
        policy: Policy | None = None,
        stages: list[Stage] | tuple[Stage, ...] = (),
        tracker: Tracker | None = None,
    ) -> None:
        self.config = config or Config()
        self.detector = detector
        self.pose = pose
        self.relevance_model: RelevanceModel = relevance or UniformRelevance()
        self.clock = clock
        self.tracker = tracker if tracker is not None else Tracker(self.config.tracker)
        # frame index -> the camera's motion from the frame before (frame pixels), while it moves:
        # a late detector result is carried through the frames since its own (camera_since)
        self.camera_log: dict[int, np.ndarray] = {}
        self._prev_image: np.ndarray | None = None  # the previous frame (the flow's, tracking/flow.py)
        # per frame with flow on: its time and the flow measured into it (the track ids and their
        # measurement), kept as the camera's are, to carry a late detector result forward
        self.flow_log: dict[int, tuple[float, np.ndarray, FlowMeasurement | None]] = {}
        # the tracks as they were before this frame's flow was fused (frame index, snapshot): a
        # detection of this frame supersedes the flow into it (tracks_for_detection)
        self._unflowed: tuple[int, dict] | None = None
        self.scene = SceneAnalyzer(self.config.scene_params)
        self._no_memory = PoseMemory()  # the memory and pending set of a pipeline without pose
        self.timebase = TimeBase()
        self.relevance: dict[int, float] = {}
        self._no_pending: set[int] = set()
        self.last_poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # the last frame's, for relevance
        self._people: tuple[np.ndarray | None, np.ndarray] = (None, np.zeros(0, dtype=np.int64))
        declared = [DetectorStage(detector)] + ([PoseStage(pose)] if pose is not None else []) + list(stages)
        # the scheduled modules, each after those it depends on (stages/base.py: the contract)
        self.stages: dict[str, Stage] = {stage.name: stage for stage in in_dependency_order(declared)}
        for stage in self.stages.values():
            stage.bind(self)
        self.policy = policy or HeedfulPolicy()
        self.policy.bind(self)
        # every run of a module goes through its guard (modules/guard.py)
        self.guards = {
            name: GuardedModule(st.module, self.config.guard, name) for name, st in self.stages.items()
        }

    @property
    def memory(self) -> PoseMemory:
        """The whole-body pose stage's memory (each person's last pose, carried with their box)."""
        stage = self.stages.get("pose")
        return stage.memory if isinstance(stage, PoseStage) else self._no_memory

    @property
    def pose_pending(self) -> set[int]:
        """The people whose whole-body pose run is in flight."""
        stage = self.stages.get("pose")
        return stage.pending if isinstance(stage, PoseStage) else self._no_pending

    @property
    def pose_layout(self) -> KeypointLayout | None:
        """The layout of the records' poses: the whole-body module's, the parts' merge
        (COCO-WholeBody-133), or None without poses."""
        if self.pose is not None:
            return self.pose.layout
        return COCO_WHOLEBODY133 if any(name in PARTS for name in self.stages) else None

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

        def run(name: str, job: Job) -> None:
            t_run = self.clock()
            attempt = self.guards[name].call(ctx.t, frame, *self.stages[name].args(job))
            ctx.module_ms[name] = (self.clock() - t_run) * 1000.0
            self.apply_attempt(ctx, job, attempt, name)  # fused now: later decisions see it

        self.decide_and_start(ctx, lambda name: self.guards[name].ready(ctx.t), run, late=False)
        return self.finish(ctx)

    def decide_and_start(
        self,
        ctx: FrameContext,
        may_start: Callable[[str], bool],
        start: Callable[[str, Job], None],
        late: bool = True,
    ) -> Launch:
        """The decisions of one frame, for every driver (:meth:`step`, the simulated clock, the live
        runtime): each stage's in dependency order (the detector's before the pose module's, so that
        a result ``start`` fuses at once is seen). A stage whose decision is to run gets a job
        (``stage.job``; a stage on people, on the targets its decision chose) and is handed to
        ``start`` when ``may_start(name)`` allows (its guard is ready, no run of it in flight).
        ``late``: a result may arrive on a later frame (the job keeps what fusing it then needs)."""
        out = Launch()
        for name, stage in self.stages.items():
            decision, targets = self.policy.decide(stage, ctx)
            ctx.decisions[name] = decision
            if stage.runs_on == "people":
                out.targets_wanted[name] = list(targets)
                if not targets:
                    continue
            elif not decision.run:
                continue
            out.wanted.append(name)
            if may_start(name):
                job = stage.job(ctx, list(targets), late)
                ctx.charged_ms[name] = ctx.charged_ms.get(name, 0.0) + stage.charge_ms(job)
                start(name, job)
                out.started.append(name)
                if stage.runs_on == "people":
                    out.targets_started[name] = list(targets)
        return out

    def camera_since(self, index: int, until: int) -> np.ndarray | None:
        """The camera's motion from frame ``index`` to frame ``until`` (composed, frame pixels), or
        None when it did not move (or moved before the log's memory: nothing is compensated)."""
        moves = [self.camera_log[i] for i in range(index + 1, until + 1) if i in self.camera_log]
        if not moves:
            return None
        total = moves[0]
        for later in moves[1:]:
            total = compose(later, total)
        return total

    # -- phases ----------------------------------------------------------------------------------
    def begin(self, frame: Frame) -> FrameContext:
        """Time, scene analysis, relevance and the tracker's prediction for ``frame``."""
        start = self.clock()
        t, dt = self.timebase.advance(frame.t, frame.index)
        prev_ids = self.tracker.ids.copy()
        # where the boxes were on the previous frame (before the camera moved them): the flow's start
        flowing = self.config.carried_by_flow and not isinstance(self.tracker, ByteTrackTracker)
        prev_boxes = self.tracker.xyxy.copy() if flowing else None
        prev_shadow = self.tracker.flow_xyxy if flowing else None
        analysis = self.scene.analyze(frame.image, self.tracker.xyxy)
        if analysis.camera is not None:  # the camera moved: the tracks move with the view
            self.tracker.compensate(analysis.camera)
            self.camera_log[frame.index] = analysis.camera
            _trim(self.camera_log, frame.index)
        moving = dict(zip(prev_ids.tolist(), analysis.moving.tolist()))
        state = self._scene_state(t, analysis.moving)
        if dt is not None and len(self.tracker):
            motion = self.config.motion.scales(
                analysis.moving, dt, analysis.patch_cr, self.config.scene.epsilon
            )
            self.tracker.predict(dt, *motion)
        else:
            self.tracker.observed[:] = False
        flowed = self._follow_flow(frame, t, dt, prev_ids, prev_boxes, prev_shadow)
        rel = np.asarray(self.relevance_model.relevance(state), float).reshape(-1)
        rel = np.minimum(np.maximum(rel, 0.0), 1.0)  # np.clip's numbers, without its Python overhead
        self.relevance = dict(zip(prev_ids.tolist(), rel.tolist())) if len(rel) == len(prev_ids) else {}
        ctx = FrameContext(frame, t, dt, analysis, moving, start)
        ctx.flow_boxes = flowed
        ctx.died = self.tracker.drop_outside((frame.height, frame.width))
        for stage in self.stages.values():
            stage.begin(ctx)
        return ctx

    def apply_attempt(self, ctx: FrameContext, job: Job, attempt: Attempt, name: str) -> None:
        """Fuse a guarded run of stage ``name``: its faults go to the frame's record; nothing usable
        is not fused (the estimates carry on, as on a frame without the module); a result on people
        with some rows rejected is fused for the others (modules/guard.py)."""
        stage = self.stages[name]
        ctx.faults += attempt.faults
        stage.settle(job)
        if attempt.output is None:
            return
        stage.apply(ctx, job if attempt.keep is None else stage.subset(job, attempt.keep), attempt.output)

    def finish(self, ctx: FrameContext) -> FrameRecord:
        """Carry what was not refreshed (each stage's estimate), account compute, record the frame."""
        for stage in self.stages.values():
            stage.finish(ctx)
        if ctx.poses is None and ctx.part_poses:  # the parts' poses, as the whole body's
            ctx.poses = merge_wholebody(ctx.part_poses)
        charged = self._charged_ms(ctx)
        self.policy.account(ctx, charged)
        ran: list[str] = [name for name in self.stages if name in ctx.module_ms]
        sched_ms = (self.clock() - ctx.start) * 1000.0 - sum(ctx.module_ms.values())
        a = ctx.analysis
        outputs = {
            name: out
            for name, st in self.stages.items()
            if not st.builtin and (out := st.outputs(ctx)) is not None
        }
        return FrameRecord(
            index=ctx.frame.index,
            t=ctx.t,
            ran=ran,
            decisions=ctx.decisions,
            tracks=self._track_dicts(ctx.t),
            poses=ctx.poses,
            scheduler_ms=sched_ms,
            module_ms=ctx.module_ms,
            pose_targets=ctx.targets,
            scene={"bg_cr": a.bg_cr, "bg_hist": a.bg_hist, "bg_changed": a.bg_changed},
            faults=ctx.faults,
            degraded=[name for name, guard in self.guards.items() if guard.degraded],
            pose_measurements={tid: (xy, conf) for tid, (xy, conf, t) in ctx.fresh.items() if t != ctx.t},
            outputs=outputs,
            flow_boxes=ctx.flow_boxes,
        )

    # -- helpers ---------------------------------------------------------------------------------
    def _follow_flow(
        self,
        frame: Frame,
        t: float,
        dt: float | None,
        prev_ids: np.ndarray,
        prev_boxes: np.ndarray | None,
        prev_shadow: np.ndarray | None,
    ) -> int:
        """Carry the tracks by optical flow from the previous frame to ``frame`` (tracking/flow.py):
        each box's measured move and scale change, from where it was on the previous frame, is
        fused as a measurement of the step (Tracker.follow) and logged (:meth:`carry_late`).
        Returns the boxes worked on (what the flow cost). ``prev_boxes`` None: the flow is off
        (by the config, or for the ByteTrack yardstick, which is ByteTrack as published)."""
        prev, self._prev_image = self._prev_image, frame.image
        if prev_boxes is None or prev_shadow is None:
            return 0
        tr = self.tracker
        self.flow_log[frame.index] = (t, np.zeros(0, np.int64), None)
        _trim(self.flow_log, frame.index)
        if prev is None or dt is None or prev.shape != frame.image.shape or not len(prev_ids):
            return 0
        if not np.array_equal(tr.ids, prev_ids):  # (nothing between the two frames changes them)
            return 0
        flow = box_flow(prev, frame.image, prev_boxes, self.config.flow, dt)
        if flow.ok.any():
            self._unflowed = (frame.index, tr.snapshot())
            rows = np.flatnonzero(flow.ok)
            measured = flow.take(rows)
            tr.follow(measured, rows, prev_boxes[rows], prev_shadow[rows])
            self.flow_log[frame.index] = (t, prev_ids[rows].copy(), measured)
        return flow.tried

    def tracks_for_detection(self, index: int) -> dict | None:
        """The tracks a detector result of frame ``index`` is to be fused into: as they were
        before that frame's flow when it was fused there and nothing has changed them since
        (the detection supersedes the flow into its own frame: both measure that frame, and the
        flow's error is not independent of the detection's), else None (as they are)."""
        if self._unflowed is not None and self._unflowed[0] == index:
            return self._unflowed[1]
        return None

    def detections_fused(self) -> None:
        """A detector result was fused: the tracks before this frame's flow are history."""
        self._unflowed = None

    def carry_late(self, index: int, t: float, until: int, moving: dict[int, bool]) -> bool:
        """Bring the tracks, fused with a detector result of frame ``index`` (time ``t``), forward
        to frame ``until`` as the frames between moved them: per frame, the camera's motion, the
        prediction and the flow measured into it (each move and scale applied to where the box is
        now).
        False, with nothing done, when no flow was logged for ``until`` (flow off: the caller
        predicts in one step)."""
        if until not in self.flow_log:
            return False
        tr = self.tracker
        observed = tr.observed.copy() if len(tr) else None
        for f in sorted(i for i in self.flow_log if index < i <= until):
            t_f, ids, flow = self.flow_log[f]
            before, shadow = tr.xyxy.copy(), tr.flow_xyxy
            if f in self.camera_log:
                tr.compensate(self.camera_log[f])
            if not (len(tr) and t_f > t):
                continue
            still = np.array([moving.get(int(i), True) for i in tr.ids], dtype=bool)
            tr.predict(t_f - t, *self.config.motion.scales(still, t_f - t))
            t = t_f
            at = {int(i): k for k, i in enumerate(tr.ids.tolist())}
            pairs = [(at[int(i)], k) for k, i in enumerate(ids.tolist()) if int(i) in at]
            if flow is not None and pairs:
                rows, cols = np.array(pairs).T
                tr.follow(flow.take(cols), rows, before[rows], shadow[rows])
        if observed is not None and len(observed) == len(tr):
            tr.observed[:] = observed  # observed, on the frame it was computed on
        return True

    def _charged_ms(self, ctx: FrameContext) -> dict[str, float]:
        """Compute charged to the budgets on this frame: a module whose cost is fixed (simulated
        or profiled, ``cost.fixed``) is charged that cost per run (per crop for pose), as its
        reward prices it; any other module its measured time when it ran here, else its estimate."""
        charged = dict(ctx.charged_ms)
        for name, stage in self.stages.items():
            cost = getattr(stage.module, "cost", None)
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
            poses=dict(self.last_poses),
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
        velocity = tr.mean[:, 4:6].round(1).tolist()
        track_age = np.maximum(t - tr.born_t, 0.0).round(3).tolist()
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
                "velocity": v,
                "track_age_s": life,
                "hits": hits,
                "entropy": e,
            }
            for tid, box, name, cid, score, r, relevant, measured, age, v, life, hits, e in zip(
                ids,
                boxes,
                tr.class_name,
                tr.class_id.tolist(),
                tr.score.round(4).tolist(),
                rel.round(4).tolist(),
                (rel > threshold).tolist(),
                tr.observed.tolist(),
                age_ms,
                velocity,
                track_age,
                tr.hits.tolist(),
                ent,
            )  # fmt: skip
        ]
        for row in np.flatnonzero(tr.observed).tolist():
            out[row]["measured_xyxy"] = tr.det_xyxy[row].round(2).tolist()
        return out
