"""Poses carried with their box, confidence extrapolation across runs, pruning."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.tracking.pose_memory import PoseMemory

EPS = 1e-3
BOX = np.array([10.0, 20.0, 50.0, 100.0])  # w 40, h 80
XY = np.array([[10.0, 20.0], [30.0, 60.0], [50.0, 100.0]])  # top-left, centre, bottom-right
CONF = np.array([0.9, 0.5, 0.0])  # last keypoint not produced
SIGMA = np.array([2.0, 3.0, 4.0])


def _memory() -> PoseMemory:
    mem = PoseMemory()
    mem.record(7, XY, CONF, BOX, t=1.0, sigma=SIGMA, box_var=2.5)
    return mem


def test_record_stores_relative_pose_and_run_data() -> None:
    mem = _memory()
    assert 7 in mem and len(mem) == 1 and mem.get(8) is None
    memo = mem.get(7)
    assert memo is not None
    np.testing.assert_allclose(memo.rel_xy, [[0, 0], [0.5, 0.5], [1, 1]])
    np.testing.assert_array_equal(memo.produced, [True, True, False])
    assert memo.t_last == 1.0 and memo.t_prev is None and memo.conf_prev is None
    np.testing.assert_array_equal(memo.sigma_last, SIGMA)
    assert memo.box_var_at_run == 2.5


def test_record_copies_inputs() -> None:
    conf, sigma = CONF.copy(), SIGMA.copy()
    mem = PoseMemory()
    mem.record(1, XY, conf, BOX, 0.0, sigma, 1.0)
    conf[:] = 0.0
    sigma[:] = 0.0
    memo = mem.get(1)
    assert memo is not None
    np.testing.assert_array_equal(memo.conf_last, CONF)
    np.testing.assert_array_equal(memo.sigma_last, SIGMA)


def test_estimate_in_the_same_box_returns_the_pose() -> None:
    xy, conf = _memory().estimate(7, BOX, t=1.0, eps=EPS)
    np.testing.assert_allclose(xy, XY)
    np.testing.assert_allclose(conf, [0.9, 0.5, 0.0])  # unproduced stays 0, no extrapolation yet


@pytest.mark.parametrize(
    ("box", "expected"),
    [
        # translation by (+5, -10)
        ([15, 10, 55, 90], [[15, 10], [35, 50], [55, 90]]),
        # doubled in size about the top-left corner
        ([10, 20, 90, 180], [[10, 20], [50, 100], [90, 180]]),
        # halved about the centre and moved
        ([100, 100, 120, 140], [[100, 100], [110, 120], [120, 140]]),
    ],
)
def test_carried_pose_follows_translation_and_scale(box: list[float], expected: list) -> None:
    xy, _ = _memory().estimate(7, np.array(box, float), t=1.0, eps=EPS)
    np.testing.assert_allclose(xy, expected)


def test_confidence_extrapolated_from_two_runs() -> None:
    mem = PoseMemory()
    mem.record(3, XY, np.array([0.6, 0.8, 0.5]), BOX, t=1.0, sigma=SIGMA, box_var=1.0)
    mem.record(3, XY, np.array([0.7, 0.6, 0.5]), BOX, t=1.5, sigma=SIGMA, box_var=1.0)
    memo = mem.get(3)
    assert memo is not None and memo.t_prev == 1.0 and memo.t_last == 1.5
    np.testing.assert_allclose(memo.conf_prev, [0.6, 0.8, 0.5])
    # slopes per second: +0.2, -0.4, 0; at t = 2.0 (0.5 s ahead): 0.8, 0.4, 0.5
    _, conf = mem.estimate(3, BOX, t=2.0, eps=EPS)
    np.testing.assert_allclose(conf, [0.8, 0.4, 0.5])
    # far ahead: clamped to [eps, 1 - eps]
    _, conf = mem.estimate(3, BOX, t=100.0, eps=EPS)
    np.testing.assert_allclose(conf, [1 - EPS, EPS, 0.5])


def test_keypoint_not_produced_at_last_run_stays_zero() -> None:
    mem = PoseMemory()
    mem.record(3, XY, np.array([0.6, 0.8, 0.5]), BOX, t=1.0, sigma=SIGMA, box_var=1.0)
    mem.record(3, XY, np.array([0.7, 0.0, 0.5]), BOX, t=1.5, sigma=SIGMA, box_var=1.0)
    _, conf = mem.estimate(3, BOX, t=2.0, eps=EPS)
    assert conf[1] == 0.0 and conf[0] > 0


def test_degenerate_box_does_not_divide_by_zero() -> None:
    mem = PoseMemory()
    mem.record(
        1, np.array([[5.0, 5.0]]), np.array([0.5]), np.array([5.0, 5.0, 5.0, 5.0]), 0.0, np.ones(1), 0.0
    )
    memo = mem.get(1)
    assert memo is not None and np.all(np.isfinite(memo.rel_xy))


def test_prune_keeps_only_live_tracks() -> None:
    mem = PoseMemory()
    for tid in (1, 2, 3):
        mem.record(tid, XY, CONF, BOX, 0.0, SIGMA, 1.0)
    mem.prune(np.array([2, 3, 9]))
    assert len(mem) == 2 and 1 not in mem and 2 in mem and 3 in mem
    mem.prune(np.zeros(0, dtype=np.int64))
    assert len(mem) == 0


@pytest.mark.parametrize("horizon", [None, 0.3])
def test_batched_confidences_equal_the_memo_by_memo_extrapolation(horizon: float | None) -> None:
    """``estimate_many`` (batched, cached per time) gives ``estimate``'s numbers for every track:
    never run twice, run twice, run twice at the same time (slope 0)."""
    rng = np.random.default_rng(0)
    mem = PoseMemory()
    box = np.array([10.0, 20.0, 110.0, 220.0])
    for tid, times in {1: [0.0], 2: [0.0, 0.4], 3: [0.5, 0.5], 4: [0.1, 0.2, 0.6]}.items():
        for t in times:
            conf = rng.uniform(0, 1, 17)
            mem.record(tid, rng.uniform(10, 200, (17, 2)), conf, box, t, np.ones(17), 4.0)
    for t in (0.6, 0.9, 2.0):
        ids = [1, 2, 3, 4]
        xy, conf = mem.estimate_many(ids, np.tile(box, (4, 1)), t, 1e-3, horizon)
        for row, tid in enumerate(ids):
            one_xy, one_conf = mem.estimate(tid, box, t, 1e-3, horizon)
            np.testing.assert_allclose(conf[row], one_conf, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(xy[row], one_xy)


def test_table_rows_hold_each_memo_through_growth_and_reuse() -> None:
    """The packed table (one slot per track) grows past its first capacity, reuses the slots of
    pruned tracks, and every slot holds its track's memo."""
    rng = np.random.default_rng(2)
    mem = PoseMemory()
    for tid in range(1, 21):  # 20 tracks: the table grows from 8 slots
        mem.record(tid, rng.uniform(0, 50, (3, 2)), rng.uniform(0, 1, 3), BOX, 0.1 * tid, SIGMA, float(tid))
    mem.prune(np.arange(1, 21, 2))  # the odd ids live
    for tid in (30, 31, 32):  # new tracks take the freed slots
        mem.record(tid, XY, CONF, BOX, 5.0, SIGMA, 1.0)
    table = mem.table
    assert table is not None and len(table) == 32
    ids = [*range(1, 21, 2), 30, 31, 32]
    slots = mem.slots(ids)
    assert len(set(slots.tolist())) == len(ids) and mem.slots([2, 99]).tolist() == [-1, -1]
    for tid, slot in zip(ids, slots.tolist()):
        memo = mem.get(tid)
        assert memo is not None and memo.runs == 1 and memo.t_prev is None
        np.testing.assert_array_equal(table.rel_xy[slot], memo.rel_xy)
        assert table.t_last[slot] == memo.t_last == mem.last_run_time(tid)
        assert table.box_var_at_run[slot] == memo.box_var_at_run
    memo = mem.get(31)
    assert memo is not None and memo.box_var_at_run == 1.0 and memo.t_last == 5.0
    np.testing.assert_allclose(memo.rel_xy, [[0, 0], [0.5, 0.5], [1, 1]])  # not a pruned track's
    assert mem.last_run_time(2) is None


def test_a_batched_run_equals_runs_recorded_one_by_one() -> None:
    rng = np.random.default_rng(3)
    one, many = PoseMemory(), PoseMemory()
    for t in (0.0, 0.4, 1.0):
        ids = [4, 9, 2]
        xy, conf = rng.uniform(0, 90, (3, 3, 2)), rng.uniform(0, 1, (3, 3))
        conf[1] = 0.0 if t == 0.4 else conf[1]  # a run that found nobody
        boxes = np.array([BOX, BOX + 5, BOX * 2])
        sigma, var = rng.uniform(1, 5, (3, 3)), rng.uniform(0, 9, 3)
        for i, tid in enumerate(ids):
            one.record(tid, xy[i], conf[i], boxes[i], t, sigma[i], float(var[i]))
        many.record_many(ids, xy, conf, boxes, t, sigma, var)
    for tid in (4, 9, 2):
        a, b = one.get(tid), many.get(tid)
        assert a is not None and b is not None
        for name in ("rel_xy", "conf_last", "conf_prev", "sigma_last", "produced", "box_wh", "slope"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12)
        assert (a.t_last, a.t_prev, a.runs, a.found, a.empty) == (
            b.t_last,
            b.t_prev,
            b.runs,
            b.found,
            b.empty,
        )
        assert a.success_rate == b.success_rate and a.confidence_sum == pytest.approx(b.confidence_sum)
    memo = one.get(9)
    assert memo is not None and memo.runs == 3 and memo.found == 2 and memo.success_rate == 3 / 5
    with pytest.raises(ValueError, match="recorded twice"):
        many.record_many([4, 4], xy[:2], conf[:2], boxes[:2], 2.0, sigma[:2], var[:2])


def test_a_second_keypoint_count_is_refused_by_name() -> None:
    mem = _memory()
    with pytest.raises(ValueError, match="5 keypoints recorded into a memory of 3-keypoint poses"):
        mem.record(8, np.zeros((5, 2)), np.ones(5) * 0.5, BOX, 0.0, np.ones(5), 1.0)


def test_batched_reads_of_an_unknown_track_name_it() -> None:
    with pytest.raises(KeyError, match=r"no pose memo for track\(s\) \[5\]"):
        _memory().estimate_many([7, 5], np.tile(BOX, (2, 1)), 1.0, EPS)


def test_a_new_run_refreshes_the_cached_confidences() -> None:
    mem = _memory()
    before = mem.extrapolated_confidence([7], 1.0, EPS)
    mem.record(7, XY, np.array([0.2, 0.2, 0.2]), BOX, t=1.0, sigma=SIGMA, box_var=2.5)
    np.testing.assert_allclose(mem.extrapolated_confidence([7], 1.0, EPS), [[0.2, 0.2, 0.2]])
    assert not np.allclose(before, [[0.2, 0.2, 0.2]])


MOVED = np.array([14.0, 26.0, 54.0, 106.0])  # BOX shifted by (+4, +6), same size


def _reanchored(old_var: float, anchor_var: float = 2.5) -> np.ndarray:
    """XY recorded on BOX with box variance ``anchor_var``, carried to MOVED's place before a
    correction back to BOX: where the memory carries the keypoints with BOX after it."""
    mem = PoseMemory()
    mem.record(7, XY, CONF, BOX, t=1.0, sigma=SIGMA, box_var=anchor_var)
    mem.reanchor([7], MOVED[None], np.array([old_var]), BOX[None], np.array([0.75]))
    xy, _ = mem.estimate(7, BOX, t=1.0, eps=EPS)
    memo = mem.get(7)
    assert memo is not None and mem.table is not None
    assert mem.table.anchor_var[mem.slots([7])[0]] == 0.75  # the new box is the anchor now
    return xy


def test_a_correction_the_box_error_at_the_run_explains_keeps_the_keypoints_in_place() -> None:
    # v_old == the anchor's variance: the whole correction is the box's error at the run, so the
    # keypoints stay where they were carried (on MOVED), not where the box now is
    np.testing.assert_allclose(_reanchored(old_var=2.5), XY + [4.0, 6.0])


def test_a_correction_after_much_motion_follows_the_box() -> None:
    # the anchor's variance is a tiny share of the box's: the correction is the carry's error
    np.testing.assert_allclose(_reanchored(old_var=2.5e6), XY, atol=1e-4)


def test_the_share_kept_is_the_anchor_variance_over_the_box_variance() -> None:
    # a / v_old = 1/4: a quarter of the way from following the box to keeping the place
    np.testing.assert_allclose(_reanchored(old_var=10.0), XY + 0.25 * np.array([4.0, 6.0]))


def test_reanchor_rescales_to_the_new_box_and_ignores_unknown_tracks() -> None:
    mem = PoseMemory()
    mem.record(7, XY, CONF, BOX, t=1.0, sigma=SIGMA, box_var=5.0)
    wide = np.array([10.0, 20.0, 90.0, 100.0])  # the box doubled in width about its left edge
    mem.reanchor([9, 7], np.stack([wide, BOX]), np.array([1.0, 5.0]), np.stack([wide, wide]), np.ones(2))
    assert 9 not in mem
    xy, _ = mem.estimate(7, wide, t=1.0, eps=EPS)
    np.testing.assert_allclose(xy, XY)  # kept wholly in place, although the box changed shape
