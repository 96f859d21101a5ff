from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from heedful.io.annotate import (
    MODULE_COLOURS,
    annotate,
    annotated_size,
    place_labels,
    strip_height,
    track_colour,
)
from heedful.io.sources import open_source

COCO17_SKELETON = (
    (15, 13), (13, 11), (16, 14), (14, 12), (11, 12), (5, 11), (6, 12), (5, 6), (5, 7), (6, 8),
    (7, 9), (8, 10), (1, 2), (0, 1), (0, 2), (1, 3), (2, 4), (3, 5), (4, 6),
)  # fmt: skip
MODULES = ["detector", "pose", "face"]


def _track(tid: int, xyxy: list[float], observed: bool = True) -> dict:
    return {"id": tid, "xyxy": xyxy, "class": "person", "score": 0.9, "relevance": 0.5, "measured": observed}


def _pose(
    tid: int, cx: float, top: float, scale: float, estimated: bool = False, low: tuple[int, ...] = ()
) -> dict:
    offsets = [(0, 0), (-2, -2), (2, -2), (-4, 0), (4, 0), (-8, 10), (8, 10), (-11, 22), (11, 22), (-12, 34),
               (12, 34), (-5, 36), (5, 36), (-6, 52), (6, 52), (-6, 68), (6, 68)]  # fmt: skip
    kps = [
        [cx + dx * scale, top + dy * scale, 0.1 if i in low else 0.9] for i, (dx, dy) in enumerate(offsets)
    ]
    return {"track_id": tid, "layout": "coco17", "keypoints": kps, "measured": not estimated}


def test_strip_makes_the_image_taller() -> None:
    img = np.zeros((120, 200, 3), np.uint8)
    out = annotate(img, [], [], ["detector"], [["detector"], []], MODULES, None)
    assert out.shape == (120 + strip_height(3, 200), 200, 3) and out.dtype == np.uint8
    assert annotated_size(200, 120, 3) == (out.shape[1], out.shape[0])
    assert np.array_equal(out[:120], img)  # nothing drawn on the frame itself
    assert annotate(img, [], [], [], [], [], None).shape == img.shape
    assert not img.any()  # the input is not modified


def test_boxes_are_drawn_on_their_outline() -> None:
    img = np.zeros((200, 300, 3), np.uint8)
    out = annotate(img, [_track(3, [50, 60, 150, 180])], [], [], [], [], None)
    colour = np.array(track_colour(3))
    changed = np.any(out != 0, axis=2)
    assert changed[120, 49:52].any() and changed[120, 149:152].any()  # left and right edges
    assert changed[178:182, 100].any()  # bottom edge
    assert not changed[120, 100]  # the box inside stays clear
    assert np.all(out[120, 50] == colour)
    assert changed[40:60, 50:120].any()  # the label above the box


def test_estimated_tracks_are_dashed() -> None:
    img = np.zeros((200, 300, 3), np.uint8)
    solid = annotate(img, [_track(1, [50, 60, 250, 180])], [], [], [], [], None)
    dashed = annotate(img, [_track(1, [50, 60, 250, 180], observed=False)], [], [], [], [], None)
    edge = slice(100, 180)
    assert np.any(solid[edge, 49:52] != 0, axis=(1, 2)).all()
    gaps = ~np.any(dashed[edge, 49:52] != 0, axis=(1, 2))
    assert gaps.any() and not gaps.all()


def test_skeleton_points_and_links() -> None:
    img = np.zeros((300, 300, 3), np.uint8)
    pose = _pose(2, 150, 40, 3.0, low=(9,))  # left wrist below the confidence threshold
    out = annotate(img, [], [pose], [], [], [], lambda name: COCO17_SKELETON)
    kp = np.asarray(pose["keypoints"])
    at = lambda i: out[int(round(kp[i, 1])), int(round(kp[i, 0]))]  # noqa: E731
    assert np.any(at(0) != 0) and np.any(at(15) != 0)
    assert not np.any(at(9) != 0)  # not drawn
    mid = (kp[11, :2] + kp[13, :2]) / 2  # the middle of the left hip -> left knee link
    assert np.any(out[int(round(mid[1])), int(round(mid[0]))] != 0)
    est = annotate(
        img, [], [_pose(2, 150, 40, 3.0, estimated=True)], [], [], [], lambda name: COCO17_SKELETON
    )
    assert not np.array_equal(
        est[int(round(mid[1])), int(round(mid[0]))], out[int(round(mid[1])), int(round(mid[0]))]
    )
    pts_only = annotate(img, [], [pose], [], [], [], None)
    assert not np.any(pts_only[int(round(mid[1])), int(round(mid[0]))] != 0)


def test_strip_cells_follow_the_schedule() -> None:
    img = np.zeros((100, 600, 3), np.uint8)
    history = [["detector", "pose"]] + [["detector"]] * 9
    out = annotate(img, [], [], ["detector", "face"], history, MODULES, None)
    strip = out[100:]
    row_h = (strip.shape[0] - 4) // len(MODULES)

    def cell(row: int, x: int) -> np.ndarray:
        return strip[2 + row * row_h + row_h // 2, x]

    last_x = 600 - 6  # inside the rightmost (current) column
    bg = cell(1, last_x)  # pose did not run now
    assert not np.array_equal(cell(0, last_x), bg) and not np.array_equal(cell(2, last_x), bg)
    assert np.array_equal(cell(0, last_x), cell(0, last_x - 40))  # the detector ran on earlier frames too
    # pose ran 11 frames ago only: exactly one filled pose cell
    pose_row = strip[2 + row_h + row_h // 2]
    filled = np.all(pose_row == np.array(MODULE_COLOURS[1]), axis=1)
    assert 3 <= filled.sum() <= 12
    where = np.flatnonzero(filled)  # about 11 cells (of ~8.7 px) from the right edge
    assert 600 - 13 * 9 < where.min() and where.max() < 600 - 10 * 8


def test_annotated_real_frame(shared_data: Path) -> None:
    with open_source(shared_data / "clips" / "one-by-one-person.mp4") as src:
        frame = next(f for f in src if f.index == 300)
    tracks = [_track(1, [385, 5, 535, 385]), _track(2, [555, 170, 680, 300], observed=False)]
    tracks[1]["class"] = "bottle"
    poses = [_pose(1, 460, 40, 4.8), _pose(2, 620, 120, 2.5, estimated=True)]
    rng = np.random.default_rng(0)
    history = [["detector"] + [m for m in MODULES[1:] if rng.random() < 0.3] for _ in range(80)]
    out = annotate(
        frame.image, tracks, poses, ["detector", "pose"], history, MODULES, lambda n: COCO17_SKELETON
    )
    assert out.shape[0] > frame.image.shape[0]
    assert cv2.imwrite("/tmp/annotate_example.png", cv2.cvtColor(out, cv2.COLOR_RGB2BGR))


def _overlaps(rects: list) -> int:
    return sum(
        1
        for a in range(len(rects))
        for b in range(a + 1, len(rects))
        if not (
            rects[a][2] + rects[a][4] <= rects[b][2]
            or rects[b][2] + rects[b][4] <= rects[a][2]
            or rects[a][3] + rects[a][5] <= rects[b][3]
            or rects[b][3] + rects[b][5] <= rects[a][3]
        )
    )


def test_crowd_labels_do_not_cover_each_other() -> None:
    """Eight walkers side by side, closer than a label is long: every label placed where no other
    is (the naive top-left placement overlaps them all), near its own box."""
    tracks = [_track(i, [40 + 70 * i, 200, 100 + 70 * i, 360]) for i in range(8)]
    shape = (480, 640, 3)
    rects = place_labels(tracks, shape, 0.4)
    assert sorted(r[0] for r in rects) == list(range(8)) and _overlaps(rects) == 0
    for i, _, x, y, w, h in rects:
        x1, y1, x2, y2 = tracks[i]["xyxy"]
        assert x1 - w <= x <= x2 and y1 - 3 * h <= y <= y2 + h  # beside its box, not anywhere
    naive = [
        (i, "", int(t["xyxy"][0]), int(t["xyxy"][1]) - h, w, h)
        for i, t, (_, _, _, _, w, h) in zip(range(8), tracks, rects)
    ]
    assert _overlaps(naive) > 0


def test_a_packed_crowd_falls_back_to_short_labels() -> None:
    tracks = [_track(i, [300 + 4 * i, 200, 340 + 4 * i, 300]) for i in range(12)]
    rects = place_labels(tracks, (480, 640, 3), 0.4)
    assert any(text == f"#{i}" for i, text, *_ in rects)  # the id alone where the label finds no room
    assert len(rects) == 12
