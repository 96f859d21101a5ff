"""Information gain of running the object detector (paper IV-A), in nats.

All functions are pure; they take the Kalman prior projected into measurement space
(``hph`` = H P_prior H^T, (n, 4, 4)), the detector's measurement noise ``r`` (n, 4, 4) and each
track's relevance, and return one gain per track so that per-target selection can use them.

- ``gain_paper``: the paper's G2 (IV-A): 1/2 r log(det(H P H^T) / det(R)); it can be negative
  right after an update, when the prior is tighter than one measurement.
- ``gain_mutual_information`` (heedful's default): the Gaussian mutual information between the
  state and one detection, 1/2 log det(H P H^T + R) - 1/2 log det(R) = 1/2 log det(I + R^-1 HPH^T),
  which is never negative and is what a measurement can actually teach.
- ``discovery_gain``: the information of finding an object that entered unseen; it grows with
  the time since the detector last ran and with sub-threshold background change, so an empty
  scene is re-checked at a rate set by the detector's cost (docs/rewards.md).
"""

from __future__ import annotations

import numpy as np


def _logdet(m: np.ndarray) -> np.ndarray:
    return np.linalg.slogdet(m)[1]


def gain_paper(hph: np.ndarray, r: np.ndarray, relevance: np.ndarray) -> np.ndarray:
    """Per-track terms of G2^yolo = sum_p 1/2 r_p log(det(H P_p H^T) / det(R)) (paper IV-A)."""
    if not len(hph):
        return np.zeros(0)
    return 0.5 * np.asarray(relevance, float) * (_logdet(hph) - _logdet(r))


def gain_mutual_information(hph: np.ndarray, r: np.ndarray, relevance: np.ndarray) -> np.ndarray:
    """Per-track r_p [1/2 log det(H P H^T + R) - 1/2 log det(R)] >= 0."""
    if not len(hph):
        return np.zeros(0)
    gain = 0.5 * (_logdet(hph + r) - _logdet(r))
    return np.asarray(relevance, float) * np.maximum(gain, 0.0)


def new_object_information(image_w: float, image_h: float, r_typical: np.ndarray) -> float:
    """Nats gained by detecting one new object: entropy of a box uniform over the image
    (cx in [0, W], cy in [0, H], w in [0, W], h in [0, H]: 2 ln(W H)) minus the entropy of one
    detection, 1/2 ln((2 pi e)^4 det R) with R of a typical box."""
    uniform = 2.0 * np.log(max(image_w, 1.0) * max(image_h, 1.0))
    measured = 0.5 * (4 * np.log(2 * np.pi * np.e) + float(_logdet(r_typical)))
    return max(uniform - measured, 0.0)


def discovery_probability(
    since_run_s: float, bg_cr: float, bg_cr_threshold: float, rate_hz: float, change_boost: float
) -> float:
    """Chance that an object entered unseen during ``since_run_s`` seconds: a Poisson arrival
    rate ``rate_hz`` raised by up to ``1 + change_boost`` as the background change ratio nears
    the hard-trigger threshold: p = 1 - exp(-rate * (1 + boost * min(CR / CR_thr, 1)) * tau)."""
    level = min(bg_cr / bg_cr_threshold, 1.0) if bg_cr_threshold > 0 else 0.0
    rate = rate_hz * (1.0 + change_boost * level)
    if not rate > 0:  # no arrivals: p = 0 even for tau = inf (0 * inf would be NaN)
        return 0.0
    return float(1.0 - np.exp(-rate * max(since_run_s, 0.0)))


def discovery_gain(probability: float, information: float, relevance_prior: float) -> float:
    """Expected gain of the discovery term: p * I_new * r_prior."""
    return float(probability * information * relevance_prior)
