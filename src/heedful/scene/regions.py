"""Region segmentation and motion status (paper III-A).

From the previous frame's tracks the frame is split into *human* regions (person boxes),
*object* regions (other boxes) and the *background* (everything else). Each track's patch is
*moving* iff its change ratio CR > epsilon (Eq. 3); the background's change ratio and its
colour-histogram distance feed the detector's hard trigger (IV-A).

The analysis runs on a copy downscaled to ``analysis_width`` pixels wide (default 320; boxes
are scaled alike), which keeps it near a millisecond per frame; see docs/scene-analysis.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from heedful.scene.change import box_change_ratios, change_ratio, chi_square, histograms, luminance_diff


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

    def _small(self, image: np.ndarray) -> tuple[np.ndarray, float]:
        width = self.params.analysis_width
        if not width or image.shape[1] <= width:
            return image, 1.0
        scale = width / image.shape[1]
        size = (width, max(1, round(image.shape[0] * scale)))
        return cv2.resize(image, size, interpolation=cv2.INTER_AREA), scale

    def analyze(self, image: np.ndarray, boxes: np.ndarray) -> SceneAnalysis:
        """Motion of each previous-frame box and background change, from ``I_{k-1}`` to ``I_k``."""
        p = self.params
        small, scale = self._small(image)
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4) * scale
        prev, self._prev = self._prev, small
        n = len(boxes)
        if prev is None or prev.shape != small.shape:
            return SceneAnalysis(True, np.zeros(n), np.zeros(n, bool), 1.0, 1.0, True, scale)
        delta = luminance_diff(prev, small)
        cr = box_change_ratios(delta, boxes, p.zeta)
        background = np.ones(delta.shape, dtype=bool)
        h, w = delta.shape
        for x1, y1, x2, y2 in boxes:
            # clamp both ends into the frame: a negative end would index from the far side
            r1, r2 = min(h, max(0, int(np.floor(y1)))), min(h, max(0, int(np.ceil(y2))))
            c1, c2 = min(w, max(0, int(np.floor(x1)))), min(w, max(0, int(np.ceil(x2))))
            background[r1:r2, c1:c2] = False
        if not background.any():  # boxes cover the frame: judge the whole frame instead
            background[:] = True
        bg_cr = change_ratio(delta, p.zeta, background)
        bg_hist = chi_square(
            histograms(prev, p.hist_bins, background), histograms(small, p.hist_bins, background)
        )
        changed = bg_cr > p.bg_change_ratio and bg_hist > p.bg_hist_distance
        return SceneAnalysis(False, cr, cr > p.epsilon, bg_cr, bg_hist, changed, scale)
