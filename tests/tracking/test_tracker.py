"""Tracker lifecycle: births, class-consistent matching, deaths, predict-only frames, ids, velocity."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.tracking.tracker import Tracker, TrackerParams, UpdateResult, _buffered_iou
from heedful.types import Detections, box_iou

DT = 1.0 / 30


def dets(
    boxes: list[list[float]], classes: list[int] | None = None, scores: list[float] | None = None
) -> Detections:
    n = len(boxes)
    classes = classes if classes is not None else [0] * n
    names = ["person" if c == 0 else f"c{c}" for c in classes]
    return Detections(
        np.array(boxes, float).reshape(-1, 4), scores if scores is not None else [0.9] * n, classes, names
    )


def test_empty_tracker_predict_and_update_are_no_ops() -> None:
    tr = Tracker()
    tr.predict(DT)
    res = tr.update(Detections.empty(), 0.0)
    assert len(tr) == 0 and res.matched == [] and res.born == [] and res.died == []
    assert tr.xyxy.shape == (0, 4)


def test_births_with_fields_set() -> None:
    tr = Tracker()
    res = tr.update(dets([[0, 0, 10, 20], [50, 50, 70, 90]], [0, 2]), t=1.5)
    assert res.born == [1, 2] and res.matched == [] and res.died == []
    np.testing.assert_array_equal(tr.ids, [1, 2])
    np.testing.assert_allclose(tr.xyxy, [[0, 0, 10, 20], [50, 50, 70, 90]])
    np.testing.assert_array_equal(tr.class_id, [0, 2])
    assert list(tr.class_name) == ["person", "c2"]
    np.testing.assert_array_equal(tr.born_t, [1.5, 1.5])
    np.testing.assert_array_equal(tr.last_update_t, [1.5, 1.5])
    np.testing.assert_array_equal(tr.hits, [1, 1])
    np.testing.assert_array_equal(tr.misses, [0, 0])
    assert tr.observed.all()
    np.testing.assert_array_equal(tr.prior_cov, tr.cov)
    assert tr.index_of(2) == 1
    with pytest.raises(KeyError, match="99"):
        tr.index_of(99)


@pytest.mark.parametrize(("score", "born"), [(0.29, False), (0.3, True), (0.9, True)])
def test_birth_needs_new_track_score(score: float, born: bool) -> None:
    tr = Tracker(TrackerParams(new_track_score=0.3, high_score=0.3))
    res = tr.update(dets([[0, 0, 10, 10]], scores=[score]), 0.0)
    assert bool(res.born) is born


def test_matching_updates_the_right_track() -> None:
    tr = Tracker()
    tr.update(dets([[0, 0, 20, 20], [100, 100, 140, 140]]), 0.0)
    tr.predict(DT)
    # detections in the other order, slightly moved
    res = tr.update(dets([[102, 101, 142, 141], [1, 1, 21, 21]], scores=[0.8, 0.7]), DT)
    assert sorted(res.matched) == [(1, 1), (2, 0)]
    assert res.born == [] and res.died == []
    np.testing.assert_array_equal(tr.hits, [2, 2])
    np.testing.assert_allclose(tr.score, [0.7, 0.8])
    assert tr.observed.all()
    np.testing.assert_array_equal(tr.last_update_t, [DT, DT])
    assert tr.xyxy[1, 0] > 100  # moved toward the measurement


def test_low_iou_is_not_a_match() -> None:
    tr = Tracker(TrackerParams(match_iou=0.3, confirm_score=0.0))  # births reported at once
    tr.update(dets([[0, 0, 10, 10]]), 0.0)
    tr.predict(DT)
    res = tr.update(dets([[8, 8, 18, 18]]), DT)  # IoU 4/196
    assert res.matched == [] and res.born == [2]
    np.testing.assert_array_equal(tr.misses, [1, 0])


def test_another_class_continues_a_track_only_where_it_overlaps_and_the_class_is_voted() -> None:
    """The detector renames one object (identical box, another class): the track goes on, and its
    class follows the vote of the detections' scores, not the last one."""
    tr = Tracker(TrackerParams(cross_class_iou=0.7))
    tr.update(dets([[0, 0, 50, 50]], [0], [0.9]), 0.0)
    res = tr.update(dets([[0, 0, 50, 50]], [1], [0.5]), DT)  # renamed once: outvoted
    assert res.matched == [(1, 0)] and list(tr.class_id) == [0] and list(tr.class_name) == ["person"]
    res = tr.update(dets([[0, 0, 50, 50]], [1], [0.5]), 2 * DT)  # 1.0 against 0.9: renamed
    assert res.matched == [(1, 0)] and list(tr.class_id) == [1] and list(tr.class_name) == ["c1"]
    tr.update(dets([[0, 0, 50, 50]], [0], [0.9]), 3 * DT)  # and back: 1.8 against 1.0
    assert list(tr.class_id) == [0]
    res = tr.update(dets([[10, 10, 60, 60]], [1], [0.9]), 4 * DT)  # IoU 0.47: another object
    assert res.matched == [] and res.born == [2]


def test_class_consistent_assignment_prefers_same_class() -> None:
    tr = Tracker()
    tr.update(dets([[0, 0, 50, 50], [0, 0, 50, 50]], [0, 1]), 0.0)
    tr.predict(DT)
    res = tr.update(dets([[1, 1, 51, 51], [0, 0, 50, 50]], [1, 0]), DT)
    assert sorted(res.matched) == [(1, 1), (2, 0)]


@pytest.mark.parametrize("max_misses", [1, 2, 3, 5])
def test_death_after_max_misses_detector_runs(max_misses: int) -> None:
    tr = Tracker(TrackerParams(max_misses=max_misses))
    tr.update(dets([[0, 0, 20, 20]]), 0.0)
    for k in range(1, max_misses):
        tr.predict(DT)
        res = tr.update(Detections.empty(), k * DT)
        assert res.died == [] and tr.misses[0] == k
    tr.predict(DT)
    res = tr.update(Detections.empty(), max_misses * DT)
    assert res.died == [1] and len(tr) == 0


def test_a_match_resets_misses() -> None:
    tr = Tracker(TrackerParams(max_misses=2))
    tr.update(dets([[0, 0, 20, 20]]), 0.0)
    tr.predict(DT)
    tr.update(Detections.empty(), DT)
    assert tr.misses[0] == 1
    tr.predict(DT)
    tr.update(dets([[0, 0, 20, 20]]), 2 * DT)
    assert tr.misses[0] == 0
    tr.predict(DT)
    res = tr.update(Detections.empty(), 3 * DT)
    assert res.died == [] and len(tr) == 1


def test_predict_only_frames_never_miss_or_kill() -> None:
    tr = Tracker(TrackerParams(max_misses=1))
    tr.update(dets([[100, 100, 140, 180]]), 0.0)
    for _ in range(1000):
        tr.predict(DT)
        assert not tr.observed.any()
    assert len(tr) == 1 and tr.misses[0] == 0 and tr.ids[0] == 1
    assert np.all(np.isfinite(tr.cov))
    # a still track stays where it was
    np.testing.assert_allclose(tr.xyxy[0], [100, 100, 140, 180], atol=1e-9)


def test_predict_clears_observed_only() -> None:
    tr = Tracker()
    tr.update(dets([[0, 0, 20, 20]]), 0.0)
    assert tr.observed.all()
    tr.predict(DT)
    assert not tr.observed.any()


@pytest.mark.parametrize(
    ("box", "gone"),
    [
        ([-30, 10, -5, 40], True),  # left of the image
        ([10, -40, 30, -1], True),  # above
        ([200, 10, 230, 40], True),  # right of a 200-wide image
        ([10, 100, 30, 130], True),  # below a 100-high image
        ([-10, 10, 5, 40], False),  # partly inside
        ([190, 90, 230, 130], False),
    ],
)
def test_drop_when_the_box_leaves_the_image(box: list[float], gone: bool) -> None:
    image_size = (100, 200)  # (h, w)
    tr = Tracker()
    tr.update(dets([box]), 0.0)
    assert tr.drop_outside(image_size) == ([1] if gone else [])
    assert len(tr) == (0 if gone else 1)


def test_update_with_image_size_buries_tracks_outside() -> None:
    tr = Tracker()
    tr.update(dets([[0, 0, 10, 10], [50, 50, 60, 60]]), 0.0)
    tr.mean[0, :2] = [-100.0, -100.0]  # pretend it drifted away
    res = tr.update(dets([[50, 50, 60, 60]]), DT, image_size=(100, 100))
    assert res.died == [1] and list(tr.ids) == [2]


def test_ids_unique_never_reused_and_per_instance() -> None:
    tr = Tracker(TrackerParams(max_misses=1, confirm_score=0.0))  # births reported at once
    seen: list[int] = []
    for k in range(5):
        res = tr.update(dets([[k * 100, 0, k * 100 + 10, 10]]), k * DT)  # far apart: always new
        seen += res.born
        tr.predict(DT)
    assert seen == [1, 2, 3, 4, 5] and len(set(seen)) == len(seen)
    other = Tracker()
    assert other.update(dets([[0, 0, 10, 10]]), 0.0).born == [1]  # its own counter
    assert tr.update(dets([[900, 0, 910, 10]]), 1.0).born == [6]  # unaffected by the other


@pytest.mark.parametrize("fps", [30.0, 15.0])
def test_velocity_in_px_per_second(fps: float) -> None:
    """A box moving 900 px/s (30 px per frame at 30 FPS) converges to vx ~ 900 px/s at any fps."""
    dt = 1.0 / fps
    speed = 900.0
    tr = Tracker()
    tr.update(dets([[0, 100, 150, 220]]), 0.0)  # wide enough to match before velocity is known
    for k in range(1, 61):
        x = speed * k * dt
        tr.predict(dt)
        res = tr.update(dets([[x, 100, x + 150, 220]]), k * dt)
        assert res.matched == [(1, 0)]
    assert tr.mean[0, 4] == pytest.approx(speed, rel=0.02)
    assert abs(tr.mean[0, 5]) < 5.0
    assert tr.xyxy[0, 0] == pytest.approx(speed * 60 * dt, abs=1.0)


def test_noise_scale_per_track() -> None:
    tr = Tracker()
    tr.update(dets([[0, 0, 20, 20], [100, 100, 120, 120]]), 0.0)
    tr.predict(DT, np.array([5.0, 0.1]))
    assert tr.cov[0, 0, 0] > tr.cov[1, 0, 0]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"match_iou": 1.5}, "match_iou"),
        ({"match_iou": -0.1}, "match_iou"),
        ({"new_track_score": 2.0}, "new_track_score"),
        ({"max_misses": 0}, "max_misses"),
        ({"velocity_buffer": -1.0}, "velocity_buffer"),
    ],
)
def test_params_validation(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=f"TrackerParams.{field}"):
        TrackerParams(**kwargs)


def test_assignment_without_the_solver_matches_it_where_objects_are_apart() -> None:
    """Whenever no row or column overlaps twice, the pairs kept (IoU above any threshold > 0)
    are the solver's; elsewhere the solver runs."""
    from scipy.optimize import linear_sum_assignment

    from heedful.tracking.tracker import _assign

    rng = np.random.default_rng(8)
    for _ in range(300):
        n, m = (int(v) for v in rng.integers(1, 8, 2))
        iou = np.where(rng.random((n, m)) < 0.25, rng.uniform(0.01, 1, (n, m)), 0.0)
        rows, cols = _assign(iou)
        r, c = linear_sum_assignment(1.0 - iou)
        got = {(i, j) for i, j in zip(rows.tolist(), cols.tolist()) if iou[i, j] > 0}
        want = {(i, j) for i, j in zip(r.tolist(), c.tolist()) if iou[i, j] > 0}
        assert got == want


def test_boxes_follow_every_change_of_the_state_and_cannot_be_written() -> None:
    tr = Tracker()
    tr.update(dets([[10, 10, 30, 50], [100, 100, 120, 160]]), 0.0)
    first = tr.xyxy
    np.testing.assert_allclose(first, [[10, 10, 30, 50], [100, 100, 120, 160]])
    assert tr.xyxy is first  # unchanged state: the same boxes
    with pytest.raises(ValueError):
        first[0, 0] = 0.0  # read-only: a caller cannot corrupt what the next phase reads
    tr.mean[0, 0] += 5.0  # a write into the state is seen
    np.testing.assert_allclose(tr.xyxy[0], [15, 10, 35, 50])
    tr.predict(0.1)
    np.testing.assert_allclose(tr.xyxy, xywh_boxes(tr))
    tr.update(dets([[16, 10, 36, 50]]), 0.1)
    np.testing.assert_allclose(tr.xyxy, xywh_boxes(tr))


def xywh_boxes(tr: Tracker) -> np.ndarray:
    cx, cy, w, h = tr.mean[:, :4].T
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)


def _seen_once_then_walked(buffer: float) -> UpdateResult:
    """A walker 25 px wide detected once, then, three frames later at 7 FPS, one box width on."""
    tr = Tracker(TrackerParams(velocity_buffer=buffer))
    tr.update(dets([[100, 100, 125, 160]]), 0.0)
    for _ in range(3):
        tr.predict(1 / 7)
    return tr.update(dets([[126, 100, 151, 160]]), 3 / 7)


def test_a_track_seen_once_keeps_its_id_across_a_gap_its_unknown_velocity_covers() -> None:
    """Seen once, a track's velocity is unknown (zero, with the filter's initial spread): its box
    stands still while the detector sleeps. With plain IoU the walker's next detection, a box
    width on, overlaps nothing and starts a second track; buffered by the spread its unknown
    velocity gave it since (velocity_buffer), the same track continues."""
    plain, buffered = _seen_once_then_walked(0.0), _seen_once_then_walked(1.0)
    assert plain.matched == [] and plain.born == [2]
    assert buffered.matched == [(1, 0)] and buffered.born == []


def test_buffered_iou_is_the_iou_without_a_buffer_and_one_for_coinciding_boxes() -> None:
    rng = np.random.default_rng(3)
    corner = rng.uniform(0, 100, (6, 2))
    a = np.concatenate([corner, corner + rng.uniform(5, 40, (6, 2))], axis=1)
    b = a[rng.permutation(6)] + rng.normal(0, 5, (6, 4))
    np.testing.assert_allclose(_buffered_iou(a, b, np.zeros((6, 2))), box_iou(a, b))
    buffered = _buffered_iou(a, b, rng.uniform(1, 30, (6, 2)))
    np.testing.assert_allclose(np.diagonal(_buffered_iou(a, a, rng.uniform(1, 30, (6, 2)))), 1.0)
    # a buffer never separates boxes that overlapped
    assert (buffered[box_iou(a, b) > 0] > 0).all()
