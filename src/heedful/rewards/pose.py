"""Information gain of running the whole-body pose module (paper IV-B), in nats.

Pure functions over arrays of people (n) and keypoints (D). Each gain is returned per person,
so per-person selection sums or picks them; the frame-level gain is their sum.

Paper equations implemented here:
- confidence extrapolation from the last two runs, clamped (Eq. "s_hat"); heedful clamps to
  [eps, 1 - eps], since a confidence of 1 gives sigma = 0 and an infinite gain, and measures the
  slope per second (timestamps) rather than per frame index;
- sigma_d = -sigma_base_d log(s_hat_d) (Eq. "sigma"), with sigma_base_d = 2 k_d sqrt(w h): the
  pixel standard deviation that COCO's OKS assigns keypoint d (sigma k_d) on a person of area w h;
- H_pre = D sum_s r_s ln[(w_s + sigma_w)(h_s + sigma_h)] (Eq. "H_pre", uniform-in-box entropy);
- H_pose = sum_s r_s [D log(2 pi e) + sum_d 2 log sigma_d] (Eq. "H_pose");
- G2 = H_pre - H_pose (Eq. "G2 pose").

heedful's default variant replaces H_pre by the entropy of the pose estimate currently held
(carried with the box since the last pose run, its variance growing with time and motion, capped
by the uniform-in-box entropy), so the gain is zero right after a run and grows with staleness.
"""

from __future__ import annotations

import numpy as np

LOG_2PI_E = float(np.log(2 * np.pi * np.e))


def extrapolate_confidence(
    s_last: np.ndarray,
    s_prev: np.ndarray | None,
    t_last: np.ndarray | float,
    t_prev: np.ndarray | float | None,
    t_now: np.ndarray | float,
    eps: float = 1e-3,
    horizon_s: float | None = None,
) -> np.ndarray:
    """s_hat = clamp(s_last + (s_last - s_prev) / (t_last - t_prev) * (t_now - t_last), eps, 1 - eps).

    Without a previous run (``s_prev`` None or ``t_prev`` not before ``t_last``) the slope is 0.
    ``horizon_s`` (heedful) extrapolates at most that far past the last run, then holds: a line
    through two noisy confidences is no forecast seconds ahead (None: the paper's, unbounded).
    Arrays broadcast: ``s_*`` (n, D), times (n,) or scalars.
    """
    s_last = np.asarray(s_last, dtype=np.float64)
    lead = s_last.shape[:-1]
    ahead = np.broadcast_to(np.asarray(t_now, dtype=np.float64), lead) - np.broadcast_to(
        np.asarray(t_last, dtype=np.float64), lead
    )
    slope = confidence_slope(s_last, s_prev, t_last, t_prev)
    return extrapolate_with_slope(s_last, slope, ahead, eps, horizon_s)


MIN_STEP_S = 1e-9  # two runs closer than this are one instant: no slope (a subnormal step overflows)


def confidence_slope(
    s_last: np.ndarray,
    s_prev: np.ndarray | None,
    t_last: np.ndarray | float,
    t_prev: np.ndarray | float | None,
) -> np.ndarray:
    """(..., D) confidence change per second between the last two runs, 0 where there is no
    previous run or its time is not at least :data:`MIN_STEP_S` before the last one's (the slope of
    :func:`extrapolate_confidence`)."""
    s_last = np.asarray(s_last, dtype=np.float64)
    if s_prev is None or t_prev is None:
        return np.zeros_like(s_last)
    if np.ndim(t_last) == 0 and np.ndim(t_prev) == 0:  # one pair of runs (a pose memo): no broadcasting
        step = float(t_last) - float(t_prev)  # type: ignore[arg-type]
        if not (np.isfinite(step) and step > MIN_STEP_S):
            return np.zeros_like(s_last)
        return (s_last - np.asarray(s_prev, float)) / step
    lead = s_last.shape[:-1]
    span = np.asarray(t_last, dtype=np.float64) - np.asarray(t_prev, dtype=np.float64)
    if span.shape != lead:  # a time shared by every row (broadcast_to is slow on small arrays)
        span = np.broadcast_to(span, lead)
    ok = np.isfinite(span) & (span > MIN_STEP_S)
    diff = s_last - np.asarray(s_prev, float)
    return np.divide(diff, span[..., None], out=np.zeros_like(diff), where=ok[..., None])


def extrapolate_with_slope(
    s_last: np.ndarray,
    slope: np.ndarray,
    ahead: np.ndarray | float,
    eps: float = 1e-3,
    horizon_s: float | None = None,
) -> np.ndarray:
    """The line of :func:`extrapolate_confidence` from a known ``slope``: ``ahead`` seconds past
    the last run (at most ``horizon_s``), clamped to [eps, 1 - eps]."""
    ahead = np.asarray(ahead, dtype=np.float64)
    if horizon_s is not None:
        ahead = np.minimum(ahead, horizon_s)
    s_hat = np.asarray(s_last, dtype=np.float64) + slope * ahead[..., None]
    return np.minimum(np.maximum(s_hat, eps), 1 - eps)


def sigma_base(layout_sigmas: np.ndarray, box_w: np.ndarray, box_h: np.ndarray) -> np.ndarray:
    """(n, D) base pixel std 2 k_d sqrt(w h) of each keypoint (COCO OKS's per-keypoint spread)."""
    scale = np.sqrt(np.maximum(np.asarray(box_w, float) * np.asarray(box_h, float), 1.0))
    return np.multiply.outer(scale, 2.0 * np.asarray(layout_sigmas, float))


def keypoint_sigma(
    s_hat: np.ndarray, base: np.ndarray, floor_px: float = 0.0, floor_fraction: float = 0.0
) -> np.ndarray:
    """sigma_d = -sigma_base_d log(s_hat_d) (paper), optionally floored (heedful) at
    max(``floor_px``, ``floor_fraction`` sigma_base_d): no model locates a keypoint better than a
    fraction of the human annotators' own spread, whatever confidence it reports."""
    # base (> 0) times the larger factor is the larger product: one product, floored once
    spread = -np.log(np.asarray(s_hat, float))
    if floor_fraction > 0:
        spread = np.maximum(spread, floor_fraction)
    sigma = np.asarray(base, float) * spread
    return np.maximum(sigma, floor_px) if floor_px > 0 else sigma


def box_entropy(w: np.ndarray, h: np.ndarray, sigma_w: np.ndarray, sigma_h: np.ndarray) -> np.ndarray:
    """ln[(w + sigma_w)(h + sigma_h)]: entropy of one keypoint uniform in the (uncertain) box."""
    area = (np.asarray(w, float) + np.asarray(sigma_w, float)) * (np.asarray(h, float) + sigma_h)
    return np.log(np.maximum(area, 1e-12))


def h_pre(count: np.ndarray, box_ent: np.ndarray, relevance: np.ndarray) -> np.ndarray:
    """Per-person terms of H_pre = D sum_s r_s ln[(w + sigma_w)(h + sigma_h)] (D per person)."""
    return np.asarray(count, float) * np.asarray(relevance, float) * np.asarray(box_ent, float)


def h_pose(sigma: np.ndarray, produced: np.ndarray, relevance: np.ndarray) -> np.ndarray:
    """Per-person terms of H_pose = sum_s r_s [D log(2 pi e) + sum_d 2 log sigma_d] over produced d."""
    sigma = np.asarray(sigma, float)
    produced = np.asarray(produced, bool)
    logs = np.where(produced, 2.0 * np.log(np.where(produced, sigma, 1.0)), 0.0)
    count = produced.sum(axis=-1)
    return np.asarray(relevance, float) * (count * LOG_2PI_E + logs.sum(axis=-1))


def gain_paper(
    box_ent: np.ndarray, sigma: np.ndarray, produced: np.ndarray, relevance: np.ndarray
) -> np.ndarray:
    """Per-person G2^pose = H_pre - H_pose, exactly as the paper writes it."""
    count = np.asarray(produced, bool).sum(axis=-1)
    return h_pre(count, box_ent, relevance) - h_pose(sigma, produced, relevance)


def held_variance(
    sigma_at_run: np.ndarray,
    box_var_growth: np.ndarray,
    drift_var: np.ndarray,
    reshape_var: np.ndarray | float = 0.0,
) -> np.ndarray:
    """(n, D) per-coordinate variance of the carried pose: the run's own sigma^2 plus the carry's
    (:func:`carry_variance`)."""
    sigma = np.asarray(sigma_at_run, float)
    return sigma * sigma + carry_variance(box_var_growth, drift_var, reshape_var)[:, None]


def status_drift_var(
    moving: dict[int, bool], ids: list[int], drift_moving: float, drift_still: float, age_s: np.ndarray
) -> np.ndarray:
    """(n,) the articulation drift's variance, per unit of box area, of the people ``ids`` over
    ``age_s`` seconds at the drift of each one's motion status (``moving``: track id -> moving on
    this frame; a person not in it counts as moving): ``drift^2 tau`` (docs/rewards.md)."""
    drift = np.array([drift_moving if moving.get(tid, True) else drift_still for tid in ids], dtype=float)
    return drift * drift * np.maximum(np.asarray(age_s, float), 0.0)


def carry_variance(
    box_var_growth: np.ndarray, drift_var: np.ndarray, reshape_var: np.ndarray | float = 0.0
) -> np.ndarray:
    """(n,) per-coordinate variance (px^2) the carry added to a pose since its run, shared by the
    person's keypoints: the box's positional variance gained since the run, articulation drift
    and the carry's reshape error (see :func:`reshape_variance`)."""
    return (
        np.maximum(np.asarray(box_var_growth, float), 0.0)
        + np.maximum(np.asarray(drift_var, float), 0.0)
        + np.maximum(np.asarray(reshape_var, float), 0.0)
    )


def reshape_variance(wh_now: np.ndarray, wh_at_run: np.ndarray, weight: float = 1.0 / 3.0) -> np.ndarray:
    """(n,) per-coordinate variance (px^2) of a carried pose's error from the box's change of size.

    The carry maps a keypoint at box-relative position u to u * size_now: exact when the body was
    rescaled, wrong by u * delta when the box grew or shrank by extent (a person walking in from the
    edge, turning, bending). Over u uniform in [0, 1] that error's mean square is delta^2 / 3 per
    axis; averaged over the two axes: ``weight * (dw^2 + dh^2) / 2`` with ``weight`` = 1/3."""
    d = np.asarray(wh_now, float) - np.asarray(wh_at_run, float)
    return weight * 0.5 * (d[..., 0] ** 2 + d[..., 1] ** 2)


def gain_heedful(
    held_var: np.ndarray,
    sigma_after: np.ndarray,
    box_ent: np.ndarray,
    produced: np.ndarray,
    relevance: np.ndarray,
) -> np.ndarray:
    """Per-person r_s sum_d max(0, min(H_held_d, H_box) - H_after_d).

    H_held_d = log(2 pi e) + log var_held_d (2-D isotropic Gaussian), capped by the uniform-in-box
    entropy H_box; H_after_d = log(2 pi e) + 2 log sigma_d is the paper's per-keypoint H_pose.
    """
    # log(2 pi e) is in both entropies: their difference is min(log var_held, H_box - log(2 pi e))
    # - 2 log sigma, computed in place on one (n, D) array
    held = np.log(np.maximum(np.asarray(held_var, float), 1e-300))
    np.minimum(held, (np.asarray(box_ent, float) - LOG_2PI_E)[:, None], out=held)
    held -= 2.0 * np.log(np.maximum(np.asarray(sigma_after, float), 1e-150))
    np.maximum(held, 0.0, out=held)
    held *= np.asarray(produced, bool)
    return np.asarray(relevance, float) * held.sum(axis=-1)
