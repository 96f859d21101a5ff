"""Benchmark metrics on hand-made streams (every number derived by hand) and simulated ones."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hand_traces import make_trace, pose_in

from heedful.bench.metrics import evaluate
from heedful.bench.needs import NeedParams, Needs, compute_needs
from heedful.bench.policies import OraclePolicy, ParallelPolicy
from heedful.bench.trace import Trace, record_trace
from heedful.bench.trace_modules import TraceDetector, TracePose
from heedful.io.sources import ArraySource
from heedful.layouts import COCO17
from heedful.pipeline import FrameRecord, Pipeline
from heedful.policy import Policy
from heedful.runtime.replay import SimFrame, StreamSimulator
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Poses

A, B = (0.0, 0.0, 100.0, 200.0), (10.0, 0.0, 110.0, 200.0)  # IoU(A, B) = 90 / 110
C, D = (300.0, 300.0, 320.0, 340.0), (400.0, 300.0, 420.0, 340.0)


def _track(tid: int, box: tuple[float, ...], name: str) -> dict:
    return {"id": tid, "xyxy": list(box), "class": name, "class_id": 0, "score": 0.9, "measured": True}


def _hand_trace() -> Trace:
    xy, conf = pose_in(A)
    conf[:2] = 0.2  # below conf_min: not part of any OKS
    crop = (A, 7, xy, conf)
    return make_trace(
        [
            {"dets": [(A, 0.9, "person")], "crops": [crop]},
            {"dets": [(A, 0.9, "person"), (C, 0.4, "bottle")], "crops": [crop]},  # the bottle is faint
            {"dets": [(A, 0.9, "person")], "crops": [crop]},
            {"dets": [(A, 0.9, "person"), (C, 0.8, "bottle"), (D, 0.7, "bottle")], "crops": [crop]},
        ]
    )


def _sim(index: int, started, wanted, pose_started, pose_wanted, sched, run, age, pose_age, tracks, poses):  # type: ignore[no-untyped-def]
    record = FrameRecord(index, index / 10.0, list(started), {}, tracks, poses, sched)
    return SimFrame(
        index, index / 10.0, list(started), list(wanted), [], list(pose_started), list(pose_wanted), sched,
        dict(run), dict(age), record, dict(pose_age), sched,
    )  # fmt: skip


def _hand_stream(trace: Trace) -> list[SimFrame]:
    gt = trace.pose_xy[0].astype(np.float64)
    none = Poses.empty(COCO17)
    exact = Poses(gt[None], np.full((1, 17), 0.9), COCO17, box=np.array([B]), track_id=np.array([1]))
    conf = np.full((1, 17), 0.9)
    conf[0, 16] = 0.0  # a keypoint the pose in use does not have: a miss
    moved = Poses((gt + [5.0, 0.0])[None], conf, COCO17, box=np.array([A]), track_id=np.array([1]))
    three = [_track(1, A, "person"), _track(2, C, "bottle"), _track(3, D, "cup")]
    return [
        _sim(0, ["detector"], ["detector"], [], [], 2.0, {"detector": 20.0}, {}, {}, [], none),
        _sim(1, ["pose"], ["detector", "pose"], [1], [1], 1.0, {"pose": 40.0}, {"detector": 100.0}, {},
             [_track(1, A, "person")], none),
        _sim(2, ["detector"], ["detector", "pose"], [], [1], 1.0, {"detector": 20.0},
             {"detector": 200.0, "pose": 100.0}, {1: 100.0}, [_track(1, B, "person")], exact),
        _sim(3, ["pose"], ["pose"], [1], [1], 1.0, {"pose": 40.0}, {"detector": 100.0, "pose": 200.0},
             {1: 200.0}, three, moved),
    ]  # fmt: skip


def _hand_needs() -> Needs:
    return Needs(
        detector=np.array([True, True, True, False]),
        pose=np.array([True, False, True, True]),
        person={0: {7}, 2: {7}, 3: {7}},
    )


def test_every_metric_of_a_hand_made_stream() -> None:
    trace = _hand_trace()
    m = evaluate(_hand_stream(trace), trace, _hand_needs())
    assert m["frames"] == 4 and m["duration_s"] == pytest.approx(0.4)  # 0.3 s + one 0.1 s step
    assert m["latency_ms"] == pytest.approx((2 + 1 + 1 + 1 + 20 + 40 + 20 + 40) / 4)
    # the compute axis: module compute plus the loop time charged, per second of video
    assert m["loop_ms_per_s"] == pytest.approx(5 / 0.4)
    assert m["total_ms_per_s"] == pytest.approx((5 + 120) / 0.4)
    assert m["compute_ms_per_s"] == pytest.approx(120 / 0.4)
    assert m["compute_ms_per_s_by_module"] == pytest.approx({"detector": 40 / 0.4, "pose": 80 / 0.4})
    assert m["needs"] == {"detector": 3, "pose": 3} and m["person_needs"] == 3
    assert m["runs"] == {"detector": 2, "pose": 2}
    # detector: needed {0, 1, 2}, started {0, 2}, wanted {0, 1, 2}; pose: needed {0, 2, 3},
    # started {1, 3}, wanted {1, 2, 3}
    assert m["activation_recall"] == pytest.approx({"detector": 2 / 3, "pose": 1 / 3})
    assert m["keyframe_accuracy"] == pytest.approx({"detector": 1.0, "pose": 2 / 3})
    assert m["activation_precision"] == pytest.approx({"detector": 1.0, "pose": 1 / 2})
    # person 7: frame 0 no policy track; frame 2 track 1 (IoU 0.82) wanted, not started; frame 3 both
    assert m["person_activation_recall"] == pytest.approx(1 / 3)
    assert m["person_keyframe_accuracy"] == pytest.approx(2 / 3)
    # ages: detector 100, 200, 100 (p95 at rank 0.95 * 2 = 1.9 of [100, 100, 200]); pose 100, 200
    assert m["staleness_ms_mean"] == pytest.approx({"detector": 400 / 3, "pose": 150.0})
    assert m["staleness_ms_p95"] == pytest.approx({"detector": 190.0, "pose": 195.0})
    # boxes: confident detections 1 + 1 + 1 + 3 (the faint bottle is not one); matched: frame 1
    # A-A, frame 2 A-B, frame 3 A-A and C-C (D is a bottle, the track on it a cup)
    assert m["stream_box_iou"] == pytest.approx((1 + 90 / 110 + 1 + 1) / 4)
    assert m["stream_box_miss_rate"] == pytest.approx(2 / 6)
    # poses: frames 0 and 1 none in use (0), frame 2 the exact pose (1), frame 3 moved by 5 px
    # with keypoint 16 missing, over the 15 keypoints visible in the trace (0 and 1 are faint)
    var = (2 * COCO17.sigma_array[2:16]) ** 2
    oks3 = np.exp(-25.0 / var / (20000.0 + np.spacing(1)) / 2).sum() / 15
    assert m["stream_pose_oks"] == pytest.approx((0 + 0 + 1 + oks3) / 4)
    json.dumps(m, allow_nan=False)


def test_the_box_match_threshold_is_a_parameter() -> None:
    trace = _hand_trace()
    m = evaluate(_hand_stream(trace), trace, _hand_needs(), iou_match=0.9)
    assert m["stream_box_iou"] == pytest.approx(1.0) and m["stream_box_miss_rate"] == pytest.approx(3 / 6)


def test_undefined_ratios_are_none() -> None:
    trace = make_trace([{"dets": [(A, 0.9, "person")]}] * 2, layout=None)
    run, tracks = {"detector": 10.0}, [_track(1, A, "person")]
    stream = [_sim(k, ["detector"], ["detector"], [], [], 1.0, run, {}, {}, tracks, None) for k in range(2)]
    needs = Needs(np.array([True, False]), np.zeros(2, bool), {})
    m = evaluate(stream, trace, needs)
    assert m["activation_recall"] == {"detector": 1.0, "pose": None}
    assert m["keyframe_accuracy"]["pose"] is None
    assert m["activation_precision"] == {"detector": 0.5, "pose": None}
    assert m["person_activation_recall"] is None and m["person_keyframe_accuracy"] is None
    assert m["staleness_ms_mean"] == {"detector": None, "pose": None} and m["stream_pose_oks"] is None
    assert m["stream_box_iou"] == 1.0 and m["stream_box_miss_rate"] == 0.0
    json.dumps(m, allow_nan=False)
    with pytest.raises(ValueError, match="no frames"):
        evaluate([], trace, needs)
    with pytest.raises(ValueError, match="outside the trace"):
        evaluate([_sim(5, [], [], [], [], 0.0, {}, {}, {}, [], None)], trace, needs)


# -- simulated streams ------------------------------------------------------------------------------

FPS = 30.0
COST_MS = 50.0  # started on frame k, available from frame k + 2 (66.7 ms later), not k + 1 (33.3 ms)


def _record(actors: list[Actor], seconds: float) -> tuple[SyntheticScene, Trace]:
    scene = SyntheticScene(width=320, height=240, fps=FPS, actors=actors)
    source = ArraySource([(f.t, f.image) for f in scene.frames(seconds)], source_fps=FPS, name="synthetic")
    return scene, record_trace(source, TruthDetector(scene), TruthPose(scene), progress=False)


def _simulate(scene: SyntheticScene, trace: Trace, policy: Policy, seconds: float) -> list[SimFrame]:
    det, pose = TraceDetector(trace, cost_ms=COST_MS), TracePose(trace, cost_ms=COST_MS)
    sim = StreamSimulator(
        Pipeline(det, pose, policy=policy), det.run_ms, pose.run_ms, device="separate", charge_scheduler=False
    )
    return sim.run(scene.frames(seconds))


STILL = [Actor("person", (40, 40), (40, 90)), Actor("bottle", (200, 150), (12, 30), class_id=39)]


def test_parallel_on_a_still_scene() -> None:
    scene, trace = _record(STILL, 1.0)
    needs = compute_needs(trace)
    frames = _simulate(scene, trace, ParallelPolicy(), 1.0)
    m = evaluate(frames, trace, needs)
    # the detector runs on frames 0, 2, 4, ...: from frame 2 on, the output in use is alternately
    # 2 frames (66.7 ms, on even frames) and 3 frames (100 ms, odd frames) old: 14 of each on 2..29
    assert [f.started.count("detector") for f in frames] == [1, 0] * 15
    assert m["staleness_ms_mean"]["detector"] == pytest.approx((2 + 3) / 2 / FPS * 1000)
    assert m["staleness_ms_p95"]["detector"] == pytest.approx(3 / FPS * 1000)
    # pose starts once the first detections arrive (frame 2), on frames 2, 4, ..., 28; ages from
    # frame 4: 13 of 66.7 ms and 13 of 100 ms
    assert [k for k, f in enumerate(frames) if "pose" in f.started] == list(range(2, 30, 2))
    assert m["staleness_ms_mean"]["pose"] == pytest.approx((2 + 3) / 2 / FPS * 1000)
    assert m["runs"] == {"detector": 15, "pose": 14}
    assert m["duration_s"] == pytest.approx(1.0)
    assert m["compute_ms_per_s"] == pytest.approx(29 * COST_MS)
    assert all(f.loop_ms == 0.0 for f in frames)  # charge_scheduler=False: no loop time on the clock
    assert m["latency_ms"] == pytest.approx(29 * COST_MS / 30)
    assert m["total_ms_per_s"] == pytest.approx(29 * COST_MS)
    # a still scene: each module is needed on frame 0 only, where pose has nobody to run on yet
    assert m["needs"] == {"detector": 1, "pose": 1} and m["person_needs"] == 1
    assert m["activation_recall"] == {"detector": 1.0, "pose": 0.0}
    assert m["activation_precision"] == pytest.approx({"detector": 1 / 15, "pose": 0.0})
    assert m["person_activation_recall"] == 0.0
    # nothing in use on frames 0 and 1 (2 boxes missed each), then the exact boxes; poses from frame 4
    assert m["stream_box_iou"] == pytest.approx(1.0) and m["stream_box_miss_rate"] == pytest.approx(4 / 60)
    assert m["stream_pose_oks"] == pytest.approx(26 / 30)


def _expected_starts(needed: np.ndarray) -> list[int]:
    """The frames a 50 ms module starts on when asked exactly on ``needed``: free again 2 frames on."""
    starts: list[int] = []
    for k in np.flatnonzero(needed).tolist():
        if not starts or k >= starts[-1] + 2:
            starts.append(k)
    return starts


def test_the_oracle_wants_every_needed_frame_and_runs_when_free() -> None:
    actors = [
        Actor("person", (20, 40), (40, 90), velocity=(60, 0)),
        Actor("bottle", (200, 150), (12, 30), class_id=39, t_in=0.5),
    ]
    scene, trace = _record(actors, 2.0)
    needs = compute_needs(trace)
    assert 5 < needs.detector.sum() < 60 and needs.detector[15]  # moving, and the bottle at frame 15
    frames = _simulate(scene, trace, OraclePolicy(*needs.oracle_sets()), 2.0)
    m = evaluate(frames, trace, needs)
    assert m["keyframe_accuracy"]["detector"] == 1.0 and m["activation_precision"]["detector"] == 1.0
    starts = _expected_starts(needs.detector)
    assert [k for k, f in enumerate(frames) if "detector" in f.started] == starts
    assert m["activation_recall"]["detector"] == pytest.approx(len(starts) / needs.detector.sum())
    # pose is wanted on every needed frame where someone is tracked (not frame 0: nothing arrived yet)
    tracked = [any(t["class"] == "person" for t in f.record.tracks) for f in frames]
    needed = np.flatnonzero(needs.pose).tolist()
    assert needed[0] == 0 and not tracked[0]
    assert m["keyframe_accuracy"]["pose"] == pytest.approx(sum(tracked[k] for k in needed) / len(needed))
    assert m["activation_precision"]["pose"] == 1.0
    assert m["activation_recall"]["pose"] <= m["keyframe_accuracy"]["pose"] < 1.0
    assert not math.isnan(m["stream_pose_oks"])


def test_need_params_travel_with_the_needs() -> None:
    trace = _hand_trace()
    needs = Needs(**{**_hand_needs().__dict__, "params": NeedParams(score_hi=0.3)})
    m = evaluate(_hand_stream(trace), trace, needs)
    assert m["stream_box_miss_rate"] == pytest.approx(3 / 7)  # the faint bottle of frame 1 counts now
