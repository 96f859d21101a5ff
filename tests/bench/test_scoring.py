"""Streaming scores (heedful.bench.scoring.stream_scores) of hand-made streams; every number by hand.

COCO's AP is the precision interpolated at the 101 recall thresholds 0, .01, .., 1 (the best
precision at any recall >= the threshold, 0 past the highest recall reached), averaged (and over the
IoU thresholds .50:.05:.95, and over the classes with a reference box). So:

- every reference box held, nothing else: precision 1 up to recall 1, AP 1;
- the reference boxes held on half of the frames (one object a frame): recall 0.5 at precision 1,
  thresholds 0 .. .50 score 1 and .51 .. 1 score 0: AP = 51 / 101;
- one false positive scored above every true positive, with everything found: the precision is
  1/2 after the first true positive and n/(n+1) at the end, so the interpolated precision is
  n/(n+1) at every threshold: AP = n / (n + 1).

Tracking (TrackEval, IoU 0.5): MOTA = 1 - (FN + FP + IDSW) / GT, IDF1 = 2 IDTP / (2 IDTP + IDFP +
IDFN), HOTA = sqrt(DetA * AssA) with exact boxes (the same at every alpha).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hand_traces import make_trace, pose_in

from heedful.bench import coco
from heedful.bench.mot import MotFrame, MotSequence
from heedful.bench.scoring import person_tracks, policy_poses, reference_boxes, stream_scores, track_boxes
from heedful.bench.trace import Trace
from heedful.layouts import COCO17, COCO_WHOLEBODY133
from heedful.pipeline import FrameRecord
from heedful.runtime.replay import SimFrame
from heedful.types import Poses

SCORE_HI, CONF_MIN = 0.5, 0.3
HALF = 51 / 101

A = (0.0, 0.0, 100.0, 200.0)  # area 20000
B = (10.0, 0.0, 110.0, 200.0)  # IoU(A, B) = 90 / 110
E = (300.0, 0.0, 400.0, 200.0)  # another person, IoU(A, E) = 0
C = (150.0, 300.0, 170.0, 340.0)  # a bottle
D = (200.0, 300.0, 220.0, 340.0)  # a faint cup


def _track(tid: int, box: tuple[float, ...], name: str = "person", score: float = 0.9) -> dict[str, Any]:
    return {"id": tid, "xyxy": list(box), "class": name, "class_id": 0, "score": score, "measured": True}


def _frame(index: int, tracks: list[dict[str, Any]], poses: Poses | None = None) -> SimFrame:
    """A simulated frame holding ``tracks`` and ``poses`` (nothing started: only the state counts)."""
    record = FrameRecord(index, index / 10.0, [], {}, tracks, poses, 1.0)
    return SimFrame(
        index=index, t=index / 10.0, started=[], wanted=[], arrived=[], pose_started=[], pose_wanted=[],
        sched_ms=1.0, run_ms={}, age_ms={}, record=record,
    )  # fmt: skip


def _dets(*boxes: tuple[float, ...], name: str = "person", score: float = 0.9) -> list[tuple[Any, ...]]:
    return [(b, score, name) for b in boxes]


# -- boxes against the always trace -----------------------------------------------------------------


def test_exact_boxes_on_every_frame_score_one() -> None:
    # the faint cup (score 0.3 < score_hi) is no reference: not holding it costs nothing
    frames = [{"dets": _dets(A) + _dets(C, name="bottle", score=0.8) + _dets(D, name="cup", score=0.3)}] * 4
    trace = make_trace(frames, layout=None)
    stream = [_frame(k, [_track(1, A), _track(2, C, "bottle")]) for k in range(4)]
    s = stream_scores(stream, trace, SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(1.0) and s["stream_ap50"] == pytest.approx(1.0)
    # no layout: no pose figures; no labels: no tracking figures
    assert "stream_pose_ap" not in s and "stream_pose_ap_parts" not in s
    assert not {"stream_ap_gt", "mota", "idf1", "hota", "tracking"} & set(s)


def test_boxes_held_on_half_the_frames_halve_recall() -> None:
    trace = make_trace([{"dets": _dets(A)}] * 4, layout=None)
    stream = [_frame(k, [_track(1, A)] if k < 2 else []) for k in range(4)]
    s = stream_scores(stream, trace, SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(HALF, abs=1e-9)
    assert s["stream_ap50"] == pytest.approx(HALF, abs=1e-9)
    recall = coco.box_ap(reference_boxes(trace, SCORE_HI), [track_boxes(f) for f in stream])["ar100"]
    assert recall == pytest.approx(0.5, abs=1e-9)


def test_a_loose_box_counts_at_the_low_iou_thresholds_only() -> None:
    # IoU(A, B) = 90 / 110 = 0.818: a match at the thresholds .50 .. .80 (7 of 10): AP 0.7, AP50 1
    trace = make_trace([{"dets": _dets(A)}] * 2, layout=None)
    s = stream_scores([_frame(k, [_track(1, B)]) for k in range(2)], trace, SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(0.7, abs=1e-9)
    assert s["stream_ap50"] == pytest.approx(1.0, abs=1e-9)


def test_every_class_of_the_trace_counts() -> None:
    # person found (AP 1), the bottle held as a cup (bottle AP 0; cup is no reference class): mean 1/2
    trace = make_trace([{"dets": _dets(A) + _dets(C, name="bottle")}] * 2, layout=None)
    stream = [_frame(k, [_track(1, A), _track(2, C, "cup")]) for k in range(2)]
    s = stream_scores(stream, trace, SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(0.5, abs=1e-9)


def test_a_class_seen_too_briefly_is_left_out_of_the_class_mean() -> None:
    # 6 s of video at 10 FPS: the person on every frame (found), a bottle on 3 frames (0.3 s, under
    # the 0.6 s a tenth of the clip asks; missed). The class mean is the person's alone, 1; the mean
    # over every class, as before, (1 + 0) / 2
    frames = [{"dets": _dets(A) + (_dets(C, name="bottle") if k < 3 else [])} for k in range(60)]
    trace = make_trace(frames, layout=None)
    stream = [_frame(k, [_track(1, A)]) for k in range(60)]
    s = stream_scores(stream, trace, SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(1.0) and s["stream_ap_all_classes"] == pytest.approx(0.5)
    assert s["stream_ap_by_class"] == {"bottle": 0.0, "person": pytest.approx(1.0)}
    # held for 0.6 s, the bottle counts
    frames = [{"dets": _dets(A) + (_dets(C, name="bottle") if k < 6 else [])} for k in range(60)]
    s = stream_scores(stream, make_trace(frames, layout=None), SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(0.5)


def test_a_track_on_a_faint_reference_is_neither_found_nor_a_false_positive() -> None:
    # the cup's score hovers under score_hi (0.3-0.45): an ignore region. Holding it, with a score
    # above the person's, costs nothing; holding it where the reference has nothing is a ghost
    faint = [{"dets": _dets(A) + _dets(D, name="cup", score=0.3 + 0.05 * k)} for k in range(4)]
    trace = make_trace(faint + [{"dets": _dets(A)}], layout=None)
    held = [_frame(k, [_track(1, A, score=0.6), _track(2, D, "cup", score=0.9)]) for k in range(4)]
    s = stream_scores(held + [_frame(4, [_track(1, A, score=0.6)])], trace, SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(1.0) and s["stream_ap_by_class"] == {"person": pytest.approx(1.0)}
    # the same cup held on a frame where the detector sees no cup at all: a false positive
    ghost = held + [_frame(4, [_track(1, A, score=0.6), _track(2, D, "cup", score=0.9)])]
    trace_ghost = make_trace(faint + [{"dets": _dets(A)}], layout=None)
    cup_class = stream_scores(ghost, trace_ghost, SCORE_HI, CONF_MIN)
    assert cup_class["stream_ap"] == pytest.approx(1.0)  # cup is no reference class: COCO drops it
    confident_cup = make_trace(faint + [{"dets": _dets(A) + _dets(C, name="cup")}], layout=None)
    with_cup = stream_scores(
        ghost[:4]
        + [_frame(4, [_track(1, A, score=0.6), _track(2, D, "cup", score=0.9), _track(3, C, "cup")])],
        confident_cup,
        SCORE_HI,
        CONF_MIN,
    )
    # cup is a class now (one confident box at C, found); the held D box at frame 4 overlaps no
    # faint region there: one false positive ranked above the true cup -> cup AP 1/2, person AP 1
    assert with_cup["stream_ap_by_class"] == {"person": pytest.approx(1.0), "cup": pytest.approx(0.5)}
    assert with_cup["stream_ap"] == pytest.approx(0.75) and with_cup["stream_ap_person"] == pytest.approx(1.0)


def test_a_ghost_track_lowers_ap_while_every_box_is_found() -> None:
    # the person leaves after frame 1; the track stays on frame 2 with a higher score: one false
    # positive ranked first, two true positives: AP = 2 / 3 at every IoU threshold
    trace = make_trace([{"dets": _dets(A)}, {"dets": _dets(A)}, {}], layout=None)
    stream = [_frame(0, [_track(1, A)]), _frame(1, [_track(1, A)]), _frame(2, [_track(1, A, score=0.95)])]
    s = stream_scores(stream, trace, SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(2 / 3, abs=1e-9)
    assert s["stream_ap50"] == pytest.approx(2 / 3, abs=1e-9)
    recall = coco.box_ap(reference_boxes(trace, SCORE_HI), [track_boxes(f) for f in stream])["ar100"]
    assert recall == pytest.approx(1.0, abs=1e-9)


def test_an_inverted_box_is_a_false_positive_not_an_error() -> None:
    # frame 1's track is A with its corners swapped (a Kalman prediction of negative size): not A
    # flipped back, an empty box (IoU 0). FP at 0.95, then the TP of frame 0: recall 1/2 at
    # precision 1/2: AP = 1/2 * 51/101
    inverted = (A[2], A[3], A[0], A[1])
    trace = make_trace([{"dets": _dets(A)}] * 2, layout=None)
    stream = [_frame(0, [_track(1, A)]), _frame(1, [_track(1, inverted, score=0.95)])]
    s = stream_scores(stream, trace, SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(0.5 * HALF, abs=1e-9)
    box = track_boxes(stream[1]).xyxy[0]
    assert box[2] >= box[0] and box[3] >= box[1]
    people, scores = person_tracks(stream[1])
    assert people.ids.tolist() == [1] and scores.tolist() == [0.95]
    assert np.all(people.xyxy[:, 2:] >= people.xyxy[:, :2])


def test_the_reference_is_the_frame_of_the_same_index() -> None:
    # a stream of frames 2 and 3 only is scored against the trace's frames 2 and 3 (E, its box and
    # its pose), not 0 and 1 (A)
    xy_a, conf = pose_in(A)
    xy_e, _ = pose_in(E)
    on_a = {"dets": _dets(A), "crops": [(A, 7, xy_a, conf)]}
    on_e = {"dets": _dets(E), "crops": [(E, 8, xy_e, conf)]}
    trace = make_trace([on_a, on_a, on_e, on_e])
    held = Poses(xy_e[None], conf[None], COCO17, box=np.array([E]), track_id=np.array([1]))
    stream = [_frame(k, [_track(1, E)], held) for k in (2, 3)]
    s = stream_scores(stream, trace, SCORE_HI, CONF_MIN)
    assert s["stream_ap"] == pytest.approx(1.0) and s["stream_pose_ap"] == pytest.approx(1.0)


# -- poses against the always trace -----------------------------------------------------------------


def _poses(xy: np.ndarray, conf: np.ndarray, layout: Any = COCO17, box: tuple[float, ...] = A) -> Poses:
    return Poses(xy[None], conf[None], layout, box=np.array([box]), track_id=np.array([1]))


def test_exact_poses_score_one_and_faint_keypoints_are_not_scored() -> None:
    xy, conf = pose_in(A)
    conf[:2] = 0.2  # at most conf_min: not part of the reference
    trace = make_trace([{"dets": _dets(A), "crops": [(A, 7, xy, conf)]}] * 3)
    held = xy.astype(np.float64).copy()
    held[:2] += 500.0  # wrong only where the reference has nothing
    stream = [_frame(k, [_track(1, A)], _poses(held, np.full(17, 0.9))) for k in range(3)]
    s = stream_scores(stream, trace, SCORE_HI, CONF_MIN)
    assert s["stream_pose_ap"] == pytest.approx(1.0) and s["stream_pose_ap50"] == pytest.approx(1.0)
    assert "stream_pose_ap_parts" not in s  # coco17 has one group: no parts


def test_a_person_without_a_pose_in_use_is_a_miss() -> None:
    xy, conf = pose_in(A)
    trace = make_trace([{"dets": _dets(A), "crops": [(A, 7, xy, conf)]}] * 4)
    exact = _poses(xy.astype(np.float64), np.full(17, 0.9))
    stream = [_frame(k, [_track(1, A)], exact if k < 2 else Poses.empty(COCO17)) for k in range(4)]
    s = stream_scores(stream, trace, SCORE_HI, CONF_MIN)
    assert s["stream_pose_ap"] == pytest.approx(HALF, abs=1e-9)
    assert s["stream_pose_ap50"] == pytest.approx(HALF, abs=1e-9)


def test_a_loose_pose_counts_at_the_low_oks_thresholds_only() -> None:
    # every keypoint 12 px off: OKS 0.712 (crop A's area 20000): a match at .50 .. .70 (5 of 10)
    xy, conf = pose_in(A)
    trace = make_trace([{"dets": _dets(A), "crops": [(A, 7, xy, conf)]}] * 2)
    var = (2 * COCO17.sigma_array) ** 2
    oks = float(np.mean(np.exp(-(12.0**2) / var / (20000.0 + np.spacing(1)) / 2)))
    assert 0.7 < oks < 0.75
    held = _poses(xy.astype(np.float64) + [12.0, 0.0], np.full(17, 0.9))
    s = stream_scores([_frame(k, [_track(1, A)], held) for k in range(2)], trace, SCORE_HI, CONF_MIN)
    assert s["stream_pose_ap"] == pytest.approx(0.5, abs=1e-9)
    assert s["stream_pose_ap50"] == pytest.approx(1.0, abs=1e-9)


def test_a_pose_with_an_inverted_box_does_not_raise() -> None:
    xy, conf = pose_in(A)
    trace = make_trace([{"dets": _dets(A), "crops": [(A, 7, xy, conf)]}])
    held = _poses(xy.astype(np.float64), np.full(17, 0.9), box=(A[2], A[3], A[0], A[1]))
    frame = _frame(0, [_track(1, A)], held)
    pose = policy_poses(frame, 17)
    assert np.all(pose.box[:, 2:] >= pose.box[:, :2])
    # the reference's area (the crop's) is the OKS scale, so the exact keypoints still match
    assert stream_scores([frame], trace, SCORE_HI, CONF_MIN)["stream_pose_ap"] == pytest.approx(1.0)


K133 = COCO_WHOLEBODY133.num_keypoints
PARTS = ("body", "foot", "face", "left_hand", "right_hand")


def _pose133(box: tuple[float, ...]) -> np.ndarray:
    """133 distinct keypoints inside ``box``."""
    x1, y1, x2, y2 = box
    rel = np.stack([np.linspace(0.1, 0.9, K133), np.linspace(0.05, 0.95, K133)], axis=1)
    return np.array([x1, y1]) + rel * np.array([x2 - x1, y2 - y1])


def _trace133(n: int) -> Trace:
    """``n`` frames with person A and its 133-point pose (confidence 0.9) in crop A."""
    base = make_trace([{"dets": _dets(A)}] * n, layout="coco_wholebody133")
    return dataclasses.replace(
        base,
        crop_offsets=np.arange(n + 1, dtype=np.int64),
        crop_xyxy=np.tile(np.array(A), (n, 1)),
        crop_track_id=np.full(n, 7, dtype=np.int64),
        pose_xy=np.tile(_pose133(A).astype(np.float32), (n, 1, 1)),
        pose_conf=np.full((n, K133), 0.9, dtype=np.float32),
        crop_ms=np.full(n, 20.0),
    )


def test_wholebody_exact_poses_score_one_on_every_part() -> None:
    trace = _trace133(3)
    assert trace.layout is COCO_WHOLEBODY133 and trace.layout.group_names == PARTS
    exact = _poses(_pose133(A), np.full(K133, 0.9), COCO_WHOLEBODY133)
    s = stream_scores([_frame(k, [_track(1, A)], exact) for k in range(3)], trace, SCORE_HI, CONF_MIN)
    assert s["stream_pose_ap"] == pytest.approx(1.0) and s["stream_pose_ap50"] == pytest.approx(1.0)
    assert set(s["stream_pose_ap_parts"]) == set(PARTS)
    assert s["stream_pose_ap_parts"] == pytest.approx(dict.fromkeys(PARTS, 1.0))


def test_wholebody_pose_wrong_on_the_face_scores_zero_there_only() -> None:
    trace = _trace133(3)
    xy = _pose133(A)
    xy[COCO_WHOLEBODY133.group("face")] += 1000.0  # every face point far off: OKS term 0
    held = _poses(xy, np.full(K133, 0.9), COCO_WHOLEBODY133)
    s = stream_scores([_frame(k, [_track(1, A)], held) for k in range(3)], trace, SCORE_HI, CONF_MIN)
    parts = s["stream_pose_ap_parts"]
    assert parts["face"] == pytest.approx(0.0, abs=1e-12)
    for part in ("body", "foot", "left_hand", "right_hand"):
        assert parts[part] == pytest.approx(1.0), part
    # the whole pose: OKS = (133 - 68) / 133 = 0.489 < 0.5 at every threshold: AP 0
    assert s["stream_pose_ap"] == pytest.approx(0.0, abs=1e-12)


# -- against human labels ---------------------------------------------------------------------------


def _labels(
    frames: Sequence[Sequence[tuple[int, tuple[float, ...]]]], ignored: Sequence[Sequence[Any]] | None = None
) -> MotSequence:
    mot_frames = tuple(
        MotFrame(np.array([i for i, _ in f], dtype=np.int64), np.array([b for _, b in f]).reshape(-1, 4))
        for f in frames
    )
    ign = tuple(np.array(g, dtype=np.float64).reshape(-1, 4) for g in (ignored or [[] for _ in frames]))
    return MotSequence("hand", Path("hand"), 10.0, len(frames), None, None, mot_frames, ign)


def _scores_gt(stream: list[SimFrame], labels: MotSequence) -> dict[str, Any]:
    n = labels.length
    trace = make_trace(
        [{"dets": _dets(*(b for b in labels.frames[k].xyxy.tolist()))} for k in range(n)], layout=None
    )
    return stream_scores(stream, trace, SCORE_HI, CONF_MIN, labels)


def test_exact_person_tracks_score_one_against_the_labels() -> None:
    labels = _labels([[(1, A), (2, E)]] * 4)
    # a bottle track is no person: it plays no part against the labels
    stream = [_frame(k, [_track(11, A), _track(12, E), _track(13, C, "bottle", 0.99)]) for k in range(4)]
    s = _scores_gt(stream, labels)
    assert s["stream_ap_gt"] == pytest.approx(1.0) and s["stream_ap50_gt"] == pytest.approx(1.0)
    assert (
        s["mota"] == pytest.approx(1.0)
        and s["idf1"] == pytest.approx(1.0)
        and s["hota"] == pytest.approx(1.0)
    )
    t = s["tracking"]
    assert (t["tp"], t["fp"], t["fn"], t["idsw"]) == (8, 0, 0, 0)
    assert not {"mota", "idf1", "hota"} & set(t)


def test_missing_half_the_people() -> None:
    # person 2 never tracked: FN 4 of 8: MOTA 1/2; IDTP 4, IDFN 4: IDF1 8/12; DetA 1/2, AssA 1
    labels = _labels([[(1, A), (2, E)]] * 4)
    stream = [_frame(k, [_track(11, A)]) for k in range(4)]
    s = _scores_gt(stream, labels)
    assert s["mota"] == pytest.approx(0.5)
    assert s["idf1"] == pytest.approx(2 / 3)
    assert s["hota"] == pytest.approx(math.sqrt(0.5))
    assert s["tracking"]["fn"] == 4 and s["tracking"]["fp"] == 0
    assert s["tracking"]["deta"] == pytest.approx(0.5) and s["tracking"]["assa"] == pytest.approx(1.0)
    assert s["stream_ap_gt"] == pytest.approx(HALF, abs=1e-9)


def test_an_identity_switch_lowers_idf1_but_not_stream_ap_gt() -> None:
    # one person, tracked as 1 on frames 0-1 and as 2 on frames 2-3: IDSW 1: MOTA 3/4; the best
    # identity match covers 2 of 4: IDTP 2, IDFN 2, IDFP 2: IDF1 1/2; AssA 2/4: HOTA sqrt(1/2)
    labels = _labels([[(1, A)]] * 4)
    stream = [_frame(k, [_track(1 if k < 2 else 2, A)]) for k in range(4)]
    s = _scores_gt(stream, labels)
    assert s["stream_ap_gt"] == pytest.approx(1.0) and s["stream_ap50_gt"] == pytest.approx(1.0)
    assert s["tracking"]["idsw"] == 1
    assert s["mota"] == pytest.approx(0.75)
    assert s["idf1"] == pytest.approx(0.5)
    assert s["hota"] == pytest.approx(math.sqrt(0.5))


def test_a_track_on_an_ignored_person_is_a_false_positive_for_ap_gt() -> None:
    # E is labelled to ignore (conf 0): it is nothing to find, and the track on it (0.95, above the
    # true ones) is a false positive: 4 FPs first, then 4 TPs: AP = 4/8 at every threshold
    labels = _labels([[(1, A)]] * 4, ignored=[[E]] * 4)
    stream = [_frame(k, [_track(1, A), _track(2, E, score=0.95)]) for k in range(4)]
    s = _scores_gt(stream, labels)
    assert s["stream_ap_gt"] == pytest.approx(0.5, abs=1e-9)
    assert s["tracking"]["fp"] == 4  # MOT15: nothing removed from the tracks


def test_a_loose_person_track_against_the_labels() -> None:
    # IoU 0.818: AP_gt 0.7 and AP50_gt 1 as for the trace; a CLEAR match (IoU >= 0.5) of that IoU
    labels = _labels([[(1, A)]] * 2)
    s = _scores_gt([_frame(k, [_track(1, B)]) for k in range(2)], labels)
    assert s["stream_ap_gt"] == pytest.approx(0.7, abs=1e-9)
    assert s["stream_ap50_gt"] == pytest.approx(1.0, abs=1e-9)
    assert s["mota"] == pytest.approx(1.0) and s["idf1"] == pytest.approx(1.0)
    assert s["tracking"]["motp"] == pytest.approx(90 / 110)


def test_the_labels_are_those_of_the_frame_of_the_same_index() -> None:
    # a stream of frames 2 and 3 only: scored against label frames 2 and 3 (E), whose ignored box is A
    labels = _labels([[(1, A)]] * 2 + [[(2, E)]] * 2, ignored=[[]] * 2 + [[A]] * 2)
    s = _scores_gt([_frame(k, [_track(5, E)]) for k in (2, 3)], labels)
    assert s["stream_ap_gt"] == pytest.approx(1.0)
    assert (
        s["mota"] == pytest.approx(1.0)
        and s["idf1"] == pytest.approx(1.0)
        and s["hota"] == pytest.approx(1.0)
    )
    assert s["tracking"]["gt_dets"] == 2


def test_poses_are_ranked_by_their_score_so_a_stale_pose_scored_low_costs_less() -> None:
    """policy_poses scores each pose by ``Poses.score`` (not its keypoints' mean confidence): of
    two frames, one with the exact pose and one with a pose 40 px off, keypoint AP is higher when
    the wrong one is scored below the right one (a carried pose's score falls with its carry)."""
    xy, conf = pose_in(A)
    trace = make_trace([{"dets": _dets(A), "crops": [(A, 7, xy, conf)]}] * 2)
    right, wrong = xy.astype(np.float64), xy.astype(np.float64) + [40.0, 0.0]

    def ap(right_score: float, wrong_score: float) -> float:
        frames = []
        for k, (pts, score) in enumerate(((right, right_score), (wrong, wrong_score))):
            poses = Poses(pts[None], np.full((1, 17), 0.9), COCO17, box=np.array([A]), track_id=np.array([1]),
                          score=np.array([score]))  # fmt: skip
            frames.append(_frame(k, [_track(1, A)], poses))
        assert policy_poses(frames[1], 17).score.tolist() == [wrong_score]
        return stream_scores(frames, trace, SCORE_HI, CONF_MIN)["stream_pose_ap"]

    assert ap(0.9, 0.3) > ap(0.3, 0.9) + 0.2
