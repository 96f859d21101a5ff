"""A cheap appearance cue for re-identification: colour histograms of the detection crops.

The tracker's motion model loses people who are occluded, stop or turn while the detector sleeps;
when one comes back, IoU with the predicted box is all that links the detection to the old track.
A colour signature of the box tells a returning person from a newcomer at almost no cost (no
network: the issue's "colour histogram or similar"): each box's inner part (the middle 60 % of its
width and 80 % of its height, to keep the background out) is resized to ``CROP`` pixels, split
into an upper and a lower half (clothes above and below the waist), and each half's HSV histogram
(``BINS`` hue x saturation x value bins, OpenCV's ``calcHist``) is normalised; the signature is the
two halves' square-rooted histograms, each of unit L1 mass before the root, so that the dot
product of two signatures is the mean of the halves' Bhattacharyya coefficients and
:func:`distance` (1 minus it) lies in [0, 1].
"""

from __future__ import annotations

import cv2
import numpy as np

BINS = (8, 4, 4)  # hue, saturation, value
CROP = (16, 32)  # (w, h) px of the resized inner box
DIM = 2 * int(np.prod(BINS))
_RANGES = [0, 180, 0, 256, 0, 256]


def signatures(image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(n, DIM) float32 signatures of ``xyxy`` ``boxes`` in the RGB ``image``; a box with no pixel
    inside the image gets the zero vector (:func:`distance` 1 to everything)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    out = np.zeros((len(boxes), DIM), np.float32)
    if not len(boxes):
        return out
    h, w = image.shape[:2]
    x1, y1, x2, y2 = boxes.T
    bw, bh = x2 - x1, y2 - y1
    ix1 = np.clip(np.floor(x1 + 0.2 * bw), 0, w).astype(int)
    ix2 = np.clip(np.ceil(x2 - 0.2 * bw), 0, w).astype(int)
    iy1 = np.clip(np.floor(y1 + 0.1 * bh), 0, h).astype(int)
    iy2 = np.clip(np.ceil(y2 - 0.1 * bh), 0, h).astype(int)
    half = CROP[1] // 2
    for i in range(len(boxes)):
        if ix2[i] - ix1[i] < 2 or iy2[i] - iy1[i] < 2:
            continue
        crop = cv2.resize(image[iy1[i] : iy2[i], ix1[i] : ix2[i]], CROP, interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(np.ascontiguousarray(crop), cv2.COLOR_RGB2HSV)
        parts = []
        for part in (hsv[:half], hsv[half:]):
            hist = cv2.calcHist([np.ascontiguousarray(part)], [0, 1, 2], None, list(BINS), _RANGES).reshape(
                -1
            )
            parts.append(np.sqrt(hist / max(float(hist.sum()), 1.0)))
        out[i] = np.concatenate(parts) / np.sqrt(2.0)
    return out


def distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) appearance distances in [0, 1] between signature rows of ``a`` and ``b``: 1 minus
    the mean Bhattacharyya coefficient of the two halves (0: the same colours)."""
    a = np.asarray(a, np.float32).reshape(-1, DIM)
    b = np.asarray(b, np.float32).reshape(-1, DIM)
    return np.clip(1.0 - a @ b.T, 0.0, 1.0).astype(np.float64)


def blend(old: np.ndarray, new: np.ndarray, momentum: float, fresh: np.ndarray) -> np.ndarray:
    """A track's signature after a match: ``momentum * old + (1 - momentum) * new``, renormalised
    (DeepSORT / BoT-SORT keep an exponential moving average of their embeddings alike); ``fresh``
    rows (no signature yet) take ``new``."""
    mixed = momentum * np.asarray(old, np.float32) + (1.0 - momentum) * np.asarray(new, np.float32)
    norm = np.linalg.norm(mixed, axis=1, keepdims=True)
    mixed = np.where(norm > 0, mixed / np.maximum(norm, 1e-12), mixed)
    return np.where(np.asarray(fresh, bool)[:, None], new, mixed).astype(np.float32)
