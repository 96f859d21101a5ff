"""The detector stage: one run on the whole frame; its boxes update the pipeline's tracker, which
carries them (predicted) while it is skipped. Valued by the policies themselves (``policy.py``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from heedful.stages.base import Boxes, Job, Stage
from heedful.types import Detections

if TYPE_CHECKING:
    from heedful.context import FrameContext
    from heedful.policy import Policy
    from heedful.scheduler import Decision
    from heedful.tracking.tracker import Tracker


@dataclass
class DetectorJob(Job):
    """A detector run started on frame ``index`` (time ``t``), with the tracks as they were and
    the frame's image (the tracker's appearance cue reads the detections' boxes in it)."""

    snapshot: dict[str, Any] | None  # None: fused on the frame it was started on (no late result)
    image: np.ndarray | None = None


class DetectorStage(Stage):
    name = "detector"
    runs_on = "frame"
    builtin = True
    role = "boxes"

    def decide_with(self, policy: Policy, ctx: FrameContext) -> tuple[Decision, list[int]]:
        return policy.detector(ctx), []

    def job(self, ctx: FrameContext, targets: list[int], late: bool = True) -> DetectorJob:
        """Start the detector on this frame. ``late``: its result may arrive on a later frame, so
        the tracks are kept as they are now to fuse it at this frame's time (``False`` for a run
        fused before the frame closes, as :meth:`Pipeline.step`'s)."""
        pipe = self.pipe
        assert pipe is not None
        hook = getattr(pipe.policy, "detector_submitted", None)
        if hook is not None:
            hook(ctx.t)
        snapshot = None
        if late:  # the tracks to fuse its result into, kept (before this frame's flow: Pipeline)
            snapshot = pipe.tracks_for_detection(ctx.frame.index) or pipe.tracker.snapshot()
        return DetectorJob(ctx.frame.index, ctx.t, snapshot, ctx.frame.image)

    def _corrected(self, ctx: FrameContext, before: tuple[list[int], Boxes]) -> None:
        """Tell every stage which tracks this result moved (``Stage.boxes_corrected``)."""
        pipe = self.pipe
        assert pipe is not None
        ids_then, old = before
        ids_now, new = _boxes(pipe.tracker)
        row = {tid: i for i, tid in enumerate(ids_then)}
        both = [(row[tid], i) for i, tid in enumerate(ids_now) if tid in row]
        if not both:
            return
        a, b = (np.array(x, dtype=int) for x in zip(*both))
        ids = [ids_now[i] for i in b.tolist()]
        for stage in pipe.stages.values():
            stage.boxes_corrected(ctx, ids, Boxes(old.xyxy[a], old.var[a]), Boxes(new.xyxy[b], new.var[b]))

    def apply(self, ctx: FrameContext, job: Job, output: Detections) -> None:
        """Fuse a detector result computed on ``job``'s frame: at that frame's time, then
        predicted forward to now when it arrives late (docs/streaming.md)."""
        pipe = self.pipe
        assert pipe is not None and isinstance(job, DetectorJob)
        tr, size = pipe.tracker, (ctx.frame.height, ctx.frame.width)
        late = ctx.t - job.t
        before = _boxes(tr)  # what the estimates carried with the boxes follow until now
        if late > 0:
            if job.snapshot is None:
                raise ValueError(
                    f"detector result of frame {job.index} arrived at t={ctx.t} (started at t={job.t}) but its "
                    "job kept no snapshot of the tracks: start a run that may land late with late=True"
                )
            tr.restore(job.snapshot)
            tr.observed[:] = False  # observed: by this run (not by one fused on the snapshot's frame)
        elif (unflowed := pipe.tracks_for_detection(job.index)) is not None:
            tr.restore(unflowed)  # this frame's detection supersedes the flow into it
        pipe.detections_fused()
        result = tr.update(output, job.t, size, job.image)
        fused = getattr(pipe.policy, "detections_fused", None)
        if fused is not None:  # the run's residuals and births: what the value model learns from
            fused(result)
        if late > 0 and not pipe.carry_late(job.index, job.t, ctx.frame.index, ctx.moving):
            camera = pipe.camera_since(job.index, ctx.frame.index)
            if camera is not None:  # the view moved since the run's frame: so do its tracks
                tr.compensate(camera)
            moving = np.array([ctx.moving.get(int(i), True) for i in tr.ids], dtype=bool)
            if len(tr):
                observed = tr.observed.copy()
                tr.predict(late, *pipe.config.motion.scales(moving, late))
                tr.observed[:] = observed  # observed, on the frame it was computed on
        if late > 0:
            result.died += tr.drop_outside(size)
        self._corrected(ctx, before)
        ctx.born += result.born
        ctx.died += result.died
        for tid in result.born:
            pipe.relevance[tid] = pipe.config.detection.new_object_relevance


def _boxes(tr: Tracker) -> tuple[list[int], Boxes]:
    """The reported tracks' ids and boxes, with each box's mean positional variance (of cx, cy)."""
    return tr.ids.tolist(), Boxes(tr.xyxy.copy(), tr.position_var())
