"""Each evidence term of task relevance, checked against its formula by hand (docs/relevance.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heedful.layouts import COCO17, COCO_WHOLEBODY133, MEDIAPIPE33
from heedful.scene import evidence as ev


def _coco(points: dict[str, tuple[float, float]], conf: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """A COCO-17 pose with only ``points`` confident."""
    xy, c = np.zeros((17, 2)), np.zeros(17)
    for name, p in points.items():
        xy[COCO17.index(name)], c[COCO17.index(name)] = p, conf
    return xy, c


def test_hand_keypoints_of_each_layout() -> None:
    names = lambda lay: {lay.names[i] for i in ev.hand_indices(lay.name, lay.num_keypoints)}  # noqa: E731
    assert names(COCO17) == {"left_wrist", "right_wrist"}
    wb = names(COCO_WHOLEBODY133)
    assert len(wb) == 2 + 42 and {"left_hand_root", "right_pinky_finger4", "left_forefinger1"} <= wb
    mp = names(MEDIAPIPE33)
    assert mp == {f"{s}_{p}" for s in ("left", "right") for p in ("wrist", "pinky", "index", "thumb")}
    assert "left_foot_index" not in mp
    assert len(ev.hand_indices("unknown", 5)) == 0


def test_hand_points_keep_confident_finite_points() -> None:
    xy, conf = _coco({"left_wrist": (10, 20), "right_wrist": (30, 40)})
    conf[COCO17.index("right_wrist")] = 0.3  # not above the 0.3 threshold
    assert ev.hand_points(xy, conf, "coco17").tolist() == [[10, 20]]
    xy[COCO17.index("left_wrist")] = np.nan
    assert len(ev.hand_points(xy, conf, "coco17")) == 0


def test_box_distances() -> None:
    boxes = np.array([[0, 0, 10, 10], [20, 0, 30, 10]], float)
    d = ev.box_point_distance(boxes, np.array([[5, 5], [13, 14]], float))
    assert d[0].tolist() == [0.0, 5.0]  # inside; (3, 4) from the corner (10, 10)
    assert d[1, 1] == pytest.approx(math.hypot(7, 4))
    assert ev.box_box_distance(boxes, np.array([13, 14, 15, 20])).tolist() == pytest.approx(
        [5.0, math.hypot(5, 4)]
    )


def test_proximity_is_exp_of_distance_over_person_scale() -> None:
    box = np.array([[100, 100, 120, 120]], float)
    hands = np.array([[150, 110], [0, 0]], float)  # nearest: 30 px from the box
    p = ev.proximity(box, hands, scale=200.0, d0=0.15)
    assert p[0] == pytest.approx(math.exp(-30 / (0.15 * 200)))  # = exp(-1)
    assert ev.proximity(box, np.array([[110, 110]]), 200.0)[0] == 1.0  # a hand inside the box
    assert ev.proximity(box, np.zeros((0, 2)), 200.0)[0] == 0.0


def test_proximity_falls_back_to_the_person_box_at_half_weight() -> None:
    person = np.array([0, 0, 100, 200], float)  # s = 200
    boxes = np.array([[50, 50, 60, 60], [130, 0, 140, 10]], float)
    p = ev.proximity_to_box(boxes, person, d0=0.15, weight=0.5)
    assert p[0] == pytest.approx(0.5)  # overlapping: gap 0
    assert p[1] == pytest.approx(0.5 * math.exp(-30 / 30))


def test_contact_uses_the_grown_box() -> None:
    box = np.array([[100, 100, 200, 150]], float)  # grown by 10 % -> x 90..210, y 95..155
    assert ev.contact(box, np.array([[150, 120]]))[0] == 1.0
    assert ev.contact(box, np.array([[205, 152]]))[0] == 1.0
    assert ev.contact(box, np.array([[212, 120]]))[0] == 0.0
    assert ev.contact(box, np.array([[212, 120]]), grow=0.2)[0] == 1.0
    assert ev.contact(box, np.zeros((0, 2)))[0] == 0.0


def test_head_direction_from_nose_and_ears() -> None:
    # profile facing right: nose 20 px right of the one visible ear, person scale 200 -> |v|/s = 0.1
    xy, conf = _coco({"nose": (120, 50), "left_ear": (100, 50), "left_eye": (112, 48)}, conf=0.8)
    origin, direction, k = ev.head_direction(xy, conf, "coco17", scale=200.0)  # type: ignore[misc]
    assert origin.tolist() == [120, 50] and direction.tolist() == pytest.approx([1.0, 0.0])
    assert k == pytest.approx(0.8)  # min confidence 0.8, offset past b = 0.05 s
    # a frontal face: nose 4 px below the ear midpoint -> |v|/s = 0.02, k = 0.8 * (0.02 - 0.015) / 0.035
    xy, conf = _coco({"nose": (100, 54), "left_ear": (90, 50), "right_ear": (110, 50)}, conf=0.8)
    _, direction, k = ev.head_direction(xy, conf, "coco17", scale=200.0)  # type: ignore[misc]
    assert direction.tolist() == pytest.approx([0.0, 1.0])
    assert k == pytest.approx(0.8 * 0.005 / 0.035)
    # no ear: the eye midpoint; no nose: nothing
    xy, conf = _coco({"nose": (100, 60), "left_eye": (95, 50), "right_eye": (105, 50)})
    assert ev.head_direction(xy, conf, "coco17", 200.0)[1].tolist() == pytest.approx([0.0, 1.0])  # type: ignore[index]
    xy, conf = _coco({"left_ear": (90, 50), "right_ear": (110, 50)})
    assert ev.head_direction(xy, conf, "coco17", 200.0) is None


def test_gaze_is_confidence_times_cos_power() -> None:
    origin, direction = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    boxes = np.array(
        [[99, -1, 101, 1], [99, 99, 101, 101], [-1, 99, 1, 101], [-101, -1, -99, 1], [-5, -5, 5, 5]], float
    )
    g = ev.gaze(boxes, origin, direction, confidence=0.5, power=4.0)
    assert g.tolist() == pytest.approx([0.5, 0.5 * math.cos(math.pi / 4) ** 4, 0.0, 0.0, 0.5])


def test_motion_and_interaction() -> None:
    assert ev.motion(np.array([True, False])).tolist() == [1.0, 0.0]
    total = ev.accumulate_contact(np.array([1.0, 1.0]), np.array([1.0, 0.0]), dt=0.5, tau_leak=5.0)
    assert total.tolist() == pytest.approx([1.5, math.exp(-0.1)])
    assert ev.interaction(np.array([0.0, 2.0, 1e6]), t0=2.0).tolist() == pytest.approx(
        [0.0, 1 - math.exp(-1), 1.0]
    )


def test_batched_heads_and_hands_match_one_pose_at_a_time() -> None:
    poses = [
        _coco({"nose": (120, 50), "left_ear": (100, 50), "left_wrist": (5, 5)}),
        _coco({"nose": (100, 60), "left_eye": (95, 50), "right_eye": (105, 50), "right_wrist": (7, 9)}),
        _coco({"left_ear": (90, 50)}),  # no nose: no head, no hands
    ]
    xy, conf = np.stack([p[0] for p in poses]), np.stack([p[1] for p in poses])
    origin, direction, k, found = ev.head_directions(xy, conf, "coco17", np.full(3, 200.0))
    assert found.tolist() == [True, True, False] and k[2] == 0.0
    for i in range(2):
        one = ev.head_direction(*poses[i], "coco17", 200.0)
        assert one is not None
        assert origin[i].tolist() == one[0].tolist() and direction[i].tolist() == pytest.approx(
            one[1].tolist()
        )
        assert k[i] == pytest.approx(one[2])
    points, owner = ev.hand_points_many(xy, conf, "coco17")
    assert points.tolist() == [[5, 5], [7, 9]] and owner.tolist() == [0, 1]


def test_several_people_give_the_max_of_their_terms() -> None:
    boxes = np.array([[0, 0, 10, 10]], float)
    hands = np.array([[40.0, 5.0], [16.0, 5.0]])  # two people's hands, of sizes 100 and 300
    p = ev.proximity(boxes, hands, np.array([100.0, 300.0]), d0=0.1)
    assert p[0] == pytest.approx(max(math.exp(-30 / 10), math.exp(-6 / 30)))
    people = np.array([[20, 0, 120, 50], [500, 0, 600, 50]], float)
    assert ev.proximity_to_box(boxes, people)[0] == pytest.approx(0.5 * math.exp(-10 / 15))
    heads = np.array([[20.0, 5.0], [5.0, 40.0]]), np.array([[1.0, 0.0], [0.0, -1.0]])
    assert ev.gaze(boxes, *heads, np.array([0.9, 0.4]))[0] == pytest.approx(
        0.4
    )  # only the second looks at it
