"""Information gain of running the object detector (paper IV-A), in nats.

All functions are pure; they take the Kalman prior projected into measurement space
(``hph`` = H P_prior H^T, (n, 4, 4)), the detector's measurement noise ``r`` (n, 4, 4) and each
track's relevance, and return one gain per track so that per-target selection can use them.
Diagonal ``hph`` and ``r`` (the filter's, kalman.py) may be given as their (n, 4) diagonals.

- ``gain_paper``: the paper's G2 (IV-A): 1/2 r log(det(H P H^T) / det(R)); it can be negative
  right after an update, when the prior is tighter than one measurement.
- ``gain_mutual_information`` (heedful's default): the Gaussian mutual information between the
  state and one detection, 1/2 log det(H P H^T + R) - 1/2 log det(R) = 1/2 log det(I + R^-1 HPH^T),
  which is never negative and is what a measurement can actually teach.
- ``discovery_gain``: the expected information of finding objects that entered unseen: the
  expected number of arrivals since the detector last ran (a rate integrated over time, raised by
  sub-threshold background change, :func:`arrival_rate`) times the information of one new box,
  so an empty scene is re-checked at a rate set by the detector's cost (docs/rewards.md).
"""

from __future__ import annotations

import numpy as np


def _logdet(m: np.ndarray) -> np.ndarray:
    return np.linalg.slogdet(m)[1]


def _batch_logdet(m: np.ndarray) -> np.ndarray:
    """log det of (n, 4, 4) matrices, or of diagonal ones given as their (n, 4) diagonals."""
    return np.log(m).sum(axis=1) if m.ndim == 2 else _logdet(m)


def gain_paper(hph: np.ndarray, r: np.ndarray, relevance: np.ndarray) -> np.ndarray:
    """Per-track terms of G2^yolo = sum_p 1/2 r_p log(det(H P_p H^T) / det(R)) (paper IV-A)."""
    if not len(hph):
        return np.zeros(0)
    return 0.5 * np.asarray(relevance, float) * (_batch_logdet(hph) - _batch_logdet(r))


def gain_mutual_information(hph: np.ndarray, r: np.ndarray, relevance: np.ndarray) -> np.ndarray:
    """Per-track r_p [1/2 log det(H P H^T + R) - 1/2 log det(R)] >= 0."""
    if not len(hph):
        return np.zeros(0)
    if hph.ndim == 2:  # diagonals: det(I + R^-1 H P H^T) is the product of 1 + hph / r
        gain = 0.5 * np.log1p(hph / r).sum(axis=1)
    else:
        gain = 0.5 * (_logdet(hph + r) - _logdet(r))
    return np.asarray(relevance, float) * np.maximum(gain, 0.0)


def new_object_information(image_w: float, image_h: float, r_typical: np.ndarray) -> float:
    """Nats gained by detecting one new object: entropy of a box uniform over the image
    (cx in [0, W], cy in [0, H], w in [0, W], h in [0, H]: 2 ln(W H)) minus the entropy of one
    detection, 1/2 ln((2 pi e)^4 det R) with R of a typical box."""
    uniform = 2.0 * np.log(max(image_w, 1.0) * max(image_h, 1.0))
    measured = 0.5 * (4 * np.log(2 * np.pi * np.e) + float(_logdet(r_typical)))
    return max(uniform - measured, 0.0)


def arrival_rate(bg_cr: float, base_hz: float, change_hz: float, reference_cr: float) -> float:
    """Rate (per second) at which unseen objects are expected to enter: a prior ``base_hz`` plus
    ``change_hz`` times (CR_bg / CR_ref)^2 clipped to 1, where CR_bg is the background change ratio.
    The square keeps compression noise (CR ~ 0.001) from counting while a person or object moving
    on the background (CR of a few per cent) raises the rate to ``change_hz`` within a frame."""
    level = min(max(bg_cr, 0.0) / reference_cr, 1.0) if reference_cr > 0 else 0.0
    return float(base_hz + change_hz * level**2)


def discovery_gain(expected_arrivals: float, information: float, relevance_prior: float) -> float:
    """Expected gain of the discovery term: E[N_new] * I_new * r_prior, where E[N_new] is the
    arrival rate integrated over the time since the detector last ran (so it grows without bound
    and an empty scene is re-checked at a period set by the detector's priced cost)."""
    return float(max(expected_arrivals, 0.0) * information * relevance_prior)
