"""The module contract: what the loop needs to know about a perception module it schedules.

A :class:`Stage` wraps one module (the model: ``cost``, ``cost_ms``, ``backend``, called as
``module(frame, *stage.args(job))``) and declares, in one place:

- ``name``: how records, budgets and configs name it (``decisions``, ``ran``, ``lambdas``);
- ``runs_on``: ``"frame"`` (one run on the whole frame) or ``"people"`` (one run on chosen
  person tracks, a crop each);
- ``depends_on``: the stages whose output it needs on the same frame (they decide and fuse first);
- its job (:meth:`job`: what a run started on this frame needs to be fused later, at its own time)
  and the module call's arguments (:meth:`args`);
- how a result is fused (:meth:`apply`) and what it leaves while skipped, on every frame
  (:meth:`finish`: the estimate, e.g. boxes predicted by a tracker);
- its value (:meth:`value`: the gain of a run now, in the units of the configuration's value, and
  a hard trigger), which heedful's policy prices against the module's cost;
- what it adds to a frame's record (:meth:`outputs`).

The loop (``pipeline.py``), the live runtime and the synchronous step iterate over the declared
stages; the built-in detector and pose stages keep their names (``detector``, ``pose``). A stage of
one's own is registered under the ``heedful.modules`` entry-point group (docs/extending.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from heedful.context import FrameContext, Loop
    from heedful.policy import Policy
    from heedful.scheduler import Decision

RUNS_ON = ("frame", "people")


@dataclass
class Job:
    """A run of a stage's module started on frame ``index`` (time ``t``)."""

    index: int
    t: float

    @property
    def items(self) -> int:
        """Crops (a run on people) or 1: what the module's cost is counted per."""
        return 1


@dataclass
class Value:
    """A stage's value of a run now: ``gain`` (the configuration's unit), its parts (``terms``),
    and a hard trigger (``g1``, with ``why``), as the policy's decision records them."""

    gain: float
    terms: dict[str, float]
    g1: bool = False
    why: str = ""


@dataclass(frozen=True)
class Boxes:
    """Tracks' boxes, (n, 4) ``xyxy``, with the (n,) mean positional variance of each (px^2)."""

    xyxy: np.ndarray
    var: np.ndarray


class Stage:
    """One scheduled module; see the module docstring. Subclasses set ``name``, ``runs_on`` and
    ``depends_on`` and implement :meth:`apply`; the rest has defaults for a whole-frame module."""

    name = "stage"
    runs_on = "frame"
    depends_on: tuple[str, ...] = ()
    builtin = False  # the detector and keypoint stages: the policies value them themselves
    role = "custom"  # "boxes" (the tracker's detector), "keypoints" (pose, or a part of it), "custom"

    def __init__(self, module: Any) -> None:
        self.module = module
        self.pipe: Loop | None = None

    def bind(self, pipe: Loop) -> None:
        """Called once by the pipeline that schedules this stage."""
        self.pipe = pipe

    # -- a run ------------------------------------------------------------------------------------
    def job(self, ctx: FrameContext, targets: list[int], late: bool) -> Job:
        """The job of a run started on this frame (``targets``: track ids, for a run on people;
        ``late``: its result may arrive on a later frame)."""
        return Job(ctx.frame.index, ctx.t)

    def args(self, job: Job) -> tuple:
        """The module call's arguments after the frame."""
        return ()

    def charge_ms(self, job: Job) -> float:
        """The compute a run is charged to the budgets when started (its cost estimate)."""
        return float(self.module.cost_ms) * job.items

    def measured_ms(self) -> float:
        """The module's measured inference of its last run (the live runtime reads it)."""
        return float(getattr(self.module, "last_ms", 0.0))

    def warm_up_args(self, width: int, height: int) -> tuple:
        """The arguments after a grey frame for one run before the clock starts."""
        return ()

    def apply(self, ctx: FrameContext, job: Job, output: Any) -> None:
        """Fuse a result computed on ``job``'s frame (possibly frames ago) into the state."""
        raise NotImplementedError

    def settle(self, job: Job) -> None:
        """A run ended, fused or not (faults included): release what it held."""

    def subset(self, job: Job, keep: np.ndarray) -> Job:
        """The job on the targets at rows ``keep`` only (a result some rows of which were rejected)."""
        return job

    # -- every frame ------------------------------------------------------------------------------
    def decide_with(self, policy: Policy, ctx: FrameContext) -> tuple[Decision, list[int]]:
        """This stage's decision by ``policy`` (and the targets chosen, on people): a declared
        stage is priced by its own :meth:`value` (``Policy.other``)."""
        return policy.other(self, ctx)

    def begin(self, ctx: FrameContext) -> None:
        """Advance the stage's own estimate to this frame (before any decision)."""

    def value(self, ctx: FrameContext) -> Value:
        """The value of a run on this frame (for a stage the policies do not value themselves)."""
        raise NotImplementedError(f"stage {self.name!r} declares no value(): heedful cannot price its runs")

    def finish(self, ctx: FrameContext) -> None:
        """Close the frame: carry what was not refreshed."""

    def boxes_corrected(self, ctx: FrameContext, ids: list[int], old: Boxes, new: Boxes) -> None:
        """A detector result moved the tracks ``ids`` from ``old`` to ``new`` (their boxes and
        positional variances just before and after it was fused): an estimate carried with the
        boxes may keep what of it the correction does not concern (the pose memory's anchors)."""

    def outputs(self, ctx: FrameContext) -> Any:
        """What this stage adds to the frame's record (``outputs[name]``; None: nothing)."""
        return None


def in_dependency_order(stages: list[Stage]) -> list[Stage]:
    """``stages`` ordered so that each comes after those it depends on (stable otherwise); a
    missing dependency or a cycle is refused with the names involved."""
    by_name: dict[str, Stage] = {}
    for stage in stages:
        if stage.runs_on not in RUNS_ON:
            raise ValueError(f"stage {stage.name!r}: runs_on must be one of {RUNS_ON}, got {stage.runs_on!r}")
        if stage.name in by_name:
            raise ValueError(f"two stages are named {stage.name!r}: module names must be unique")
        by_name[stage.name] = stage
    for stage in stages:
        missing = [d for d in stage.depends_on if d not in by_name]
        if missing:
            raise ValueError(
                f"stage {stage.name!r} depends on {', '.join(missing)}, which is not scheduled: "
                f"add it to --modules (scheduled: {', '.join(by_name)})"
            )
    order: list[Stage] = []
    state: dict[str, int] = {}  # 1: visiting, 2: placed

    def visit(stage: Stage, path: tuple[str, ...]) -> None:
        if state.get(stage.name) == 2:
            return
        if state.get(stage.name) == 1:
            raise ValueError(f"stages depend on each other in a cycle: {' -> '.join(path + (stage.name,))}")
        state[stage.name] = 1
        for dep in stage.depends_on:
            visit(by_name[dep], path + (stage.name,))
        state[stage.name] = 2
        order.append(stage)

    for stage in stages:
        visit(stage, ())
    return order
