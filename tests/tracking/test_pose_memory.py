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
