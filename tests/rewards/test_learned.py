"""heedful.rewards.learned: the drift and arrival scales learn what the runs show."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.rewards.learned import ArrivalScale, ChangeClock, DriftScale
from heedful.tracking.tracker import Residuals


def _residuals(
    rng: np.random.Generator, ids: list[int], true_scale: list[float], hph: float = 4.0, r: float = 1.0
) -> Residuals:
    """Residuals drawn as a filter whose predicted variance is ``true_scale`` times too small would see them."""
    k = len(ids)
    var = np.array(true_scale)[:, None] * hph + r
    y = rng.normal(size=(k, 4)) * np.sqrt(var)
    return Residuals(np.array(ids), y**2, np.full((k, 4), hph), np.full((k, 4), r))


@pytest.mark.parametrize("true_scale", [0.1, 1.0, 6.0])
def test_the_drift_scale_converges_to_the_true_one(true_scale: float) -> None:
    rng = np.random.default_rng(0)
    drift = DriftScale()
    seen = []
    for _ in range(400):
        drift.observe(_residuals(rng, [1], [true_scale]))
        seen.append(drift.scales(np.array([1]))[0])
    settled = float(np.exp(np.mean(np.log(seen[200:]))))  # geometric mean once settled
    assert settled == pytest.approx(true_scale, rel=0.35), settled
    assert drift.global_scale == pytest.approx(true_scale, rel=0.5)


def test_each_track_learns_its_own_drift_and_new_tracks_start_from_the_global_one() -> None:
    rng = np.random.default_rng(1)
    drift = DriftScale()
    for _ in range(300):
        drift.observe(_residuals(rng, [1, 2], [0.1, 8.0]))
    still, moving = drift.scales(np.array([1, 2]))
    assert still < 0.3 < 3.0 < moving
    assert still < drift.global_scale < moving  # the global scale: between the two
    assert drift.scales(np.array([7]))[0] == drift.global_scale  # never measured
    drift.forget([2])
    assert drift.scales(np.array([2]))[0] == drift.global_scale


def test_an_outlier_moves_the_scale_by_a_bounded_step() -> None:
    drift = DriftScale()
    huge = Residuals(np.array([1]), np.full((1, 4), 1e9), np.ones((1, 4)), np.ones((1, 4)))
    drift.observe(huge)
    assert drift.scales(np.array([1]))[0] == pytest.approx(np.e)  # max_step 1: a factor e at most
    for _ in range(20):
        drift.observe(huge)
    assert drift.scales(np.array([1]))[0] == 16.0  # bounded
    drift.observe(Residuals.empty())  # nothing matched: nothing learned
    assert drift.scales(np.array([1]))[0] == 16.0


def test_drift_scale_checks_its_parameters() -> None:
    with pytest.raises(ValueError, match="bounds"):
        DriftScale(prior=100.0)
    with pytest.raises(ValueError, match="rate"):
        DriftScale(rate=0.0)


def test_the_arrival_scale_falls_when_runs_find_nothing_and_recovers_when_they_do() -> None:
    arrivals = ArrivalScale()
    assert arrivals.scale == 1.0  # the prior: as many found as expected
    for _ in range(60):
        arrivals.observe(expected=2.0, found=0)  # a changing background, nothing new
    assert arrivals.scale < 0.05
    for _ in range(120):
        arrivals.observe(expected=0.5, found=1)  # people keep arriving: more than expected
    assert arrivals.scale == pytest.approx(2.0, rel=0.1)
    with pytest.raises(ValueError, match="decay"):
        ArrivalScale(decay=0.0)


def test_a_keypoint_stage_learns_how_much_its_carry_errs() -> None:
    """KeypointDriftScale: residuals as large as the carry's expected variance keep the scale;
    residuals far smaller (a face carried well with its box) drive it down, far larger (hands
    moving on their own) up, toward the scale that makes them consistent."""
    from heedful.rewards.learned import KeypointDriftScale

    rng = np.random.default_rng(0)
    carry, own = np.full(200, 100.0), np.full(200, 4.0)
    for true_scale, lo, hi in ((1.0, 0.7, 1.4), (0.05, 0.02, 0.12), (6.0, 4.0, 9.0)):
        drift = KeypointDriftScale()
        for _ in range(60):
            squared = rng.normal(0.0, np.sqrt(true_scale * carry + own)) ** 2
            drift.observe(squared, carry, own)
        assert lo < drift.scale < hi, (true_scale, drift.scale)
        assert drift.runs == 60
    drift = KeypointDriftScale()
    drift.observe(np.zeros(0), np.zeros(0), np.zeros(0))  # nothing seen twice: nothing learned
    assert drift.scale == 1.0 and drift.runs == 0


def test_each_keypoint_group_learns_its_own_carry_scale() -> None:
    """GroupDriftScales: one scale per layout group; a face carried well (residuals 0.05 of the
    expected carry) and hands moving on their own (6x) learn apart, the body keeps 1, and the
    per-keypoint scales follow each keypoint's group."""
    from heedful.layouts import COCO_WHOLEBODY133
    from heedful.rewards.learned import GroupDriftScales

    drift = GroupDriftScales.for_layout(COCO_WHOLEBODY133)
    assert drift.names == ("body", "foot", "face", "left_hand", "right_hand")
    truth = np.ones(COCO_WHOLEBODY133.num_keypoints)
    truth[23:91] = 0.05
    truth[91:133] = 6.0
    rng = np.random.default_rng(1)
    keypoint = np.arange(COCO_WHOLEBODY133.num_keypoints)
    carry, own = np.full(keypoint.size, 100.0), np.full(keypoint.size, 4.0)
    for _ in range(80):
        squared = rng.normal(0.0, np.sqrt(truth * carry + own)) ** 2
        drift.observe(squared, carry, own, keypoint)
    assert 0.6 < drift.scale_of("body") < 1.6
    assert 0.02 < drift.scale_of("face") < 0.12
    assert 4.0 < drift.scale_of("left_hand") < 9.0 and 4.0 < drift.scale_of("right_hand") < 9.0
    per = drift.per_keypoint()
    assert per[30] == drift.scale_of("face") and per[100] == drift.scale_of("left_hand")
    assert drift.runs == 80
    drift.observe(np.zeros(1), np.ones(1), np.ones(1), np.array([0]))  # only the body seen
    assert drift.scales[0].runs == 81 and drift.scales[2].runs == 80


def test_the_change_clock_runs_at_the_typical_movement_and_learns_what_is_typical() -> None:
    """A patch changing as the stream's typical moving patch ages a second a second (the prior's
    typical change is twice the moving threshold), a still one not at all, one changing twice as
    much twice as fast, up to the cap; the typical change follows what the stream shows."""
    clock = ChangeClock(epsilon=0.05, prior_n=30.0, cap=10.0)
    assert clock.reference == pytest.approx(0.1)
    clock.advance([1, 2, 3, 4], np.array([0.1, 0.0, 0.2, 5.0]), 0.5, alive={1, 2, 3, 4})
    first = clock.reference  # three moving patches of 0.1, 0.2 and 5.0 have joined the prior
    assert first == pytest.approx((0.1 * 30 + 5.3) / 33)
    np.testing.assert_allclose(clock.read([1, 2, 3, 4]), [0.05 / first, 0.0, 0.1 / first, 5.0])
    for _ in range(2000):  # a stream whose moving patches all change by 0.3
        clock.advance([1], np.array([0.3]), 0.01, alive={1})
    assert clock.reference == pytest.approx(0.3, rel=0.02)
    assert clock.read([2, 3, 4]).tolist() == [0.0, 0.0, 0.0]  # gone tracks are forgotten


def test_the_change_clock_checks_its_parameters() -> None:
    with pytest.raises(ValueError, match="epsilon"):
        ChangeClock(epsilon=0.0)
