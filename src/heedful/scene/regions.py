"""Region segmentation and motion status (paper III-A).

From the previous frame's tracks the frame is split into *human* regions (person boxes),
*object* regions (other boxes) and the *background* (everything else). Each track's patch is
*moving* iff its change ratio CR > epsilon (Eq. 3); the background's change ratio and its
colour-histogram distance feed the detector's hard trigger (IV-A).

The analysis runs on a copy downscaled to ``analysis_width`` pixels wide (default 320; boxes
are scaled alike), which keeps it near a millisecond per frame; see docs/scene-analysis.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from heedful.scene.change import (
    changed_box_ratios,
    chi_square,
    histogram_counts,
    luminance_diff,
    normalize_counts,
)

# Above this share of the frame, the foreground's bounding rectangle is not worth subtracting:
# the background histograms are counted under the mask directly.
FOREGROUND_SUBTRACT_MAX = 0.6


@dataclass(frozen=True)
class SceneParams:
    zeta: float = 25.0  # luminance difference (0-255) above which a pixel has changed (Eq. 2)
    epsilon: float = 0.05  # patch change ratio above which a patch is moving (Eq. 3)
    bg_change_ratio: float = 0.01  # background CR threshold of the detector's hard trigger
    bg_hist_distance: float = 0.002  # background chi-square threshold of the hard trigger
    hist_bins: int = 32
    analysis_width: int = 320  # px; 0 analyses at full resolution

    def __post_init__(self) -> None:
        if not 0 <= self.zeta <= 255:
            raise ValueError(f"SceneParams.zeta must be in [0, 255], got {self.zeta}")
        for name in ("epsilon", "bg_change_ratio", "bg_hist_distance"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise ValueError(f"SceneParams.{name} must be in [0, 1], got {value}")
        if not 2 <= self.hist_bins <= 256:
            raise ValueError(f"SceneParams.hist_bins must be in [2, 256], got {self.hist_bins}")
        if self.analysis_width < 0:
            raise ValueError(f"SceneParams.analysis_width must be >= 0, got {self.analysis_width}")


@dataclass
class SceneAnalysis:
    """What scene analysis found on one frame."""

    first: bool  # no previous frame (or its size changed): everything is new
    patch_cr: np.ndarray  # (n,) change ratio of each track's patch
    moving: np.ndarray  # (n,) bool motion status s^i
    bg_cr: float  # change ratio over the background mask
    bg_hist: float  # chi-square histogram distance over the background mask
    bg_changed: bool  # both above their thresholds: G1 for the detector
    scale: float  # analysis pixels per frame pixel


class SceneAnalyzer:
    """Keeps the previous (downscaled) frame; call :meth:`analyze` once per frame."""

    def __init__(self, params: SceneParams | None = None) -> None:
        self.params = params or SceneParams()
        self._prev: np.ndarray | None = None
        self._prev_counts: np.ndarray | None = None  # unmasked histogram counts of ``_prev``, if known

    def _small(self, image: np.ndarray) -> tuple[np.ndarray, float]:
        width = self.params.analysis_width
        if not width or image.shape[1] <= width:
            return image, 1.0
        scale = width / image.shape[1]
        size = (width, max(1, round(image.shape[0] * scale)))
        # halving by area averaging is fast; an arbitrary INTER_AREA factor costs 10 ms at 1080p
        small = image
        while small.shape[1] >= 2 * width:
            small = cv2.resize(
                small, (small.shape[1] // 2, small.shape[0] // 2), interpolation=cv2.INTER_AREA
            )
        if small.shape[1] != width:
            small = cv2.resize(small, size, interpolation=cv2.INTER_LINEAR)
        return small, scale

    def analyze(self, image: np.ndarray, boxes: np.ndarray) -> SceneAnalysis:
        """Motion of each previous-frame box and background change, from ``I_{k-1}`` to ``I_k``."""
        p = self.params
        small, scale = self._small(image)
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4) * scale
        prev, self._prev = self._prev, small
        prev_counts, self._prev_counts = self._prev_counts, None
        n = len(boxes)
        if prev is None or prev.shape != small.shape:
            return SceneAnalysis(True, np.zeros(n), np.zeros(n, bool), 1.0, 1.0, True, scale)
        delta = luminance_diff(prev, small)
        above = delta > p.zeta  # changed pixels, thresholded once for the patches and the background
        cr = changed_box_ratios(above, boxes)
        background = np.ones(delta.shape, dtype=bool)
        h, w = delta.shape
        top, bottom, left, right = h, 0, w, 0  # bounding rectangle of the boxes (the foreground)
        for x1, y1, x2, y2 in boxes.tolist():
            # clamp both ends into the frame: a negative end would index from the far side
            r1, r2 = min(h, max(0, math.floor(y1))), min(h, max(0, math.ceil(y2)))
            c1, c2 = min(w, max(0, math.floor(x1))), min(w, max(0, math.ceil(x2)))
            if r2 > r1 and c2 > c1:
                background[r1:r2, c1:c2] = False
                top, bottom, left, right = min(top, r1), max(bottom, r2), min(left, c1), max(right, c2)
        if bottom <= top or not background.any():  # no box, or boxes cover the frame: whole frame
            background[:] = True
            prev_counts = histogram_counts(prev, p.hist_bins) if prev_counts is None else prev_counts
            cur_counts = histogram_counts(small, p.hist_bins)
            self._prev_counts = cur_counts
            prev_bg, cur_bg = prev_counts, cur_counts
        elif (bottom - top) * (right - left) <= FOREGROUND_SUBTRACT_MAX * h * w:
            # background counts = whole-frame counts - counts of the (small) foreground rectangle,
            # exactly (integer counts); the whole-frame counts of this frame serve the next one
            prev_counts = histogram_counts(prev, p.hist_bins) if prev_counts is None else prev_counts
            cur_counts = histogram_counts(small, p.hist_bins)
            self._prev_counts = cur_counts
            fg = np.logical_not(background[top:bottom, left:right]).view(np.uint8)
            prev_bg = prev_counts - histogram_counts(prev[top:bottom, left:right], p.hist_bins, fg)
            cur_bg = cur_counts - histogram_counts(small[top:bottom, left:right], p.hist_bins, fg)
        else:
            mask = background.view(np.uint8)
            prev_bg = histogram_counts(prev, p.hist_bins, mask)
            cur_bg = histogram_counts(small, p.hist_bins, mask)
        count = np.count_nonzero(background)
        bg_cr = float(np.count_nonzero(above & background) / count)
        bg_hist = chi_square(normalize_counts(prev_bg), normalize_counts(cur_bg))
        changed = bg_cr > p.bg_change_ratio and bg_hist > p.bg_hist_distance
        return SceneAnalysis(False, cr, cr > p.epsilon, bg_cr, bg_hist, changed, scale)
