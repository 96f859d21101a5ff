"""The simulated streaming clock, on hand-made traces whose timings are computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.bench.policies import ParallelPolicy
from heedful.bench.trace import Trace, record_trace
from heedful.bench.trace_modules import TraceDetector, TracePose
from heedful.config import Config
from heedful.pipeline import Pipeline
from heedful.runtime.replay import StreamSimulator
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Frame, xyxy_to_xywh_center

FPS = 30.0


def _scene(velocity: float = 0.0) -> SyntheticScene:
    return SyntheticScene(
        fps=FPS,
        actors=[
            Actor("person", (200, 100), (80, 200), (velocity, 0.0)),
            Actor("cup", (500, 380), (40, 50), class_id=41),
        ],
    )


@pytest.fixture(scope="module")
def still() -> tuple[SyntheticScene, list[Frame], Trace]:
    scene = _scene()
    frames = list(scene.frames(2.0))
    return scene, frames, record_trace(frames, TruthDetector(scene), TruthPose(scene), progress=False)


def _simulate(
    trace: Trace,
    frames: list[Frame],
    det_ms: float,
    pose_ms: float | None,
    device: str = "shared",
    hold_s: float | str = 0.0,
):
    det = TraceDetector(trace, cost_ms=det_ms)
    pose = TracePose(trace, cost_ms=pose_ms) if pose_ms is not None else None
    pipe = Pipeline(det, pose, Config(), policy=ParallelPolicy())
    # the scheduler's (noisy) wall time is not charged here, so timings are the arithmetic's
    sim = StreamSimulator(
        pipe, det.run_ms, pose.run_ms if pose else None, device=device, charge_scheduler=False, hold_s=hold_s
    )
    return sim.run(frames)


def test_a_frame_waits_only_for_the_runs_it_started_as_the_live_loop(still) -> None:
    # held a frame, a 50 ms run is not waited for (its cost does not fit the 33 ms period), and
    # the frame after it, which started nothing, does not wait for it either: it lands on frame
    # 2, as it would live (runtime/live.py: only a run just started is held for)
    _, frames, trace = still
    out = _simulate(trace, frames, det_ms=50.0, pose_ms=None, hold_s="frame")
    assert all(f.hold_ms == 0.0 for f in out[:3]) and out[2].arrived == ["detector"]
    # a fixed hold is waited out for a run just started, up to a frame period, landed or not
    held = _simulate(trace, frames, det_ms=50.0, pose_ms=None, hold_s=0.06)
    assert held[0].hold_ms == pytest.approx(1000.0 / FPS) and held[0].arrived == []
    assert held[1].hold_ms == 0.0 and held[1].arrived == [] and held[2].arrived == ["detector"]
    # a 20 ms run is held for and fused on its own frame; the frame waited its 20 ms
    fast = _simulate(trace, frames, det_ms=20.0, pose_ms=None, hold_s="frame")
    assert fast[1].arrived == ["detector"] and fast[1].started == ["detector"]
    assert fast[1].hold_ms == pytest.approx(20.0)


def test_50ms_module_started_at_frame_0_is_available_from_frame_2(still) -> None:
    _, frames, trace = still
    out = _simulate(trace, frames, det_ms=50.0, pose_ms=None)
    assert out[0].started == ["detector"]
    assert out[1].arrived == [] and "detector" not in out[1].started  # busy until 50 ms > 33.3 ms
    assert out[2].arrived == ["detector"] and out[2].started == ["detector"]
    assert not out[0].record.tracks and len(out[2].record.tracks) == 2


def test_parallel_staleness_on_a_constant_trace_is_the_arithmetic(still) -> None:
    """50 ms runs at 30 FPS start every 2 frames; the output in use is 2 then 3 frame periods old."""
    _, frames, trace = still
    out = _simulate(trace, frames, det_ms=50.0, pose_ms=None)
    starts = [f.index for f in out if "detector" in f.started]
    assert starts == list(range(0, len(frames), 2))
    ages = np.array([f.age_ms["detector"] for f in out[2:]])
    period = 1000.0 / FPS
    assert np.allclose(ages[0::2], 2 * period, atol=1e-6) and np.allclose(ages[1::2], 3 * period, atol=1e-6)
    assert ages.mean() == pytest.approx(2.5 * period, abs=1e-6)


def test_shared_device_queues_pose_behind_the_detector(still) -> None:
    _, frames, trace = still
    shared = _simulate(trace, frames, det_ms=50.0, pose_ms=40.0, device="shared")
    separate = _simulate(trace, frames, det_ms=50.0, pose_ms=40.0, device="separate")
    # separate workers: the pose (first possible on frame 2, when the first person is tracked) runs
    # every 2 frames (40 ms < 66.7 ms); shared: it must wait for the detector too, so it runs less
    runs = {
        name: sum("pose" in f.started for f in out)
        for name, out in (("shared", shared), ("separate", separate))
    }
    assert runs["shared"] < runs["separate"]
    det_runs = {
        name: sum("detector" in f.started for f in out)
        for name, out in (("shared", shared), ("separate", separate))
    }
    assert det_runs["shared"] < det_runs["separate"]


def test_one_run_in_flight_and_wanted_recorded_when_busy(still) -> None:
    _, frames, trace = still
    out = _simulate(trace, frames, det_ms=120.0, pose_ms=None)
    for f in out:
        assert "detector" in f.wanted  # parallel wants it on every frame
    starts = [f.index for f in out if "detector" in f.started]
    assert np.all(np.diff(starts) == 4)  # 120 ms = 3.6 periods: available (and free) on the 4th frame


def test_late_detection_is_fused_at_its_own_time() -> None:
    """A box moving at 300 px/s, detected with 100 ms of latency: once the first few detections
    have given the tracker its velocity, the fused state at arrival is near the truth *now*."""
    scene = _scene(velocity=300.0)
    frames = list(scene.frames(1.5))
    trace = record_trace(frames, TruthDetector(scene), None, progress=False)
    det = TraceDetector(trace, cost_ms=100.0)
    pipe = Pipeline(det, None, Config(), policy=ParallelPolicy())
    sim = StreamSimulator(pipe, det.run_ms, None, device="separate", charge_scheduler=False)
    errors_now, errors_then = [], []
    for f in frames:
        out = sim.step(f)
        if "detector" in out.arrived and f.t > 0.5:
            person = [t for t in out.record.tracks if t["class"] == "person"][0]
            cx = xyxy_to_xywh_center(np.array(person["xyxy"]))[0, 0]
            truth_now = xyxy_to_xywh_center(scene.truth(f.t).xyxy[:1])[0, 0]
            truth_then = truth_now - 300.0 * (out.age_ms["detector"] / 1000.0)
            errors_now.append(abs(cx - truth_now))
            errors_then.append(abs(cx - truth_then))
    assert errors_now and np.mean(errors_now) < 5.0  # px: predicted forward to the present
    assert np.mean(errors_then) > 20.0  # and not left where the object was when it was detected


def test_late_results_are_shown_measured_on_arrival_then_estimated() -> None:
    """A result computed on frame k that arrives on frame k + m is measured there (age = its
    source frame's age; the model's output unchanged beside the value brought to the present),
    and moved by the tracker or carried with the box after (estimated, older each frame)."""
    scene = _scene(velocity=90.0)
    frames = list(scene.frames(1.5))
    trace = record_trace(frames, TruthDetector(scene), TruthPose(scene), progress=False)
    det, pose = TraceDetector(trace, cost_ms=50.0), TracePose(trace, cost_ms=40.0)
    pipe = Pipeline(det, pose, Config(), policy=ParallelPolicy())
    outputs: dict[int, tuple[float, np.ndarray]] = {}  # frame index -> (source t, the model's poses)
    stage = pipe.stages["pose"]
    apply_poses = stage.apply

    def spy(ctx, job, out):  # type: ignore[no-untyped-def]
        outputs[ctx.frame.index] = (job.t, out.xy.copy())
        apply_poses(ctx, job, out)

    stage.apply = spy  # type: ignore[method-assign]
    sim = StreamSimulator(pipe, det.run_ms, pose.run_ms, device="separate", charge_scheduler=False)
    out = sim.run(frames)
    period_ms = 1000.0 / FPS
    det_starts = {f.index: f.t for f in out if "detector" in f.started}
    seen_measured_box = seen_measured_pose = seen_estimated_pose = False
    for f in out:
        record = f.record.to_dict()
        for track in record["tracks"]:
            if "detector" in f.arrived and track["measured"]:
                # the detection itself: the trace's box of the frame the run started on
                (source,) = [k for k, t in det_starts.items() if k < f.index and k >= f.index - 2]
                s = slice(int(trace.det_offsets[source]), int(trace.det_offsets[source + 1]))
                raw = np.array(track["measured_xyxy"])
                assert np.min(np.abs(trace.det_xyxy[s] - raw).max(axis=1)) < 0.01
                assert track["age_ms"] == pytest.approx((f.t - det_starts[source]) * 1000.0, abs=0.1)
                # xyxy: the same detection, predicted forward to now (the walker moves right,
                # at a velocity the filter knows once it has seen a few detections)
                if track["class"] == "person" and f.t > 0.5:
                    assert track["xyxy"][0] > raw[0] + 1.0
                seen_measured_box = True
            if "detector" not in f.arrived:
                assert not track["measured"] and "measured_xyxy" not in track
                assert track["age_ms"] >= period_ms - 0.1
        for p in record["poses"]:
            if p["measured"]:
                source_t, xy = outputs[f.index]
                assert p["age_ms"] == pytest.approx((f.t - source_t) * 1000.0, abs=0.1) and p["age_ms"] > 0
                # the run's output unchanged beside the keypoints carried to the present
                raw = np.array(p["measured_keypoints"])[:, :2]
                np.testing.assert_allclose(raw, xy[0], atol=0.01)
                if f.t > 0.5:  # the box's velocity known: the carry moved it with the walker
                    assert np.mean(np.array(p["keypoints"])[:, 0] - raw[:, 0]) > 1.0
                seen_measured_pose = True
            else:
                assert f.index not in outputs and p["age_ms"] > period_ms
                assert "measured_keypoints" not in p
                seen_estimated_pose = True
    assert seen_measured_box and seen_measured_pose and seen_estimated_pose
