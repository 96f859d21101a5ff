"""Output folders that never lie (issue 17, cases 1 and 2): heedful writes only into new, empty or
its own folders, deletes only what it wrote, and its summary says how the run really ended."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

import heedful.io.sources as sources
from heedful.bench.trace import Trace
from heedful.bench.trace_io import TraceError, save_trace
from heedful.cli import main
from heedful.io.frame_source import ArraySource, SourceError
from heedful.io.outdir import MANIFEST, OutputFolderError, claim
from heedful.io.sinks import read_jsonl
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose


def _scene() -> SyntheticScene:
    return SyntheticScene(actors=[Actor("person", (200, 100), (120, 300), (40.0, 0.0), class_id=0)])


@pytest.fixture
def clip(truth_clip: Callable[..., Path]) -> Path:
    """A 1 s synthetic clip, with the detector and pose modules replaced by the scene's truth."""
    return truth_clip(_scene(), 1.0)


def _run(clip: Path, out: Path, *extra: str) -> int:
    return main(["run", "--source", str(clip), "--out", str(out), "--quiet", *extra])


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_run_refuses_a_folder_of_someone_elses_files_and_touches_nothing(clip: Path, tmp_path: Path) -> None:
    out = tmp_path / "theirs"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    (out / "frames.jsonl").write_text("not heedful's\n")
    before = _snapshot(out)
    assert _run(clip, out) == 2
    assert _snapshot(out) == before
    file_out = tmp_path / "a-file"
    file_out.write_text("keep me")
    assert _run(clip, file_out) == 2 and file_out.read_text() == "keep me"


def test_a_second_run_needs_exist_ok_and_then_leaves_nothing_of_the_first(
    clip: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "out"
    assert _run(clip, out, "--video-out") == 0
    assert {"frames.jsonl", "summary.json", "annotated.mp4", MANIFEST} <= {p.name for p in out.iterdir()}
    first = _snapshot(out)
    capsys.readouterr()
    assert _run(clip, out, "--max-frames", "5") == 2  # refused: an earlier run is there
    assert "--exist-ok" in capsys.readouterr().err and _snapshot(out) == first
    assert _run(clip, out, "--costs", "detector=-1", "--exist-ok") == 2  # a bad argument: nothing touched
    assert _snapshot(out) == first
    assert _run(clip, out, "--max-frames", "5", "--exist-ok") == 0
    assert not (out / "annotated.mp4").exists()  # the first run's video is gone with it
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == len(read_jsonl(out / "frames.jsonl")) == 5 and summary["status"] == "finished"
    assert summary["source"] == clip.stem


def test_exist_ok_still_refuses_foreign_files_beside_an_earlier_run(clip: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert _run(clip, out, "--max-frames", "3") == 0
    (out / "notes.txt").write_text("mine")
    assert _run(clip, out, "--exist-ok") == 2 and (out / "notes.txt").read_text() == "mine"
    assert (out / "frames.jsonl").exists()


def test_a_killed_run_is_reported_as_killed(tmp_path: Path) -> None:
    out = claim(tmp_path / "out", "run")
    (out / "frames.jsonl").write_text("{}\n")
    (out / "summary.json").write_text(json.dumps({"status": "running", "pid": 2**22 + 12345}))
    with pytest.raises(OutputFolderError, match="killed"):
        claim(out, "run")
    (out / "summary.json").write_text(json.dumps({"status": "running", "pid": __import__("os").getpid()}))
    with pytest.raises(OutputFolderError, match="still writing"):
        claim(out, "run", exist_ok=True)  # a live run's folder is never cleared
    with pytest.raises(OutputFolderError, match="heedful run"):
        claim(out, "bench", exist_ok=True)


def test_a_source_that_dies_mid_run_exits_3_and_says_so(
    clip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    scene = _scene()
    images = [f.image for f in scene.frames(1.0)]

    def dying(*args: object, **kwargs: object) -> ArraySource:
        def frames():  # type: ignore[no-untyped-def]
            yield from images[:12]
            raise SourceError("cannot read rtsp://cam after 5 attempts; check the camera")

        return ArraySource(frames(), scene.fps, name="cam")

    monkeypatch.setattr(sources, "open_source", dying)
    out = tmp_path / "out"
    assert _run(clip, out) == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["stopped_by"].startswith("source failed: cannot read")
    assert summary["frames"] == len(read_jsonl(out / "frames.jsonl")) == 12
    assert "source failed" in capsys.readouterr().err


def test_a_truncated_file_is_marked_truncated(
    clip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scene = _scene()
    images = [f.image for f in scene.frames(1.0)][:9]

    def cut(*args: object, **kwargs: object) -> ArraySource:
        src = ArraySource(images, scene.fps, name="cut")
        src.truncated = True  # as VideoFileSource sets it when the decoder fails before the end
        return src

    monkeypatch.setattr(sources, "open_source", cut)
    out = tmp_path / "out"
    assert _run(clip, out) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"] == "truncated" and summary["truncated"] and summary["status"] == "finished"


def _tiny_trace() -> Trace:
    scene = _scene()
    from heedful.bench.trace import record_trace

    return record_trace(list(scene.frames(0.2)), TruthDetector(scene), TruthPose(scene), progress=False)


def test_trace_never_deletes_what_it_did_not_write(tmp_path: Path) -> None:
    trace = _tiny_trace()
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "data.csv").write_text("1,2,3")
    with pytest.raises(TraceError, match="not a trace's"):
        save_trace(trace, theirs)
    assert (theirs / "data.csv").read_text() == "1,2,3"
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(TraceError, match="is a file"):
        save_trace(trace, a_file)
    assert a_file.read_text() == "x"
    mine = save_trace(trace, tmp_path / "mine")
    save_trace(trace, mine)  # a trace folder is replaced
    assert sorted(p.name for p in mine.iterdir()) == ["arrays.npz", "meta.json"]


def test_heedful_trace_refuses_before_loading_models(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "data.csv").write_text("1,2,3")
    assert main(["trace", "--source", "x.mp4", "--out", str(theirs), "--detector", "nope"]) == 2
    assert "never deletes" in capsys.readouterr().err and (theirs / "data.csv").exists()


def test_bench_refuses_a_folder_source_and_unknown_policies_before_tracing(tmp_path: Path) -> None:
    folder = tmp_path / "clips"
    folder.mkdir()
    out = tmp_path / "out"
    assert main(["bench", "--source", str(folder), "--out", str(out), "--quiet"]) == 2
    assert not out.exists()
    clip = tmp_path / "c.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    writer.write(np.zeros((24, 32, 3), np.uint8))
    writer.release()
    assert main(["bench", "--source", str(clip), "--out", str(out), "--policies", "heedful,bogus"]) == 2
    assert main(["bench", "--source", str(clip), "--out", str(out), "--policies", "heedful-bogus"]) == 2
    assert not out.exists()
