"""Global camera motion between two frames: its one home (docs/scene-analysis.md, docs/tracking.md).

:func:`estimate_camera_motion` finds the similarity transform (rotation, uniform scale,
translation) that carries the previous frame's background onto the current one, as BoT-SORT's
sparse optical-flow GMC does (Aharon et al., 2022): Shi-Tomasi corners of the previous grey
image (``cv2.goodFeaturesToTrack``), followed into the current one by pyramidal Lucas-Kanade
(``cv2.calcOpticalFlowPyrLK``), and a RANSAC fit (``cv2.estimateAffinePartial2D``), so that the
people and objects that move on their own are outliers. It runs on the scene analysis's
downscaled copy and answers in its pixels; :func:`to_frame_pixels` converts.

The estimate is *trusted* only when enough corners agree (``min_inliers`` and ``min_inlier_share``
of those followed) and the agreeing corners are spread over the view (in ``min_quadrants`` of its
four quadrants): a scene cut, a blank wall, or a hand lifting a bottle in front of one (the
corners left are the hand's and the bottle's) leaves it ``None``, and nothing is compensated. A trusted estimate that moves no pixel by more than
``min_shift`` px is the identity (a still camera): also ``None``, so a static camera's analysis is
exactly the uncompensated one.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class CameraMotionParams:
    max_corners: int = 100
    quality: float = 0.01  # Shi-Tomasi quality level (share of the best corner's response)
    min_distance: float = 8.0  # px between corners (analysis pixels)
    ransac_px: float = 1.0  # RANSAC reprojection threshold (analysis pixels)
    min_inliers: int = 20
    min_inlier_share: float = 0.5
    min_shift: float = 0.25  # px (analysis pixels): below it the camera is taken as still
    min_quadrants: int = 3  # of the image's four quadrants that must hold agreeing corners

    def __post_init__(self) -> None:
        if self.max_corners < 3 or self.min_inliers < 3:
            raise ValueError(
                "CameraMotionParams: max_corners and min_inliers must be >= 3 (a similarity needs 2 points, RANSAC more)"
            )
        if not 1 <= self.min_quadrants <= 4:
            raise ValueError(f"CameraMotionParams.min_quadrants must be 1 to 4, got {self.min_quadrants}")
        for name in ("quality", "min_inlier_share"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"CameraMotionParams.{name} must be in (0, 1], got {getattr(self, name)}")
        for name in ("min_distance", "ransac_px", "min_shift"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"CameraMotionParams.{name} must be >= 0, got {getattr(self, name)}")


def estimate_camera_motion(
    prev_grey: np.ndarray,
    cur_grey: np.ndarray,
    params: CameraMotionParams | None = None,
    foreground: np.ndarray | None = None,
) -> np.ndarray | None:
    """The (2, 3) similarity mapping ``prev_grey``'s pixels to ``cur_grey``'s (``x' = A[:, :2] x +
    A[:, 2]``), or None when it is not trusted or is the identity (module docstring).
    ``foreground``: ``xyxy`` boxes (in these pixels) of what may move on its own in ``prev_grey``
    (the tracks): no corner is taken inside them, as BoT-SORT masks its detections, so that a
    large, strongly textured object moving alone is not taken for the camera."""
    p = params or CameraMotionParams()
    if prev_grey.shape != cur_grey.shape or prev_grey.ndim != 2:
        raise ValueError(
            f"camera motion needs two grey images of one size, got {prev_grey.shape} and {cur_grey.shape}"
        )
    mask = (
        None if foreground is None or not len(foreground) else _background_mask(prev_grey.shape, foreground)
    )
    corners = cv2.goodFeaturesToTrack(
        prev_grey,
        maxCorners=p.max_corners,
        qualityLevel=p.quality,
        minDistance=p.min_distance,
        blockSize=3,
        mask=mask,  # type: ignore[arg-type]
    )
    if corners is None or len(corners) < p.min_inliers:
        return None
    moved, status, _ = cv2.calcOpticalFlowPyrLK(
        prev_grey, cur_grey, corners, corners.copy(), winSize=(15, 15), maxLevel=2
    )  # (the fourth, nextPts, is an output)
    ok = status.reshape(-1) == 1
    if ok.sum() < p.min_inliers:
        return None
    matrix, inliers = cv2.estimateAffinePartial2D(
        corners[ok], moved[ok], method=cv2.RANSAC, ransacReprojThreshold=p.ransac_px
    )
    if matrix is None or inliers is None:
        return None
    count = int(inliers.sum())
    if count < p.min_inliers or count < p.min_inlier_share * int(ok.sum()):
        return None
    h, w = prev_grey.shape
    agree = corners[ok].reshape(-1, 2)[inliers.reshape(-1).astype(bool)]
    quadrants = {(int(x >= w / 2), int(y >= h / 2)) for x, y in agree.tolist()}
    if len(quadrants) < p.min_quadrants:  # one region moving (a hand, an object), not the view
        return None
    frame_corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], np.float64)
    shift = frame_corners @ matrix[:, :2].T + matrix[:, 2] - frame_corners
    if np.abs(shift).max() <= p.min_shift:
        return None
    return matrix.astype(np.float64)


def _background_mask(shape: tuple[int, ...], boxes: np.ndarray, margin: int = 2) -> np.ndarray:
    """uint8 mask of ``shape``: 255 outside the boxes (grown by ``margin`` px), 0 inside."""
    h, w = shape[:2]
    mask = np.full((h, w), 255, np.uint8)
    for x1, y1, x2, y2 in np.asarray(boxes, np.float64).reshape(-1, 4).tolist():
        r1, r2 = max(int(y1) - margin, 0), min(int(np.ceil(y2)) + margin, h)
        c1, c2 = max(int(x1) - margin, 0), min(int(np.ceil(x2)) + margin, w)
        if r2 > r1 and c2 > c1:
            mask[r1:r2, c1:c2] = 0
    return mask


def to_frame_pixels(matrix: np.ndarray, scale: float) -> np.ndarray:
    """A (2, 3) transform in analysis pixels (``scale`` analysis pixels per frame pixel) in frame
    pixels: the linear part is the same, the translation divided by ``scale``."""
    out = np.array(matrix, np.float64).reshape(2, 3)
    out[:, 2] /= scale
    return out


def compose(later: np.ndarray, earlier: np.ndarray) -> np.ndarray:
    """The (2, 3) transform applying ``earlier`` and then ``later``."""
    return np.hstack([later[:, :2] @ earlier[:, :2], (later[:, :2] @ earlier[:, 2] + later[:, 2])[:, None]])


class CameraMotion:
    """Keeps the previous grey analysis image; :meth:`step` gives each frame's motion from the
    previous one (or None: first frame, size change, not trusted, still)."""

    def __init__(self, params: CameraMotionParams | None = None) -> None:
        self.params = params or CameraMotionParams()
        self._prev: np.ndarray | None = None

    def step(
        self, small_rgb: np.ndarray, scale: float, foreground: np.ndarray | None = None
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(analysis-pixel matrix, frame-pixel matrix)`` of the motion from the previous call's
        image to ``small_rgb`` (the analysis copy, ``scale`` analysis pixels per frame pixel);
        ``foreground``: the previous image's boxes to leave out, in analysis pixels."""
        grey = cv2.cvtColor(np.ascontiguousarray(small_rgb), cv2.COLOR_RGB2GRAY)
        prev, self._prev = self._prev, grey
        if prev is None or prev.shape != grey.shape:
            return None, None
        matrix = estimate_camera_motion(prev, grey, self.params, foreground)
        if matrix is None:
            return None, None
        return matrix, to_frame_pixels(matrix, scale)
