"""``heedful run --objective`` / ``--relevance-in`` and ``heedful bench --objective`` on a synthetic clip."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from heedful.cli import build_parser, main
from heedful.io.sinks import read_jsonl
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose


def _scene() -> SyntheticScene:
    return SyntheticScene(
        actors=[
            Actor("person", (200, 100), (120, 300), class_id=0, color=(60, 160, 220)),
            Actor("cup", (330, 250), (30, 40), class_id=41, color=(220, 60, 60)),
            Actor("book", (560, 20), (50, 40), class_id=73, color=(60, 200, 60)),
        ]
    )


@pytest.fixture
def clip(truth_clip: Callable[..., Path]) -> Path:
    """A 1 s synthetic clip, with the detector and pose modules replaced by the scene's truth."""
    return truth_clip(_scene(), 1.0, "scene.mp4", "mp4v")


def _tracks(records: list[dict], cls: str) -> list[dict]:
    return [t for r in records for t in r["tracks"] if t["class"] == cls]


def test_run_with_an_objective_and_external_relevance(clip: Path, tmp_path: Path) -> None:
    ext = tmp_path / "relevance.jsonl"
    ext.write_text(json.dumps({"t": 0.5, "class": "book", "relevance": 0.9, "fixed": True}) + "\n")
    out = tmp_path / "out"
    args = ["run", "--source", str(clip), "--out", str(out), "--quiet", "--video-out"]
    assert main(args + ["--objective", "eating", "--relevance-in", str(ext)]) == 0
    records = read_jsonl(out / "frames.jsonl")
    books = [t for r in records for t in r["tracks"] if t["class"] == "book" and r["t"] > 0.6]
    assert books and all(t["relevance"] == 0.9 and t["relevant"] for t in books)
    early = [t for r in records[2:10] for t in r["tracks"] if t["class"] == "book"]
    assert early and not any(t["relevant"] for t in early)
    assert all(t["relevant"] for t in _tracks(records[2:], "cup"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["relevance"]["objective"]["name"] == "eating"
    assert (out / "annotated.mp4").exists()


def test_generic_is_the_default(clip: Path, tmp_path: Path) -> None:
    assert build_parser().parse_args(["run", "--source", "x", "--out", "y"]).objective == "generic"
    assert build_parser().parse_args(["bench", "--source", "x", "--out", "y"]).objective == "generic"
    out = tmp_path / "out"
    assert main(["run", "--source", str(clip), "--out", str(out), "--quiet", "--max-frames", "5"]) == 0
    assert json.loads((out / "summary.json").read_text())["relevance"]["objective"]["name"] == "generic"
    assert {t["relevance"] for t in _tracks(read_jsonl(out / "frames.jsonl")[2:], "cup")} != {1.0}


def test_unknown_objective_is_named(clip: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--source", str(clip), "--out", str(tmp_path / "o"), "--objective", "cooking"]) == 2
    err = capsys.readouterr().err
    assert "cooking" in err and "reading" in err


def test_objective_file_on_the_command_line(clip: Path, tmp_path: Path) -> None:
    objective = tmp_path / "tea.yaml"
    objective.write_text("name: tea\ndefault: 0.05\ncup: 0.95\n")
    out = tmp_path / "out"
    args = ["run", "--source", str(clip), "--out", str(out), "--quiet", "--objective", str(objective)]
    assert main(args) == 0
    cups = _tracks(read_jsonl(out / "frames.jsonl")[2:], "cup")
    assert np.all([t["relevance"] > 0.9 for t in cups])


def test_bench_stores_the_objective(clip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import heedful.bench.command as command
    from heedful.bench.trace import record_trace

    scene = _scene()
    trace = record_trace(str(clip), TruthDetector(scene), TruthPose(scene), progress=False, max_frames=10)
    monkeypatch.setattr(command, "cached_trace", lambda *a, **k: trace)
    out = tmp_path / "bench"
    results = command.run_bench(
        [str(clip)], out, policies=["always"], sweeps=False, progress=False, objective="reading"
    )
    assert results["objective"]["spec"] == "reading" and results["objective"]["priors"]["book"] == 0.9
    assert json.loads((out / "results.json").read_text())["objective"]["name"] == "reading"
    with pytest.raises(ValueError, match="cooking"):
        command.run_bench(["scene.mp4"], tmp_path / "never", objective="cooking")
    assert not (tmp_path / "never").exists()


def test_run_policy_heedful_uniform_ignores_the_objective(clip: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = ["run", "--source", str(clip), "--out", str(out), "--quiet", "--max-frames", "8"]
    assert main(args + ["--objective", "eating", "--policy", "heedful-uniform"]) == 0
    tracks = [t for r in read_jsonl(out / "frames.jsonl")[2:] for t in r["tracks"]]
    assert tracks and {t["relevance"] for t in tracks} == {1.0}
    assert json.loads((out / "summary.json").read_text())["relevance"]["objective"]["name"] == "eating"
