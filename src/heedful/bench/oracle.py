"""The clairvoyant upper bound: the ``oracle-frontier`` curve.

An offline scheduler that sees the whole ``always`` reference and chooses on which frames each
module runs (and on which people the pose module runs), on the same simulated clock, device model,
cost-jitter seeds and real module outputs as the online policies. The exact optimum is
intractable; this is a search, seeded with the online policies' own schedules and improved:

1. **Seeds.** Every policy and sweep point's realised schedule (the frames each module *started*
   on, and the pose run's people), per cost seed. Replayed by :class:`SchedulePolicy` under the
   same seed and configuration, a schedule reproduces its policy's stream exactly (the clock and
   the modules are deterministic; ``tests/bench/test_oracle.py``), so every online policy's point
   is one of the frontier's candidates and the frontier dominates it by construction.
2. **Pruning with hindsight.** From each seed schedule on the Pareto front of either axis, the
   runs that the reference says changed least are dropped: a detector run's value is the number of
   confident reference boxes of its frame without a partner of IoU >= ``box_tol`` on the frame
   of the previous kept run (and the reverse), a pose run's is one minus the OKS of the reference
   people between its frame and the previous kept pose run's. The ``PRUNE`` shares of the
   lowest-valued runs are dropped, each module in turn, and both at the largest share; the pruned
   schedules are replayed and scored like any policy.

The curve is the Pareto set of all candidates per axis (heedful.bench.frontier interpolates it);
each point carries the same metrics as a policy, its ``budget_ms_per_s`` (its ``total_ms_per_s``)
and ``runs``. It is an upper bound only as good as its search: a policy above it would mean the
search is wrong, and the test holds every policy to it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from heedful.bench.needs import NeedParams, PoseRows
from heedful.bench.policies import _decision
from heedful.bench.trace import Trace
from heedful.policy import Policy
from heedful.scheduler import Decision
from heedful.types import box_iou

if TYPE_CHECKING:
    from heedful.context import FrameContext
    from heedful.runtime.replay import SimFrame

PRUNE = (0.25, 0.5)  # shares of the lowest-valued runs dropped (each module, then both at the largest)


@dataclass(frozen=True)
class Schedule:
    """Which frames each module starts on, the pose run's people, and the config it ran with."""

    detector: frozenset[int]
    pose: dict[int, tuple[int, ...]]  # frame -> track ids (the replay's own tracker ids)
    config_of: str  # the policy whose configuration the replay uses (config_for)

    @classmethod
    def of(cls, frames: Sequence[SimFrame], policy: str) -> Schedule:
        det = frozenset(f.index for f in frames if "detector" in f.started)
        pose = {f.index: tuple(f.pose_started) for f in frames if "pose" in f.started}
        return cls(det, pose, policy)

    def without(self, det: set[int], pose: set[int]) -> Schedule:
        return Schedule(
            self.detector - det, {k: v for k, v in self.pose.items() if k not in pose}, self.config_of
        )


class SchedulePolicy(Policy):
    """Starts each module exactly on a :class:`Schedule`'s frames; the pose module on the
    schedule's people that are tracked (all tracked people when none of them is)."""

    name = "schedule"

    def __init__(self, schedule: Schedule) -> None:
        self.schedule = schedule

    def detector(self, ctx: FrameContext) -> Decision:
        run = ctx.frame.index in self.schedule.detector
        return _decision("detector", run, "scheduled", self.pipe.detector.cost_ms)

    def pose(self, ctx: FrameContext) -> tuple[Decision, list[int]]:
        pipe = self.pipe
        assert pipe.pose is not None
        wanted = self.schedule.pose.get(ctx.frame.index)
        if wanted is None:
            return _decision("pose", False, "", 0.0), []
        ids = pipe.tracker.ids[pipe.person_index()].tolist()
        targets = [i for i in wanted if i in ids] or ids
        return _decision("pose", bool(targets), "scheduled", pipe.pose.cost_ms * len(targets)), targets


def detector_values(trace: Trace, frames: Sequence[int], p: NeedParams) -> dict[int, float]:
    """The hindsight value of each detector run of ``frames`` (sorted): boxes that appeared, left or
    moved (IoU < ``box_tol``) since the previous run's frame; the first run is worth infinity."""
    out: dict[int, float] = {}
    prev = None
    names = trace.class_names
    for k in sorted(frames):
        s = slice(int(trace.det_offsets[k]), int(trace.det_offsets[k + 1]))
        keep = trace.det_score[s] >= p.score_hi
        cur = (trace.det_xyxy[s][keep], names[trace.det_class[s][keep]])
        if prev is None:
            out[k] = np.inf
        else:
            iou = np.where(cur[1][:, None] == prev[1][None, :], box_iou(cur[0], prev[0]), 0.0)
            a = (iou.max(axis=1) < p.box_tol).sum() if iou.size else len(cur[0])
            b = (iou.max(axis=0) < p.box_tol).sum() if iou.size else len(prev[0])
            out[k] = float(a + b)
        prev = cur
    return out


def pose_values(trace: Trace, frames: Sequence[int], p: NeedParams) -> dict[int, float]:
    """The hindsight value of each pose run of ``frames``: summed over the reference people of its
    frame, one minus their OKS against the previous run's frame (1 for a person not there)."""
    rows = PoseRows(trace, p.conf_min)
    out: dict[int, float] = {}
    prev: dict[int, int] | None = None
    for k in sorted(frames):
        cur = rows.people(k)
        if prev is None:
            out[k] = np.inf
        else:
            both = [t for t in cur if t in prev]
            oks = rows.oks([cur[t] for t in both], [prev[t] for t in both]) if both else np.zeros(0)
            out[k] = float((1.0 - oks).sum() + (len(cur) - len(both)) + (len(prev) - len(both)))
        prev = cur
    return out


def _lowest(values: dict[int, float], share: float) -> set[int]:
    """The ``share`` (rounded down) of the runs of lowest value; a first run (infinite value) is
    never dropped."""
    droppable = [k for k in values if np.isfinite(values[k])]
    n = min(int(share * len(values)), len(droppable))
    ranked = sorted(droppable, key=lambda k: (values[k], k))
    return set(ranked[:n])


def pruned(schedule: Schedule, trace: Trace, p: NeedParams) -> list[tuple[str, Schedule]]:
    """The pruned variants of ``schedule`` (module docstring, step 2), named by what was dropped."""
    dv = detector_values(trace, sorted(schedule.detector), p)
    pv = pose_values(trace, sorted(schedule.pose), p) if trace.layout is not None else {}
    out = []
    for share in PRUNE:
        out.append((f"det-{share:g}", schedule.without(_lowest(dv, share), set())))
        if pv:
            out.append((f"pose-{share:g}", schedule.without(set(), _lowest(pv, share))))
    if pv:
        share = PRUNE[-1]
        out.append((f"both-{share:g}", schedule.without(_lowest(dv, share), _lowest(pv, share))))
    return out


def _front(candidates: Sequence[dict[str, Any]], axis: str) -> list[dict[str, Any]]:
    """The Pareto candidates on ``axis`` against ``total_ms_per_s``, by increasing compute."""
    scored = [c for c in candidates if c.get(axis) is not None]
    out: list[dict[str, Any]] = []
    for cand in sorted(scored, key=lambda c: (c["total_ms_per_s"], -c[axis])):
        if not out or cand[axis] > out[-1][axis]:
            out.append(cand)
    return out


def oracle_frontier(
    seeds: dict[str, list[Schedule]],
    scored: dict[str, dict[str, Any]],
    run: Callable[[list[list[Schedule]]], list[dict[str, Any]]],
    trace: Trace,
    p: NeedParams,
    axes: Sequence[str] = ("stream_ap", "stream_ap_person", "stream_pose_ap"),
) -> list[dict[str, Any]]:
    """The ``oracle-frontier`` curve (module docstring). ``seeds``: per policy, its schedule under
    each cost seed; ``scored``: the policies' metrics (the seed schedules replay to them exactly);
    ``run``: replays schedules (one per seed, for each candidate) and returns each candidate's
    aggregated metrics, in order (heedful.bench.pool may run them side by side)."""
    candidates = [{"policy": f"schedule:{name}", **m} for name, m in scored.items()]
    grow = sorted({c["policy"].removeprefix("schedule:") for axis in axes for c in _front(candidates, axis)})
    labels, plans = [], []
    for name in grow:
        variants = [pruned(s, trace, p) for s in seeds[name]]
        for j, (label, _) in enumerate(variants[0]):
            labels.append(f"schedule:{name}:{label}")
            plans.append([v[j][1] for v in variants])
    candidates += [{"policy": label, **m} for label, m in zip(labels, run(plans))]
    keep: dict[str, dict[str, Any]] = {}
    for axis in axes:
        for cand in _front(candidates, axis):
            keep[cand["policy"]] = cand
    points = sorted(keep.values(), key=lambda c: c["total_ms_per_s"])
    return [{**c, "budget_ms_per_s": c["total_ms_per_s"]} for c in points]
