"""Draw tracks, poses and the module schedule (the paper's Fig. 2 as a strip) onto a frame.

:func:`annotate` returns a new, taller RGB image: the frame with boxes and skeletons on top, and below
it a strip with one row per module and one cell per recent frame, filled where the module ran. Use
:func:`annotated_size` to create a video writer with the final size before the first frame.
"""

from __future__ import annotations

import colorsys
from collections.abc import Callable, Sequence
from typing import Any

import cv2
import numpy as np

from heedful.types import KEYPOINT_MIN_CONF

FONT = cv2.FONT_HERSHEY_SIMPLEX
WINDOW = 60  # frames shown in the schedule strip
MIN_CELL_PX = 3
MODULE_COLOURS = [
    (80, 200, 120),
    (240, 170, 60),
    (90, 160, 250),
    (230, 90, 200),
    (250, 230, 80),
    (120, 230, 230),
]


def track_colour(track_id: int) -> tuple[int, int, int]:
    """A stable, distinct RGB colour per track id (golden-ratio hues); grey for ids < 0."""
    if track_id < 0:
        return (170, 170, 170)
    r, g, b = colorsys.hsv_to_rgb((track_id * 0.618033988749895) % 1.0, 0.85, 1.0)
    return (int(r * 255), int(g * 255), int(b * 255))


def _muted(colour: tuple[int, int, int]) -> tuple[int, int, int]:
    return tuple(int(0.45 * c + 0.55 * 128) for c in colour)  # type: ignore[return-value]


def _text_scale(width: int) -> float:
    return float(np.clip(width / 1400.0, 0.33, 0.7))


def _row_height(width: int) -> int:
    (_, th), base = cv2.getTextSize("Ag", FONT, _text_scale(width), 1)
    return max(10, int((th + base) * 1.5))


def strip_height(n_modules: int, width: int) -> int:
    """Height in pixels of the schedule strip for ``n_modules`` rows on an image ``width`` wide."""
    return 0 if n_modules == 0 else _row_height(width) * n_modules + 4


def annotated_size(width: int, height: int, n_modules: int) -> tuple[int, int]:
    """(width, height) of :func:`annotate`'s output for a ``width`` x ``height`` frame."""
    return width, height + strip_height(n_modules, width)


def _put_label(
    img: np.ndarray, text: str, x: int, y: int, colour: tuple[int, int, int], scale: float
) -> None:
    """Text on a filled box of ``colour`` with its top-left at (x, y), kept inside the image."""
    (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
    h, w = img.shape[:2]
    x = int(np.clip(x, 0, max(0, w - tw - 4)))
    y = int(np.clip(y, 0, max(0, h - th - base - 4)))
    cv2.rectangle(img, (x, y), (x + tw + 4, y + th + base + 4), colour, -1)
    ink = (0, 0, 0) if sum(colour) > 380 else (255, 255, 255)
    cv2.putText(img, text, (x + 2, y + th + 2), FONT, scale, ink, 1, cv2.LINE_AA)


def _dashed_rect(img: np.ndarray, p1: tuple[int, int], p2: tuple[int, int], colour: Any, thick: int) -> None:
    (x1, y1), (x2, y2) = p1, p2
    dash, gap = 7, 5
    for a, b, fixed, horizontal in (
        (x1, x2, y1, True),
        (x1, x2, y2, True),
        (y1, y2, x1, False),
        (y1, y2, x2, False),
    ):
        for s in range(a, b, dash + gap):
            e = min(s + dash, b)
            pts = ((s, fixed), (e, fixed)) if horizontal else ((fixed, s), (fixed, e))
            cv2.line(img, pts[0], pts[1], colour, thick, cv2.LINE_AA)


def _fmt(value: Any, spec: str) -> str | None:
    try:
        return format(float(value), spec) if value is not None else None
    except (TypeError, ValueError):
        return None


def _label_text(tr: dict[str, Any]) -> tuple[str, str]:
    """A track's label, and its short form (the id alone) for where the long one finds no room."""
    relevant, observed = tr.get("relevant"), bool(tr.get("measured", True))
    parts = [f"#{tr.get('id', '?')}", str(tr.get("class", ""))]
    score, rel = _fmt(tr.get("score"), ".2f"), _fmt(tr.get("relevance"), ".2f")
    parts += [score] if score else []
    parts += [f"rel {rel}{'*' if relevant else ''}"] if rel else []
    parts += [] if observed else ["est"]
    return " ".join(p for p in parts if p), f"#{tr.get('id', '?')}" + ("" if observed else " est")


def place_labels(
    tracks: Sequence[dict[str, Any]], shape: tuple[int, ...], scale: float
) -> list[tuple[int, str, int, int, int, int]]:
    """Where each track's label goes, so that labels do not cover each other on a crowd: per track
    (the relevant ones first, then the larger boxes), the first free spot of: above the box's
    top-left corner, just inside it, below the box, above its top-right corner; the short label
    (the id) where the long one fits nowhere, and where nothing fits the short label on its first
    spot, overlapping. Returns (track index, text, x, y, w, h) rectangles, inside the image."""
    h_img, w_img = shape[:2]
    order = sorted(
        range(len(tracks)),
        key=lambda i: (
            not tracks[i].get("relevant"),
            -abs(
                (tracks[i]["xyxy"][2] - tracks[i]["xyxy"][0]) * (tracks[i]["xyxy"][3] - tracks[i]["xyxy"][1])
            ),
        ),
    )
    placed: list[tuple[int, str, int, int, int, int]] = []

    def free(x: int, y: int, w: int, h: int) -> bool:
        return all(
            x + w <= px or px + pw <= x or y + h <= py or py + ph <= y for _, _, px, py, pw, ph in placed
        )

    for i in order:
        x1, y1, x2, y2 = (int(round(float(v))) for v in tracks[i]["xyxy"])
        spot = None
        for text in _label_text(tracks[i]):
            (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
            w, h = tw + 4, th + base + 4
            for x, y in ((x1, y1 - h), (x1, y1 + 1), (x1, y2 + 1), (x2 - w, y1 - h), (x1, y2 - h)):
                x = int(np.clip(x, 0, max(0, w_img - w)))
                y = int(np.clip(y, 0, max(0, h_img - h)))
                fallback = (text, x, y, w, h) if spot is None or spot[0] != text else spot
                if free(x, y, w, h):
                    spot = (text, x, y, w, h)
                    break
                spot = fallback  # nothing free: the short label's first spot, overlapping
            else:
                continue
            break
        assert spot is not None
        placed.append((i, *spot))
    return placed


def _draw_tracks(img: np.ndarray, tracks: Sequence[dict[str, Any]], scale: float, thick: int) -> None:
    for tr in tracks:
        x1, y1, x2, y2 = (int(round(float(v))) for v in tr["xyxy"])
        ident = tr.get("id", -1)
        colour = track_colour(ident if isinstance(ident, int) else -1)
        observed = bool(tr.get("measured", True))
        relevant = tr.get("relevant")  # in the relevant set: thicker box, corner marker; not: thinner
        width = thick if relevant is None else (thick + 2 if relevant else max(1, thick - 1))
        if observed:
            cv2.rectangle(img, (x1, y1), (x2, y2), colour, width, cv2.LINE_AA)
        else:
            _dashed_rect(img, (x1, y1), (x2, y2), colour, max(1, width - 1))
        if relevant:
            m = max(6, 4 * thick)
            cv2.fillPoly(
                img, [np.array([(x2, y1), (x2 - m, y1), (x2, y1 + m)], np.int32)], colour, cv2.LINE_AA
            )
    for i, text, x, y, _, _ in place_labels(tracks, img.shape, scale):  # after every box: on top
        colour = track_colour(int(tracks[i].get("id", -1)))
        _put_label(img, text, x, y, colour if tracks[i].get("measured", True) else _muted(colour), scale)


def _draw_poses(
    img: np.ndarray,
    poses: Sequence[dict[str, Any]],
    skeleton_for: Callable[[str], Sequence[tuple[int, int]]] | None,
    thick: int,
) -> None:
    radius = max(2, thick + 1)
    for pose in poses:
        kp = np.asarray(pose.get("keypoints", []), dtype=np.float64)
        if kp.size == 0:
            continue
        kp = kp.reshape(len(kp), -1)
        conf = kp[:, 2] if kp.shape[1] > 2 else np.ones(len(kp))
        ok = (conf > KEYPOINT_MIN_CONF) & np.all(np.isfinite(kp[:, :2]), axis=1)
        colour = track_colour(int(pose.get("track_id", -1)))
        if not pose.get("measured", True):  # estimated: carried since its run
            colour = _muted(colour)
        pairs: Sequence[tuple[int, int]] = ()
        if skeleton_for is not None and pose.get("layout"):
            try:
                pairs = skeleton_for(str(pose["layout"]))
            except (KeyError, ValueError):
                pairs = ()
        pts = np.round(kp[:, :2]).astype(int)
        for a, b in pairs:
            if a < len(kp) and b < len(kp) and ok[a] and ok[b]:
                cv2.line(img, tuple(pts[a]), tuple(pts[b]), colour, thick, cv2.LINE_AA)
        for i in np.flatnonzero(ok):
            r = radius if i < 17 or len(kp) <= 33 else max(1, radius - 1)
            cv2.circle(img, tuple(pts[i]), r, colour, -1, cv2.LINE_AA)
            cv2.circle(img, tuple(pts[i]), r, (0, 0, 0), 1, cv2.LINE_AA)


def _strip(
    width: int, ran: Sequence[str], history: Sequence[Sequence[str]], modules: Sequence[str]
) -> np.ndarray:
    scale, row_h = _text_scale(width), _row_height(width)
    strip = np.full((strip_height(len(modules), width), width, 3), 24, np.uint8)
    widest = max(cv2.getTextSize(m, FONT, scale, 1)[0][0] for m in modules)
    label_w = min(widest + 10, width // 3)
    scale *= min(1.0, (label_w - 8) / max(widest, 1))  # shrink labels that would not fit
    grid_x0, grid_w = label_w, width - label_w - 3
    window = int(max(1, min(WINDOW, grid_w // MIN_CELL_PX)))
    columns = [set(c) for c in history][-(window - 1) :] if window > 1 else []
    columns.append(set(ran))
    cell_w = grid_w / window
    first = window - len(columns)
    for row, name in enumerate(modules):
        y0 = 2 + row * row_h
        colour = MODULE_COLOURS[row % len(MODULE_COLOURS)]
        (_, th), _ = cv2.getTextSize(name, FONT, scale, 1)
        cv2.putText(strip, name, (4, y0 + (row_h + th) // 2), FONT, scale, (235, 235, 235), 1, cv2.LINE_AA)
        for k in range(window):
            x0, x1 = int(grid_x0 + k * cell_w), int(grid_x0 + (k + 1) * cell_w) - 1
            on = k >= first and name in columns[k - first]
            fill = colour if on else (52, 52, 52)
            cv2.rectangle(strip, (x0, y0 + 1), (max(x0, x1 - 1), y0 + row_h - 2), fill, -1)
    x_now = int(grid_x0 + (window - 1) * cell_w)
    cv2.rectangle(
        strip, (x_now - 1, 0), (int(grid_x0 + window * cell_w) - 1, strip.shape[0] - 1), (255, 255, 255), 1
    )
    return strip


def output_boxes(outputs: dict[str, Any] | None) -> list[dict[str, Any]]:
    """The boxes in a record's ``outputs`` (declared stages, docs/extending.md), drawn as tracks
    are: every list under a stage's outputs whose items are dicts with an ``xyxy`` (``id`` and
    ``measured`` used when there), labelled with the stage's name."""
    boxes = []
    for stage, out in (outputs or {}).items():
        lists = out.values() if isinstance(out, dict) else [out]
        for items in lists:
            if not isinstance(items, list):
                continue
            for item in items:
                if isinstance(item, dict) and len(item.get("xyxy", ())) == 4:
                    ident = item.get("id", "?")
                    boxes.append(
                        {
                            "id": ident if isinstance(ident, int) else "?",
                            "xyxy": item["xyxy"],
                            "class": stage,
                            "measured": bool(item.get("measured", True)),
                        }
                    )
    return boxes


def annotate(
    image_rgb: np.ndarray,
    tracks: Sequence[dict[str, Any]],
    poses: Sequence[dict[str, Any]],
    ran: Sequence[str],
    history: Sequence[Sequence[str]],
    modules: Sequence[str],
    skeleton_for: Callable[[str], Sequence[tuple[int, int]]] | None = None,
    outputs: dict[str, Any] | None = None,
) -> np.ndarray:
    """The frame with tracks and poses drawn, above a schedule strip; a new (taller) RGB uint8 image.

    ``tracks``: dicts with ``id``, ``xyxy``, ``class``, ``score``, ``relevance``, ``measured`` (solid box
    when measured, dashed and labelled ``est`` when estimated) and ``relevant`` (in the relevant set: a
    thicker box, a filled corner triangle and ``rel 0.85*``; out of it: a thinner box). ``poses``: dicts with ``track_id``,
    ``layout`` (name for ``skeleton_for``), ``keypoints`` ([[x, y, conf], ...]; points with conf > 0.3 and
    links between two such points are drawn) and ``measured`` (false: an estimate, muted colour). ``history`` lists the
    module names that ran on earlier frames, oldest first; ``ran`` is this frame's and is the strip's
    rightmost (outlined) column. ``modules`` gives the strip's rows, in order. ``outputs``: the
    record's outputs of declared stages; their boxes are drawn as tracks (:func:`output_boxes`).
    """
    img = np.ascontiguousarray(image_rgb, dtype=np.uint8).copy()
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"annotate takes an RGB (H, W, 3) image, got shape {img.shape}")
    width = img.shape[1]
    scale, thick = _text_scale(width), max(1, int(round(width / 450)))
    _draw_poses(img, poses, skeleton_for, thick)
    _draw_tracks(img, [*tracks, *output_boxes(outputs)], scale, thick + 1)
    if not modules:
        return img
    return np.vstack([img, _strip(width, ran, history, modules)])
