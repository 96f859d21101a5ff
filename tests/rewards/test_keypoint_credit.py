"""The pose module's value in accuracy (rewards/accuracy.py: keypoint_credit, pose_loss) on
keypoint errors whose OKS is known, checked against COCO's OKS computed on sampled poses."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.rewards.accuracy import COCO_IOU_THRESHOLDS, keypoint_credit, pose_loss
from heedful.rewards.pose import sigma_base

# COCO's 17 body keypoint sigmas (k_d)
COCO_SIGMAS = np.array(
    [0.026, 0.025, 0.025, 0.035, 0.035, 0.079, 0.079, 0.072, 0.072, 0.062, 0.062, 0.107, 0.107, 0.087,
     0.087, 0.089, 0.089]
)  # fmt: skip


def _sampled_credit(own: np.ndarray, shared: float | np.ndarray, w: float, h: float, seed: int = 0) -> float:
    """The share of COCO's OKS thresholds passed, over many sampled poses: each keypoint moved by
    its own Gaussian error plus one displacement shared by the whole body, scaled per keypoint
    where ``shared`` is an array of variances (COCO's OKS formula)."""
    rng = np.random.default_rng(seed)
    n = 20000
    area = w * h
    own_err = rng.standard_normal((n, len(own), 2)) * np.sqrt(own)[None, :, None]
    shared_sd = np.sqrt(np.broadcast_to(np.asarray(shared, float), (len(own),)))
    shared_err = rng.standard_normal((n, 1, 2)) * shared_sd[None, :, None]
    d2 = ((own_err + shared_err) ** 2).sum(axis=-1)
    oks = np.exp(-d2 / (2 * area * (2 * COCO_SIGMAS) ** 2)).mean(axis=1)
    return float((oks[:, None] >= COCO_IOU_THRESHOLDS).mean())


def test_an_exact_pose_passes_every_threshold_and_a_lost_one_none() -> None:
    base = sigma_base(COCO_SIGMAS, np.array([60.0]), np.array([160.0]))
    w = np.ones((1, 17))
    assert keypoint_credit(np.zeros((1, 17)), np.zeros(1), base, w)[0] == pytest.approx(1.0)
    assert keypoint_credit(np.full((1, 17), 1e6), np.zeros(1), base, w)[0] == 0.0
    assert keypoint_credit(np.zeros((1, 17)), np.array([1e6]), base, w)[0] == 0.0
    assert keypoint_credit(np.zeros((1, 17)), np.zeros(1), base, np.zeros((1, 17)))[0] == 0.0


@pytest.mark.parametrize(
    ("own_px", "shared_px"), [(0.0, 3.0), (2.0, 0.0), (2.0, 4.0), (4.0, 8.0), (1.0, 15.0)]
)
def test_keypoint_credit_matches_the_oks_of_sampled_poses(own_px: float, shared_px: float) -> None:
    w, h = 60.0, 160.0
    own = np.full(17, own_px**2)
    want = _sampled_credit(own, shared_px**2, w, h)
    base = sigma_base(COCO_SIGMAS, np.array([w]), np.array([h]))
    got = keypoint_credit(own[None], np.array([shared_px**2]), base, np.ones((1, 17)))[0]
    # the own errors enter by their expectation (OKS averages 17 of them), the shared one exactly
    assert got == pytest.approx(want, abs=0.06)


def test_a_carry_scaled_per_keypoint_matches_the_oks_of_sampled_poses() -> None:
    """The carry as one displacement scaled per keypoint (a group's learned carry scale: the
    head carried well, the limbs not): (n, D) shared variances against sampled poses, and equal
    to the (n,) form where every keypoint has the same."""
    w, h = 60.0, 160.0
    own = np.full(17, 1.0)
    shared = np.where(np.arange(17) < 5, 1.0, 49.0)  # head 1 px, the rest 7 px
    base = sigma_base(COCO_SIGMAS, np.array([w]), np.array([h]))
    got = keypoint_credit(own[None], shared[None], base, np.ones((1, 17)))[0]
    assert got == pytest.approx(_sampled_credit(own, shared, w, h), abs=0.06)
    uniform = keypoint_credit(own[None], np.full((1, 17), 16.0), base, np.ones((1, 17)))[0]
    assert uniform == keypoint_credit(own[None], np.array([16.0]), base, np.ones((1, 17)))[0]


def test_credit_falls_as_the_carry_grows_and_a_bigger_person_tolerates_more() -> None:
    sizes = np.array([[30.0, 80.0], [120.0, 320.0]])
    base = sigma_base(COCO_SIGMAS, sizes[:, 0], sizes[:, 1])
    own = np.full((2, 17), 1.0)
    w = np.ones((2, 17))
    credit = np.array([keypoint_credit(own, np.full(2, s * s), base, w) for s in (0, 1, 2, 4, 8, 16, 32)])
    assert (np.diff(credit, axis=0) <= 1e-12).all()
    assert (credit[:, 1] >= credit[:, 0]).all() and credit[-1, 0] < 0.01 and credit[3, 1] > 0.5


def test_weights_pick_the_keypoints_the_reference_holds() -> None:
    """A pose whose face is lost and whose hips are exact: credited by the keypoints weighted."""
    base = sigma_base(COCO_SIGMAS, np.array([60.0]), np.array([160.0]))
    own = np.zeros((1, 17))
    own[0, :5] = 1e6  # the face points are lost
    face, rest = np.zeros((1, 17)), np.ones((1, 17))
    face[0, :5] = 1.0
    rest[0, :5] = 0.0
    assert keypoint_credit(own, np.zeros(1), base, face)[0] == 0.0
    assert keypoint_credit(own, np.zeros(1), base, rest)[0] == pytest.approx(1.0)


def test_pose_loss_is_what_a_fresh_run_restores() -> None:
    base = sigma_base(COCO_SIGMAS, np.full(3, 60.0), np.full(3, 160.0))
    own = np.full((3, 17), 4.0)
    w = np.ones((3, 17))
    # just posed (no carry yet), carried a little, carried far
    loss = pose_loss(own, np.array([0.0, 9.0, 2500.0]), own, base, w)
    fresh = keypoint_credit(own, np.zeros(3), base, w)
    assert loss[0] == 0.0 and 0 < loss[1] < loss[2] <= fresh[2] + 1e-12
    assert loss[2] == pytest.approx(fresh[2], abs=0.02)  # carried far: little credit left
    # a run expected to be worse than the pose held restores nothing
    assert pose_loss(own, np.zeros(3), np.full((3, 17), 400.0), base, w).max() == 0.0
