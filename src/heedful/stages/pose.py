"""The pose stage: one run on chosen person tracks (a crop each); its keypoints go into the
pose memory, which carries each person's pose with their box while they are skipped. Valued by
the policies themselves (``policy.py``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from heedful.rewards import accuracy as acc_rewards
from heedful.rewards import pose as pose_rewards
from heedful.stages.base import Boxes, Job, Stage
from heedful.tracking.pose_memory import PoseMemory
from heedful.types import Poses

if TYPE_CHECKING:
    from heedful.context import FrameContext
    from heedful.policy import Policy
    from heedful.scheduler import Decision


@dataclass
class PoseJob(Job):
    """A pose run started on frame ``index`` on ``targets`` with their boxes then."""

    targets: list[int]
    boxes: np.ndarray  # (m, 4) xyxy
    sizes: np.ndarray  # (m, 2) w, h of the tracks' state
    box_var: np.ndarray  # (m,) positional variance of the boxes

    @property
    def items(self) -> int:
        return len(self.targets)

    def subset(self, rows: np.ndarray) -> PoseJob:
        """The job on the people at ``rows`` only (a result whose other rows were rejected)."""
        rows = np.asarray(rows, dtype=int)
        targets = [self.targets[i] for i in rows.tolist()]
        return PoseJob(self.index, self.t, targets, self.boxes[rows], self.sizes[rows], self.box_var[rows])


class PoseStage(Stage):
    """A keypoint stage: the whole-body ``pose`` (default) or a part of it under another name. It
    keeps its own pose memory (``memory``: each person's last run, carried with their box) and the
    people whose run is in flight (``pending``)."""

    name = "pose"
    runs_on = "people"
    depends_on = ("detector",)
    builtin = True
    role = "keypoints"
    learns_drift = False  # the whole-body pose learns its drift with pose.learn_drift only

    def __init__(self, module: Any, name: str | None = None) -> None:
        super().__init__(module)
        if name is not None:
            self.name = name
        self.whole = name is None  # the whole-body pose: its poses are the record's (a part's merge)
        self.memory = PoseMemory()
        self.pending: set[int] = set()  # people whose run is in flight

    def decide_with(self, policy: Policy, ctx: FrameContext) -> tuple[Decision, list[int]]:
        return policy.keypoints(self, ctx)

    def job(self, ctx: FrameContext, targets: list[int], late: bool = True) -> PoseJob:
        """Start the pose module on ``targets`` (track ids) of this frame."""
        pipe = self.pipe
        assert pipe is not None
        tr = pipe.tracker
        row_of = {tid: row for row, tid in enumerate(tr.ids.tolist())}
        rows = np.array([row_of[tid] for tid in targets], dtype=int)
        sizes = np.maximum(tr.mean[rows, 2:4], 1.0)
        box_var = tr.position_var(rows)
        hook = getattr(pipe.policy, "keypoints_submitted", None)
        if hook is not None:  # before the run is recorded: the policy reads the ages it ends
            hook(self, list(targets), ctx.t)
        self.pending.update(targets)
        ctx.targets += [tid for tid in targets if tid not in ctx.targets]
        return PoseJob(ctx.frame.index, ctx.t, list(targets), tr.xyxy[rows], sizes, box_var)

    def args(self, job: Job) -> tuple:
        assert isinstance(job, PoseJob)
        return (job.boxes, np.array(job.targets))

    def measured_ms(self) -> float:
        return float(sum(self.module.last_crop_ms))

    def warm_up_args(self, width: int, height: int) -> tuple:
        box = np.array([[width * 0.25, height * 0.1, width * 0.75, height * 0.9]])
        return (box, np.array([-1]))

    def settle(self, job: Job) -> None:
        assert isinstance(job, PoseJob)
        self.pending.difference_update(job.targets)

    def subset(self, job: Job, keep: np.ndarray) -> Job:
        assert isinstance(job, PoseJob)
        return job.subset(keep)

    def apply(self, ctx: FrameContext, job: Job, output: Poses) -> None:
        """Store a pose result computed on ``job``'s frame; it is carried with each box from then."""
        pipe = self.pipe
        assert pipe is not None and isinstance(job, PoseJob)
        pp = pipe.config.pose
        self.pending.difference_update(job.targets)
        live = set(pipe.tracker.ids.tolist())
        base = pose_rewards.sigma_base(self.module.layout.sigma_array, job.sizes[:, 0], job.sizes[:, 1])
        s = np.minimum(np.maximum(output.confidence, pp.confidence_eps), 1 - pp.confidence_eps)
        if pipe.config.variant == "heedful":
            sigmas = pose_rewards.keypoint_sigma(s, base, pp.sigma_floor_px, pp.sigma_floor_fraction)
        else:
            sigmas = pose_rewards.keypoint_sigma(s, base)
        rows = [i for i, tid in enumerate(job.targets) if tid in live]
        ids = [job.targets[i] for i in rows]
        hook = getattr(pipe.policy, "keypoints_residuals", None)
        if hook is not None and (self.learns_drift or pp.learn_drift):  # the drift's labels, before
            # the memory forgets what it carried
            self._residuals(ctx, job, output, rows, ids, sigmas, hook)
        self.memory.record_many(
            ids,
            output.xy[rows],
            output.confidence[rows],
            job.boxes[rows],
            job.t,
            sigmas[rows],
            job.box_var[rows],
        )
        # measured on the frame it arrives on, carried with the box from then on (estimated)
        for i, tid in zip(rows, ids):
            self._fresh(ctx)[tid] = (output.xy[i], output.confidence[i], job.t)
        hook = getattr(pipe.policy, "keypoints_completed", None)
        if hook is not None:
            hook(self, float(output.confidence.sum(axis=1).max(initial=0.0)))

    def _residuals(
        self,
        ctx: FrameContext,
        job: PoseJob,
        output: Poses,
        rows: list[int],
        ids: list[int],
        sigmas: np.ndarray,
        hook: Any,
    ) -> None:
        """The carried keypoints' errors against this run's, per coordinate, for the people run
        on before (keypoints both runs saw, confidence > 0.3), with the variance the value model
        expected the carry to add (the box's change of position and size, the drift constants'
        over the time carried) and the model's own noise both times."""
        pipe = self.pipe
        assert pipe is not None
        table, pp = self.memory.table, pipe.config.pose
        if table is None or not rows:
            return
        slots = self.memory.slots(ids)
        known = np.flatnonzero(slots >= 0)
        if not len(known):
            return
        r = np.asarray(rows)[known]
        s = slots[known]
        carried, _ = self.memory.carry(s, job.boxes[r], job.t, pp.confidence_eps)
        seen = (table.conf_last[s] > 0.3) & (output.confidence[r] > 0.3)
        if not seen.any():
            return
        wh = job.sizes[r]
        moving = np.array([ctx.moving.get(tid, True) for tid in np.asarray(ids)[known].tolist()])
        drift = np.where(moving, pp.drift_moving, pp.drift_still)
        dt = np.maximum(job.t - table.t_last[s], 0.0)
        carry = pose_rewards.carry_variance(  # (m,) per coordinate, as the value model has it
            job.box_var[r] - table.box_var_at_run[s],
            drift * drift * wh[:, 0] * wh[:, 1] * dt,
            pose_rewards.reshape_variance(wh, table.box_wh[s], pp.reshape_var),
        )
        own = table.sigma_last[s] ** 2 + sigmas[r] ** 2
        err2 = np.sum((carried - output.xy[r]) ** 2, axis=2) / 2.0  # per coordinate
        keypoint = np.nonzero(seen)[1]  # each residual's keypoint, in the order seen selects them
        hook(self, err2[seen], np.broadcast_to(carry[:, None], seen.shape)[seen], own[seen], keypoint)

    def _fresh(self, ctx: FrameContext) -> dict[int, tuple[np.ndarray, np.ndarray, float]]:
        """The results of this stage measured on this frame (the whole body's are the record's)."""
        return ctx.fresh if self.whole else ctx.part_fresh.setdefault(self.name, {})

    def finish(self, ctx: FrameContext) -> None:
        """Every person's pose on this frame (``ctx.poses`` for the whole body, ``ctx.part_poses``
        for a part), then forget the people gone."""
        pipe = self.pipe
        assert pipe is not None
        carried = self._carried_poses(ctx)
        ctx.part_poses[self.name] = carried
        if self.whole:
            ctx.poses = carried
        self.memory.prune(pipe.tracker.ids)
        self.pending.intersection_update(pipe.tracker.ids.tolist())

    def boxes_corrected(self, ctx: FrameContext, ids: list[int], old: Boxes, new: Boxes) -> None:
        """heedful (``pose.reanchor``): each carried pose keeps the share of its place that the
        correction does not concern (tracking/pose_memory.py: PoseMemory.reanchor)."""
        pipe = self.pipe
        assert pipe is not None
        if pipe.config.variant == "heedful" and pipe.config.pose.reanchor:
            self.memory.reanchor(ids, old.xyxy, old.var, new.xyxy, new.var)

    def carry_var(self, rows: np.ndarray, slots: np.ndarray, drift_var: np.ndarray) -> np.ndarray:
        """(m,) per-coordinate variance (px^2) the carry added to the memos at table ``slots``,
        carried with the tracks at tracker ``rows``: the box's positional variance gained since the
        run, the articulation drift ``drift_var`` (per unit of box area) times the box's area, and
        the reshape error (rewards/pose.py: carry_variance). The one carry model of the policy's
        pose value and of the poses' score."""
        pipe = self.pipe
        assert pipe is not None
        table = self.memory.table
        assert table is not None
        tr = pipe.tracker
        wh = np.maximum(tr.mean[rows, 2:4], 1.0)
        return pose_rewards.carry_variance(
            tr.position_var(rows) - table.box_var_at_run[slots],
            drift_var * (wh[:, 0] * wh[:, 1]),
            pose_rewards.reshape_variance(wh, table.box_wh[slots], pipe.config.pose.reshape_var),
        )

    def _carried_trust(
        self,
        ctx: FrameContext,
        ids: list[int],
        rows: np.ndarray,
        slots: np.ndarray,
        carried: np.ndarray,
        conf: np.ndarray,
    ) -> np.ndarray:
        """(m,) the share of its keypoint-AP credit each carried pose (``carried``: indices into
        ``ids`` / tracker ``rows`` / memory ``slots``) is expected to have kept
        (rewards/accuracy.py: carried_trust), its carry's variance as the loop models it for every
        policy (:meth:`carry_var`, the articulation drift of the person's motion status over the
        seconds since: ``pose.drift_moving`` / ``drift_still``); the run's own error from its
        confidences."""
        pipe = self.pipe
        assert pipe is not None
        table = self.memory.table
        assert table is not None
        pp = pipe.config.pose
        r, s = rows[carried], slots[carried]
        age_s = ctx.t - table.t_last[s]
        drift_var = pose_rewards.status_drift_var(
            ctx.moving, [ids[i] for i in carried.tolist()], pp.drift_moving, pp.drift_still, age_s
        )
        wh = np.maximum(pipe.tracker.mean[r, 2:4], 1.0)
        base = pose_rewards.sigma_base(self.module.layout.sigma_array, wh[:, 0], wh[:, 1])
        return acc_rewards.carried_trust(
            table.sigma_last[s] ** 2, self.carry_var(r, s, drift_var), base, conf[carried]
        )

    def _carried_poses(self, ctx: FrameContext) -> Poses:
        """Every person's pose on this frame, with its age (since its source frame): measured where a
        run on them arrived here, estimated (carried) elsewhere; people never posed have none. The
        keypoints are the run's own where it was computed on this frame, else the memo carried
        with the current box (a late run's too: its unchanged output is in the record's
        ``pose_measurements``, docs/output.md says why)."""
        pipe = self.pipe
        assert pipe is not None
        tr, pp, layout = pipe.tracker, pipe.config.pose, self.module.layout
        rows = pipe.person_index()
        person_ids = tr.ids[rows].tolist()
        fresh = self._fresh(ctx)
        slots = self.memory.slots(person_ids)
        is_fresh = (
            np.array([tid in fresh for tid in person_ids], dtype=bool) if fresh else np.zeros(len(rows), bool)
        )
        keep = is_fresh | (slots >= 0)
        if not keep.any():
            if self.whole:
                pipe.last_poses = {}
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
                slots[carried], boxes[carried], ctx.t, pp.confidence_eps, pipe.config.horizon_s
            )
            table = self.memory.table
            assert table is not None  # people with a memo have a table row
            source_t[carried] = table.t_last[slots[carried]]
        for row in np.flatnonzero(on_frame).tolist():
            xy[row], conf[row], source_t[row] = fresh[ids[row]]
        age_ms = np.maximum(ctx.t - source_t, 0.0) * 1000.0
        score = conf.mean(axis=1)
        if len(carried):
            score[carried] *= self._carried_trust(ctx, ids, rows, slots, carried, conf)
        tids = np.array(ids, dtype=np.int64)
        poses = Poses.of_checked(xy, conf, layout, boxes, tids, ~is_fresh, age_ms, score)
        if self.whole:  # what relevance reads of the last frame's poses
            pipe.last_poses = {tid: (xy[i], conf[i]) for i, tid in enumerate(ids)}
        return poses
