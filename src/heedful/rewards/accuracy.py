"""The detector's value in accuracy (heedful's default; docs/rewards.md, "Value in accuracy").

The streaming yardstick scores each frame's boxes by COCO AP: a held box counts at each IoU
threshold 0.50, 0.55, ..., 0.95 it still passes against the truth. So the value of a detector run
is measured in the unit the metric counts: **object-frames of AP credit**, where one object held
exactly for one frame earns a credit of 1 and a box that passes half the thresholds earns 0.5.

- :func:`box_credit`: the expected credit of a box whose centre and size errors are Gaussian
  with the given variances (the Kalman filter's, in pixels), by a fixed set of antithetic normal
  draws (deterministic: the same variances always give the same credit).
- :func:`track_loss`: per track, the credit a detection would restore now, ``credit(posterior)
  - credit(prior)``, posterior being the prior fused with one detection of noise ``r``. It is
  bounded by 1 per object (an IoU cannot be better than exact), so a crowd of well-tracked
  walkers is worth little while a fast or small box is worth a lot, unlike the mutual
  information, which grows without bound with log variance and is the same for a 20-pixel and a
  200-pixel box.
- :func:`held_value`: the rule that turns a per-frame loss into a run's value: the loss now,
  ``L``, times the frames it will be held if the detector does not run now, the horizon ``H``:
  the gap between the detector's starts learned online (rewards/learned.py: RunGap), or the
  frames already held since the last fused detection when longer. For a loss that grows
  linearly, L(k) = a k, the steady state H = T gives runs every ``sqrt(price / a)`` frames: the
  period that minimises the mean of (held loss + price per run) per frame, ``sqrt(2 price / a)``,
  with the factor 2 in the price; a loss that appears at once and persists (a scene cut, an
  object walking in) is valued at once over the whole horizon instead of accruing frame by
  frame (the renewal regret ``T L(T) - sum_k L(k)``, exact for gradual drift, would freeze a step
  at its size times the frames before it, and might never run).
"""

from __future__ import annotations

import numpy as np

COCO_IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
_DRAWS = 64  # antithetic pairs: 128 error samples per box


def _normal_draws(pairs: int = _DRAWS, seed: int = 0) -> np.ndarray:
    """(2 pairs, 4) fixed standard normal draws, antithetic so that their mean is exactly 0."""
    z = np.random.default_rng(seed).standard_normal((pairs, 4))
    return np.concatenate([z, -z])


_Z = _normal_draws()


def iou_of_errors(wh: np.ndarray, err: np.ndarray) -> np.ndarray:
    """IoU of a true box of size ``wh`` (n, 2) with the boxes moved by ``err`` (n, s, 4): errors of
    centre x, centre y, width and height, in pixels (a size that falls below 0 is an empty box)."""
    w, h = wh[:, 0:1], wh[:, 1:2]
    ew = np.maximum(w + err[..., 2], 0.0)
    eh = np.maximum(h + err[..., 3], 0.0)
    dx, dy = err[..., 0], err[..., 1]
    ix = np.minimum(w / 2, dx + ew / 2) - np.maximum(-w / 2, dx - ew / 2)
    iy = np.minimum(h / 2, dy + eh / 2) - np.maximum(-h / 2, dy - eh / 2)
    inter = np.maximum(ix, 0.0) * np.maximum(iy, 0.0)
    union = w * h + ew * eh - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def iou_thresholds(lowest: float = 0.5, highest: float = 0.95) -> np.ndarray:
    """The IoU thresholds a box is credited at: COCO's 0.50, 0.55, ..., 0.95 by default; a
    tracking user who counts a box once it overlaps by half (MOTA, IDF1) sets both to 0.5."""
    if not 0 < lowest <= highest <= 1:
        raise ValueError(f"IoU thresholds need 0 < lowest <= highest <= 1, got {lowest}, {highest}")
    return np.linspace(lowest, highest, int(round((highest - lowest) / 0.05)) + 1)


def box_credit(wh: np.ndarray, var: np.ndarray, thresholds: np.ndarray = COCO_IOU_THRESHOLDS) -> np.ndarray:
    """(n,) expected share of the IoU ``thresholds`` (COCO's) passed by boxes of size ``wh``
    (n, 2) whose centre/size errors are independent Gaussians of variances ``var`` (n, 4): cx,
    cy, w, h."""
    wh = np.maximum(np.asarray(wh, float).reshape(-1, 2), 1e-6)
    var = np.maximum(np.asarray(var, float).reshape(-1, 4), 0.0)
    if not len(wh):
        return np.zeros(0)
    err = _Z[None, :, :] * np.sqrt(var)[:, None, :]
    iou = iou_of_errors(wh, err)
    passed = iou[..., None] >= np.asarray(thresholds, float)
    return passed.mean(axis=(1, 2))


def track_loss(
    wh: np.ndarray,
    hph: np.ndarray,
    r: np.ndarray,
    weight: np.ndarray,
    thresholds: np.ndarray = COCO_IOU_THRESHOLDS,
) -> np.ndarray:
    """(n,) object-frames of credit one detection would restore now, per track, times ``weight``
    (relevance times the chance the track is real): ``credit(posterior) - credit(prior)``, with the
    prior ``hph`` and the detector noise ``r`` given as (n, 4) diagonals."""
    hph = np.maximum(np.asarray(hph, float), 0.0)
    r = np.maximum(np.asarray(r, float), 1e-12)
    if not len(hph):
        return np.zeros(0)
    post = hph * r / (hph + r)
    gain = box_credit(wh, post, thresholds) - box_credit(wh, hph, thresholds)
    return np.asarray(weight, float) * np.maximum(gain, 0.0)


def held_value(horizon: float, loss_now: float) -> float:
    """``H L``: the loss now over the ``horizon`` (H frames, at least 1) it will be held if the
    detector does not run now; never negative."""
    return max(float(horizon), 1.0) * max(loss_now, 0.0)


# -- pose: keypoint-AP credit (person-frames) ------------------------------------------------------
_CHI2_QUANTILES = 32  # quantiles of the shared error's squared length (chi-square, 2 dof)
_U = -2.0 * np.log(1.0 - (np.arange(_CHI2_QUANTILES) + 0.5) / _CHI2_QUANTILES)


def keypoint_credit(
    own_var: np.ndarray,
    shared_var: np.ndarray,
    base: np.ndarray,
    weight: np.ndarray,
    thresholds: np.ndarray = COCO_IOU_THRESHOLDS,
) -> np.ndarray:
    """(n,) expected share of COCO's OKS ``thresholds`` (0.50-0.95) a held pose passes, per person.

    COCO's OKS is the mean over the reference's keypoints of ``exp(-d^2 / (2 base^2))``, ``base``
    = 2 k_d sqrt(area) (rewards/pose.py: sigma_base). A keypoint's error has two parts, both
    Gaussian per coordinate: the run's own (``own_var`` (n, D), independent from keypoint to
    keypoint: the model's jitter, from its confidence) and what the carry added since the run
    (``shared_var`` (n,) px^2: box motion, drift, reshape), which moves the whole body together
    (or (n, D): the same displacement scaled per keypoint, a group's learned carry scale). Given the shared displacement ``c``, a keypoint's expected term is
    ``b^2 / (b^2 + own) exp(-|c|^2 / (2 (b^2 + own)))``; ``|c|^2 / shared`` is chi-square with 2
    degrees of freedom, taken at fixed quantiles (deterministic). ``weight`` (n, D): how likely the
    reference holds each keypoint (its expected confidence, 0 where the model produces none);
    a person with no weight has no credit."""
    own = np.maximum(np.asarray(own_var, float), 0.0)
    if not own.size:
        return np.zeros(len(own))
    b2 = np.maximum(np.asarray(base, float), 1e-9) ** 2
    w = np.maximum(np.asarray(weight, float), 0.0)
    total = w.sum(axis=-1)
    spread = b2 + own  # (n, D)
    scale = np.where(total[:, None] > 0, w * (b2 / spread), 0.0) / np.maximum(total, 1e-12)[:, None]
    shared = np.maximum(np.asarray(shared_var, float).reshape(len(own), -1), 0.0)  # (n, 1 or D)
    # (n, S, D): each keypoint's term at each quantile of the shared displacement
    expo = np.exp(-(shared[:, None, :] * _U[None, :, None]) / (2.0 * spread[:, None, :]))
    oks = np.einsum("nsd,nd->ns", expo, scale)
    passed = oks[..., None] >= np.asarray(thresholds, float)
    return passed.mean(axis=(1, 2))


def carried_trust(
    own_var: np.ndarray, shared_var: np.ndarray, base: np.ndarray, weight: np.ndarray
) -> np.ndarray:
    """(n,) the share of a pose's keypoint-AP credit its carry is expected to have kept:
    :func:`keypoint_credit` with the carry's variance ``shared_var`` over the same without it (1
    for a pose with no credit to keep). A held pose's score is its run's times this, so that a
    pose carried through movement ranks below a fresh one of the same confidence (docs/output.md)."""
    kept = keypoint_credit(own_var, shared_var, base, weight)
    whole = keypoint_credit(own_var, np.zeros(len(kept)), base, weight)
    return np.where(whole > 0, np.clip(kept / np.maximum(whole, 1e-12), 0.0, 1.0), 1.0)


def pose_loss(
    own_var: np.ndarray,
    shared_var: np.ndarray,
    fresh_var: np.ndarray,
    base: np.ndarray,
    weight: np.ndarray,
    thresholds: np.ndarray = COCO_IOU_THRESHOLDS,
) -> np.ndarray:
    """(n,) person-frames of keypoint-AP credit a pose run would restore now, per person:
    ``credit(fresh) - credit(held)``, the held pose's error its run's own (``own_var``) plus the
    carry's (``shared_var``), the fresh one's its expected own error (``fresh_var``); never
    negative (:func:`keypoint_credit`)."""
    fresh = keypoint_credit(fresh_var, np.zeros(len(fresh_var)), base, weight, thresholds)
    held = keypoint_credit(own_var, shared_var, base, weight, thresholds)
    return np.maximum(fresh - held, 0.0)


def metric_shares(class_id: np.ndarray) -> np.ndarray:
    """(n,) each target's share of one frame of its axis' AP: COCO's box AP is a mean over the
    classes held of a mean over each class' targets, so one target-frame of credit moves it by
    ``1 / (targets of its class x classes)`` of a frame; the same with one class (keypoint AP:
    every person) gives ``1 / people``."""
    cls = np.asarray(class_id).reshape(-1)
    if not len(cls):
        return np.zeros(0)
    _, inverse, counts = np.unique(cls, return_inverse=True, return_counts=True)
    return 1.0 / (counts[inverse] * len(counts))
