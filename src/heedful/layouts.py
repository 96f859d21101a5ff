"""Keypoint layouts (names, OKS sigmas, skeletons) and the COCO OKS similarity.

Three layouts are defined, keypoints in each model's own output order:

* ``coco17`` — the 17 COCO person keypoints with the official COCO sigmas
  (cocoapi ``COCOeval``: ``[.26, .25, .25, .35, .35, .79, .79, .72, .72, .62, .62, 1.07, 1.07, .87, .87,
  .89, .89] / 10``) and the standard COCO skeleton.
* ``coco_wholebody133`` — COCO-WholeBody: 0-16 body (COCO-17), 17-22 feet, 23-90 face (68 points in the
  iBUG/300W order, named ``face-0`` .. ``face-67``), 91-111 left hand, 112-132 right hand (21 each:
  ``hand_root`` (the hand's wrist point), then thumb, forefinger, middle, ring and pinky finger 1-4 from
  the palm outwards). Names follow mmpose's ``coco_wholebody.py``. The sigmas are transcribed exactly
  from the official evaluation, jin-s13/COCO-WholeBody ``evaluation/myeval_wholebody.py``
  (``MYeval_wholebody.computeOks``), identical to mmpose ``configs/_base_/datasets/coco_wholebody.py``.
  The foot sigmas are not left/right symmetric in that source (0.068, 0.066, 0.066 | 0.092, 0.094,
  0.094); they are kept as published so OKS matches the official numbers.
* ``mediapipe33`` — MediaPipe BlazePose, names in ``PoseLandmark`` order, skeleton = MediaPipe's
  ``POSE_CONNECTIONS`` (transcribed, mediapipe is not imported). MediaPipe has no official sigmas;
  ours are:

  - the 17 points shared with COCO-17 (nose, eyes, ears, shoulders, elbows, wrists, hips, knees,
    ankles) take the COCO sigma of that point;
  - eye inner/outer corners take the COCO eye sigma, 0.025;
  - mouth corners take 0.025 (face points of a size similar to the eyes);
  - heels take the COCO-WholeBody heel sigmas (left 0.066, right 0.094) and foot_index (the tip of
    the foot) the big-toe sigmas (left 0.068, right 0.092);
  - pinky, index and thumb (the hand points BlazePose tracks) take the COCO wrist sigma, 0.062.

OKS follows cocoapi ``COCOeval.computeOks``: with ``vars = (2 * sigma) ** 2`` and ``d`` the distance
between a predicted and a ground-truth keypoint, ``e = d**2 / vars / (area + eps) / 2`` (so
``e = d**2 / (2 * area * (2 * sigma)**2)``, ``eps = np.spacing(1)``), and the OKS is the mean of
``exp(-e)`` over the ground truth's visible keypoints (visibility flag > 0).
"""

from __future__ import annotations

import difflib
import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

GroupSpec = tuple[tuple[str, tuple[int, ...]], ...]


@dataclass(frozen=True)
class KeypointLayout:
    """An ordered set of named keypoints with their OKS sigmas, skeleton and named groups.

    ``groups`` is a tuple of ``(group name, keypoint indices)`` pairs (a mapping is accepted and
    converted), so the layout stays immutable and hashable; use :meth:`group` to read one.
    """

    name: str
    names: tuple[str, ...]
    sigmas: tuple[float, ...]
    skeleton: tuple[tuple[int, int], ...] = ()
    groups: GroupSpec = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"KeypointLayout.name must be a non-empty string, got {self.name!r}")
        names = tuple(self.names)
        if not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"KeypointLayout.names must be non-empty strings, got {names!r}")
        dupes = sorted(n for n, c in Counter(names).items() if c > 1)
        if dupes:
            raise ValueError(f"KeypointLayout.names must be unique, duplicated: {dupes}")
        sigmas = tuple(float(s) for s in self.sigmas)
        if len(sigmas) != len(names):
            raise ValueError(
                f"KeypointLayout.sigmas has {len(sigmas)} values but names has {len(names)} "
                f"(layout {self.name!r})"
            )
        for i, s in enumerate(sigmas):
            if not (math.isfinite(s) and s > 0):
                raise ValueError(f"KeypointLayout.sigmas[{i}] ({names[i]!r}) must be finite and > 0, got {s}")
        k = len(names)
        skeleton = tuple((int(a), int(b)) for a, b in self.skeleton)
        for a, b in skeleton:
            if not (0 <= a < k and 0 <= b < k):
                raise ValueError(f"KeypointLayout.skeleton link ({a}, {b}) is out of range for {k} keypoints")
        raw = self.groups.items() if isinstance(self.groups, Mapping) else self.groups
        groups = tuple((str(g), tuple(int(i) for i in idx)) for g, idx in raw)
        group_names = [g for g, _ in groups]
        if len(set(group_names)) != len(group_names):
            raise ValueError(f"KeypointLayout.groups names must be unique, got {group_names}")
        for g, idx in groups:
            bad = [i for i in idx if not 0 <= i < k]
            if bad:
                raise ValueError(f"KeypointLayout.groups[{g!r}] indices {bad} out of range for {k} keypoints")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "sigmas", sigmas)
        object.__setattr__(self, "skeleton", skeleton)
        object.__setattr__(self, "groups", groups)

    @property
    def num_keypoints(self) -> int:
        return len(self.names)

    @property
    def sigma_array(self) -> np.ndarray:
        """The sigmas as a fresh float64 array of shape (num_keypoints,)."""
        return np.asarray(self.sigmas, dtype=np.float64)

    @property
    def group_names(self) -> tuple[str, ...]:
        return tuple(g for g, _ in self.groups)

    def group(self, name: str) -> np.ndarray:
        """The keypoint indices (int64 array) of group ``name``; KeyError lists the groups."""
        for g, idx in self.groups:
            if g == name:
                return np.asarray(idx, dtype=np.int64)
        raise KeyError(f"layout {self.name!r} has no group {name!r}; groups: {list(self.group_names)}")

    def index(self, name: str) -> int:
        """The index of keypoint ``name``; KeyError suggests close names when it is unknown."""
        try:
            return self.names.index(name)
        except ValueError:
            close = difflib.get_close_matches(str(name), self.names, n=5, cutoff=0.5)
            hint = f"; did you mean one of {close}?" if close else ""
            raise KeyError(f"layout {self.name!r} has no keypoint {name!r}{hint}") from None

    def indices(self, names: Iterable[str]) -> np.ndarray:
        """The indices (int64 array) of several keypoint names, in the order given."""
        if isinstance(names, str):
            names = [names]
        return np.asarray([self.index(n) for n in names], dtype=np.int64)


# --- COCO-17 -------------------------------------------------------------------------------------------

# fmt: off
_COCO17_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
# cocoapi COCOeval Params.kpt_oks_sigmas = [.26, .25, .25, .35, ...] / 10, written out.
_COCO17_SIGMAS = (
    0.026, 0.025, 0.025, 0.035, 0.035, 0.079, 0.079, 0.072, 0.072, 0.062, 0.062, 0.107, 0.107, 0.087, 0.087,
    0.089, 0.089,
)
# The COCO annotation file's skeleton (1-based there), 0-based here.
_COCO17_SKELETON = (
    (15, 13), (13, 11), (16, 14), (14, 12), (11, 12), (5, 11), (6, 12), (5, 6), (5, 7), (6, 8),
    (7, 9), (8, 10), (1, 2), (0, 1), (0, 2), (1, 3), (2, 4), (3, 5), (4, 6),
)
# fmt: on

COCO17 = KeypointLayout(
    name="coco17",
    names=_COCO17_NAMES,
    sigmas=_COCO17_SIGMAS,
    skeleton=_COCO17_SKELETON,
    groups=(("body", tuple(range(17))),),
)

# --- COCO-WholeBody-133 --------------------------------------------------------------------------------

_FOOT_NAMES = tuple(f"{s}_{p}" for s in ("left", "right") for p in ("big_toe", "small_toe", "heel"))
_FACE_NAMES = tuple(f"face-{i}" for i in range(68))
_FINGERS = ("thumb", "forefinger", "middle_finger", "ring_finger", "pinky_finger")


def _hand_names(side: str) -> tuple[str, ...]:
    return (f"{side}_hand_root",) + tuple(f"{side}_{f}{j}" for f in _FINGERS for j in range(1, 5))


# Sigmas transcribed exactly from jin-s13/COCO-WholeBody evaluation/myeval_wholebody.py (computeOks:
# body + foot + face + lefthand + righthand), identical to mmpose configs/_base_/datasets/coco_wholebody.py.
# The body part equals the COCO-17 sigmas above.
# fmt: off
_WB_FOOT_SIGMAS = (0.068, 0.066, 0.066, 0.092, 0.094, 0.094)
_WB_FACE_SIGMAS = (
    0.042, 0.043, 0.044, 0.043, 0.040, 0.035, 0.031, 0.025, 0.020, 0.023, 0.029, 0.032, 0.037, 0.038, 0.043,
    0.041, 0.045, 0.013, 0.012, 0.011, 0.011, 0.012, 0.012, 0.011, 0.011, 0.013, 0.015, 0.009, 0.007, 0.007,
    0.007, 0.012, 0.009, 0.008, 0.016, 0.010, 0.017, 0.011, 0.009, 0.011, 0.009, 0.007, 0.013, 0.008, 0.011,
    0.012, 0.010, 0.034, 0.008, 0.008, 0.009, 0.008, 0.008, 0.007, 0.010, 0.008, 0.009, 0.009, 0.009, 0.007,
    0.007, 0.008, 0.011, 0.008, 0.008, 0.008, 0.01, 0.008,
)
_WB_HAND_SIGMAS = (
    0.029, 0.022, 0.035, 0.037, 0.047, 0.026, 0.025, 0.024, 0.035, 0.018, 0.024, 0.022, 0.026, 0.017,
    0.021, 0.021, 0.032, 0.02, 0.019, 0.022, 0.031,
)  # the same list serves the left and the right hand
# fmt: on


def _wholebody_skeleton() -> tuple[tuple[int, int], ...]:
    links = list(_COCO17_SKELETON)
    # Feet: ankle -> big toe, ankle -> heel, big toe -> small toe (left ankle 15, right ankle 16).
    links += [(15, 17), (15, 19), (17, 18), (16, 20), (16, 22), (20, 21)]
    # Jaw line face-0 .. face-16.
    links += [(23 + i, 24 + i) for i in range(16)]
    # Hands: hand root -> finger1 -> 2 -> 3 -> 4 for each finger.
    for root in (91, 112):
        for f in range(5):
            chain = [root] + [root + 1 + 4 * f + j for j in range(4)]
            links += list(zip(chain[:-1], chain[1:], strict=True))
    return tuple(links)


COCO_WHOLEBODY133 = KeypointLayout(
    name="coco_wholebody133",
    names=_COCO17_NAMES + _FOOT_NAMES + _FACE_NAMES + _hand_names("left") + _hand_names("right"),
    sigmas=_COCO17_SIGMAS + _WB_FOOT_SIGMAS + _WB_FACE_SIGMAS + _WB_HAND_SIGMAS + _WB_HAND_SIGMAS,
    skeleton=_wholebody_skeleton(),
    groups=(
        ("body", tuple(range(0, 17))),
        ("foot", tuple(range(17, 23))),
        ("face", tuple(range(23, 91))),
        ("left_hand", tuple(range(91, 112))),
        ("right_hand", tuple(range(112, 133))),
    ),
)


# The parts of COCO-WholeBody as layouts of their own (the face and hand stages' outputs): the same
# names, sigmas and links, renumbered from 0.
def _part_links(lo: int, hi: int) -> tuple[tuple[int, int], ...]:
    return tuple((a - lo, b - lo) for a, b in _wholebody_skeleton() if lo <= a < hi and lo <= b < hi)


WHOLEBODY_FACE68 = KeypointLayout(
    name="wholebody_face68",
    names=_FACE_NAMES,
    sigmas=_WB_FACE_SIGMAS,
    skeleton=_part_links(23, 91),
    groups=(("face", tuple(range(68))),),
)
WHOLEBODY_HANDS42 = KeypointLayout(
    name="wholebody_hands42",
    names=_hand_names("left") + _hand_names("right"),
    sigmas=_WB_HAND_SIGMAS + _WB_HAND_SIGMAS,
    skeleton=_part_links(91, 133),
    groups=(("left_hand", tuple(range(21))), ("right_hand", tuple(range(21, 42)))),
)

# --- MediaPipe BlazePose 33 ----------------------------------------------------------------------------

# fmt: off
_MP_NAMES_SIGMAS = (
    ("nose", 0.026),
    ("left_eye_inner", 0.025), ("left_eye", 0.025), ("left_eye_outer", 0.025),
    ("right_eye_inner", 0.025), ("right_eye", 0.025), ("right_eye_outer", 0.025),
    ("left_ear", 0.035), ("right_ear", 0.035),
    ("mouth_left", 0.025), ("mouth_right", 0.025),
    ("left_shoulder", 0.079), ("right_shoulder", 0.079),
    ("left_elbow", 0.072), ("right_elbow", 0.072),
    ("left_wrist", 0.062), ("right_wrist", 0.062),
    ("left_pinky", 0.062), ("right_pinky", 0.062),
    ("left_index", 0.062), ("right_index", 0.062),
    ("left_thumb", 0.062), ("right_thumb", 0.062),
    ("left_hip", 0.107), ("right_hip", 0.107),
    ("left_knee", 0.087), ("right_knee", 0.087),
    ("left_ankle", 0.089), ("right_ankle", 0.089),
    ("left_heel", 0.066), ("right_heel", 0.094),
    ("left_foot_index", 0.068), ("right_foot_index", 0.092),
)
# mediapipe.python.solutions.pose_connections.POSE_CONNECTIONS (mediapipe 0.10.21), in its listed order.
_MP_SKELETON = (
    (0, 1), (1, 2), (2, 3), (3, 7), (0, 4), (4, 5), (5, 6), (6, 8), (9, 10), (11, 12), (11, 13),
    (13, 15), (15, 17), (15, 19), (15, 21), (17, 19), (12, 14), (14, 16), (16, 18), (16, 20), (16, 22),
    (18, 20), (11, 23), (12, 24), (23, 24), (23, 25), (24, 26), (25, 27), (26, 28), (27, 29), (28, 30),
    (29, 31), (30, 32), (27, 31), (28, 32),
)
# fmt: on

MEDIAPIPE33 = KeypointLayout(
    name="mediapipe33",
    names=tuple(n for n, _ in _MP_NAMES_SIGMAS),
    sigmas=tuple(s for _, s in _MP_NAMES_SIGMAS),
    skeleton=_MP_SKELETON,
    groups=(("body", tuple(range(33))),),
)

# For each COCO-17 keypoint, the MediaPipe-33 index of the same point.
MEDIAPIPE33_TO_COCO17: tuple[int, ...] = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)

LAYOUTS: dict[str, KeypointLayout] = {
    lay.name: lay for lay in (COCO17, COCO_WHOLEBODY133, MEDIAPIPE33, WHOLEBODY_FACE68, WHOLEBODY_HANDS42)
}


def get_layout(name: str) -> KeypointLayout:
    """The registered layout called ``name``; ValueError lists the valid names."""
    try:
        return LAYOUTS[name]
    except KeyError:
        raise ValueError(f"unknown keypoint layout {name!r}; valid names: {sorted(LAYOUTS)}") from None


# --- OKS -----------------------------------------------------------------------------------------------

_EPS = np.spacing(1)


def _sigma_vector(sigmas: Sequence[float] | np.ndarray | KeypointLayout, k: int) -> np.ndarray:
    s = sigmas.sigma_array if isinstance(sigmas, KeypointLayout) else np.asarray(sigmas, dtype=np.float64)
    if s.shape != (k,):
        raise ValueError(f"sigmas must have shape ({k},), got {s.shape}")
    if not (np.all(np.isfinite(s)) and np.all(s > 0)):
        raise ValueError("sigmas must be finite and > 0")
    return s


def oks_matrix(
    pred_xy: Any,
    gt_xy: Any,
    gt_visible: Any,
    gt_area: Any,
    sigmas: Sequence[float] | np.ndarray | KeypointLayout,
) -> np.ndarray:
    """COCO OKS between every prediction and every ground truth, shape (n, m).

    ``pred_xy`` (n, k, 2), ``gt_xy`` (m, k, 2), ``gt_visible`` (m, k) (bool or COCO flags; > 0 counts
    as visible), ``gt_area`` (m,) (the ground truth's segment area, pixels²), ``sigmas`` (k,) or a
    :class:`KeypointLayout`. With ``vars = (2 * sigma) ** 2``::

        e = d**2 / vars / (area + eps) / 2        # = d**2 / (2 * area * (2 * sigma)**2)
        oks = mean(exp(-e)) over the ground truth's visible keypoints

    A ground truth with no visible keypoint gives nan (cocoapi instead measures the distance to an
    enlarged box there). A non-finite predicted coordinate counts as a miss (contributes 0).
    """
    pred = np.asarray(pred_xy, dtype=np.float64)
    gt = np.asarray(gt_xy, dtype=np.float64)
    if pred.ndim != 3 or pred.shape[2] != 2:
        raise ValueError(f"pred_xy must have shape (n, k, 2), got {pred.shape}")
    n, k = pred.shape[:2]
    if gt.ndim != 3 or gt.shape[1:] != (k, 2):
        raise ValueError(f"gt_xy must have shape (m, {k}, 2), got {gt.shape}")
    m = gt.shape[0]
    vis = np.asarray(gt_visible)
    if vis.shape != (m, k):
        raise ValueError(f"gt_visible must have shape ({m}, {k}), got {vis.shape}")
    vis = vis > 0
    area = np.asarray(gt_area, dtype=np.float64)
    if area.shape != (m,):
        raise ValueError(f"gt_area must have shape ({m},), got {area.shape}")
    if not (np.all(np.isfinite(area)) and np.all(area >= 0)):
        raise ValueError(f"gt_area must be finite and >= 0, got {area}")
    if not np.all(np.isfinite(gt[vis])):
        raise ValueError("gt_xy must be finite at visible keypoints")
    var = (2.0 * _sigma_vector(sigmas, k)) ** 2

    d2 = np.sum((pred[:, None] - gt[None]) ** 2, axis=-1)  # (n, m, k)
    d2 = np.where(np.isfinite(d2), d2, np.inf)
    e = d2 / var / (area[None, :, None] + _EPS) / 2.0
    score = np.where(vis[None], np.exp(-e), 0.0).sum(axis=-1)  # (n, m)
    count = vis.sum(axis=-1).astype(np.float64)  # (m,)
    return np.divide(score, count[None], out=np.full((n, m), np.nan), where=count[None] > 0)


def oks(
    xy_pred: Any,
    xy_gt: Any,
    visible: Any,
    area: float,
    sigmas: Sequence[float] | np.ndarray | KeypointLayout,
) -> float:
    """COCO OKS of one predicted pose ``xy_pred`` (k, 2) against one ground truth ``xy_gt`` (k, 2).

    ``visible`` (k,) marks the ground truth's visible keypoints (> 0), ``area`` is its area (pixels²).
    ``e = d**2 / vars / (area + eps) / 2`` with ``vars = (2 * sigma) ** 2``; the result is the mean of
    ``exp(-e)`` over visible keypoints, nan when none is visible. See :func:`oks_matrix`.
    """
    pred = np.asarray(xy_pred, dtype=np.float64)
    gt = np.asarray(xy_gt, dtype=np.float64)
    if pred.ndim != 2 or gt.ndim != 2:
        raise ValueError(f"xy_pred and xy_gt must have shape (k, 2), got {pred.shape} and {gt.shape}")
    vis = np.asarray(visible)[None]
    return float(oks_matrix(pred[None], gt[None], vis, np.asarray([area], dtype=np.float64), sigmas)[0, 0])
