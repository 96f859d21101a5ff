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

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from heedful.scene.relevance import RelevanceParams, SceneState

HAND_MIN_CONF = 0.3
_HEAD = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")


@lru_cache(maxsize=32)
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


@lru_cache(maxsize=32)
def _hand_indices(layout_name: str | None, k: int) -> tuple[int, ...]:
    names = _layout_names(layout_name, k)
    return () if names is None else tuple(i for i, n in enumerate(names) if _is_hand(n))


@lru_cache(maxsize=32)
def _head_indices(layout_name: str | None, k: int) -> dict[str, int] | None:
    names = _layout_names(layout_name, k)
    if names is None or not set(_HEAD) <= set(names):
        return None
    return {n: names.index(n) for n in _HEAD}


def hand_indices(layout_name: str | None, k: int) -> np.ndarray:
    """Indices of the wrist and hand keypoints of a layout of ``k`` keypoints (empty when unknown).

    COCO-17: the wrists; COCO-WholeBody: the wrists and the 2 x 21 hand points (``*_hand_root``,
    fingers); MediaPipe-33: the wrists, pinkies, index fingers and thumbs."""
    return np.array(_hand_indices(layout_name, k), dtype=int)


def hand_points_many(
    xy: np.ndarray, conf: np.ndarray, layout_name: str | None, min_conf: float = HAND_MIN_CONF
) -> tuple[np.ndarray, np.ndarray]:
    """The confident, finite hand points of ``q`` poses (``xy`` (q, k, 2), ``conf`` (q, k)): the
    points (m, 2) and the pose each belongs to (m,)."""
    xy, conf = np.asarray(xy, float), np.asarray(conf, float)
    idx = hand_indices(layout_name, xy.shape[1])
    pts, c = xy[:, idx], conf[:, idx]
    ok = (c > min_conf) & np.all(np.isfinite(pts), axis=2)
    return pts[ok], np.nonzero(ok)[0]


def hand_points(
    xy: np.ndarray, conf: np.ndarray, layout_name: str | None, min_conf: float = HAND_MIN_CONF
) -> np.ndarray:
    """(m, 2) the confident, finite hand points of one pose."""
    xy, conf = np.asarray(xy, float).reshape(-1, 2), np.asarray(conf, float).reshape(-1)
    return hand_points_many(xy[None], conf[None], layout_name, min_conf)[0]


def person_scale(person_xyxy: np.ndarray) -> np.ndarray | float:
    """``s = max(w, h)`` of a person's box (or of each of (q, 4) boxes), at least 1 px."""
    b = np.asarray(person_xyxy, float)
    s = np.maximum(np.maximum(b[..., 2] - b[..., 0], b[..., 3] - b[..., 1]), 1.0)
    return float(s) if b.ndim == 1 else s


def box_point_distance(xyxy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(n, m) Euclidean distance from each box to each point (0 for a point inside the box)."""
    b = np.asarray(xyxy, float).reshape(-1, 4)[:, None, :]
    p = np.asarray(points, float).reshape(-1, 2)[None, :, :]
    dx = np.maximum(np.maximum(b[..., 0] - p[..., 0], p[..., 0] - b[..., 2]), 0.0)
    dy = np.maximum(np.maximum(b[..., 1] - p[..., 1], p[..., 1] - b[..., 3]), 0.0)
    return np.hypot(dx, dy)


def points_inside(xyxy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(n, m) whether each point lies inside (or on the edge of) each box."""
    b = np.asarray(xyxy, float).reshape(-1, 4)[:, None, :]
    p = np.asarray(points, float).reshape(-1, 2)[None, :, :]
    return (
        (p[..., 0] >= b[..., 0])
        & (p[..., 0] <= b[..., 2])
        & (p[..., 1] >= b[..., 1])
        & (p[..., 1] <= b[..., 3])
    )


def box_box_distance(xyxy: np.ndarray, other: np.ndarray) -> np.ndarray:
    """The gap between each box and box ``other`` (0 when they overlap): (n,) for one ``other``
    (4,), (n, q) for (q, 4)."""
    b = np.asarray(xyxy, float).reshape(-1, 4)[:, None, :]
    other = np.asarray(other, float)
    o = other.reshape(-1, 4)[None, :, :]
    dx = np.maximum(np.maximum(b[..., 0] - o[..., 2], o[..., 0] - b[..., 2]), 0.0)
    dy = np.maximum(np.maximum(b[..., 1] - o[..., 3], o[..., 1] - b[..., 3]), 0.0)
    d = np.hypot(dx, dy)
    return d[:, 0] if other.ndim == 1 else d


def proximity(xyxy: np.ndarray, hands: np.ndarray, scale: float | np.ndarray, d0: float = 0.15) -> np.ndarray:
    """(n,) ``exp(-d / (d0 * s))``, ``d`` from each box to the nearest hand point; 0 without hand points.
    ``scale`` is the person's ``s``, or one per hand point (hands of several people: the max over them)."""
    n = len(np.asarray(xyxy).reshape(-1, 4))
    if len(hands) == 0:
        return np.zeros(n)
    d = box_point_distance(xyxy, hands) / (d0 * np.maximum(np.asarray(scale, float), 1.0))
    return np.exp(-d.min(axis=1))


def proximity_to_box(
    xyxy: np.ndarray, person_xyxy: np.ndarray, d0: float = 0.15, weight: float = 0.5
) -> np.ndarray:
    """(n,) ``w_box * exp(-d_box / (d0 * s))``: proximity when the person's hands are not known (the
    max over the people for (q, 4) person boxes)."""
    people = np.asarray(person_xyxy, float).reshape(-1, 4)
    d = box_box_distance(xyxy, people) / (d0 * person_scale(people))
    return weight * np.exp(-d.min(axis=1, initial=np.inf))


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
    return points_inside(grow_boxes(xyxy, grow), hands).any(axis=1).astype(float)


def head_directions(
    xy: np.ndarray,
    conf: np.ndarray,
    layout_name: str | None,
    scale: np.ndarray,
    min_conf: float = HAND_MIN_CONF,
    offsets: tuple[float, float] = (0.015, 0.05),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`head_direction` of ``q`` poses at once: origins (q, 2), unit directions (q, 2),
    confidences (q,) and whether each head was found (q,) bool."""
    xy, conf = np.asarray(xy, float), np.asarray(conf, float)
    q = len(xy)
    none = (np.zeros((q, 2)), np.zeros((q, 2)), np.zeros(q), np.zeros(q, bool))
    at = _head_indices(layout_name, xy.shape[1]) if xy.ndim == 3 else None
    if at is None or q == 0:
        return none
    ok = {n: (conf[:, i] > min_conf) & np.all(np.isfinite(xy[:, i]), axis=1) for n, i in at.items()}
    ears = np.stack([ok["left_ear"], ok["right_ear"]], axis=1).astype(float)
    eyes = np.stack([ok["left_eye"], ok["right_eye"]], axis=1).astype(float)
    use_ears = ears.sum(axis=1) > 0
    w = np.where(use_ears[:, None], ears, eyes)  # (q, 2) weights of the back points
    count = w.sum(axis=1)
    back_idx = (np.array([at["left_ear"], at["right_ear"]]), np.array([at["left_eye"], at["right_eye"]]))
    back_xy = np.where(use_ears[:, None, None], xy[:, back_idx[0]], xy[:, back_idx[1]])  # (q, 2, 2)
    back_c = np.where(use_ears[:, None], conf[:, back_idx[0]], conf[:, back_idx[1]])
    safe = np.maximum(count, 1.0)
    back = (np.nan_to_num(back_xy) * w[:, :, None]).sum(axis=1) / safe[:, None]
    nose = xy[:, at["nose"]]
    v = np.nan_to_num(nose - back)
    length = np.hypot(v[:, 0], v[:, 1])
    found = ok["nose"] & (count > 0) & (length > 0)
    a, b = offsets
    k = np.minimum(conf[:, at["nose"]], (back_c * w).sum(axis=1) / safe)
    k = np.where(found, k * np.clip((length / np.maximum(scale, 1.0) - a) / (b - a), 0.0, 1.0), 0.0)
    direction = np.where(found[:, None], v / np.maximum(length, 1e-12)[:, None], 0.0)
    return np.where(found[:, None], nose, 0.0), direction, k, found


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
    origin, direction, k, found = head_directions(
        xy[None], conf[None], layout_name, np.array([scale]), min_conf, offsets
    )
    return (origin[0], direction[0], float(k[0])) if found[0] else None


def gaze(
    xyxy: np.ndarray,
    origin: np.ndarray,
    direction: np.ndarray,
    confidence: float | np.ndarray,
    power: float = 4.0,
) -> np.ndarray:
    """(n,) ``k * max(0, cos(theta)) ** q`` for each box's centre seen from ``origin`` (1 * k when the
    nose lies inside the box). Several heads ((h, 2) origins and directions, (h,) k): the max over them."""
    b = np.asarray(xyxy, float).reshape(-1, 4)
    o, u = np.asarray(origin, float).reshape(-1, 2), np.asarray(direction, float).reshape(-1, 2)
    k = np.asarray(confidence, float).reshape(-1)
    if len(o) == 0:
        return np.zeros(len(b))
    to = 0.5 * (b[:, None, :2] + b[:, None, 2:]) - o[None]  # (n, h, 2)
    dist = np.hypot(to[..., 0], to[..., 1])
    cos = (to * u[None]).sum(axis=2) / np.maximum(dist, 1e-12)
    cos = np.where((dist == 0) | points_inside(b, o), 1.0, cos)
    return (k[None] * np.maximum(cos, 0.0) ** power).max(axis=1)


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


def scene_evidence(state: SceneState, p: RelevanceParams) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Every term of every track of ``state`` (each the max over the people; people get motion only),
    and the (n,) availability ``a`` of the people's evidence: 1 when a person's hands or head are
    known, ``box_weight`` with boxes only, 0 without people (and 0 for the people themselves)."""
    n = len(state.track_ids)
    terms = {k: np.zeros(n) for k in ("contact", "proximity", "gaze")}
    terms["motion"] = motion(state.moving) if len(state.moving) == n else np.zeros(n)
    is_person = np.asarray(state.class_name == p.person_class, bool).reshape(-1)
    people, objects = np.flatnonzero(is_person), np.flatnonzero(~is_person)
    if not len(people):
        return terms, np.zeros(n)
    boxes = state.xyxy[people]
    scales = np.asarray(person_scale(boxes), float).reshape(-1)
    poses = [state.poses.get(int(state.track_ids[row])) for row in people]
    posed = [j for j, pose in enumerate(poses) if pose is not None]
    k = {len(np.asarray(poses[j][0]).reshape(-1, 2)) for j in posed}  # type: ignore[index]
    if len(k) > 1:  # poses of several layouts: keep the commonest (one model makes all of them)
        posed = [j for j in posed if len(np.asarray(poses[j][0]).reshape(-1, 2)) == max(k)]  # type: ignore[index]
    hands, owner = np.zeros((0, 2)), np.zeros(0, int)
    heads: tuple[np.ndarray, ...] = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool))
    if posed:
        xy = np.stack([np.asarray(poses[j][0], float).reshape(-1, 2) for j in posed])  # type: ignore[index]
        conf = np.stack([np.asarray(poses[j][1], float).reshape(-1) for j in posed])  # type: ignore[index]
        hands, rows = hand_points_many(xy, conf, state.layout_name, p.min_conf)
        owner = np.asarray(posed, int)[rows]
        heads = head_directions(xy, conf, state.layout_name, scales[posed], p.min_conf)
    has_hands = np.bincount(owner, minlength=len(people)) > 0
    has_head = np.zeros(len(people), bool)
    has_head[posed] = heads[3]
    known = has_hands | has_head
    availability = 1.0 if known.any() else p.box_weight
    if len(objects):
        obj = state.xyxy[objects]
        prox = proximity(obj, hands, scales[owner], p.d0)
        if (~has_hands).any():
            prox = np.maximum(prox, proximity_to_box(obj, boxes[~has_hands], p.d0, p.box_weight))
        terms["proximity"][objects] = prox
        terms["contact"][objects] = contact(obj, hands, p.contact_grow)
        found = heads[3]
        terms["gaze"][objects] = gaze(obj, heads[0][found], heads[1][found], heads[2][found], p.gaze_power)
    return terms, np.where(is_person, 0.0, availability)
