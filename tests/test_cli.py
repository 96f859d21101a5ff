"""End to end: ``heedful run`` on real clips, its outputs, and its errors."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import heedful
from heedful.bench.run import config_for
from heedful.cli import main
from heedful.config import Config
from heedful.io.records import SCHEMA_VERSION, schema
from heedful.io.sinks import read_jsonl
from heedful.layouts import get_layout
from heedful.types import KEYPOINT_MIN_CONF

REPO = Path(__file__).resolve().parents[1]


def _bikes(shared_data: Path) -> Path:
    """The quick start's clip (data/bikes.mp4) or its twin in the shared data."""
    local = REPO / "data" / "bikes.mp4"
    return local if local.exists() else shared_data / "clips" / "street-cuts.mp4"


def _shot_cuts(path: Path) -> list[int]:
    """Frames whose whole-image colour histogram differs sharply from the previous frame's
    (an independent cut detector: Bhattacharyya distance of 3-D colour histograms > 0.2)."""
    cap = cv2.VideoCapture(str(path))
    prev, cuts, i = None, [], 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        hist = cv2.calcHist([img], [0, 1, 2], None, [8, 8, 8], [0, 256] * 3)
        cv2.normalize(hist, hist)
        if prev is not None and cv2.compareHist(prev, hist, cv2.HISTCMP_BHATTACHARYYA) > 0.2:
            cuts.append(i)
        prev, i = hist, i + 1
    return cuts


@pytest.fixture(scope="module")
def bikes_run(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> tuple[Path, Path]:
    clip = _bikes(shared_data)
    out = tmp_path_factory.mktemp("bikes")
    # fixed costs (YOLOX-Nano and Holistic per crop, as measured here) make the schedule repeatable
    costs = "detector=18,pose=70"
    assert (
        main(["run", "--source", str(clip), "--out", str(out), "--video-out", "--quiet", "--costs", costs])
        == 0
    )
    return clip, out


@pytest.mark.slow
def test_run_writes_every_output(bikes_run: tuple[Path, Path]) -> None:
    clip, out = bikes_run
    records = read_jsonl(out / "frames.jsonl")
    cap = cv2.VideoCapture(str(clip))
    assert len(records) == int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    assert [r["index"] for r in records] == list(range(len(records)))
    assert np.all(np.diff([r["t"] for r in records]) > 0)
    first = records[0]
    assert set(first["decisions"]) >= {"detector", "pose"}
    # --log compact, the default: each decision's run and why
    assert first["decisions"]["detector"] == {"run": True, "why": "first frame"}
    assert all(set(d) == {"run", "why"} for r in records for d in r["decisions"].values())
    # the first line says what the stream is; no other line does
    stream = first["stream"]
    assert (stream["width"], stream["height"]) == (
        int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
        int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
    )
    assert stream["schema_version"] == SCHEMA_VERSION and stream["log"] == "compact"
    assert stream["pose_layout"]["keypoint_names"] == list(get_layout(stream["pose_layout"]["name"]).names)
    assert not any("stream" in r for r in records[1:])
    for rec in records:
        for track in rec["tracks"]:
            assert set(track) >= {"id", "xyxy", "class", "score", "relevance", "measured"}
        for pose in rec["poses"]:
            assert set(pose) >= {"track_id", "layout", "keypoints", "measured", "age_ms"}
            assert max(kp[2] for kp in pose["keypoints"]) > KEYPOINT_MIN_CONF  # none empty
    # results land on a later frame than their source (the live runtime's workers): shown
    # measured there, with their age, and estimated (carried) after
    poses = [p for r in records for p in r["poses"]]
    tracks = [t for r in records for t in r["tracks"]]
    assert poses and 0 < sum(p["measured"] for p in poses) < len(poses)
    assert all(p["age_ms"] > 0 for p in poses if not p["measured"])
    assert 0 < sum(t["measured"] for t in tracks) < len(tracks)
    assert all(("measured_xyxy" in t) == t["measured"] for t in tracks)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == len(records)
    # provenance: what produced these numbers
    prov = summary["provenance"]
    assert prov["heedful"] == heedful.__version__ and prov["libraries"]["mediapipe"] == "0.10.21"
    assert prov["config"] == dataclasses.asdict(config_for("heedful", Config()))
    for module in ("detector", "pose"):
        files = prov["modules"][module]["files"]
        assert prov["modules"][module]["backend"] == summary["modules"][module]["backend"] and files
        for path, digest in files.items():
            assert digest == hashlib.sha256(Path(path).read_bytes()).hexdigest()
    assert summary["modules"]["detector"]["runs"] == sum("detector" in r["ran"] for r in records)
    video = cv2.VideoCapture(str(out / "annotated.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == len(records)


@pytest.mark.slow
def test_frames_follow_the_shipped_schema(bikes_run: tuple[Path, Path], tmp_path: Path) -> None:
    """Every line of a real run, compact and full, validates against heedful's JSON Schema; a
    line that breaks the contract does not."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema())
    clip, out = bikes_run
    compact = read_jsonl(out / "frames.jsonl")
    full_out = tmp_path / "full"
    args = ["run", "--source", str(clip), "--out", str(full_out), "--quiet", "--log", "full"]
    assert main(args + ["--costs", "detector=18,pose=70", "--max-frames", "60"]) == 0
    full = read_jsonl(full_out / "frames.jsonl")
    for record in compact + full:
        errors = [e.message for e in validator.iter_errors(record)]
        assert not errors, (record["index"], errors[:3])
    assert full[0]["stream"]["log"] == "full" and "scene" in full[0]
    assert {"gain", "cost_ms", "lambda", "reward", "terms"} <= set(full[0]["decisions"]["detector"])
    assert all("entropy" in t for r in full for t in r["tracks"])
    broken = json.loads(json.dumps(next(r for r in compact if r["tracks"])))
    del broken["tracks"][0]["measured"]
    assert not validator.is_valid(broken)
    broken = json.loads(json.dumps(compact[0]))
    broken["stream"]["schema_version"] = "0.9"
    assert not validator.is_valid(broken)


@pytest.mark.slow
def test_detector_runs_at_every_shot_cut(bikes_run: tuple[Path, Path]) -> None:
    clip, out = bikes_run
    records = read_jsonl(out / "frames.jsonl")
    cuts = _shot_cuts(clip)
    assert len(cuts) >= 3, f"the clip should have shot cuts, found {cuts}"
    ran = {r["index"] for r in records if "detector" in r["ran"]}
    late = [c for c in cuts if not ({c, c + 1} & ran)]
    assert not late, f"detector did not run within one frame of cuts {late} (cuts {cuts})"


def _static_frames(path: Path, changed: float = 0.02, min_run: int = 8) -> list[int]:
    """Frames in runs of at least ``min_run`` whose share of changed pixels (grey difference > 25
    from the previous frame) is below ``changed``: the clip's static stretches."""
    cap = cv2.VideoCapture(str(path))
    prev, shares = None, []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.int16)
        shares.append(1.0 if prev is None else float((np.abs(grey - prev) > 25).mean()))
        prev = grey
    still = np.array(shares) < changed
    frames: list[int] = []
    i = 0
    while i < len(still):
        j = i
        while j < len(still) and still[j]:
            j += 1
        if j - i >= min_run:
            frames += list(range(i, j))
        i = max(j, i + 1)
    return frames


@pytest.mark.slow
def test_scheduling_saves_compute_on_static_stretches(bikes_run: tuple[Path, Path]) -> None:
    """On static stretches the detector runs on far fewer frames than an unscheduled module,
    which runs on all of them."""
    clip, out = bikes_run
    records = read_jsonl(out / "frames.jsonl")
    static = _static_frames(clip)
    assert len(static) >= 8, "the clip should have a static stretch"
    share = sum("detector" in records[i]["ran"] for i in static) / len(static)
    assert share < 0.5, f"detector ran on {share:.0%} of {len(static)} static frames"


def test_bad_config_fails_before_work(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("scene:\n  zetta: 3\n")
    out = tmp_path / "out"
    code = main(["run", "--source", "missing.mp4", "--out", str(out), "--config", str(cfg)])
    assert code == 2
    err = capsys.readouterr().err
    assert "zetta" in err and "valid fields" in err
    assert not (out / "frames.jsonl").exists()


@pytest.mark.parametrize(
    "field, value, words",
    [("lambdas", "{detector: -1}", ["lambdas.detector", "-1"]), ("scene", "{epsilon: 2}", ["epsilon", "2"])],
)
def test_out_of_range_config_names_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], field: str, value: str, words: list[str]
) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"{field}: {value}\n")
    assert main(["run", "--source", "x.mp4", "--out", str(tmp_path / "o"), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err


def test_missing_source_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--source", str(tmp_path / "nope.mp4"), "--out", str(tmp_path / "o")]) == 2
    assert "nope.mp4" in capsys.readouterr().err


@pytest.mark.parametrize("hold", ["-5", "abc", "inf"])
def test_a_bad_hold_is_named_before_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], hold: str
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--source", str(tmp_path / "nope.mp4"), "--out", str(tmp_path / "o"), "--hold-ms", hold])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--hold-ms" in err and hold in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_stop_mid_file_keeps_a_valid_log(tmp_path: Path, shared_data: Path, sig: signal.Signals) -> None:
    out = tmp_path / "out"
    clip = shared_data / "clips" / "one-by-one-person.mp4"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "heedful.cli", "run", "--source", str(clip), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = out / "frames.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and (not log.exists() or log.stat().st_size < 20000):
        time.sleep(0.1)
    proc.send_signal(sig)
    proc.wait(timeout=60)
    lines = log.read_bytes().split(b"\n")
    whole = [json.loads(line) for line in lines[:-1]]
    assert len(whole) > 5
    assert [r["index"] for r in whole] == list(range(len(whole)))
    if sig != signal.SIGKILL:
        summary = json.loads((out / "summary.json").read_text())
        assert summary["frames"] == len(whole)
        assert summary["stopped_by"].startswith(("interrupted", "terminated"))


@pytest.mark.parametrize("costs, words", [("detector=abc", ["detector", "abc"]), ("lidar=3", ["lidar"])])
def test_bad_costs_are_named(
    tmp_path: Path, shared_data: Path, capsys: pytest.CaptureFixture[str], costs: str, words: list[str]
) -> None:
    clip = shared_data / "clips" / "carphone-seated.mp4"
    args = ["run", "--source", str(clip), "--out", str(tmp_path / "o"), "--costs", costs, "--pose", "none"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err


def test_device_means_the_accelerator_and_the_old_values_point_to_device_model(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    for command in (
        ["run", "--source", "x.mp4", "--out", str(tmp_path)],
        ["bench", "--source", "x.mp4", "--out", str(tmp_path)],
    ):
        with pytest.raises(SystemExit) as exit_info:
            main([*command, "--device", "shared"])
        assert exit_info.value.code == 2
        assert "--device-model shared" in capsys.readouterr().err


@pytest.mark.slow
def test_conf_and_classes_keep_those_detections_and_the_note_names_the_modules(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    clip = _bikes(shared_data)
    args = ["run", "--source", str(clip), "--out", str(tmp_path / "o"), "--quiet", "--max-frames", "60"]
    args += ["--costs", "detector=18,pose=70", "--device-model", "shared"]
    assert main(args + ["--conf", "0.6", "--classes", "person"]) == 0
    err = capsys.readouterr().err
    assert "heedful: detector onnx:yolox:yolox_nano.onnx on cpu; pose mediapipe:holistic on cpu" in err
    tracks = [t for r in read_jsonl(tmp_path / "o" / "frames.jsonl") for t in r["tracks"]]
    assert tracks and {t["class"] for t in tracks} == {"person"}
    assert all(t["score"] >= 0.6 for t in tracks)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["device"] == "shared"
    # without them the same frames hold other classes and fainter boxes
    assert main(args[:4] + [str(tmp_path / "all")] + args[5:]) == 0
    every = [t for r in read_jsonl(tmp_path / "all" / "frames.jsonl") for t in r["tracks"]]
    assert {t["class"] for t in every} - {"person"} and min(t["score"] for t in every) < 0.6
    # a detector on an accelerator this machine lacks: the CPU, and the note says why
    import onnxruntime as ort

    if "CUDAExecutionProvider" not in ort.get_available_providers():
        assert main(args[:4] + [str(tmp_path / "gpu")] + args[5:] + ["--device", "cuda"]) == 0
        err = capsys.readouterr().err
        assert "on cpu (cuda requested but this onnxruntime has no CUDAExecutionProvider" in err
        assert "MediaPipe's Python solutions run on the CPU" in err


def test_show_without_a_display_says_so_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is Linux's (DISPLAY / WAYLAND_DISPLAY)")
    out = tmp_path / "o"
    assert main(["run", "--source", "missing.mp4", "--out", str(out), "--show"]) == 2
    err = capsys.readouterr().err
    assert "--show needs a display" in err and "--video-out" in err and not out.exists()


@pytest.mark.slow
def test_show_draws_each_annotated_frame_and_q_stops(
    shared_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With a display (here: OpenCV's window calls recorded, as no X server runs in CI), every
    processed frame is shown annotated until the user presses q."""
    monkeypatch.setenv("DISPLAY", ":99")
    shown: list[tuple[str, tuple[int, ...]]] = []
    monkeypatch.setattr(cv2, "imshow", lambda name, img: shown.append((name, img.shape)))
    monkeypatch.setattr(cv2, "waitKey", lambda ms: ord("q") if len(shown) >= 12 else -1)
    monkeypatch.setattr(cv2, "destroyAllWindows", lambda: None)
    clip = _bikes(shared_data)
    out = tmp_path / "o"
    assert (
        main(
            [
                "run",
                "--source",
                str(clip),
                "--out",
                str(out),
                "--quiet",
                "--show",
                "--costs",
                "detector=18,pose=70",
            ]
        )
        == 0
    )
    assert len(shown) == 12 and shown[0][0] == f"heedful: {clip.stem}"
    assert shown[0][1][0] > int(cv2.VideoCapture(str(clip)).get(cv2.CAP_PROP_FRAME_HEIGHT))  # with the strip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"] == "closed by the user (q)" and summary["frames"] == 12


def test_budget_spend_sets_every_budget_given_and_needs_one() -> None:
    from heedful.cli import _config_data, build_parser

    args = build_parser().parse_args(
        [
            "run",
            "--source",
            "x.mp4",
            "--out",
            "o",
            "--budget",
            "40%",
            "--budget-pose",
            "20%",
            "--budget-spend",
            "up-to",
        ]
    )
    data = _config_data(args)
    assert data["budget"]["device"] == {"share": 0.4, "spend": "up-to"}
    assert data["budget"]["pose"] == {"share": 0.2, "spend": "up-to"}
    with pytest.raises(SystemExit, match="--budget-spend needs a budget"):
        _config_data(
            build_parser().parse_args(["run", "--source", "x.mp4", "--out", "o", "--budget-spend", "all"])
        )
