from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from heedful.paths import data_root
from heedful.synthetic import SyntheticScene


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared data folder; tests that need it are skipped with the reason when it is absent."""
    root = data_root()
    if root is None:
        pytest.skip(
            "shared data folder not found: set HEEDFUL_DATA to the folder holding clips/, gt/, models/"
        )
    return root


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Benchmarks run in tests cache their traces and pose crops in a test folder, never in the
    user's cache (``$HEEDFUL_CACHE``, default ``~/.cache/heedful``)."""
    monkeypatch.setenv("HEEDFUL_CACHE", str(tmp_path_factory.mktemp("heedful-cache")))


@pytest.fixture
def truth_clip(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Callable[..., Path]:
    """``truth_clip(scene, seconds, name="scene.avi", fourcc="MJPG")``: the scene's first
    ``seconds`` written to a real video file, with the module registry building the scene's truth
    modules: a command-line run on a clip whose truth is known."""
    import cv2

    import heedful.modules.registry as registry
    from heedful.synthetic import TruthDetector, TruthPose

    def make(scene: SyntheticScene, seconds: float, name: str = "scene.avi", fourcc: str = "MJPG") -> Path:
        path = tmp_path / name
        size = (scene.width, scene.height)
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), scene.fps, size)
        for frame in scene.frames(seconds):
            writer.write(cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
        writer.release()
        monkeypatch.setattr(registry, "build_detector", lambda *a, **k: TruthDetector(scene))
        monkeypatch.setattr(registry, "build_pose", lambda *a, **k: TruthPose(scene))
        return path

    return make
