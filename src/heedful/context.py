"""What the loop hands to the policies and the stages: the frame being processed
(:class:`FrameContext`), what its decisions started (:class:`Launch`), and the loop's state they
read (:class:`Loop`, the protocol :class:`~heedful.pipeline.Pipeline` satisfies). Policies and
stages import this module, never the pipeline, so that the pipeline depends on them and not the
other way round."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from heedful.scene.regions import SceneAnalysis
from heedful.scheduler import Decision
from heedful.types import Frame, Poses

if TYPE_CHECKING:
    from heedful.config import Config
    from heedful.modules.base import DetectorModule, PoseModule
    from heedful.stages.base import Stage
    from heedful.timebase import TimeBase
    from heedful.tracking.pose_memory import PoseMemory
    from heedful.tracking.tracker import Tracker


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
    flow_boxes: int = 0  # boxes the optical flow worked on this frame (tracking/flow.py)
    poses: Poses | None = None  # every person's pose on this frame (the pose stage's finish)
    part_poses: dict[str, Poses] = field(default_factory=dict)  # per keypoint stage, carried
    part_fresh: dict[str, dict[int, tuple[np.ndarray, np.ndarray, float]]] = field(default_factory=dict)


@dataclass
class Launch:
    """What a frame's decisions asked for and what was started (``Pipeline.decide_and_start``)."""

    wanted: list[str] = field(default_factory=list)  # modules whose decision was to run
    started: list[str] = field(default_factory=list)  # of which started on this frame
    # per stage on people: the targets its decision chose, and those it was started on
    targets_wanted: dict[str, list[int]] = field(default_factory=dict)
    targets_started: dict[str, list[int]] = field(default_factory=dict)

    @property
    def pose_wanted(self) -> list[int]:
        return self.targets_wanted.get("pose", [])

    @property
    def pose_started(self) -> list[int]:
        return self.targets_started.get("pose", [])


class Loop(Protocol):
    """The scheduling loop's state that policies and stages read and update."""

    config: Config
    detector: DetectorModule
    pose: PoseModule | None
    tracker: Tracker
    timebase: TimeBase
    relevance: dict[int, float]
    last_poses: dict[int, tuple[np.ndarray, np.ndarray]]
    stages: dict[str, Stage]
    policy: Any

    @property
    def memory(self) -> PoseMemory: ...

    @property
    def pose_pending(self) -> set[int]: ...

    def relevance_of(self, ids: np.ndarray | list[int]) -> np.ndarray: ...

    def person_index(self) -> np.ndarray: ...

    def camera_since(self, index: int, until: int) -> np.ndarray | None: ...

    def carry_late(self, index: int, t: float, until: int, moving: dict[int, bool]) -> bool: ...

    def tracks_for_detection(self, index: int) -> dict | None: ...

    def detections_fused(self) -> None: ...
