"""Region segmentation and motion status (paper III-A).

From the previous frame's tracks the frame is split into *human* regions (person boxes),
*object* regions (other boxes) and the *background* (everything else). Each track's patch is
*moving* iff its change ratio CR > epsilon (Eq. 3); the background's change ratio and its
colour-histogram distance feed the detector's hard trigger (IV-A).

The analysis runs on a copy downscaled to ``analysis_width`` pixels wide (default 320; boxes
are scaled alike), which keeps it near a millisecond per frame; see docs/scene-analysis.md.

Camera motion (``camera_motion``, scene/camera.py) is compensated before differencing: the
previous copy is warped by the estimated motion onto the current one, and the pixels that came
into view are neither changed nor counted. The colour histograms stay those of the unwarped
frames: a histogram does not move with the camera (why the paper ANDs it with the change ratio),
and the warp's interpolation would blur one of the two. The estimate is the analysis's ``camera`` (frame
pixels), which the pipeline feeds to the tracker (docs/tracking.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from heedful.scene.camera import CameraMotion
from heedful.scene.change import (
    box_corners,
    chi_square,
    corner_change_ratios,
    histogram_counts,
    luminance_diff,
    normalize_counts,
    registered_diff,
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
    # background histograms count every hist_stride-th pixel of the analysis copy in each direction
    # (a colour distribution needs far fewer pixels than the per-patch change ratios do)
    hist_stride: int = 2
    # skip the histograms when the background change ratio alone rules the trigger out (bg_hist None)
    lazy_hist: bool = True
    # compensate global camera motion (scene/camera.py): the previous frame is warped onto this one
    # before differencing, so that a pan or a tilt alone changes nothing
    camera_motion: bool = True
    # a scene cut: the background changed almost wholly (docs/scene-analysis.md: on street-cuts
    # the cuts reach change ratio 0.58-0.87 and histogram distance 0.10-0.55, other frames at most
    # 0.31 / 0.02); every carried track is wrong after one, so it is a hard trigger in heedful's policy
    cut_change_ratio: float = 0.5
    cut_hist_distance: float = 0.05

    def __post_init__(self) -> None:
        if not 0 <= self.zeta <= 255:
            raise ValueError(f"SceneParams.zeta must be in [0, 255], got {self.zeta}")
        for name in (
            "epsilon",
            "bg_change_ratio",
            "bg_hist_distance",
            "cut_change_ratio",
            "cut_hist_distance",
        ):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise ValueError(f"SceneParams.{name} must be in [0, 1], got {value}")
        if not 2 <= self.hist_bins <= 256:
            raise ValueError(f"SceneParams.hist_bins must be in [2, 256], got {self.hist_bins}")
        if self.analysis_width < 0:
            raise ValueError(f"SceneParams.analysis_width must be >= 0, got {self.analysis_width}")
        if not 1 <= self.hist_stride <= 16:
            raise ValueError(f"SceneParams.hist_stride must be in [1, 16], got {self.hist_stride}")


@dataclass
class SceneAnalysis:
    """What scene analysis found on one frame."""

    first: bool  # no previous frame (or its size changed): everything is new
    patch_cr: np.ndarray  # (n,) change ratio of each track's patch
    moving: np.ndarray  # (n,) bool motion status s^i
    bg_cr: float  # change ratio over the background mask
    bg_hist: float | None  # chi-square histogram distance over the background (None: not needed)
    bg_changed: bool  # both above their thresholds: G1 for the detector
    scale: float  # analysis pixels per frame pixel
    # (2, 3) camera motion from the previous frame to this one, frame pixels (None: still or unknown)
    camera: np.ndarray | None = None
    cut: bool = False  # a scene cut (SceneParams.cut_change_ratio and cut_hist_distance)


class SceneAnalyzer:
    """Keeps the previous (downscaled) frame; call :meth:`analyze` once per frame."""

    def __init__(self, params: SceneParams | None = None) -> None:
        self.params = params or SceneParams()
        self._prev: np.ndarray | None = None
        self._prev_counts: np.ndarray | None = None  # ``_prev``'s unmasked counts (stride grid)
        self._camera = CameraMotion() if self.params.camera_motion else None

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
        motion, camera = self._camera.step(small, scale, boxes) if self._camera is not None else (None, None)
        if prev is None or prev.shape != small.shape:
            return SceneAnalysis(True, np.zeros(n), np.zeros(n, bool), 1.0, 1.0, True, scale)
        valid: np.ndarray | None = None  # pixels the warped previous frame covers
        seen = prev  # the previous frame where the camera looks now (module docstring)
        if motion is not None:
            size = (small.shape[1], small.shape[0])
            seen = cv2.warpAffine(prev, motion, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            ones = np.ones(small.shape[:2], np.uint8)
            valid = cv2.warpAffine(ones, motion, size, flags=cv2.INTER_NEAREST).astype(bool)  # 0 outside
        delta = luminance_diff(seen, small) if motion is None else registered_diff(seen, small)
        above = delta > p.zeta  # changed pixels, thresholded once for the patches and the background
        if valid is not None:
            above &= valid  # what came into view is not a change
        h, w = above.shape
        # each box's change ratio by counting its slice (Eq. 2); the foreground (the union of the
        # boxes) is painted only inside its bounding rectangle, so that the background's change
        # ratio is the frame's changed pixels less the foreground's, without a full-frame mask
        cr = np.zeros(n)
        top, bottom, left, right = h, 0, w, 0  # bounding rectangle of the boxes (the foreground)
        inside: list[tuple[int, int, int, int]] = []
        if n:
            corners = box_corners(boxes, h, w)
            cr = corner_change_ratios(above, corners)
            x1, y1, x2, y2 = corners.tolist()
            inside = [(r1, r2, c1, c2) for r1, r2, c1, c2 in zip(y1, y2, x1, x2) if r2 > r1 and c2 > c1]
            if inside:
                r1s, r2s, c1s, c2s = zip(*inside)
                top, bottom, left, right = min(r1s), max(r2s), min(c1s), max(c2s)
        fg = np.zeros((max(bottom - top, 0), max(right - left, 0)), dtype=bool)  # rectangle-local
        for r1, r2, c1, c2 in inside:
            fg[r1 - top : r2 - top, c1 - left : c2 - left] = True
        fg_count = np.count_nonzero(fg)
        whole = not inside or fg_count == h * w  # no box, or boxes cover the frame
        changed_px = np.count_nonzero(above)
        unseen = 0 if valid is None else h * w - np.count_nonzero(valid)  # came into view: not counted
        if whole:
            bg_cr = changed_px / max(h * w - unseen, 1)
        else:
            fg_changed = np.count_nonzero(above[top:bottom, left:right] & fg)
            if unseen:
                unseen -= np.count_nonzero(~valid[top:bottom, left:right] & fg)  # type: ignore[index]
            bg_cr = (changed_px - fg_changed) / max(h * w - fg_count - unseen, 1)
        bg_cr = float(bg_cr)
        if p.lazy_hist and bg_cr <= p.bg_change_ratio:
            # the trigger is an AND: with this change ratio no histogram distance can fire it
            return SceneAnalysis(False, cr, cr > p.epsilon, bg_cr, None, False, scale, camera)
        bins, stride = p.hist_bins, p.hist_stride
        sub, prev_sub = _subsample(small, stride), _subsample(prev, stride)
        if whole:  # the whole frame is background
            prev_bg = histogram_counts(prev_sub, bins) if prev_counts is None else prev_counts
            cur_bg = self._prev_counts = histogram_counts(sub, bins)
        elif (bottom - top) * (right - left) <= FOREGROUND_SUBTRACT_MAX * h * w:
            # background counts = whole-frame counts - counts of the (small) foreground rectangle,
            # exactly (integer counts); the whole-frame counts of this frame serve the next one.
            # On the subsampled grid, row r is pixel row r * stride: the rectangle's rows are
            # ceil(top / stride) .. ceil(bottom / stride)
            prev_counts = histogram_counts(prev_sub, bins) if prev_counts is None else prev_counts
            cur_counts = self._prev_counts = histogram_counts(sub, bins)
            sh, sw = sub.shape[:2]
            t0, b0 = min(-(-top // stride), sh), min(-(-bottom // stride), sh)
            l0, r0 = min(-(-left // stride), sw), min(-(-right // stride), sw)
            prev_bg, cur_bg = prev_counts, cur_counts
            if b0 > t0 and r0 > l0:
                fg_grid = fg[t0 * stride - top :: stride, l0 * stride - left :: stride][: b0 - t0, : r0 - l0]
                mask = np.ascontiguousarray(fg_grid).view(np.uint8)
                prev_bg = prev_counts - histogram_counts(prev_sub[t0:b0, l0:r0], bins, mask)
                cur_bg = cur_counts - histogram_counts(sub[t0:b0, l0:r0], bins, mask)
        else:
            background = np.ones((h, w), dtype=bool)
            background[top:bottom, left:right] = ~fg
            mask = _subsample(background.view(np.uint8), stride)
            prev_bg = histogram_counts(prev_sub, bins, mask)
            cur_bg = histogram_counts(sub, bins, mask)
        bg_hist = chi_square(normalize_counts(prev_bg), normalize_counts(cur_bg))
        changed = bg_cr > p.bg_change_ratio and bg_hist > p.bg_hist_distance
        cut = bg_cr > p.cut_change_ratio and bg_hist > p.cut_hist_distance
        return SceneAnalysis(False, cr, cr > p.epsilon, bg_cr, bg_hist, changed, scale, camera, cut)


def _subsample(image: np.ndarray, stride: int) -> np.ndarray:
    """Every ``stride``-th pixel of ``image`` in each direction (``image[::s, ::s]`` of its
    stride-multiple part), contiguous; nearest-neighbour resizing by an exact factor does this
    several times faster than numpy's strided copy."""
    if stride == 1:
        return image
    h, w = image.shape[0] // stride, image.shape[1] // stride
    if not h or not w:
        return image[:1, :1].copy()
    return cv2.resize(image[: h * stride, : w * stride], (w, h), interpolation=cv2.INTER_NEAREST)
