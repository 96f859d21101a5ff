"""Boxes carried by optical flow between detector runs (docs/tracking.md, "Carried by flow").

While the detector sleeps, a constant-velocity prediction is all that moves a track, and people
do not walk at constant velocity: on the development clip at 7 FPS, with the detector on every
third frame, 8 % of the carried boxes had drifted below IoU 0.5 of their detection when it came.
What MediaPipe's box tracking and DeepStream's NvDCF tracker do between inference runs is
measure each box's motion on the image itself; heedful does it with OpenCV's pyramidal
Lucas-Kanade flow, and fuses what it measures into the Kalman filter as a measurement of the box
centre, so that the filter's velocity learns from it and its covariance (and with it the
detector's value) says how well the box is held:

- per box, corners (``cv2.goodFeaturesToTrack``) inside its inner part (the middle 70 % of its
  width, 80 % of its height: less background) on the previous frame, tracked into this frame and
  back again; a point whose round trip misses by more than ``fb_error`` px is dropped (Kalal et
  al.'s forward-backward check, as MedianFlow does);
- each box is worked on at a size of at most ``work_height`` px (a crop around it, resized), so
  that a box costs about the same whatever the frame's resolution;
- the measurement (``min_points`` kept at least) is the box's scale change, MedianFlow's median
  ratio of the points' pairwise separations after and before, per axis (a person squatting
  shrinks in height, not in width; pairs at least a tenth of the box apart on the axis; without it a size rate the filter learned from two detections would stretch a
  carried box for as long as the detector sleeps), and the centre's move, the median of the
  points' moves once that scaling about the centre is taken out; the variances are the points'
  own spread (their median absolute deviation: where the points disagree, a body's parts moving
  apart, a box's move is ambiguous however many points there are) plus a floor of ``noise_floor`` box heights (a share of
  the size for the scale) per square root of the step's seconds (the flow of a body is not one
  displacement: limbs swing around the torso, more the longer the step);
- a box's points are never taken where their Lucas-Kanade window reaches into another track's
  box: there they may lie on the other
  person, and a flow that follows the occluder carries both tracks onto one body (measured:
  identity switches rose with flow on overlapping boxes). Until 2026-12-24 a box overlapping
  another's by IoU 0.05 was not measured at all, a third of the boxes on the dev clip's crowd;
  measured on its own part instead, heedful's MOTA under its schedule there rose 0.523 -> 0.547
  (docs/tracking.md). ``occlusion_iou`` still leaves out boxes overlapping another that much (1,
  the default: none).

Chosen on the development split's labelled clip (PETS09-S2L1, 7 FPS): the floor at 0.5 %, 1 %,
2 % and 5 % of the height a step (with and without a share of the displacement), gating at IoU
0, 0.05 and 1 (docs/tracking.md gives the figures); the floor is written per square root of a
second so that a 30 FPS stream's steps are not drowned by a 7 FPS one's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from heedful.types import box_iou

_LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)


@dataclass(frozen=True)
class FlowParams:
    """How boxes are carried by flow (module docstring); ``enabled`` False: by the motion model only."""

    enabled: bool = True
    work_height: float = 96.0  # px: each box's crop is resized so the box is at most this tall
    margin: float = 0.5  # the crop around a box: this share of its size on every side
    max_points: int = 30
    min_points: int = 5
    fb_error: float = 1.0  # px at the working size: forward-backward round trip
    # the measurement's standard deviation at least this many box heights per sqrt(second) of
    # the step (a body's parts move about its centre as a random walk: 0.05 heights at 7 FPS)
    noise_floor: float = 0.13
    occlusion_iou: float = 1.0  # boxes overlapping another this much are not measured (1: none)
    window: int = 15  # px: Lucas-Kanade window (three pyramid levels)

    def __post_init__(self) -> None:
        for name in ("work_height", "margin", "fb_error", "noise_floor"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"FlowParams.{name} must be a positive finite number, got {value}")
        if not 0 <= self.occlusion_iou <= 1:
            raise ValueError(f"FlowParams.occlusion_iou must be in [0, 1], got {self.occlusion_iou}")
        if not 1 <= self.min_points <= self.max_points:
            raise ValueError(
                f"FlowParams needs 1 <= min_points <= max_points, got {self.min_points}, {self.max_points}"
            )
        if self.window < 3 or self.window % 2 == 0:
            raise ValueError(f"FlowParams.window must be an odd number of px >= 3, got {self.window}")


@dataclass
class FlowMeasurement:
    """Per box: the centre's displacement (n, 2) px from the previous frame to this one and its
    variance per coordinate (n,) px^2, the box's scale change per axis (n, 2) (MedianFlow's, per
    axis: the median ratio of the points' pairwise separations after and before) and its
    variance (n, 2), and whether it was measured (n,) (the rest are NaN)."""

    shift: np.ndarray
    var: np.ndarray
    scale: np.ndarray
    scale_var: np.ndarray
    ok: np.ndarray
    tried: int  # boxes worked on (what the flow cost: a box gated out costs nothing)

    def take(self, rows: np.ndarray) -> FlowMeasurement:
        """The measurement of the boxes at ``rows`` only (``tried`` counts those measured)."""
        rows = np.asarray(rows, np.int64).reshape(-1)
        return FlowMeasurement(
            self.shift[rows], self.var[rows], self.scale[rows], self.scale_var[rows], self.ok[rows],
            int(self.ok[rows].sum()),
        )  # fmt: skip

    def boxes(self, before: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the measured boxes are now, as the filter's ``(cx, cy, w, h)`` (k, 4), and the
        variances of those four (k, 4) px^2, for the boxes ``before`` (n, 4) ``xyxy`` at ``ok``."""
        b = np.asarray(before, np.float64).reshape(-1, 4)[self.ok]
        wh = b[:, 2:] - b[:, :2]
        centre = 0.5 * (b[:, :2] + b[:, 2:]) + self.shift[self.ok]
        size = wh * self.scale[self.ok]
        var_size = wh**2 * self.scale_var[self.ok]
        var = np.concatenate([np.repeat(self.var[self.ok, None], 2, axis=1), var_size], axis=1)
        return np.concatenate([centre, size], axis=1), var


def _median(a: np.ndarray) -> float:
    """``np.median`` of a 1-D array, the same value, without its generic machinery (a flow step
    takes some 30 medians of a few hundred values: numpy's overhead was most of their cost)."""
    n = a.size
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    part = np.partition(a, (k - 1, k))
    return float((part[k - 1] + part[k]) / 2.0)


def _gray(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def box_flow(
    prev: np.ndarray, image: np.ndarray, boxes: np.ndarray, params: FlowParams, dt: float
) -> FlowMeasurement:
    """The flow of each ``xyxy`` box of the previous frame ``prev`` into ``image`` (both RGB or
    gray, the same size), ``dt`` seconds later (module docstring)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    n = len(boxes)
    shift, var, ok = np.full((n, 2), np.nan), np.full(n, np.nan), np.zeros(n, bool)
    scale, scale_var = np.full((n, 2), np.nan), np.full((n, 2), np.nan)
    if prev.shape[:2] != image.shape[:2]:
        raise ValueError(f"box_flow: frames of different sizes {prev.shape[:2]} and {image.shape[:2]}")
    measure, overlap = np.ones(n, bool), np.zeros((n, n), bool)
    if n > 1:
        iou = box_iou(boxes, boxes)
        np.fill_diagonal(iou, 0.0)
        overlap = iou > 0
        measure = iou.max(axis=1) < max(params.occlusion_iou, 1e-12)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"box_flow: the step between the frames must be > 0 s, got {dt}")
    floor = float(dt)  # the floor's variance grows with the step
    height, width = image.shape[:2]
    tried = 0
    rows = boxes.tolist()  # Python floats: the per-box arithmetic below is scalar
    for i in np.flatnonzero(measure).tolist():
        x1, y1, x2, y2 = rows[i]
        bw, bh = x2 - x1, y2 - y1
        if not (bw >= 2 and bh >= 2):
            continue
        # the crop: the box and a margin, inside the frame
        cx1, cy1 = (
            max(math.floor(x1 - params.margin * bw), 0),
            max(math.floor(y1 - params.margin * bh), 0),
        )
        cx2 = min(math.ceil(x2 + params.margin * bw), width)
        cy2 = min(math.ceil(y2 + params.margin * bh), height)
        if cx2 - cx1 < 8 or cy2 - cy1 < 8:
            continue
        tried += 1
        zoom = min(1.0, params.work_height / bh)
        size = (max(int(round((cx2 - cx1) * zoom)), 8), max(int(round((cy2 - cy1) * zoom)), 8))
        a = _gray(cv2.resize(prev[cy1:cy2, cx1:cx2], size, interpolation=cv2.INTER_LINEAR))
        b = _gray(cv2.resize(image[cy1:cy2, cx1:cx2], size, interpolation=cv2.INTER_LINEAR))
        sx, sy = size[0] / (cx2 - cx1), size[1] / (cy2 - cy1)
        mask = np.zeros_like(a)
        mx1, mx2 = int((x1 + 0.15 * bw - cx1) * sx), math.ceil((x2 - 0.15 * bw - cx1) * sx)
        my1, my2 = int((y1 + 0.1 * bh - cy1) * sy), math.ceil((y2 - 0.1 * bh - cy1) * sy)
        mask[max(my1, 0) : my2, max(mx1, 0) : mx2] = 255
        # never a point whose Lucas-Kanade window reaches into another track's box
        reach = params.window // 2
        for j in np.flatnonzero(overlap[i]).tolist():
            ox1, oy1, ox2, oy2 = rows[j]
            mask[
                max(int((oy1 - cy1) * sy) - reach, 0) : max(math.ceil((oy2 - cy1) * sy) + reach, 0),
                max(int((ox1 - cx1) * sx) - reach, 0) : max(math.ceil((ox2 - cx1) * sx) + reach, 0),
            ] = 0
        points = cv2.goodFeaturesToTrack(a, params.max_points, 0.01, 3, mask=mask)
        if points is None or len(points) < params.min_points:
            continue
        win = (params.window, params.window)
        # (the fourth argument, nextPts, is an output)
        ahead, st1, _ = cv2.calcOpticalFlowPyrLK(
            a, b, points, points.copy(), winSize=win, maxLevel=2, criteria=_LK_CRITERIA
        )
        back, st2, _ = cv2.calcOpticalFlowPyrLK(
            b, a, ahead, ahead.copy(), winSize=win, maxLevel=2, criteria=_LK_CRITERIA
        )
        good = (st1[:, 0] == 1) & (st2[:, 0] == 1)
        good &= np.linalg.norm((back - points)[:, 0], axis=1) < params.fb_error
        if good.sum() < params.min_points:
            continue
        # the points in frame px, about the box's centre
        centre = np.array([0.5 * (x1 + x2), 0.5 * (y1 + y2)])
        p0 = points[good, 0] / np.array([sx, sy]) + [cx1, cy1] - centre
        p1 = ahead[good, 0] / np.array([sx, sy]) + [cx1, cy1] - centre
        # the scale, per axis (a person squatting shrinks in height, not in width): the pairs'
        # separations along each axis after over before, for pairs a tenth of the box apart on it
        first, second = np.triu_indices(len(p0), 1)
        sep0, sep1 = p0[first] - p0[second], p1[first] - p1[second]
        scale[i], scale_var[i] = 1.0, floor * params.noise_floor**2
        for axis, extent in ((0, bw), (1, bh)):
            far = np.abs(sep0[:, axis]) > 0.1 * extent  # pairs too close give ratios of noise
            if far.sum() >= params.min_points:
                ratio = np.log(np.maximum(np.abs(sep1[far, axis]), 1e-6) / np.abs(sep0[far, axis]))
                mid = _median(ratio)
                scale[i, axis] = float(np.exp(mid))
                scale_var[i, axis] += (1.4826 * _median(np.abs(ratio - mid))) ** 2
        # the centre's move: what is left of each point's once the box's scaling is taken out
        d = p1 - scale[i] * p0  # (per axis)
        med = np.array([_median(d[:, 0]), _median(d[:, 1])])
        spread = 1.4826 * _median(np.abs(d - med).ravel())
        shift[i] = med
        var[i] = spread**2 + floor * (params.noise_floor * bh) ** 2
        ok[i] = True
    return FlowMeasurement(shift, var, scale, scale_var, ok, tried)


# -- which carries a box better, learned online from the detector's own runs ---------------------
# Per track, two counterfactual boxes run beside the filter from its last detection: the motion
# model's (the detection's state moved at its velocity) and the flow's (the detection's box moved
# by the raw flow, frame by frame; by that velocity where the flow measured nothing). When the next
# detection matches the track, the one nearer to it (by IoU) earns the difference, and the track's
# ``flow_trust`` (an exponential average of ``IoU(flow) - IoU(motion)``) decides whether the flow is
# fused into the filter (>= 0) while the detector sleeps. A new track starts from the stream's
# average; the first detections of a stream start it at 0 (trusted: what the development clip
# measured). The free label is the detection itself: nothing is fitted offline.
TRUST_MOMENTUM = 0.7  # a track's earlier evidence kept at each detection


def motion_box(anchor: np.ndarray, age: np.ndarray) -> np.ndarray:
    """(n, 4) ``(cx, cy, w, h)``: the state ``anchor`` (n, 8) of the last detection moved at its
    velocity for ``age`` (n,) seconds (the motion model's counterfactual, without damping)."""
    return anchor[:, :4] + anchor[:, 4:] * np.asarray(age, np.float64)[:, None]


def learn_trust(
    trust: np.ndarray, flow_iou: np.ndarray, motion_iou: np.ndarray, momentum: float = TRUST_MOMENTUM
) -> np.ndarray:
    """The tracks' new trust in the flow after a detection: ``momentum`` of the old, the rest the
    detection's verdict ``flow_iou - motion_iou``."""
    return momentum * np.asarray(trust, np.float64) + (1.0 - momentum) * (flow_iou - motion_iou)
