"""ByteTrack's stages in heedful's tracker: low-score detections, tentative and lost tracks."""

from __future__ import annotations

import numpy as np

from heedful.tracking.tracker import Tracker, TrackerParams
from heedful.types import Detections

DT = 1.0 / 30
CONFIRM = TrackerParams(confirm_score=0.8)  # confirmation on (off by default: docs/tracking.md)


def dets(boxes: list[list[float]], scores: list[float]) -> Detections:
    return Detections(
        np.array(boxes, float).reshape(-1, 4), scores, [0] * len(boxes), ["person"] * len(boxes)
    )


def test_first_run_reports_at_once_later_births_wait_for_a_second_run() -> None:
    tr = Tracker(CONFIRM)
    assert tr.update(dets([[0, 0, 10, 20]], [0.7]), 0.0).born == [1]
    tr.predict(DT)
    res = tr.update(dets([[0, 0, 10, 20], [100, 0, 110, 20]], [0.9, 0.7]), DT)
    assert res.born == [] and tr.ids.tolist() == [1] and tr.tentative_ids.tolist() == [2]
    tr.predict(DT)
    res = tr.update(dets([[0, 0, 10, 20], [101, 0, 111, 20]], [0.9, 0.7]), 2 * DT)
    assert res.born == [2] and tr.ids.tolist() == [1, 2] and tr.hits.tolist() == [3, 2]
    assert len(tr.tentative_ids) == 0


def test_a_tentative_track_missed_once_is_dropped() -> None:
    tr = Tracker(CONFIRM)
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    tr.update(dets([[0, 0, 10, 20], [100, 0, 110, 20]], [0.9, 0.7]), DT)
    res = tr.update(dets([[0, 0, 10, 20]], [0.9]), 2 * DT)
    assert res.born == [] and res.died == [] and len(tr.tentative_ids) == 0 and tr.ids.tolist() == [1]


def test_confirm_score_reports_confident_births_at_once() -> None:
    tr = Tracker(TrackerParams(confirm_score=0.8))
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    res = tr.update(dets([[0, 0, 10, 20], [100, 0, 110, 20], [200, 0, 210, 20]], [0.9, 0.85, 0.7]), DT)
    assert res.born == [2] and tr.tentative_ids.tolist() == [3]


def test_low_score_detections_continue_tracks_but_start_none() -> None:
    tr = Tracker(TrackerParams(high_score=0.5, new_track_score=0.5))
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    res = tr.update(dets([[0, 0, 10, 20], [100, 0, 110, 20]], [0.35, 0.45]), DT)  # below high_score
    assert res.matched == [(1, 0)] and res.born == [] and len(tr.tentative_ids) == 0
    assert tr.score.tolist() == [0.35] and tr.misses.tolist() == [0]


def test_a_low_score_detection_needs_the_second_stage_iou() -> None:
    tr = Tracker(TrackerParams(low_match_iou=0.5, match_iou=0.3, high_score=0.5, new_track_score=0.5))
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    res = tr.update(dets([[4, 0, 14, 20]], [0.4]), DT)  # IoU 6/14 = 0.43: enough for a confident one only
    assert res.matched == [] and tr.misses.tolist() == [1]
    res = tr.update(dets([[4, 0, 14, 20]], [0.9]), 2 * DT)
    assert res.matched == [(1, 0)]


def test_a_lost_track_is_hidden_then_found_again_under_its_id() -> None:
    tr = Tracker(TrackerParams(max_misses=2, lost_s=1.0))
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    assert tr.update(Detections.empty(), DT).died == []
    res = tr.update(Detections.empty(), 2 * DT)  # second miss: no longer reported
    assert res.died == [1] and len(tr) == 0 and tr.lost_ids.tolist() == [1]
    tr.predict(DT)
    res = tr.update(dets([[1, 0, 11, 20]], [0.9]), 3 * DT)
    assert res.born == [1] and res.matched == [(1, 0)] and tr.ids.tolist() == [1]
    assert len(tr.lost_ids) == 0 and tr.misses.tolist() == [0]
    assert res.residuals.ids.tolist() == []  # a track found again had no reported prediction


def test_low_score_detections_never_bring_a_lost_track_back() -> None:
    tr = Tracker(TrackerParams(max_misses=1, high_score=0.5, new_track_score=0.5))
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    tr.update(Detections.empty(), DT)
    res = tr.update(dets([[0, 0, 10, 20]], [0.4]), 2 * DT)
    assert res.born == [] and tr.lost_ids.tolist() == [1]


def test_a_lost_track_is_forgotten_after_lost_s() -> None:
    tr = Tracker(TrackerParams(max_misses=1, lost_s=0.5, confirm_score=0.8))
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    tr.update(Detections.empty(), 0.4)
    assert tr.lost_ids.tolist() == [1]
    tr.update(Detections.empty(), 0.6)
    assert len(tr.lost_ids) == 0
    res = tr.update(dets([[0, 0, 10, 20]], [0.7]), 0.7)
    assert res.born == [] and tr.tentative_ids.tolist() == [2]  # a newcomer, not track 1


def test_predict_only_frames_never_lose_a_track() -> None:
    tr = Tracker(TrackerParams(max_misses=1, lost_s=0.1))
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    for _ in range(30):
        tr.predict(DT)
    assert tr.ids.tolist() == [1] and len(tr.lost_ids) == 0


def test_tracks_aside_are_predicted_with_their_velocity() -> None:
    tr = Tracker(TrackerParams(max_misses=1, lost_s=5.0))
    for k in range(10):
        tr.update(dets([[10 * k, 0, 10 * k + 100, 20]], [0.9]), k * DT)
        tr.predict(DT)
    tr.update(Detections.empty(), 10 * DT)  # lost at x = 100
    for _ in range(5):
        tr.predict(DT)
    # where it walked to while hidden: IoU 0.25 with the box where it was lost, below match_iou
    res = tr.update(dets([[150, 0, 250, 20]], [0.9]), 15 * DT)
    assert res.born == [1]


def test_snapshot_keeps_the_tracks_aside() -> None:
    tr = Tracker(TrackerParams(max_misses=1, confirm_score=0.8))
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    tr.update(dets([[100, 0, 110, 20]], [0.7]), DT)  # track 1 lost, track 2 tentative
    snap = tr.snapshot()
    tr.update(Detections.empty(), 2 * DT)
    assert len(tr.tentative_ids) == 0
    tr.restore(snap)
    assert tr.lost_ids.tolist() == [1] and tr.tentative_ids.tolist() == [2]


def test_drop_outside_forgets_tracks_aside_too() -> None:
    tr = Tracker(TrackerParams(max_misses=1, confirm_score=0.8))
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    tr.update(dets([[100, 0, 110, 20]], [0.7]), DT)
    assert tr.drop_outside((50, 50)) == [] and len(tr.tentative_ids) == 0 and tr.lost_ids.tolist() == [1]


def test_a_track_missed_after_half_a_second_unseen_is_set_aside_at_once() -> None:
    """``miss_s``: with the detector running every frame a track needs ``max_misses`` (3) missed
    runs to be set aside; under a sparse schedule (a run a second) one miss does it, since the
    track has gone unobserved for longer than 0.5 s: a person who left is no longer reported for
    three detector periods (a ghost). Without the rule (None) it is."""
    dense = Tracker(TrackerParams())
    dense.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    assert [dense.update(Detections.empty(), k * DT).died for k in (1, 2, 3)] == [[], [], [1]]
    for miss_s, gone in ((0.5, [[1], [], []]), (None, [[], [], [1]])):
        sparse = Tracker(TrackerParams(miss_s=miss_s))
        sparse.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
        assert [sparse.update(Detections.empty(), float(k)).died for k in (1, 2, 3)] == gone
    # a run 0.4 s after the last observation is a miss, not yet a loss
    tr = Tracker(TrackerParams())
    tr.update(dets([[0, 0, 10, 20]], [0.9]), 0.0)
    assert tr.update(Detections.empty(), 0.4).died == [] and tr.update(Detections.empty(), 0.6).died == [1]
