"""Baseline policies, all run through the same loop, tracker and estimation as heedful.

- ``always``: every module on every frame (offline: the reference);
- ``parallel``: every module re-runs as soon as it is free, on the newest frame (the paper's
  baseline; the simulator only starts a module that is free);
- ``oracle``: runs exactly on the frames that need it (from the ``always`` trace);
- ``interval-N``: DeepStream's inference interval: the detector on every N-th frame, the tracker in
  between; the pose module on the same frames, on every tracked person;
- ``diff-threshold``: Reducto-style: a module runs when the low-level difference between this frame
  and the last frame it ran on (share of changed pixels) exceeds a threshold;
- ``detect-when-lost[-nN][-tT]``: MediaPipe's rule, as its Tasks landmarkers run it in video mode
  (``num_poses`` / ``num_hands``, ``min_tracking_confidence``): the detector runs when fewer than
  ``N`` targets are tracked (default 1, MediaPipe's), when a track was lost, or when the presence
  of a tracked person's latest pose (the mean confidence of its body keypoints) is below ``T``
  (default 0.5, MediaPipe's); otherwise the tracker carries the boxes. The pose module runs
  whenever it is free, on the tracked people. A person whose pose has not been run yet does not
  trigger it; a pose run that found nobody does. ``N`` is the user's expected number of targets:
  the benchmark sweeps it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from heedful.policy import HeedfulPolicy, Policy
from heedful.scene.change import change_ratio, luminance_diff
from heedful.scheduler import Decision

if TYPE_CHECKING:
    from heedful.context import FrameContext
    from heedful.stages.base import Stage


def _decision(module: str, run: bool, why: str, cost: float) -> Decision:
    return Decision(module, bool(run), why if run else "", 0.0, cost, 0.0, 0.0, bool(run))


class _AllPeople(Policy):
    """Pose on every tracked person whenever :meth:`pose_now` says so; any other declared stage
    when :meth:`stage_now` says so (on every tracked person, for a stage on people)."""

    def pose_now(self, ctx: FrameContext) -> bool:
        return True

    def stage_now(self, ctx: FrameContext, name: str) -> bool:
        """When a declared stage beyond detector and pose runs: with the pose module by default."""
        return self.pose_now(ctx)

    def other(self, stage: Stage, ctx: FrameContext) -> tuple[Decision, list[int]]:
        run = self.stage_now(ctx, stage.name)
        cost = float(stage.module.cost_ms)
        if stage.runs_on == "frame":
            return _decision(stage.name, run, self.name, cost), []
        ids = self.pipe.tracker.ids[self.pipe.person_index()].tolist() if run else []
        return _decision(stage.name, bool(ids), self.name, cost * len(ids)), ids

    def pose(self, ctx: FrameContext) -> tuple[Decision, list[int]]:
        pipe = self.pipe
        assert pipe.pose is not None
        ids = pipe.tracker.ids[pipe.person_index()].tolist()
        run = bool(ids) and self.pose_now(ctx)
        return _decision("pose", run, self.name, pipe.pose.cost_ms * len(ids)), ids if run else []


class AlwaysPolicy(_AllPeople):
    name = "always"

    def detector(self, ctx: FrameContext) -> Decision:
        return _decision("detector", True, self.name, self.pipe.detector.cost_ms)


class ParallelPolicy(AlwaysPolicy):
    """Wants every module on every frame; the streaming clock starts it whenever it is free."""

    name = "parallel"


class IntervalPolicy(_AllPeople):
    """Due on the first frame processed in each block of ``every`` source frames (blocks by frame
    index: 0..N-1, N..2N-1, ...). Offline that is every frame whose index is a multiple of N; live,
    where the loop drops frames, a block whose first frame was dropped is still served by the
    next frame that arrives in it, so dropped frames never skip an inference."""

    def __init__(self, every: int) -> None:
        if every < 1:
            raise ValueError(f"interval must be >= 1 frame, got {every}")
        self.every = every
        self.name = f"interval-{every}"
        self._block = -1  # the last block that was due
        self._due_index: int | None = None  # the frame the detector was due on

    def detector(self, ctx: FrameContext) -> Decision:
        block = ctx.frame.index // self.every
        due = block != self._block
        if due:
            self._block, self._due_index = block, ctx.frame.index
        return _decision("detector", due, self.name, self.pipe.detector.cost_ms)

    def pose_now(self, ctx: FrameContext) -> bool:
        return ctx.frame.index == self._due_index  # the detector's frames, as DeepStream's secondaries


class DiffThresholdPolicy(_AllPeople):
    """Run when the share of pixels whose luminance changed by more than ``zeta`` since the last
    frame the module ran on exceeds ``threshold`` (Reducto's pixel feature, on a 160-px copy)."""

    def __init__(self, threshold: float, zeta: float = 25.0, width: int = 160) -> None:
        if not 0 <= threshold <= 1:
            raise ValueError(f"diff threshold must be in [0, 1], got {threshold}")
        self.threshold, self.zeta, self.width = threshold, zeta, width
        self.name = f"diff-{threshold:g}"
        self._ref: dict[str, np.ndarray] = {}
        self._small: np.ndarray | None = None

    def _changed(self, ctx: FrameContext, module: str) -> bool:
        image = ctx.frame.image
        scale = self.width / image.shape[1]
        small = cv2.resize(
            image, (self.width, max(1, round(image.shape[0] * scale))), interpolation=cv2.INTER_AREA
        )
        ref = self._ref.get(module)
        if ref is None or ref.shape != small.shape:
            self._ref[module] = small
            return True
        if change_ratio(luminance_diff(ref, small), self.zeta) > self.threshold:
            self._ref[module] = small
            return True
        return False

    def detector(self, ctx: FrameContext) -> Decision:
        return _decision("detector", self._changed(ctx, "detector"), self.name, self.pipe.detector.cost_ms)

    def pose_now(self, ctx: FrameContext) -> bool:
        return self._changed(ctx, "pose")

    def stage_now(self, ctx: FrameContext, name: str) -> bool:
        return self._changed(ctx, name)


class DetectWhenLostPolicy(_AllPeople):
    """MediaPipe's detect-when-lost rule (module docstring): re-detect while fewer than
    ``max_targets`` are tracked or a person's presence is below ``threshold``."""

    def __init__(self, threshold: float = 0.5, max_targets: int = 1) -> None:
        if not 0 <= threshold <= 1:
            raise ValueError(f"detect-when-lost threshold must be in [0, 1], got {threshold}")
        if max_targets < 1:
            raise ValueError(f"detect-when-lost max targets must be >= 1, got {max_targets}")
        self.threshold, self.max_targets = threshold, max_targets
        name = "detect-when-lost"
        if max_targets != 1:
            name += f"-n{max_targets}"
        if threshold != 0.5:
            name += f"-t{threshold:g}"
        self.name = name

    def _lowest_presence(self) -> float | None:
        """The lowest presence over the tracked people whose pose has been run (None: none has)."""
        pipe = self.pipe
        if pipe.pose is None:
            return None
        body = pipe.pose.layout.group(pipe.pose.layout.group_names[0])
        lowest: float | None = None
        for tid in pipe.tracker.ids[pipe.person_index()].tolist():
            memo = pipe.memory.get(tid)
            if memo is not None:
                presence = float(np.mean(memo.conf_last[body]))
                lowest = presence if lowest is None else min(lowest, presence)
        return lowest

    def detector(self, ctx: FrameContext) -> Decision:
        pipe = self.pipe
        if ctx.analysis.first:
            why = "first frame"
        elif len(pipe.tracker) < self.max_targets:
            why = "nothing tracked" if not len(pipe.tracker) else "fewer tracked than expected"
        elif ctx.died:
            why = "track lost"
        elif (p := self._lowest_presence()) is not None and p < self.threshold:
            why = "low presence"
        else:
            why = ""
        return _decision("detector", bool(why), why, pipe.detector.cost_ms)


class OraclePolicy(_AllPeople):
    """Runs on exactly the frames the ``always`` reference says need each module."""

    name = "oracle"

    def __init__(self, needs_detector: set[int], needs_pose: set[int]) -> None:
        self.needs_detector, self.needs_pose = needs_detector, needs_pose

    def detector(self, ctx: FrameContext) -> Decision:
        run = ctx.frame.index in self.needs_detector
        return _decision("detector", run, "needed", self.pipe.detector.cost_ms)

    def pose_now(self, ctx: FrameContext) -> bool:
        return ctx.frame.index in self.needs_pose

    def stage_now(self, ctx: FrameContext, name: str) -> bool:
        raise ValueError(f"the oracle knows the frames that need the detector and pose, not {name!r}")


def _detect_when_lost(name: str) -> DetectWhenLostPolicy:
    """``detect-when-lost-n4-t0.7`` -> its policy (module docstring)."""
    args: dict[str, float] = {}
    for part in name.removeprefix("detect-when-lost-").split("-"):
        key = {"n": "max_targets", "t": "threshold"}.get(part[:1])
        try:
            value = float(part[1:])
        except ValueError:
            key = None
        else:
            key = key if np.isfinite(value) else None
        if key is None or key in args:
            raise ValueError(
                f"unknown policy {name!r}: detect-when-lost[-nN][-tT], e.g. detect-when-lost-n4-t0.7"
            )
        args[key] = value
    n = args.get("max_targets", 1)
    if n != int(n):
        raise ValueError(f"policy {name!r}: N (targets) must be a whole number")
    return DetectWhenLostPolicy(args.get("threshold", 0.5), int(n))


def make_policy(name: str, needs: tuple[set[int], set[int]] | None = None) -> Policy:
    """A policy from its benchmark name (``heedful`` and its variants, ``heedful-uniform`` among them,
    are configured by the caller's :class:`~heedful.config.Config` and relevance model)."""
    if name.startswith("heedful"):
        return HeedfulPolicy()
    if name == "always":
        return AlwaysPolicy()
    if name == "parallel":
        return ParallelPolicy()
    if name == "detect-when-lost":
        return DetectWhenLostPolicy()
    if name.startswith("detect-when-lost-"):
        return _detect_when_lost(name)
    if name == "oracle":
        if needs is None:
            raise ValueError("the oracle needs the frames that need each module")
        return OraclePolicy(*needs)
    if name.startswith("interval-"):
        return IntervalPolicy(int(name.split("-", 1)[1]))
    if name.startswith("diff-"):
        return DiffThresholdPolicy(float(name.split("-", 1)[1]))
    raise ValueError(
        f"unknown policy {name!r}: heedful, heedful-uniform, heedful-paper, heedful-frame, always, "
        "parallel, oracle, interval-N, diff-T, detect-when-lost[-nN][-tT]"
    )
