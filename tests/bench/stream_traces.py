"""Synthetic clips for the multi-stream tests: a busy scene and a still one, traced with their truth."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from heedful.bench.costs import CostProfile
from heedful.bench.trace import Trace, record_trace
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose

SECONDS = 4.0
PROFILE = CostProfile(detector=20.0, pose=40.0, loop=1.0, jitter=0.0, about="test", flow=0.0)


def _busy(fps: float = 20.0) -> SyntheticScene:
    """Two people crossing the view fast: boxes that a carried estimate loses quickly."""
    return SyntheticScene(
        fps=fps,
        actors=[
            Actor("person", (20, 100), (80, 200), velocity=(140, 10), class_id=0, color=(60, 160, 220)),
            Actor("person", (560, 220), (70, 180), velocity=(-120, -15), class_id=0, color=(220, 160, 60)),
        ],
    )


def _still() -> SyntheticScene:
    """One person standing still: a carried estimate stays right."""
    return SyntheticScene(
        fps=20.0, actors=[Actor("person", (300, 150), (80, 200), class_id=0, color=(90, 200, 90))]
    )


def _traced(scene: SyntheticScene, path: Path) -> Trace:
    writer = cv2.VideoWriter(
        str(path), cv2.VideoWriter_fourcc(*"MJPG"), scene.fps, (scene.width, scene.height)
    )
    for frame in scene.frames(SECONDS):
        writer.write(cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
    writer.release()
    return record_trace(str(path), TruthDetector(scene), TruthPose(scene), progress=False)


def two_traces(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Trace]:
    """The busy and the still clip, written and traced."""
    folder = tmp_path_factory.mktemp("streams")
    return {"busy": _traced(_busy(), folder / "busy.avi"), "still": _traced(_still(), folder / "still.avi")}


def one_world_two_rates(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Trace]:
    """The busy scene filmed at 30 and at 10 FPS: the same world, three frames against one."""
    folder = tmp_path_factory.mktemp("rates")
    return {f"busy{fps}": _traced(_busy(float(fps)), folder / f"busy{fps}.avi") for fps in (30, 10)}
