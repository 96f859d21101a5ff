"""The detector's value in accuracy (rewards/accuracy.py) on box errors whose IoU is known."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.config import ConfigError, DetectionRewardParams
from heedful.rewards import accuracy as acc
from heedful.rewards.accuracy import (
    COCO_IOU_THRESHOLDS,
    box_credit,
    held_value,
    iou_of_errors,
    iou_thresholds,
    metric_shares,
    track_loss,
)
from heedful.rewards.learned import RunGap


def test_iou_of_known_errors() -> None:
    wh = np.array([[30.0, 90.0]])
    # a shift by a third of the width: overlap 2/3, union 4/3 of the box: IoU 1/2
    shifted = iou_of_errors(wh, np.array([[[10.0, 0.0, 0.0, 0.0]]]))
    # the same centre, twice the width: IoU 1/2; a box that shrank to nothing: 0
    wider = iou_of_errors(wh, np.array([[[0.0, 0.0, 30.0, 0.0]]]))
    gone = iou_of_errors(wh, np.array([[[0.0, 0.0, -40.0, 0.0]]]))
    exact = iou_of_errors(wh, np.zeros((1, 1, 4)))
    assert shifted[0, 0] == pytest.approx(0.5) and wider[0, 0] == pytest.approx(0.5)
    assert gone[0, 0] == 0.0 and exact[0, 0] == pytest.approx(1.0)


def test_box_credit_counts_the_coco_thresholds_passed() -> None:
    wh = np.array([[40.0, 100.0], [200.0, 500.0]])
    assert np.allclose(box_credit(wh, np.zeros((2, 4))), 1.0)  # held exactly: every threshold
    stds = [0.5, 1.0, 2.0, 4.0, 8.0, 16.0]
    credit = np.array([box_credit(wh, np.full((2, 4), s * s)) for s in stds])
    assert (np.diff(credit, axis=0) <= 1e-12).all() and credit[-1, 0] < 0.1  # falls with the error
    assert (credit[:, 1] >= credit[:, 0]).all() and credit[-1, 1] > 0.5  # a big box tolerates more
    # scale free: a box k times bigger with errors k times bigger earns the same credit
    k = 3.0
    assert box_credit(wh * k, np.full((2, 4), 4.0 * k * k)) == pytest.approx(
        box_credit(wh, np.full((2, 4), 4.0))
    )
    # deterministic: the same variances give the same credit
    assert (box_credit(wh, np.full((2, 4), 9.0)) == box_credit(wh, np.full((2, 4), 9.0))).all()
    assert len(COCO_IOU_THRESHOLDS) == 10 and box_credit(np.zeros((0, 2)), np.zeros((0, 4))).shape == (0,)


def test_box_credit_matches_a_known_shift() -> None:
    """A pure horizontal shift of a fixed size d gives IoU (w - d) / (w + d): with the x variance
    tiny around it the credit is the share of thresholds that IoU passes."""
    w, d = 60.0, 6.0  # IoU = 54 / 66 = 0.818: passes 0.50 ... 0.80, 7 of 10
    err = np.array([[[d, 0.0, 0.0, 0.0]]])
    iou = float(iou_of_errors(np.array([[w, 80.0]]), err)[0, 0])
    assert iou == pytest.approx((w - d) / (w + d))
    assert float(np.mean(iou >= COCO_IOU_THRESHOLDS)) == pytest.approx(0.7)


def test_track_loss_is_what_a_detection_restores() -> None:
    wh = np.array([[40.0, 100.0]] * 3)
    r = (wh[:, [0, 1, 0, 1]] / 20.0) ** 2  # the detector's noise: std w/20, h/20
    hph = np.array([[0.0] * 4, [9.0] * 4, [100.0] * 4])
    loss = track_loss(wh, hph, r, np.ones(3))
    assert loss[0] == 0.0 and 0 < loss[1] < loss[2] <= 1.0  # grows with the held variance
    assert track_loss(wh, hph, r, np.array([1.0, 0.5, 0.25]))[2] == pytest.approx(0.25 * loss[2])
    # bounded: one object can never be worth more than one object-frame however lost it is
    assert track_loss(wh[:1], np.full((1, 4), 1e8), r[:1], np.ones(1))[0] <= 1.0


def test_held_value_and_the_learned_gap() -> None:
    assert held_value(3, 0.5) == 1.5 and held_value(0, 0.5) == 0.5 and held_value(4, -1.0) == 0.0
    gap = RunGap(weight=0.5)
    assert gap.frames is None
    gap.observe(4)
    gap.observe(2)
    assert gap.frames == pytest.approx(3.0)
    gap.observe(0)  # a gap is at least one frame
    assert gap.frames == pytest.approx(2.0)
    with pytest.raises(ValueError, match="weight"):
        RunGap(weight=0.0)


def test_a_tracking_user_credits_a_box_once_it_overlaps_by_half() -> None:
    """``detection.credit_iou_min/max`` = 0.5: a held box is worth its object whenever its IoU is
    at least 0.5 (MOTA and IDF1's test), so a drift that costs COCO credit costs it nothing."""
    wh, var = np.array([[40.0, 100.0]]), np.full((1, 4), 4.0)  # 2 px errors: IoU about 0.85-0.9
    assert iou_thresholds().tolist() == pytest.approx(COCO_IOU_THRESHOLDS.tolist())
    half = iou_thresholds(0.5, 0.5)
    assert half.tolist() == [0.5]
    assert box_credit(wh, var, half)[0] == pytest.approx(1.0) and box_credit(wh, var)[0] < 0.9
    assert box_credit(wh, np.full((1, 4), 400.0), half)[0] < 0.5  # 20 px off a 40 px box: lost
    for lowest, highest in ((0.0, 0.5), (0.6, 0.5), (0.5, 1.2)):
        with pytest.raises(ValueError, match="IoU thresholds"):
            iou_thresholds(lowest, highest)
    with pytest.raises(ConfigError, match="credit_iou_min"):
        DetectionRewardParams(credit_iou_min=0.9, credit_iou_max=0.5)
    with pytest.raises(ConfigError, match="value must be one of"):
        DetectionRewardParams(value="nats")


def test_metric_shares_are_each_targets_share_of_the_frames_ap() -> None:
    """COCO's box AP is a mean over classes of a mean over each class' boxes: with two people and
    a cup, a person's frame of credit is a quarter of the frame's AP and the cup's a half."""
    np.testing.assert_allclose(metric_shares(np.array([0, 0, 41])), [0.25, 0.25, 0.5])
    np.testing.assert_allclose(metric_shares(np.array([5, 5, 5, 5])), [0.25] * 4)  # one class: 1 / people
    assert metric_shares(np.array([], dtype=np.int64)).shape == (0,)
    assert metric_shares(np.array([0, 41, 41, 73])).sum() == pytest.approx(1.0)  # the frame's AP, shared


def test_a_carried_pose_keeps_all_its_trust_without_carry_and_less_the_more_it_was_carried() -> None:
    """carried_trust: the share of the credit a carry kept, 1 with none, falling with the carry's
    variance, the same ratio keypoint_credit gives; 1 for a pose with no credit to keep."""
    base = np.full((4, 17), 10.0)
    own = np.full((4, 17), 4.0)
    weight = np.ones((4, 17))
    shared = np.array([0.0, 10.0, 100.0, 1000.0])
    trust = acc.carried_trust(own, shared, base, weight)
    assert trust[0] == 1.0 and np.all(np.diff(trust) < 0) and trust[-1] < 0.05
    kept = acc.keypoint_credit(own, shared, base, weight) / acc.keypoint_credit(
        own, np.zeros(4), base, weight
    )
    np.testing.assert_allclose(trust, kept)
    assert acc.carried_trust(own[:1], shared[:1], base[:1], np.zeros((1, 17))).tolist() == [1.0]
