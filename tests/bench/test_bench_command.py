"""``heedful bench`` end to end on a synthetic clip with human-style labels (MOTChallenge files)
written from the scene's truth: --gt pairing and its errors, the labelled metrics, the frontier
table, the outputs others can score, and repeatability through the command."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import cv2
import pytest

import heedful.bench.command as command
from heedful.bench.mot import read_mot_txt
from heedful.bench.trace import record_trace
from heedful.cli import main
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose

SECONDS = 1.5


def _scene() -> SyntheticScene:
    return SyntheticScene(
        fps=20.0,
        actors=[
            Actor("person", (40, 100), (80, 200), velocity=(120, 0), class_id=0, color=(60, 160, 220)),
            Actor("person", (420, 120), (70, 180), t_in=0.5, class_id=0, color=(220, 160, 60)),
            Actor("cup", (330, 380), (30, 40), class_id=41, color=(220, 60, 60)),
        ],
    )


def _write_labels(scene: SyntheticScene, folder: Path, frames: int, length: int | None = None) -> Path:
    """A MOTChallenge sequence folder of the scene's people: ids by actor, 1-based frames."""
    (folder / "gt").mkdir(parents=True)
    rows = []
    for i in range(frames):
        t = i / scene.fps
        for pid, actor in enumerate(scene.actors, start=1):
            box = actor.box(t)
            if actor.class_name != "person" or box is None:
                continue
            x1, y1, x2, y2 = box
            rows.append(f"{i + 1},{pid},{x1:.2f},{y1:.2f},{x2 - x1:.2f},{y2 - y1:.2f},1,-1,-1,-1")
    (folder / "gt" / "gt.txt").write_text("\n".join(rows) + "\n")
    (folder / "seqinfo.ini").write_text(
        f"[Sequence]\nname={folder.name}\nframeRate={scene.fps:g}\nseqLength={length or frames}\n"
        f"imWidth={scene.width}\nimHeight={scene.height}\n"
    )
    return folder


@pytest.fixture
def setup(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Path, Path, SyntheticScene]:
    scene = _scene()
    clip = tmp_path / "walk.mp4"
    writer = cv2.VideoWriter(
        str(clip), cv2.VideoWriter_fourcc(*"mp4v"), scene.fps, (scene.width, scene.height)
    )
    for frame in scene.frames(SECONDS):
        writer.write(cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
    writer.release()
    trace = record_trace(str(clip), TruthDetector(scene), TruthPose(scene), progress=False)
    monkeypatch.setattr(command, "cached_trace", lambda *a, **k: trace)
    # picklable (functools.partial of a module-level class): the bench's workers build it themselves
    monkeypatch.setattr(command, "_pose_factory", lambda name: functools.partial(TruthPose, scene))
    labels = _write_labels(scene, tmp_path / "WALK-01", len(trace))
    return clip, labels, scene


def _bench(clip: Path, out: Path, *extra: str) -> int:
    args = ["bench", "--source", str(clip), "--out", str(out), "--quiet", "--seeds", "2"]
    args += ["--policies", "heedful,parallel,interval-3,always", "--cache", str(out.parent / "cache")]
    return main(args + list(extra))


def test_bench_with_labels_scores_and_writes_everything(
    setup: tuple[Path, Path, SyntheticScene], tmp_path: Path
) -> None:
    clip, labels, _ = setup
    out = tmp_path / "bench"
    assert _bench(clip, out, "--gt", f"walk={labels}") == 0
    results = json.loads((out / "results.json").read_text())
    clip_res = results["clips"]["walk"]
    assert clip_res["labels"] == "mot15" and clip_res["labels_source"]["length"] == clip_res["frames"]
    always, parallel = clip_res["policies"]["always"], clip_res["policies"]["parallel"]
    # the truth detector on every frame, offline: the labels are met exactly
    assert always["stream_ap_gt"] == pytest.approx(1.0, abs=0.02) and always["mota"] == pytest.approx(
        1.0, abs=0.02
    )
    assert always["idf1"] == pytest.approx(1.0, abs=0.02) and always["hota"] > 0.9
    # streaming costs something: results arrive late
    assert parallel["mota"] < always["mota"] and parallel["stream_ap"] < always["stream_ap"]
    for key in (
        "stream_ap",
        "stream_ap50",
        "stream_pose_ap",
        "total_ms_per_s",
        "stream_ap_gt",
        "mota",
        "idf1",
        "hota",
    ):
        assert all(isinstance(m[key], float) for m in clip_res["policies"].values()), key
    assert set(clip_res["frontier"]) == {"box_ap", "box_ap_person", "pose_ap", "idf1"}
    assert clip_res["curves"]["oracle-frontier"] and all(
        "budget_ms_per_s" in p and "idf1" in p for p in clip_res["curves"]["oracle-frontier"]
    )
    assert "measured" not in clip_res and "walk" in results["measured"]["clips"]
    md = (out / "results.md").read_text()
    assert md.index("## Frontier") < md.index("## Table I")
    # outputs others can score
    streams = out / "streams" / "walk" / "heedful"
    tracks = read_mot_txt(streams / "tracks.txt", clip_res["frames"])
    assert sum(len(f.ids) for f in tracks) > 0
    assert json.loads((streams / "detections.json").read_text())
    assert (streams / "keypoints.json").exists() and (streams / "categories.json").exists()


def test_bytetrack_yardstick_runs_on_the_offline_detections(
    setup: tuple[Path, Path, SyntheticScene], tmp_path: Path
) -> None:
    """``always-bytetrack``: supervision's ByteTrack on the offline detections, scored with the same
    box and tracking metrics; no pose module ran, so its pose figures are null."""
    pytest.importorskip("supervision")
    clip, labels, _ = setup
    out = tmp_path / "bench"
    args = ["bench", "--source", str(clip), "--out", str(out), "--quiet", "--seeds", "1", "--no-sweeps"]
    args += [
        "--policies",
        "always,always-bytetrack",
        "--cache",
        str(tmp_path / "cache"),
        "--gt",
        f"walk={labels}",
    ]
    assert main(args) == 0
    policies = json.loads((out / "results.json").read_text())["clips"]["walk"]["policies"]
    bt, always = policies["always-bytetrack"], policies["always"]
    assert bt["idf1"] == pytest.approx(1.0, abs=0.02) and bt["mota"] > 0.9  # the truth, tracked
    assert bt["stream_ap_gt"] > 0.9 and always["stream_pose_ap"] is not None
    assert bt["stream_pose_ap"] is None and bt["stream_pose_oks"] is None
    assert bt["tracking"]["idsw_per_100"] == 0.0


def test_two_runs_write_identical_clips(setup: tuple[Path, Path, SyntheticScene], tmp_path: Path) -> None:
    clip, labels, _ = setup
    a, b = tmp_path / "a", tmp_path / "b"
    assert _bench(clip, a, "--gt", f"walk={labels}", "--no-sweeps") == 0
    assert _bench(clip, b, "--gt", f"walk={labels}", "--no-sweeps") == 0
    ra, rb = (json.loads((d / "results.json").read_text()) for d in (a, b))
    assert json.dumps(ra["clips"], sort_keys=True) == json.dumps(rb["clips"], sort_keys=True)


def test_gt_errors_name_what_is_wrong(
    setup: tuple[Path, Path, SyntheticScene], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    clip, labels, scene = setup
    out = tmp_path / "bench"
    assert _bench(clip, out, "--gt", f"other={labels}") == 2
    assert "no --source clip has the stem 'other'" in capsys.readouterr().err
    assert _bench(clip, out, "--gt", f"walk={tmp_path / 'missing'}") == 2
    assert "missing" in capsys.readouterr().err
    assert _bench(clip, out, "--gt", "walk") == 2
    assert "STEM=MOTDIR" in capsys.readouterr().err
    frames = int(round(SECONDS * scene.fps))
    longer = _write_labels(scene, tmp_path / "LONGER", frames, length=frames + 5)
    assert _bench(clip, out, "--gt", f"walk={longer}") == 2
    err = capsys.readouterr().err
    assert str(frames) in err and str(frames + 5) in err
    assert not (out / "results.json").exists()  # nothing half-written for a bad label folder


def test_unknown_pose_outputs_and_bad_seeds(setup: tuple[Path, Path, SyntheticScene], tmp_path: Path) -> None:
    clip, _, _ = setup
    with pytest.raises(SystemExit):
        _bench(clip, tmp_path / "x", "--pose-outputs", "guess")
    assert _bench(clip, tmp_path / "y", "--seeds", "0") == 2


def test_workers_do_not_change_the_figures(setup: tuple[Path, Path, SyntheticScene], tmp_path: Path) -> None:
    """Policies replayed in two worker processes (heedful.bench.pool) give the figures of one process,
    byte for byte: results come back in job order and the crop cache is deterministic."""
    clip, labels, _ = setup
    outs = {}
    for n in (1, 2):
        out = tmp_path / f"bench-{n}"
        assert _bench(clip, out, "--workers", str(n), "--gt", f"walk={labels}") == 0
        results = json.loads((out / "results.json").read_text())
        assert results["measured"]["clips"]["walk"]["workers"] == n
        outs[n] = json.dumps(results["clips"], sort_keys=True)
        assert (out / "streams" / "walk" / "heedful" / "tracks.txt").exists()
    assert outs[1] == outs[2]


@pytest.mark.parametrize("bad", ["0", "-1"])
def test_workers_must_be_positive(setup: tuple[Path, Path, SyntheticScene], tmp_path: Path, bad: str) -> None:
    clip, _, _ = setup
    assert _bench(clip, tmp_path / "bench", "--workers", bad) == 2


def test_held_frames_carry_their_own_detections(
    setup: tuple[Path, Path, SyntheticScene], tmp_path: Path
) -> None:
    """``--hold-ms``: every policy's frames wait for the runs they started, as ``heedful run
    --hold-ms`` does: under ``interval-3`` a frame the detector runs on then holds its own
    detection instead of the last one carried, so the walker's boxes overlap the labels better,
    and those frames' latency grows by the wait; the hold is written with the clip's figures."""
    clip, labels, _ = setup
    figures = {}
    for hold in ("0", "40"):
        out = tmp_path / f"bench-{hold}"
        args = ("--policies", "interval-3", "--no-sweeps", "--gt", f"walk={labels}", "--hold-ms", hold)
        assert _bench(clip, out, *args) == 0
        figures[hold] = json.loads((out / "results.json").read_text())["clips"]["walk"]
    assert figures["0"]["hold_ms"] == 0.0 and figures["40"]["hold_ms"] == 40.0
    unheld, held = figures["0"]["policies"]["interval-3"], figures["40"]["policies"]["interval-3"]
    assert held["runs"]["detector"] == unheld["runs"]["detector"]
    assert held["stream_box_iou"] > unheld["stream_box_iou"]
    assert unheld["hold_wait_ms_mean"] == unheld["hold_wait_ms_p95"] == 0.0
    assert 0.0 < held["hold_wait_ms_mean"] <= 40.0 and held["hold_wait_ms_p95"] <= 40.0
    assert "held up to 40 ms" in (tmp_path / "bench-40" / "results.md").read_text()
    assert "held up to" not in (tmp_path / "bench-0" / "results.md").read_text()


def test_a_bad_hold_is_refused_before_any_work(
    setup: tuple[Path, Path, SyntheticScene], tmp_path: Path
) -> None:
    clip, _, _ = setup
    with pytest.raises(SystemExit):
        _bench(clip, tmp_path / "bench", "--hold-ms", "-5")
    assert not (tmp_path / "bench").exists()
    other = tmp_path / "other.mp4"
    other.write_bytes(clip.read_bytes())
    with pytest.raises(ValueError, match="--streams"):
        command.run_bench(
            [str(clip), str(other)], tmp_path / "multi", streams=2, hold_ms=30.0, progress=False
        )
    assert not (tmp_path / "multi").exists()
