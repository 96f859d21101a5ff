"""Several live streams in one process on one device (heedful.runtime.streams, docs/scale.md):
``heedful run --source A --source B``, the arbiters, the output folders, a failing stream."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from heedful.cli import main
from heedful.config import BudgetSpec, Config
from heedful.io.sources import open_source
from heedful.pipeline import Pipeline
from heedful.policy import HeedfulPolicy
from heedful.runtime.streams import Stream, arbitrate, model_threads, run_streams, stream_names
from heedful.scheduler import BudgetController, SharedBudget
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose


def _scene() -> SyntheticScene:
    return SyntheticScene(
        fps=20.0,
        actors=[
            Actor("person", (40, 100), (80, 200), velocity=(100, 0), class_id=0, color=(60, 160, 220)),
            Actor("cup", (330, 380), (30, 40), class_id=41, color=(220, 60, 60)),
        ],
    )


def test_stream_names_are_unique_folder_names() -> None:
    names = stream_names(["a/cam.mp4", "b/cam.mp4", "0", "rtsp://host/live/front?x=1", "x/cam.mp4"])
    assert names == ["cam", "cam-2", "camera0", "front", "cam-3"]


def test_model_threads_leave_a_core_to_each_loop() -> None:
    """Several streams on the CPU: each ONNX model gets the cores the loops leave, at least one;
    the modules' own default where cores are plenty, for one stream, and on an accelerator."""
    assert model_threads(4, "cpu", cpus=2) == 1
    assert model_threads(2, "cpu", cpus=2) == 1
    assert model_threads(2, "cpu", cpus=3) == 1
    assert model_threads(4, "cpu", cpus=16) is None
    assert model_threads(1, "cpu", cpus=1) is None
    assert model_threads(4, "cuda:0", cpus=2) is None


def _pipelines(scene: SyntheticScene, n: int, config: Config) -> list[Pipeline]:
    return [
        Pipeline(TruthDetector(scene, prior_ms=10.0), TruthPose(scene, prior_ms=20.0), config)
        for _ in range(n)
    ]


def test_arbitrate_gives_one_price_or_an_equal_split() -> None:
    config = Config(budget={"device": BudgetSpec(share=0.6)})
    shared = arbitrate(pipes := _pipelines(_scene(), 3, config), "shared")
    assert isinstance(shared, SharedBudget) and shared.controller.target_ms_per_s == pytest.approx(600.0)
    members = [p.policy.device_budget for p in pipes]  # type: ignore[attr-defined]
    assert all(getattr(m, "shared", None) is shared for m in members)
    assert arbitrate(pipes := _pipelines(_scene(), 3, config), "independent") is None
    split = [p.policy.device_budget for p in pipes]  # type: ignore[attr-defined]
    assert all(isinstance(c, BudgetController) and c.target_ms_per_s == pytest.approx(200.0) for c in split)
    assert arbitrate(_pipelines(_scene(), 2, Config()), "shared") is None  # no budget: nothing to share
    with pytest.raises(ValueError, match="heedful's policy"):
        from heedful.bench.policies import ParallelPolicy

        arbitrate([Pipeline(TruthDetector(_scene()), None, config, policy=ParallelPolicy())])


def test_streams_share_one_device_lock(tmp_path: Path, truth_clip: Callable[..., Path]) -> None:
    """Every stream's module runs take one device lock: at no moment do two run at once."""
    scene = _scene()
    clip = truth_clip(scene, 1.5)
    running, overlaps, lock = [0], [0], threading.Lock()

    class Counting(TruthDetector):
        def __call__(self, frame):  # type: ignore[no-untyped-def]
            with lock:
                running[0] += 1
                overlaps[0] = max(overlaps[0], running[0])
            try:
                threading.Event().wait(0.005)
                return super().__call__(frame)
            finally:
                with lock:
                    running[0] -= 1

    streams = []
    for name in ("a", "b", "c"):
        pipe = Pipeline(Counting(scene, prior_ms=5.0), None, Config(), policy=HeedfulPolicy())
        streams.append(Stream(name, pipe, open_source(str(clip)), tmp_path / name))
    summary = run_streams(streams, tmp_path, device="shared", warmup=False)
    assert overlaps[0] == 1
    assert all(s["status"] == "finished" and s["frames"] == 30 for s in summary["streams"].values())
    assert json.loads((tmp_path / "streams.json").read_text())["device"] == "shared"


def test_run_several_sources_writes_a_folder_per_stream(
    tmp_path: Path, truth_clip: Callable[..., Path], capsys: pytest.CaptureFixture[str]
) -> None:
    clip = truth_clip(_scene(), 1.5)
    out = tmp_path / "out"
    args = ["run", "--source", str(clip), "--source", str(clip), "--out", str(out), "--quiet"]
    assert main([*args, "--budget", "40%", "--device-model", "shared"]) == 0
    summary = json.loads((out / "streams.json").read_text())
    assert set(summary["streams"]) == {"scene", "scene-2"}
    assert summary["arbiter"] == "shared" and summary["budget_ms_per_s"] == pytest.approx(400.0)
    for name in ("scene", "scene-2"):
        lines = (out / name / "frames.jsonl").read_text().splitlines()
        assert (
            len(lines) == 30 and json.loads((out / name / "summary.json").read_text())["status"] == "finished"
        )
    assert "2 streams; outputs in" in capsys.readouterr().out
    # the group's folder is heedful's: a second run replaces it only with --exist-ok
    assert main(args) == 2
    assert main([*args, "--exist-ok", "--arbiter", "independent"]) == 0
    assert json.loads((out / "streams.json").read_text())["arbiter"] is None  # no budget given
    (out / "notes.txt").write_text("mine")
    assert main([*args, "--exist-ok"]) == 2 and (out / "notes.txt").read_text() == "mine"


def test_run_several_sources_refuses_what_takes_one(
    tmp_path: Path, truth_clip: Callable[..., Path], capsys: pytest.CaptureFixture[str]
) -> None:
    clip = truth_clip(_scene(), 0.5)
    args = ["run", "--source", str(clip), "--source", str(clip), "--out", str(tmp_path / "o"), "--quiet"]
    assert main([*args, "--relevance-in", str(tmp_path / "rel.jsonl")]) == 2
    assert "--relevance-in takes one source" in capsys.readouterr().err
    assert main([*args, "--source", str(tmp_path / "missing.mp4")]) == 2
    assert not (tmp_path / "o").exists()  # nothing written before every source opened


def test_a_failing_stream_does_not_stop_the_others(tmp_path: Path, truth_clip: Callable[..., Path]) -> None:
    """One stream cannot write its folder (a file is in the way): it is reported failed, with the
    error, in streams.json; the other runs to its end."""
    scene = _scene()
    clip = truth_clip(scene, 1.0)
    (tmp_path / "bad").write_text("not a folder")
    streams = [
        Stream(
            "good", Pipeline(TruthDetector(scene), None, Config()), open_source(str(clip)), tmp_path / "good"
        ),
        Stream(
            "bad", Pipeline(TruthDetector(scene), None, Config()), open_source(str(clip)), tmp_path / "bad"
        ),
    ]
    summary = run_streams(streams, tmp_path, warmup=False)
    assert summary["streams"]["good"]["status"] == "finished" and summary["streams"]["good"]["frames"] == 20
    assert summary["streams"]["bad"]["status"] == "failed" and summary["streams"]["bad"]["error"]
    assert (tmp_path / "bad").read_text() == "not a folder"
