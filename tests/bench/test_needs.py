"""Frames that need a module, on hand-made and synthetic traces where the answer is known."""

from __future__ import annotations

import numpy as np
import pytest
from hand_traces import make_trace, pose_in

from heedful.bench.needs import (
    NeedParams,
    compute_needs,
    detector_needs,
    pair_oks,
    person_pose_needs,
    pose_needs,
)
from heedful.bench.trace import record_trace
from heedful.io.sources import ArraySource
from heedful.layouts import COCO17, oks
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose

BOX = (0.0, 0.0, 100.0, 200.0)  # area 20000


def _synthetic(actors: list[Actor], seconds: float = 2.0):  # type: ignore[no-untyped-def]
    scene = SyntheticScene(width=320, height=240, fps=10.0, actors=actors)
    source = ArraySource([(f.t, f.image) for f in scene.frames(seconds)], source_fps=10.0, name="synthetic")
    return record_trace(source, TruthDetector(scene), TruthPose(scene), progress=False)


def test_still_scene_needs_each_module_once() -> None:
    trace = _synthetic(
        [Actor("person", (40, 40), (40, 90)), Actor("bottle", (200, 150), (12, 30), class_id=39)]
    )
    assert detector_needs(trace).tolist() == [True] + [False] * 19
    assert pose_needs(trace).tolist() == [True] + [False] * 19
    (tid,) = trace.crops(0)[1].tolist()
    assert person_pose_needs(trace) == {0: {tid}}


def test_an_object_appearing_or_leaving_needs_the_detector_on_that_frame() -> None:
    bottle = Actor("bottle", (200, 150), (12, 30), class_id=39, t_in=0.5, t_out=1.2)
    trace = _synthetic([Actor("person", (40, 40), (40, 90)), bottle])
    assert np.flatnonzero(detector_needs(trace)).tolist() == [0, 5, 12]
    assert np.flatnonzero(pose_needs(trace)).tolist() == [0]  # the person did not change


def test_box_jitter_below_tolerance_needs_nothing_but_drift_accumulates() -> None:
    rng = np.random.default_rng(0)
    jitter = [{"dets": [(np.array(BOX) + rng.uniform(-2, 2, 4), 0.9, "person")]} for _ in range(30)]
    assert detector_needs(make_trace(jitter)).tolist() == [True] + [False] * 29
    # 5 px a frame on a 100 px wide box: IoU with the reference (100 - dx) / (100 + dx) is 0.818 at
    # dx = 10 (kept) and 0.739 at dx = 15 (< box_tol 0.75): a need every third frame
    drift = [{"dets": [(np.array(BOX) + [5 * k, 0, 5 * k, 0], 0.9, "person")]} for k in range(10)]
    assert np.flatnonzero(detector_needs(make_trace(drift))).tolist() == [0, 3, 6, 9]
    loose = NeedParams(box_tol=0.5)  # only appearing / leaving (IoU < match_iou 0.5): dx = 35 px
    assert np.flatnonzero(detector_needs(make_trace(drift), loose)).tolist() == [0, 7]


def test_score_hysteresis_and_classes() -> None:
    a, b = (0, 0, 100, 200), (300, 300, 320, 340)
    frames = [
        {"dets": [(a, 0.9, "person"), (b, 0.35, "bottle")]},
        {"dets": [(a, 0.9, "person")]},  # a faint detection left: not a change
        {"dets": [(a, 0.45, "person")]},  # the confident one fell below score_hi: still its partner
        {"dets": []},  # the person has no partner at all now: left
        {"dets": [(b, 0.4, "bottle")]},  # a faint one appeared: not a change
        {"dets": [(a, 0.9, "person")]},  # appeared
        {"dets": [(a, 0.9, "cup")]},  # another class on the same box
    ]
    trace = make_trace(frames)
    assert detector_needs(trace).tolist() == [True, False, False, True, False, True, True]
    no_hysteresis = NeedParams(score_hi=0.3)
    assert detector_needs(trace, no_hysteresis).tolist() == [True, True, False, True, True, True, True]


def _person(box, tid=7, shift=(0.0, 0.0), conf=0.9):  # type: ignore[no-untyped-def]
    xy, c = pose_in(box, conf, shift)
    return (box, tid, xy, c)


def test_a_pose_shifted_beyond_tolerance_needs_pose() -> None:
    base = pose_in(BOX)[0]
    vis = np.ones(17, bool)
    assert oks(base + [1, 0], base, vis, 20000, COCO17) > 0.75  # 1 px: jitter
    assert oks(base + [30, 0], base, vis, 20000, COCO17) < 0.75  # 30 px: a new pose
    assert oks(base + [31, 0], base + [30, 0], vis, 20000, COCO17) > 0.75
    faint = _person(BOX, shift=(31, 0))
    faint[3][0] = 0.2  # below conf_min: its move is ignored
    faint[2][0] += 200
    shifts = [(0, 0), (1, 0), (30, 0), (31, 0)]
    frames = [{"crops": [_person(BOX, shift=s)]} for s in shifts] + [{"crops": [faint]}]
    trace = make_trace(frames)
    assert pose_needs(trace).tolist() == [True, False, True, False, False]
    assert person_pose_needs(trace) == {0: {7}, 2: {7}}
    assert pose_needs(trace, NeedParams(oks_tol=0.999)).tolist() == [True, True, True, True, False]


def test_empty_poses_are_absent_people_without_flip_flop() -> None:
    empty = _person(BOX, conf=0.0)
    frames = [
        {"crops": [_person(BOX)]},
        {"crops": [empty]},  # the model found nobody: the person left the pose output
        {"crops": [empty]},  # empty at the reference and now: no change
        {"crops": [_person(BOX)]},  # back
        {"crops": [_person(BOX, shift=(30, 0))]},
    ]
    trace = make_trace(frames)
    assert pose_needs(trace).tolist() == [True, True, False, True, True]
    # per person, frames without a pose neither need one nor move the reference
    assert person_pose_needs(trace) == {0: {7}, 4: {7}}
    late = make_trace([{"crops": [empty]}, {"crops": [empty]}, {"crops": [_person(BOX)]}])
    assert pose_needs(late).tolist() == [False, False, True]
    assert person_pose_needs(late) == {2: {7}}


def test_per_person_references() -> None:
    other = (200.0, 0.0, 300.0, 200.0)
    frames = [
        {"crops": [_person(BOX, 1), _person(other, 2)]},
        {"crops": [_person(BOX, 1), _person(other, 2, shift=(20, 0))]},  # 2 moved
        {"crops": [_person(BOX, 1), _person(other, 2, shift=(20, 0)), _person(BOX, 3, shift=(0, 5))]},
        {"crops": [_person(BOX, 1, shift=(10, 0)), _person(other, 2, shift=(30, 0)), _person(BOX, 3)]},
        {"crops": [_person(BOX, 1, shift=(20, 0)), _person(other, 2, shift=(40, 0)), _person(BOX, 3)]},
    ]
    trace = make_trace(frames)
    # frame 3: 1 and 2 are 10 px and 3 is 5 px from frame 2 (the frame reference): no frame need;
    # frame 4: 20 px from frame 2 for 1 and 2 (frame level), and from their own references (0 and 1)
    base = pose_in(BOX)[0]
    vis = np.ones(17, bool)
    assert (
        oks(base + [10, 0], base, vis, 20000, COCO17) > 0.75 > oks(base + [20, 0], base, vis, 20000, COCO17)
    )
    assert oks(base + [0, 5], base, vis, 20000, COCO17) > 0.75
    assert pose_needs(trace).tolist() == [True, True, True, False, True]
    assert person_pose_needs(trace) == {0: {1, 2}, 1: {2}, 2: {3}, 4: {1, 2}}
    needs = compute_needs(trace)
    assert needs.person_pairs == 6 and needs.oracle_sets() == ({0}, {0, 1, 2, 4})


def test_pair_oks_is_the_layout_oks_row_by_row() -> None:
    rng = np.random.default_rng(3)
    gt = rng.uniform(0, 200, (4, 17, 2))
    pred = gt + rng.normal(0, 6, gt.shape)
    vis = rng.uniform(size=(4, 17)) > 0.3
    vis[3] = False
    area = rng.uniform(5e3, 3e4, 4)
    got = pair_oks(pred, gt, vis, area, COCO17.sigma_array)
    for i in range(3):
        assert got[i] == pytest.approx(oks(pred[i], gt[i], vis[i], area[i], COCO17), abs=1e-12)
    assert np.isnan(got[3])


def test_a_trace_without_pose_needs_no_pose() -> None:
    trace = make_trace([{"dets": [(BOX, 0.9, "person")]}] * 3, layout=None)
    assert not pose_needs(trace).any() and person_pose_needs(trace) == {}
    assert detector_needs(trace).tolist() == [True, False, False]


@pytest.mark.parametrize(
    "bad",
    [
        {"score_hi": 1.5},
        {"match_iou": 0.0},
        {"box_tol": -0.1},
        {"oks_tol": 1.1},
        {"conf_min": 1.0},
        {"oks_tol": float("nan")},
        {"score_hi": "high"},
    ],
)
def test_need_params_are_validated(bad: dict) -> None:
    with pytest.raises(ValueError, match="NeedParams"):
        NeedParams(**bad)
