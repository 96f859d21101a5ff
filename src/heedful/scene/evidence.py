"""Evidence terms of task relevance: pure functions of one frame's boxes and keypoints (docs/relevance.md).

Every term is in [0, 1]; distances are in pixels and normalised by the person's size
``s = max(w, h)`` of the person's box, so the terms do not depend on the image resolution.

* hand points: the wrists and hand keypoints of a pose (:func:`hand_points`) with confidence > 0.3;
* proximity ``p = exp(-d / (d0 * s))``, ``d`` the distance from the object's box to the nearest hand
  point (0 inside the box); without hand points, ``p = w_box * exp(-d_box / (d0 * s))`` with ``d_box``
  the gap between the object's and the person's boxes (:func:`proximity`, :func:`proximity_to_box`);
* contact ``c = 1`` when a hand point lies inside the object's box grown by ``grow`` of its size on each
  side, else 0 (:func:`contact`);
* gaze ``g = k * max(0, cos(theta)) ** q``, ``theta`` the angle between the head direction (nose minus
  the ear midpoint, or the eye midpoint without ears) and the direction from the nose to the object's
  centre, ``k`` the head's confidence (:func:`head_direction`, :func:`gaze`);
* motion ``m = 1`` when the object's patch moved (the scene analysis' flag), else 0 (:func:`motion`);
* interaction ``i = 1 - exp(-T / T0)``, ``T`` the contact time accumulated, leaking with time constant
  ``tau_leak`` out of contact (:func:`accumulate_contact`, :func:`interaction`).
"""

from __future__ import annotations

import numpy as np

HAND_MIN_CONF = 0.3
_HEAD = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")


def _layout_names(layout_name: str | None, k: int) -> tuple[str, ...] | None:
    from heedful.layouts import LAYOUTS

    layout = LAYOUTS.get(layout_name or "")
    if layout is not None and layout.num_keypoints == k:
        return layout.names
    if k == 17 or k == 133:  # COCO-17 and COCO-WholeBody share the body's first 17 names
        return LAYOUTS["coco17" if k == 17 else "coco_wholebody133"].names
    return None


_HAND_PARTS = ("wrist", "hand_root", "pinky", "index", "thumb")  # whole names after the side
_FINGERS = ("thumb", "forefinger", "middle_finger", "ring_finger", "pinky_finger")  # + 1..4


def _is_hand(name: str) -> bool:
    side, _, part = name.partition("_")
    if side not in ("left", "right"):
        return False
    return part in _HAND_PARTS or (part[-1:].isdigit() and part[:-1] in _FINGERS)


def hand_indices(layout_name: str | None, k: int) -> np.ndarray:
    """Indices of the wrist and hand keypoints of a layout of ``k`` keypoints (empty when unknown).

    COCO-17: the wrists; COCO-WholeBody: the wrists and the 2 x 21 hand points (``*_hand_root``,
    fingers); MediaPipe-33: the wrists, pinkies, index fingers and thumbs."""
    names = _layout_names(layout_name, k)
    if names is None:
        return np.zeros(0, dtype=int)
    return np.array([i for i, n in enumerate(names) if _is_hand(n)], dtype=int)


def hand_points(
    xy: np.ndarray, conf: np.ndarray, layout_name: str | None, min_conf: float = HAND_MIN_CONF
) -> np.ndarray:
    """(m, 2) the confident, finite hand points of one pose."""
    xy, conf = np.asarray(xy, float).reshape(-1, 2), np.asarray(conf, float).reshape(-1)
    idx = hand_indices(layout_name, len(xy))
    ok = (conf[idx] > min_conf) & np.all(np.isfinite(xy[idx]), axis=1)
    return xy[idx[ok]]


def person_scale(person_xyxy: np.ndarray) -> float:
    """``s = max(w, h)`` of a person's box, at least 1 px."""
    b = np.asarray(person_xyxy, float)
    return float(max(b[2] - b[0], b[3] - b[1], 1.0))


def box_point_distance(xyxy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(n, m) Euclidean distance from each box to each point (0 for a point inside the box)."""
    b = np.asarray(xyxy, float).reshape(-1, 4)[:, None, :]
    p = np.asarray(points, float).reshape(-1, 2)[None, :, :]
    dx = np.maximum(np.maximum(b[..., 0] - p[..., 0], p[..., 0] - b[..., 2]), 0.0)
    dy = np.maximum(np.maximum(b[..., 1] - p[..., 1], p[..., 1] - b[..., 3]), 0.0)
    return np.hypot(dx, dy)


def box_box_distance(xyxy: np.ndarray, other: np.ndarray) -> np.ndarray:
    """(n,) the gap between each box and box ``other`` (0 when they overlap)."""
    b, o = np.asarray(xyxy, float).reshape(-1, 4), np.asarray(other, float).reshape(4)
    dx = np.maximum(np.maximum(b[:, 0] - o[2], o[0] - b[:, 2]), 0.0)
    dy = np.maximum(np.maximum(b[:, 1] - o[3], o[1] - b[:, 3]), 0.0)
    return np.hypot(dx, dy)


def proximity(xyxy: np.ndarray, hands: np.ndarray, scale: float, d0: float = 0.15) -> np.ndarray:
    """(n,) ``exp(-d / (d0 * s))``, ``d`` from each box to the nearest hand point; 0 without hand points."""
    n = len(np.asarray(xyxy).reshape(-1, 4))
    if len(hands) == 0:
        return np.zeros(n)
    d = box_point_distance(xyxy, hands).min(axis=1)
    return np.exp(-d / (d0 * max(scale, 1.0)))


def proximity_to_box(
    xyxy: np.ndarray, person_xyxy: np.ndarray, d0: float = 0.15, weight: float = 0.5
) -> np.ndarray:
    """(n,) ``w_box * exp(-d_box / (d0 * s))``: proximity when the person's hands are not known."""
    d = box_box_distance(xyxy, person_xyxy)
    return weight * np.exp(-d / (d0 * person_scale(person_xyxy)))


def grow_boxes(xyxy: np.ndarray, frac: float) -> np.ndarray:
    """Boxes grown by ``frac`` of their width / height on each side."""
    b = np.asarray(xyxy, float).reshape(-1, 4)
    w, h = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    return b + np.stack([-frac * w, -frac * h, frac * w, frac * h], axis=1)


def contact(xyxy: np.ndarray, hands: np.ndarray, grow: float = 0.1) -> np.ndarray:
    """(n,) 1.0 where a hand point lies inside the box grown by ``grow`` of its size per side, else 0."""
    n = len(np.asarray(xyxy).reshape(-1, 4))
    if len(hands) == 0:
        return np.zeros(n)
    return (box_point_distance(grow_boxes(xyxy, grow), hands) == 0).any(axis=1).astype(float)


def head_direction(
    xy: np.ndarray,
    conf: np.ndarray,
    layout_name: str | None,
    scale: float,
    min_conf: float = HAND_MIN_CONF,
    offsets: tuple[float, float] = (0.015, 0.05),
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The head's (origin = nose, unit direction, confidence k) in the image plane, or None.

    The direction is ``v = nose - back``, ``back`` the midpoint of the confident ears (of the eyes
    when no ear is confident). ``k = min(c_nose, mean c_back) * clip((|v| / s - a) / (b - a), 0, 1)``
    with ``(a, b) = offsets``: a face seen from the front (nose close to the ear midpoint) gives a
    short, unreliable ``v``, a face in profile or tilted down a long one."""
    xy, conf = np.asarray(xy, float).reshape(-1, 2), np.asarray(conf, float).reshape(-1)
    names = _layout_names(layout_name, len(xy))
    if names is None or not set(_HEAD) <= set(names):
        return None
    at = {n: names.index(n) for n in _HEAD}
    ok = {n: conf[i] > min_conf and bool(np.all(np.isfinite(xy[i]))) for n, i in at.items()}
    if not ok["nose"]:
        return None
    back = [at[n] for n in ("left_ear", "right_ear") if ok[n]] or [
        at[n] for n in ("left_eye", "right_eye") if ok[n]
    ]
    if not back:
        return None
    nose = xy[at["nose"]]
    v = nose - xy[back].mean(axis=0)
    length = float(np.hypot(*v))
    if length == 0.0:
        return None
    a, b = offsets
    k = min(float(conf[at["nose"]]), float(conf[back].mean())) * float(
        np.clip((length / max(scale, 1.0) - a) / (b - a), 0.0, 1.0)
    )
    return nose, v / length, k


def gaze(
    xyxy: np.ndarray, origin: np.ndarray, direction: np.ndarray, confidence: float, power: float = 4.0
) -> np.ndarray:
    """(n,) ``k * max(0, cos(theta)) ** q`` for each box's centre seen from ``origin`` (1 * k when the
    nose lies inside the box)."""
    b = np.asarray(xyxy, float).reshape(-1, 4)
    to = 0.5 * (b[:, :2] + b[:, 2:]) - np.asarray(origin, float)
    dist = np.hypot(to[:, 0], to[:, 1])
    cos = np.where(dist > 0, (to @ np.asarray(direction, float)) / np.maximum(dist, 1e-12), 1.0)
    cos = np.where(box_point_distance(b, np.asarray(origin, float)[None])[:, 0] == 0, 1.0, cos)
    return confidence * np.maximum(cos, 0.0) ** power


def motion(moving: np.ndarray) -> np.ndarray:
    """(n,) 1.0 for a moving patch, else 0."""
    return np.asarray(moving, bool).astype(float)


def accumulate_contact(
    total_s: np.ndarray, contact: np.ndarray, dt: float, tau_leak: float = 5.0
) -> np.ndarray:
    """``T <- T + c * dt`` in contact (``c`` > 0), ``T <- T * exp(-dt / tau_leak)`` out of contact."""
    t, c = np.asarray(total_s, float), np.asarray(contact, float)
    dt = max(float(dt), 0.0)
    return np.where(c > 0, t + c * dt, t * np.exp(-dt / tau_leak))


def interaction(total_s: np.ndarray, t0: float = 2.0) -> np.ndarray:
    """(n,) ``1 - exp(-T / T0)``: saturates after a few ``T0`` of contact."""
    return 1.0 - np.exp(-np.maximum(np.asarray(total_s, float), 0.0) / t0)
