"""Traces: every module on every frame, stored without pickle, reloaded identically, checked on load."""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from heedful.bench import trace_io
from heedful.bench.trace import Trace, record_trace
from heedful.bench.trace_io import (
    SCHEMA,
    TraceError,
    cached_trace,
    load_trace,
    save_trace,
    trace_cache_key,
)
from heedful.io.sources import ArraySource
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.tracking.tracker import Tracker

pytest.importorskip("cv2")


def _scene() -> SyntheticScene:
    return SyntheticScene(
        width=320,
        height=240,
        fps=10.0,
        actors=[
            Actor("person", (20, 40), (40, 90), velocity=(30, 0)),
            Actor("person", (200, 60), (36, 80), velocity=(-20, 5), t_in=0.5, t_out=1.6),
            Actor("bottle", (150, 180), (12, 30), class_id=39, color=(60, 200, 60)),
        ],
    )


@pytest.fixture(scope="module")
def recorded() -> tuple[SyntheticScene, Trace]:
    scene = _scene()
    pairs = [(f.t, f.image) for f in scene.frames(2.0)]
    source = ArraySource(pairs, source_fps=scene.fps, name="synthetic")
    trace = record_trace(source, TruthDetector(scene), TruthPose(scene), progress=False)
    return scene, trace


def test_every_frame_has_an_entry_and_detections_equal_truth(recorded: tuple[SyntheticScene, Trace]) -> None:
    scene, trace = recorded
    assert len(trace) == trace.meta["frames"] == 20
    np.testing.assert_allclose(trace.t, np.arange(20) / 10.0)
    assert list(trace.frame_index) == list(range(20))
    assert trace.det_offsets.shape == trace.crop_offsets.shape == trace.track_offsets.shape == (21,)
    assert trace.det_ms.shape == (20,) and np.all(trace.det_ms >= 0)
    for k, t in enumerate(trace.t):
        truth, got = scene.truth(float(t)), trace.detections(k)
        np.testing.assert_array_equal(got.xyxy, truth.xyxy)
        np.testing.assert_array_equal(got.score, truth.score)
        np.testing.assert_array_equal(got.class_id, truth.class_id)
        assert list(got.class_name) == list(truth.class_name)
    assert trace.meta["width"] == 320 and trace.meta["height"] == 240
    assert trace.meta["clip"]["name"] == "synthetic" and trace.meta["clip"]["source_fps"] == 10.0
    assert trace.meta["detector"] == {"name": "detector", "backend": "synthetic:truth"}
    assert trace.meta["pose"]["layout"] == "coco17" and trace.meta["fps"] is None


def test_crops_are_the_tracked_person_boxes(recorded: tuple[SyntheticScene, Trace]) -> None:
    scene, trace = recorded
    tracker = Tracker()  # an independent always-run tracker over the same truth
    tracked = 0
    for k, t in enumerate(trace.t):
        if k:
            tracker.predict(float(t - trace.t[k - 1]))
        tracker.update(scene.truth(float(t)), float(t), (scene.height, scene.width))
        person = tracker.class_name == "person"
        tracked += int(person.sum())
        xyxy, ids = trace.crops(k)
        np.testing.assert_allclose(xyxy, tracker.xyxy[person], atol=1e-9)
        np.testing.assert_array_equal(ids, tracker.ids[person])
        tracks = trace.tracks(k)
        np.testing.assert_array_equal(tracks.track_id, tracker.ids)
        np.testing.assert_array_equal(tracks.xyxy, tracker.xyxy)
        assert list(tracks.class_name) == list(tracker.class_name)
        poses = trace.poses(k)
        assert len(poses) == len(ids) and poses.layout.name == "coco17"
        np.testing.assert_array_equal(poses.track_id, ids)
    # every tracked person every frame: the people in view, and for max_misses - 1 frames one that left
    n_people = sum(int(np.sum(scene.truth(float(t)).class_name == "person")) for t in trace.t)
    assert len(trace.crop_xyxy) == len(trace.crop_ms) == tracked == n_people + 2
    assert trace.pose_xy.shape == (tracked, 17, 2) and trace.pose_xy.dtype == np.float32
    assert trace.pose_conf.shape == (tracked, 17) and np.all(trace.crop_ms >= 0)


def test_crop_rows_by_track_index_each_tracks_crops_by_frame(recorded: tuple[SyntheticScene, Trace]) -> None:
    _, trace = recorded
    by_track = trace.crop_rows_by_track()
    assert sum(len(frames) for frames in by_track.values()) == len(trace.crop_xyxy)
    for tid, frames in by_track.items():
        for k, row in frames.items():
            assert trace.crop_offsets[k] <= row < trace.crop_offsets[k + 1]
            assert trace.crop_track_id[row] == tid


def test_plain_iterable_of_frames_gives_the_same_trace(recorded: tuple[SyntheticScene, Trace]) -> None:
    scene, trace = recorded
    again = record_trace(list(scene.frames(2.0)), TruthDetector(scene), TruthPose(scene), progress=False)
    for name in SCHEMA:
        if not name.endswith("_ms"):
            np.testing.assert_array_equal(getattr(again, name), getattr(trace, name), err_msg=name)


def test_round_trip_is_identical_and_needs_no_pickle(
    recorded: tuple[SyntheticScene, Trace], tmp_path: Path
) -> None:
    _, trace = recorded
    out = save_trace(trace, tmp_path / "trace")
    assert sorted(p.name for p in out.iterdir()) == ["arrays.npz", "meta.json"]
    with np.load(out / "arrays.npz", allow_pickle=False) as npz:
        assert set(npz.files) == set(SCHEMA)
        assert all(npz[name].dtype != object for name in npz.files)
    back = load_trace(out)
    assert back.meta == trace.meta
    for name in SCHEMA:
        a, b = getattr(back, name), getattr(trace, name)
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    save_trace(back, out)  # replacing a trace leaves only the trace, no temporary folders
    assert [p.name for p in tmp_path.iterdir()] == ["trace"]


def test_interrupted_save_leaves_no_trace(
    recorded: tuple[SyntheticScene, Trace], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _, trace = recorded

    def boom(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(KeyboardInterrupt):
        save_trace(trace, tmp_path / "trace")
    assert list(tmp_path.iterdir()) == []


def _rewrite(folder: Path, **changes: np.ndarray) -> None:
    with np.load(folder / "arrays.npz", allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    arrays.update(changes)
    np.savez_compressed(folder / "arrays.npz", **arrays)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda tr: {"det_offsets": tr.det_offsets[:-1]},
            "det_offsets must be integer offsets of shape (frames + 1,) = (21,), got int64 (20,)",
        ),
        (lambda tr: {"crop_offsets": tr.crop_offsets[::-1].copy()}, "crop_offsets[0] is"),
        (
            lambda tr: {"det_offsets": np.r_[tr.det_offsets[:5], tr.det_offsets[7] + 1, tr.det_offsets[6:]]},
            "det_offsets decreases at frame 5",
        ),
        (lambda tr: {"track_xyxy": tr.track_xyxy[:-1]}, "track_xyxy has shape"),
        (lambda tr: {"pose_xy": tr.pose_xy[:, :5]}, "pose_xy has shape"),
        (lambda tr: {"det_class": tr.det_class + 1000}, "det_class indexes outside"),
        (lambda tr: {"t": tr.t[::-1].copy()}, "t must be finite and strictly increasing"),
        (lambda tr: {"det_ms": np.array(["x"] * len(tr.t), dtype=object)}, "damaged or not a numeric npz"),
    ],
)
def test_load_rejects_a_corrupted_trace(
    recorded: tuple[SyntheticScene, Trace], tmp_path: Path, change, message: str
) -> None:
    _, trace = recorded
    out = save_trace(trace, tmp_path / "trace")
    _rewrite(out, **change(trace))
    with pytest.raises(TraceError, match=re.escape(message)):
        load_trace(out)


def test_load_rejects_damaged_files_and_other_versions(
    recorded: tuple[SyntheticScene, Trace], tmp_path: Path
) -> None:
    _, trace = recorded
    out = save_trace(trace, tmp_path / "trace")
    data = (out / "arrays.npz").read_bytes()
    (out / "arrays.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(TraceError, match="arrays.npz: damaged"):
        load_trace(out)
    out = save_trace(trace, tmp_path / "trace")
    with np.load(out / "arrays.npz") as npz:
        arrays = {n: npz[n] for n in npz.files if n != "crop_ms"}
    np.savez_compressed(out / "arrays.npz", **arrays)
    with pytest.raises(TraceError, match=r"missing arrays \['crop_ms'\]"):
        load_trace(out)
    out = save_trace(trace, tmp_path / "trace")
    meta = json.loads((out / "meta.json").read_text())
    (out / "meta.json").write_text(json.dumps({**meta, "version": 99}))
    with pytest.raises(TraceError, match="version 99, this heedful reads version 1"):
        load_trace(out)
    with pytest.raises(TraceError, match="no meta.json"):
        load_trace(tmp_path / "nothing")
    assert zipfile.is_zipfile(out / "arrays.npz")


def test_pose_for_box_matches_by_iou(recorded: tuple[SyntheticScene, Trace]) -> None:
    _, trace = recorded
    k = 10
    xyxy, _ = trace.crops(k)
    assert len(xyxy) == 2
    for i, box in enumerate(xyxy):
        got = trace.pose_for_box(k, box + [2, -1, 2, -1], min_iou=0.5)
        assert got is not None
        row = trace.crop_offsets[k] + i
        np.testing.assert_array_equal(got[0], trace.pose_xy[row])
        np.testing.assert_array_equal(got[1], trace.pose_conf[row])
    half = xyxy[0] + [0, 0, (xyxy[0, 2] - xyxy[0, 0]), 0]  # twice as wide: IoU 0.5
    assert trace.pose_for_box(k, half, min_iou=0.6) is None
    assert trace.pose_for_box(k, half, min_iou=0.4) is not None
    assert trace.pose_for_box(k, [300, 0, 310, 10], min_iou=0.1) is None


def test_retiming_an_iterable_keeps_every_frame() -> None:
    scene = _scene()
    pairs = [(f.t, f.image) for f in scene.frames(1.0)]
    empty = SyntheticScene(width=320, height=240)
    trace = record_trace(
        ArraySource(pairs, source_fps=10.0, fps=30.0), TruthDetector(empty), None, fps=30.0, progress=False
    )
    assert len(trace) == 10 and trace.meta["fps"] == 30.0 and trace.meta["pose"] is None
    np.testing.assert_allclose(np.diff(trace.t), 1 / 30)
    plain = record_trace(list(scene.frames(1.0)), TruthDetector(empty), None, fps=30.0, progress=False)
    np.testing.assert_allclose(plain.t, np.arange(10) / 30)
    with pytest.raises(ValueError, match="trace was recorded without a pose module"):
        trace.poses(0)


def test_cache_key_follows_clip_bytes_and_settings(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    a.write_bytes(b"clip one")
    b.write_bytes(b"clip two")
    key = trace_cache_key(a, "yolox", "body", None, None)
    assert key == trace_cache_key(a, "yolox", "body", None, None) and len(key) == 64
    others = {
        trace_cache_key(b, "yolox", "body", None, None),
        trace_cache_key(a, "picodet", "body", None, None),
        trace_cache_key(a, "yolox", "wholebody", None, None),
        trace_cache_key(a, "yolox", "body", 30.0, None),
        trace_cache_key(a, "yolox", "body", None, 10),
    }
    assert key not in others and len(others) == 5


def test_fps_30_retiming_of_a_real_clip_keeps_every_frame(shared_data: Path) -> None:
    clip = shared_data / "clips" / "one-by-one-person.mp4"
    empty = SyntheticScene(width=768, height=432)
    trace = record_trace(clip, TruthDetector(empty), None, fps=30.0, progress=False, max_frames=30)
    assert len(trace) == 30 and trace.meta["clip"]["source_fps"] == pytest.approx(10.0)
    np.testing.assert_allclose(np.diff(trace.t), 1 / 30, atol=1e-6)
    assert trace.meta["clip"]["sha256"] == trace_io.clip_sha256(clip)
    assert trace.meta["width"] == 768 and trace.meta["height"] == 432


@pytest.mark.slow
def test_real_models_trace_and_cache(
    shared_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from heedful.cli import main

    clip = shared_data / "clips" / "seated-webcam.mp4"  # a person in view from the first frame
    models = str(shared_data / "models")
    args = ["--detector", "yolox", "--pose", "body", "--models-dir", models, "--max-frames", "10"]
    assert main(["trace", "--source", str(clip), "--out", str(tmp_path / "t"), *args, "--quiet"]) == 0
    trace = load_trace(tmp_path / "t")
    assert len(trace) == 10 and trace.meta["detector"]["backend"].startswith("onnx:yolox")
    assert trace.meta["pose"]["layout"] == "coco17" and trace.meta["settings"]["pose"] == "body"
    assert np.all(np.isfinite(trace.det_ms)) and np.all(trace.det_ms > 0)
    assert len(trace.crop_ms) == len(trace.crop_xyxy) == len(trace.pose_xy)
    assert len(trace.crop_ms) >= 10 and np.all(trace.crop_ms > 0)
    assert trace.pose_xy.shape[1:] == (17, 2) and np.all(trace.pose_conf[:, :5].max(axis=1) > 0)
    cache = tmp_path / "cache"
    first = cached_trace(cache, clip, "yolox", "body", max_frames=10, models_dir=models, progress=False)
    assert len(first) == 10 and len(list(cache.iterdir())) == 1

    def no_recording(*args: object, **kwargs: object) -> None:
        raise AssertionError("the cached trace should have been loaded")

    monkeypatch.setattr(trace_io, "record_trace", no_recording)
    second = cached_trace(cache, clip, "yolox", "body", max_frames=10, models_dir=models, progress=False)
    np.testing.assert_array_equal(second.det_xyxy, first.det_xyxy)
    np.testing.assert_array_equal(second.crop_ms, first.crop_ms)
    # a re-timed request reuses the own-rate recording: same outputs, timestamps re-timed
    third = cached_trace(cache, clip, "yolox", "body", 30.0, 10, models_dir=models, progress=False)
    assert len(list(cache.iterdir())) == 1 and third.meta["fps"] == 30.0
    np.testing.assert_array_equal(third.det_xyxy, first.det_xyxy)
    np.testing.assert_allclose(third.t, first.t * (first.meta["clip"]["source_fps"] / 30.0))


def test_retimed_trace_matches_a_retimed_recording() -> None:
    scene = _scene()
    pairs = [(f.t, f.image) for f in scene.frames(1.0)]
    own = record_trace(
        ArraySource(pairs, source_fps=10.0), TruthDetector(scene), TruthPose(scene), progress=False
    )
    fast = record_trace(
        ArraySource(pairs, source_fps=10.0, fps=30.0), TruthDetector(scene), TruthPose(scene), fps=30.0,
        progress=False,
    )  # fmt: skip
    again = trace_io.retimed(own, 30.0)
    np.testing.assert_allclose(again.t, fast.t)
    assert again.meta["fps"] == 30.0 and again.meta["retimed"] == {"from_fps": 10.0, "to_fps": 30.0}
    # the truth modules read the frame's time, so only the own-rate outputs are expected back
    np.testing.assert_array_equal(again.det_xyxy, own.det_xyxy)
    np.testing.assert_array_equal(again.pose_xy, own.pose_xy)
    with pytest.raises(ValueError, match="already re-timed"):
        trace_io.retimed(again, 10.0)
    with pytest.raises(ValueError, match="positive number"):
        trace_io.retimed(own, 0.0)


@pytest.mark.parametrize("which", ["detector", "pose"])
def test_a_module_raising_mid_trace_keeps_the_frames_before_it(which: str, tmp_path: Path) -> None:
    """A raising module stops the trace after the last whole frame; those frames are kept, marked
    truncated with the reason, and they save and load like any trace."""
    from heedful.bench.trace import TraceInterrupted
    from heedful.modules.faults import FaultInjector

    scene = _scene()
    detector, pose = TruthDetector(scene), TruthPose(scene)
    if which == "detector":
        detector = FaultInjector(detector, "raise", calls=[8])  # type: ignore[assignment]
    else:
        pose = FaultInjector(pose, "raise", calls=[8])  # type: ignore[assignment]
    with pytest.raises(
        TraceInterrupted,
        match=rf"the {'detector' if which == 'detector' else 'pose module'} raised InjectedFault on frame 7",
    ) as caught:
        record_trace(list(scene.frames(2.0)), detector, pose, progress=False)
    partial = caught.value.trace
    assert len(partial) == 7 and list(partial.frame_index) == list(range(7))
    assert partial.meta["truncated"] and "frame 7" in partial.meta["stopped"]
    whole = record_trace(list(scene.frames(2.0)), TruthDetector(scene), TruthPose(scene), progress=False)
    np.testing.assert_array_equal(partial.det_xyxy, whole.det_xyxy[: partial.det_offsets[-1]])
    np.testing.assert_array_equal(partial.pose_xy, whole.pose_xy[: partial.crop_offsets[-1]])
    loaded = load_trace(save_trace(partial, tmp_path / "partial"))
    assert len(loaded) == 7 and loaded.meta["stopped"] == partial.meta["stopped"]


def test_heedful_trace_saves_the_frames_before_a_module_raised(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from heedful.cli import main
    from heedful.io.sinks import VideoWriter
    from heedful.modules import registry
    from heedful.modules.faults import FaultInjector

    scene = _scene()
    clip = tmp_path / "scene.avi"
    with VideoWriter(clip, scene.fps) as writer:
        for frame in scene.frames(2.0):
            writer.write(frame.image)
    monkeypatch.setattr(
        registry, "build_detector", lambda *a: FaultInjector(TruthDetector(scene), "raise", calls=[12])
    )
    monkeypatch.setattr(registry, "build_pose", lambda *a: TruthPose(scene))
    code = main(["trace", "--source", str(clip), "--out", str(tmp_path / "t"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert (
        "the detector raised InjectedFault on frame 11" in err and "the 11 frames before it are kept" in err
    )
    trace = load_trace(tmp_path / "t")
    assert (
        len(trace) == 11
        and trace.meta["truncated"]
        and trace.meta["stopped"].startswith("the detector raised")
    )
