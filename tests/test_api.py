"""heedful.track, the Python API: what heedful run does, one result per frame, as arrays."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import heedful
from heedful.cli import main
from heedful.config import ConfigError
from heedful.io.sinks import read_jsonl
from heedful.io.sources import SourceError, open_source
from heedful.types import KEYPOINT_MIN_CONF

REPO = Path(__file__).resolve().parents[1]
COSTS = {"detector": 18.0, "pose": 70.0}  # fixed: the schedule does not follow this host's load
LIVE_FIELDS = {"arrival_wall", "ready_wall", "latency_ms", "age_ms", "scheduler_ms", "module_ms", "run_ms"}


def _clip(shared_data: Path) -> Path:
    local = REPO / "data" / "bikes.mp4"
    return local if local.exists() else shared_data / "clips" / "street-cuts.mp4"


def _same(a: dict, b: dict) -> None:
    """Two records of one frame agree on everything but wall-clock figures."""
    keep = set(a) - LIVE_FIELDS
    assert keep == set(b) - LIVE_FIELDS
    for key in keep:
        if key == "decisions":  # decided on the same state: the same numbers
            assert json.dumps(a[key], sort_keys=True) == json.dumps(b[key], sort_keys=True)
        elif key == "faults":  # a run slower than its estimate is a wall-clock fact (a loaded
            # machine's; its output is used all the same): the rest must agree
            assert [f for f in a[key] if f["kind"] != "slow"] == [f for f in b[key] if f["kind"] != "slow"]
        else:
            assert a[key] == b[key], key


@pytest.mark.slow
def test_track_matches_heedful_run_frame_for_frame(shared_data: Path, tmp_path: Path) -> None:
    """The synchronous loop (policy always) is deterministic: the API and the command write the
    same records; heedful's own first decisions (before any result lands) are the same too,
    relevance included (the API once defaulted to uniform relevance: 1.00 against the CLI's 0.30)."""
    clip = _clip(shared_data)
    costs = ",".join(f"{k}={v:g}" for k, v in COSTS.items())
    for policy, frames in (("always", 30), ("heedful", 1)):
        out = tmp_path / policy
        args = ["run", "--source", str(clip), "--out", str(out), "--quiet", "--costs", costs]
        assert main(args + ["--policy", policy, "--max-frames", str(frames)]) == 0
        cli = read_jsonl(out / "frames.jsonl")
        api = [r.to_dict() for r in heedful.track(clip, costs=COSTS, policy=policy, max_frames=frames)]
        assert len(api) == len(cli) == frames
        for a, b in zip(api, cli):
            _same(a, b)
        if policy == "always":  # task relevance (a car matters less than a person), not uniform
            assert any(t["relevance"] < 1.0 for r in cli for t in r["tracks"])


@pytest.mark.slow
def test_results_are_the_records_as_arrays(shared_data: Path) -> None:
    clip = _clip(shared_data)
    results = list(heedful.track(clip, costs=COSTS, max_frames=40))
    assert [r.index for r in results] == list(range(40))
    with open_source(clip) as source:
        first_image = next(iter(source)).image
    assert results[0].image.shape == first_image.shape
    measured_pose = 0
    for r in results:
        rec, d, p = r.to_dict(), r.detections, r.poses
        assert r.t == rec["t"] and len(d) == len(rec["tracks"]) and len(p) == len(rec["poses"])
        for i, t in enumerate(rec["tracks"]):
            np.testing.assert_allclose(d.xyxy[i], t["xyxy"])
            assert (d.tracker_id[i], d.class_name[i], d.class_id[i]) == (t["id"], t["class"], t["class_id"])
            assert d.measured[i] == t["measured"] and d.age_ms[i] == t["age_ms"]
            assert d.relevance[i] == t["relevance"] and d.confidence[i] == t["score"]
            np.testing.assert_allclose(d.velocity[i], t["velocity"])
            assert d.track_age_s[i] == t["track_age_s"] and d.hits[i] == t["hits"] >= 1
            if t["measured"]:
                np.testing.assert_allclose(d.measured_xyxy[i], t["measured_xyxy"])
            else:
                assert np.isnan(d.measured_xyxy[i]).all()
        for i, pose in enumerate(rec["poses"]):
            kp = np.array(pose["keypoints"])
            np.testing.assert_allclose(p.xy[i], kp[:, :2])
            np.testing.assert_allclose(p.confidence[i], kp[:, 2])
            assert p.score[i] == pytest.approx(pose["score"]) and 0 <= p.score[i] <= kp[:, 2].mean() + 1e-4
            assert (p.confidence[i] > KEYPOINT_MIN_CONF).any()  # no empty pose
            measured_pose += bool(p.measured[i])
        if len(p):
            assert p.layout is not None and len(p.keypoint_names) == p.xy.shape[1] == 133
            assert p.keypoint_names[0] == "nose" and p.skeleton
            assert max(max(pair) for pair in p.skeleton) < len(p.keypoint_names)
        people = d[d.class_name == "person"]
        assert set(people.tracker_id.tolist()) <= set(d.tracker_id.tolist())
        assert set(r.decisions) == {"detector", "pose"}
        assert [m for m, dec in r.decisions.items() if dec.run] == [
            m for m, dec in rec["decisions"].items() if dec["run"]
        ]
    assert measured_pose > 0
    image = results[10].plot()
    assert image.dtype == np.uint8 and image.shape[1] == first_image.shape[1]
    assert image.shape[0] > first_image.shape[0]  # the schedule strip below
    assert not np.array_equal(image[: first_image.shape[0]], results[10].image)  # boxes drawn


@pytest.mark.slow
def test_to_supervision(shared_data: Path) -> None:
    sv = pytest.importorskip(
        "supervision", reason="the supervision extra: scripts/install-extras.sh supervision"
    )
    clip = _clip(shared_data)
    results = list(heedful.track(clip, costs=COSTS, max_frames=80))
    empty = next(r for r in results if not len(r.poses))
    _, none = empty.to_supervision()
    assert len(none) == 0
    r = next(r for r in results if len(r.detections) and len(r.poses))
    dets, kps = r.to_supervision()
    assert isinstance(dets, sv.Detections) and isinstance(kps, sv.KeyPoints)
    assert len(dets) == len(r.detections) and len(kps) == len(r.poses)
    np.testing.assert_allclose(dets.xyxy, r.detections.xyxy, atol=1e-3)
    assert dets.tracker_id.tolist() == r.detections.tracker_id.tolist()
    assert dets.data["class_name"].tolist() == r.detections.class_name.tolist()
    assert dets.data["measured"].tolist() == r.detections.measured.tolist()
    np.testing.assert_allclose(kps.xy, r.poses.xy, atol=1e-3)
    assert kps.data["tracker_id"].tolist() == r.poses.tracker_id.tolist()
    np.testing.assert_allclose(kps.data["score"], r.poses.score)
    assert dets[dets.data["class_name"] == "person"].xyxy.shape[1] == 4  # supervision's own filtering


def _tiny_video(tmp_path: Path) -> Path:
    """A source that opens: a few black frames, written with OpenCV."""
    import cv2

    path = tmp_path / "tiny.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for _ in range(3):
        writer.write(np.zeros((48, 64, 3), np.uint8))
    writer.release()
    return path


def test_bad_input_is_refused_before_the_first_frame(tmp_path: Path) -> None:
    with pytest.raises(SourceError):
        heedful.track(tmp_path / "missing.mp4")
    tiny = _tiny_video(tmp_path)
    with pytest.raises(ValueError, match="oracle"):
        heedful.track(tiny, policy="oracle", detector="mediapipe", pose="none")
    with pytest.raises(ConfigError, match="variant"):
        heedful.track(tiny, config={"variant": "nope"})
    with pytest.raises(ValueError, match="costs: unknown module 'depth'"):
        heedful.track(tiny, detector="mediapipe", pose="none", costs={"depth": 3.0})
    with pytest.raises(ValueError, match="hold_s must be a number of seconds"):
        heedful.track(tiny, detector="mediapipe", pose="none", hold_s=-0.1)


@pytest.mark.slow
def test_the_readme_python_example_runs(shared_data: Path, tmp_path: Path) -> None:
    readme = (REPO / "README.md").read_text()
    (code,) = [c for c in re.findall(r"```python\n(.*?)```", readme, re.S) if "heedful.track" in c]
    clip = _clip(shared_data)
    script = code.replace('"data/bikes.mp4"', repr(str(clip)))
    script += "\nassert result.index == 49 and image.ndim == 3 and record['index'] == 49\nprint('ok')\n"
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().endswith("ok")


@pytest.mark.slow
def test_track_feeds_recordings_every_frame(shared_data: Path, tmp_path: Path) -> None:
    pytest.importorskip("mcap", reason="the interop extra: bash scripts/install-extras.sh interop")
    from mcap.reader import make_reader

    from heedful.interop.mcap_out import IMAGE_TOPIC, McapSink

    path = tmp_path / "run.mcap"
    results = list(heedful.track(_clip(shared_data), costs=COSTS, max_frames=12, sinks=[McapSink(path)]))
    with path.open("rb") as f:
        reader = make_reader(f)
        times = [m.log_time for _, c, m in reader.iter_messages(topics=[IMAGE_TOPIC])]
    assert times == [round(r.t * 1e9) for r in results]  # one image per result, at its source time


def test_track_many_yields_every_streams_results(truth_clip, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """``heedful.track_many``: several streams on one device, ``(stream, result)`` as each frame is
    processed; every frame of each stream in order, one price on device time under a budget; the
    iterator closed early stops every stream; an unknown option is refused before any work."""
    import threading

    from heedful.synthetic import Actor, SyntheticScene

    scene = SyntheticScene(
        fps=20.0,
        actors=[Actor("person", (40, 100), (80, 200), velocity=(100, 0), class_id=0, color=(60, 160, 220))],
    )
    clip = truth_clip(scene, 1.0)
    got: dict[str, list[float]] = {}
    for name, result in heedful.track_many([str(clip), str(clip)], budget="40%", keep_images=False):
        got.setdefault(name, []).append(result.t)
        assert result.image is None and "detector" in result.decisions
    assert set(got) == {"scene", "scene-2"}
    assert all(len(ts) == 20 and ts == sorted(ts) for ts in got.values())
    stream = heedful.track_many([str(clip), str(clip), str(clip)])
    first = [next(stream) for _ in range(3)]
    stream.close()
    assert len(first) == 3
    streams = [t.name for t in threading.enumerate() if t.name.startswith("heedful-stream-")]
    assert not streams, streams  # every stream's thread ended with the iterator
    with pytest.raises(TypeError, match="unknown option 'colour'"):
        next(heedful.track_many([str(clip)], colour="red"))


def test_a_frame_held_for_a_frame_holds_its_own_detection(tmp_path: Path) -> None:
    """``hold_s="frame"`` (``heedful run --hold-ms frame``): a 20 ms detection on a 10 FPS file
    lands within the frame it was started on and is in that frame's result; without a hold it is
    in the next one's."""
    tiny = _tiny_video(tmp_path)
    for hold, lag in ((0.0, 1), ("frame", 0)):
        results = heedful.track(
            tiny, detector="mediapipe", pose="none", costs={"detector": 20.0}, policy="interval-1",
            hold_s=hold, keep_images=False,
        )  # fmt: skip
        arrived = [(k, r.record["arrived_from"].get("detector")) for k, r in enumerate(results)]
        assert [source for k, source in arrived if source is not None] == [k - lag for k, _ in arrived[lag:]]


def test_keypoints_of_records_before_schema_1_3_score_their_mean_confidence() -> None:
    from heedful.results import KeyPoints

    old = {"track_id": 3, "layout": "coco17", "keypoints": [[1.0, 2.0, 0.5]] * 16 + [[1.0, 2.0, 0.0]],
           "measured": False, "age_ms": 33.3}  # fmt: skip
    new = {**old, "score": 0.25}
    kp = KeyPoints.from_records([old, new])
    np.testing.assert_allclose(kp.score, [0.5 * 16 / 17, 0.25])
