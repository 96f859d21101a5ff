"""The whole body as three stages, each scheduled on its own (issue 18): ``body`` (MediaPipe Pose's 33
landmarks on the person box), ``hands`` (MediaPipe Hands on crops placed from the body's carried
wrists, 42 points) and ``face`` (Face Mesh on a crop placed from the body's carried head points,
68 points), all keypoint stages on people (:class:`~heedful.stages.pose.PoseStage`: each its own
memory, value and runs). Their outputs merge into COCO-WholeBody-133 for consumers
(:func:`merge_wholebody`: the record's ``poses`` look as the whole-body module's do).

``heedful run --modules detector,body,hands,face`` (or any of them after ``body``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from heedful.layouts import COCO_WHOLEBODY133
from heedful.stages.pose import PoseJob, PoseStage
from heedful.types import Poses

if TYPE_CHECKING:
    from heedful.context import FrameContext

PARTS = ("body", "hands", "face")
BODY = np.asarray((0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28))  # MediaPipe-33 -> COCO-17
# the feet 17-22 (left big toe, small toe, heel, right ...) <- MediaPipe-33; -1: not produced
FEET = np.asarray((31, -1, 29, 32, -1, 30))
FEET_AT = np.asarray((31, 31, 29, 32, 32, 30))  # where a foot point goes (a small toe: on the big toe)
RANGES = {"face": (23, 91), "hands": (91, 133)}


@dataclass
class BodyJob(PoseJob):
    """A part's run on people, with the 33 body landmarks its crops are placed from."""

    body_xy: np.ndarray | None = None  # (m, 33, 2)
    body_vis: np.ndarray | None = None  # (m, 33)


class PartStage(PoseStage):
    """``hands`` or ``face``: a keypoint stage whose crops come from the ``body`` stage's carried
    landmarks of each person (people the body has never been run on: the part's own fallback)."""

    depends_on = ("body",)
    learns_drift = True  # hands and face move unlike the body the drift constants were measured on

    def job(self, ctx: FrameContext, targets: list[int], late: bool = True) -> PoseJob:
        job = super().job(ctx, targets, late)
        pipe = self.pipe
        assert pipe is not None
        body = pipe.stages["body"]
        assert isinstance(body, PoseStage)
        xy, vis = np.zeros((len(targets), 33, 2)), np.zeros((len(targets), 33))
        slots = body.memory.slots(list(targets))
        known = np.flatnonzero(slots >= 0)
        if len(known):
            pp = pipe.config.pose
            xy[known], vis[known] = body.memory.carry(
                slots[known], job.boxes[known], ctx.t, pp.confidence_eps, pipe.config.horizon_s
            )
        return BodyJob(job.index, job.t, job.targets, job.boxes, job.sizes, job.box_var, xy, vis)

    def args(self, job: Any) -> tuple:
        return (
            job.boxes,
            np.array(job.targets),
            getattr(job, "body_xy", None),
            getattr(job, "body_vis", None),
        )

    def subset(self, job: Any, keep: np.ndarray) -> PoseJob:
        rows = np.asarray(keep, dtype=int)
        sub = job.subset(rows)
        if isinstance(job, BodyJob) and job.body_xy is not None and job.body_vis is not None:
            return BodyJob(
                sub.index,
                sub.t,
                sub.targets,
                sub.boxes,
                sub.sizes,
                sub.box_var,
                job.body_xy[rows],
                job.body_vis[rows],
            )
        return sub

    def warm_up_args(self, width: int, height: int) -> tuple:
        return (*super().warm_up_args(width, height), None, None)


def build_part_stages(names: list[str]) -> list[PoseStage]:
    """The stages of the parts among ``names`` (in :data:`PARTS` order)."""
    from heedful.modules.mediapipe_parts import MediaPipeFace, MediaPipeHands
    from heedful.modules.mediapipe_pose import MediaPipePose

    out: list[PoseStage] = []
    if "body" in names:
        body = PoseStage(MediaPipePose(layout="mediapipe33"), name="body")
        body.learns_drift = True
        out.append(body)
    if "hands" in names:
        out.append(PartStage(MediaPipeHands(), name="hands"))
    if "face" in names:
        out.append(PartStage(MediaPipeFace(), name="face"))
    return out


def merge_wholebody(parts: dict[str, Poses]) -> Poses | None:
    """The parts' poses of this frame (by stage name) as COCO-WholeBody-133, one row per person
    any part has: body 0-16 and feet 17-22 from ``body``'s 33 landmarks, face 23-90 and hands
    91-132 from theirs; a part a person lacks has confidence 0, placed on the body's nose / wrist
    (or the person box's centre). A person's pose is measured when every part they have was
    measured on this frame, and its age is its oldest part's; its score the mean over the 133
    points of each one's confidence times the trust its part's carry kept (the part's score over
    its mean confidence)."""
    present = {name: poses for name, poses in parts.items() if name in PARTS and len(poses)}
    if not present:
        return None
    ids: list[int] = []
    for poses in present.values():
        ids += [int(t) for t in poses.track_id.tolist() if int(t) not in ids]
    n = len(ids)
    row_of = {tid: i for i, tid in enumerate(ids)}
    xy, conf = np.zeros((n, 133, 2)), np.zeros((n, 133))
    boxes = np.zeros((n, 4))
    estimated = np.zeros(n, bool)
    age = np.zeros(n)
    filled = np.zeros((n, 3), bool)  # body, face, hands
    trust = np.ones((n, 133))  # each point's part's kept trust
    for name, poses in present.items():
        rows = np.array([row_of[int(t)] for t in poses.track_id.tolist()], dtype=int)
        mean = poses.confidence.mean(axis=1)
        kept = np.where(mean > 0, np.minimum(poses.score / np.maximum(mean, 1e-12), 1.0), 1.0)
        lo, hi = (0, 23) if name == "body" else RANGES[name]
        trust[rows, lo:hi] = kept[:, None]
        boxes[rows] = poses.box
        estimated[rows] |= poses.estimated
        age[rows] = np.maximum(age[rows], poses.age_ms)
        if name == "body":
            xy[rows, :17], conf[rows, :17] = poses.xy[:, BODY], poses.confidence[:, BODY]
            xy[rows, 17:23] = poses.xy[:, FEET_AT]
            conf[rows, 17:23] = np.where(FEET >= 0, poses.confidence[:, FEET_AT], 0.0)
            filled[rows, 0] = True
        else:
            lo, hi = RANGES[name]
            xy[rows, lo:hi], conf[rows, lo:hi] = poses.xy, poses.confidence
            filled[rows, 1 if name == "face" else 2] = True
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2
    for i in range(n):  # a part a person lacks: on the body's anchor point, or the box's centre
        if not filled[i, 0]:
            xy[i, :23] = centre[i]
        if not filled[i, 1]:
            xy[i, 23:91] = xy[i, 0] if filled[i, 0] else centre[i]
        if not filled[i, 2]:
            xy[i, 91:112] = xy[i, 9] if filled[i, 0] else centre[i]
            xy[i, 112:133] = xy[i, 10] if filled[i, 0] else centre[i]
    return Poses(
        xy,
        conf,
        COCO_WHOLEBODY133,
        box=boxes,
        track_id=np.array(ids, dtype=np.int64),
        estimated=estimated,
        age_ms=age,
        score=(conf * trust).mean(axis=1),
    )
