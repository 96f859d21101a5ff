"""Frame differencing and colour-histogram change (paper III-A.1 and IV-A).

- ``luminance_diff``: Delta L = Y . |I_k - I_{k-1}| with Y = (0.299, 0.587, 0.114) (Eq. 1);
- ``change_ratio``: CR = share of pixels of a patch with Delta L > zeta (Eq. 2);
- ``chi_square``: the per-channel chi-square distance of normalised RGB histograms, averaged over
  the three channels (IV-A, "D_H"). We use the symmetric form 1/2 sum (p - q)^2 / (p + q), which
  lies in [0, 1] for normalised histograms, so one threshold holds for any image size.
"""

from __future__ import annotations

import cv2
import numpy as np

LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


_LUMA_ROW = LUMA.reshape(1, 3)


def luminance_diff(prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """(H, W) float32 grey difference of the absolute RGB difference of two uint8 frames (Eq. 1).

    In floating point, not OpenCV's 8-bit grey conversion: rounding Delta L to grey levels moves
    the threshold test by half a level, which was measured to cost heedful a detector activation
    on a shared clip (docs/scene-analysis.md)."""
    if prev.shape != cur.shape:
        raise ValueError(f"frames to difference differ in shape: {prev.shape} vs {cur.shape}")
    return _luma(cv2.absdiff(np.ascontiguousarray(cur), np.ascontiguousarray(prev)))


_NEIGHBOURS = np.ones((3, 3), np.uint8)


def registered_diff(seen: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """Delta L (Eq. 1) of ``cur`` against the warped previous frame ``seen``, forgiving a pixel of
    misregistration: each channel's difference is how far ``cur`` lies outside the range of
    ``seen``'s 3x3 neighbourhood (0 inside it). A warp by a fraction of a pixel blurs sharp edges;
    without this, a city's edges alone changed 3 % of the pixels of a compensated pan."""
    lo, hi = cv2.erode(seen, _NEIGHBOURS), cv2.dilate(seen, _NEIGHBOURS)
    return _luma(cv2.add(cv2.subtract(cur, hi), cv2.subtract(lo, cur)))  # one of the two is 0


def _luma(diff: np.ndarray) -> np.ndarray:
    """(H, W) float32 Y . |dRGB| of an (H, W, 3) uint8 absolute difference."""
    return cv2.transform(diff.astype(np.float32), _LUMA_ROW).reshape(diff.shape[:2])


def change_ratio(delta_l: np.ndarray, zeta: float, mask: np.ndarray | None = None) -> float:
    """CR: share of (masked) pixels whose luminance difference exceeds ``zeta`` (Eq. 2); 0 if empty."""
    above = delta_l > zeta
    if mask is None:
        return float(above.mean()) if above.size else 0.0
    count = int(mask.sum())
    return float(above[mask].sum() / count) if count else 0.0


def box_change_ratios(delta_l: np.ndarray, boxes: np.ndarray, zeta: float) -> np.ndarray:
    """CR of each ``xyxy`` box (in ``delta_l`` pixels), 0 for a box with no pixel in the frame."""
    return changed_box_ratios(delta_l > zeta, boxes)


def changed_box_ratios(above: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """:func:`box_change_ratios` from the thresholded (H, W) bool map ``above`` = Delta L > zeta."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if not len(boxes):
        return np.zeros(0)
    return corner_change_ratios(above, box_corners(boxes, *above.shape))


def box_corners(boxes: np.ndarray, h: int, w: int) -> np.ndarray:
    """(4, n) integer pixel bounds x1, y1, x2, y2 of (n, 4) ``xyxy`` boxes in an (h, w) image:
    the top-left corner floored, the bottom-right one ceiled, both clamped into the image (a
    negative end would index from the far side)."""
    corners = np.empty((4, len(boxes)))
    np.floor(boxes[:, :2].T, out=corners[:2])
    np.ceil(boxes[:, 2:].T, out=corners[2:])
    np.maximum(corners, 0.0, out=corners)
    np.minimum(corners, np.array([[w], [h], [w], [h]], float), out=corners)
    return corners.astype(np.intp)


SLICE_COUNT_MAX_BOXES = 6  # up to this many boxes, counting each slice beats an integral image


def corner_change_ratios(above: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """CR of each box given by :func:`box_corners` in the bool map ``above``: the changed share
    of its pixels, 0 for an empty box. A few boxes are counted on their slices; more, in O(1)
    each from an integral image (the same counts)."""
    x1, y1, x2, y2 = corners
    area = np.maximum(x2 - x1, 0) * np.maximum(y2 - y1, 0)  # an inverted box is empty
    if len(area) > SLICE_COUNT_MAX_BOXES:
        integral = cv2.integral(above.view(np.uint8))
        # the four corner sums of every box in one gather: (y2, x2) - (y1, x2) - (y2, x1) + (y1, x1)
        count = _CORNER_SIGNS @ integral[corners[_CORNER_ROWS], corners[_CORNER_COLS]]
    else:
        count = np.array(
            [np.count_nonzero(above[r1:r2, c1:c2]) for r1, r2, c1, c2 in zip(*corners[[1, 3, 0, 2]].tolist())]
        )
    return np.divide(count, area, out=np.zeros(len(area)), where=area > 0)


_CORNER_ROWS = np.array([3, 1, 3, 1])  # rows of box_corners: y2, y1, y2, y1
_CORNER_COLS = np.array([2, 2, 0, 0])  # x2, x2, x1, x1
_CORNER_SIGNS = np.array([1, -1, -1, 1])


def histograms(image: np.ndarray, bins: int = 32, mask: np.ndarray | None = None) -> np.ndarray:
    """(3, bins) per-channel histograms of a uint8 RGB image, each normalised to sum 1."""
    return histograms_u8(image, bins, None if mask is None else mask.astype(np.uint8))


def histograms_u8(image: np.ndarray, bins: int = 32, mask: np.ndarray | None = None) -> np.ndarray:
    """:func:`histograms` with ``mask`` already uint8 (or None), as OpenCV takes it."""
    return normalize_counts(histogram_counts(image, bins, mask))


def histogram_counts(image: np.ndarray, bins: int = 32, mask: np.ndarray | None = None) -> np.ndarray:
    """(3, bins) per-channel pixel counts (float64, exact integers) of a uint8 RGB image, under an
    optional uint8 ``mask``; counts of disjoint regions add and subtract exactly."""
    image = np.ascontiguousarray(image)
    mask = None if mask is None else np.ascontiguousarray(mask)
    return np.stack([cv2.calcHist([image], [c], mask, [bins], [0, 256])[:, 0] for c in range(3)]).astype(
        np.float64
    )


def normalize_counts(counts: np.ndarray) -> np.ndarray:
    """Each row of ``counts`` divided by its sum (a row summing to 0 stays 0)."""
    total = counts.sum(axis=1, keepdims=True)
    return np.divide(counts, total, out=np.zeros_like(counts), where=total > 0)


def chi_square(p: np.ndarray, q: np.ndarray) -> float:
    """D_H: mean over channels of 1/2 sum (p - q)^2 / (p + q), for (3, bins) normalised histograms."""
    s = p + q
    d = np.divide(np.square(p - q), s, out=np.zeros_like(s), where=s > 0)
    return float(0.5 * d.sum() / len(d))  # the mean over channels of each channel's sum
