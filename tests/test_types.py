"""Core types: validation on construction (with errors naming what is wrong), indexing, box maths."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.layouts import COCO17
from heedful.types import (
    Detections,
    Frame,
    Poses,
    box_iou,
    xywh_center_to_xyxy,
    xyxy_to_xywh_center,
)


def test_frame_checks_image_and_time() -> None:
    frame = Frame(3, 0.1, np.zeros((4, 6, 3), np.uint8), "cam")
    assert (frame.height, frame.width) == (4, 6)
    with pytest.raises(ValueError, match=r"Frame.image must have shape \(\*, \*, 3\), got \(4, 6\)"):
        Frame(0, 0.0, np.zeros((4, 6), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        Frame(0, 0.0, np.zeros((4, 6, 3), np.float32))
    with pytest.raises(ValueError, match="finite"):
        Frame(0, float("nan"), np.zeros((4, 6, 3), np.uint8))
    with pytest.raises(TypeError, match="numpy array"):
        Frame(0, 0.0, [[0, 0, 0]])  # type: ignore[arg-type]


def test_detections_fill_defaults_and_index() -> None:
    det = Detections([[0, 0, 10, 20], [5, 5, 6, 6]], [0.9, 0.4], [0, 2])
    assert det.class_name.tolist() == ["0", "2"] and det.track_id.tolist() == [-1, -1]
    sub = det[[1]]
    assert len(sub) == 1 and sub.score[0] == 0.4
    assert len(Detections.concatenate([det, sub])) == 3
    assert len(Detections.empty()) == 0 and Detections.empty().xyxy.shape == (0, 4)


@pytest.mark.parametrize(
    ("xyxy", "score", "message"),
    [
        ([[0, 0, 10]], [0.5], r"Detections.xyxy must have shape \(\*, 4\)"),
        ([[0, 0, 10, np.nan]], [0.5], "NaN or infinite"),
        ([[10, 0, 0, 10]], [0.5], "row 0 is inverted"),
        ([[0, 0, 10, 10]], [np.inf], "score contains NaN"),
        ([[0, 0, 10, 10]], [0.5, 0.6], r"Detections.score must have shape \(1\)"),
    ],
)
def test_detections_reject_bad_input(xyxy: list, score: list, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Detections(np.array(xyxy, float), score, [0] * len(score))


def test_poses_fill_boxes_around_the_produced_keypoints() -> None:
    xy = np.tile(np.arange(17, dtype=float)[:, None], (1, 1, 2))
    conf = np.zeros((1, 17))
    conf[0, 2:5] = 0.5  # keypoints 2, 3, 4 at (2, 2) .. (4, 4)
    poses = Poses(xy, conf, COCO17)
    np.testing.assert_array_equal(poses.box, [[2, 2, 4, 4]])
    assert poses.track_id.tolist() == [-1] and poses.estimated.tolist() == [False]
    assert len(Poses.empty(COCO17)) == 0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, -0.01, 1.01])
def test_poses_reject_confidences_outside_0_1(bad: float) -> None:
    conf = np.full((2, 17), 0.5)
    conf[1, 7] = bad
    with pytest.raises(ValueError, match=r"Poses.confidence must be finite and within \[0, 1\]"):
        Poses(np.zeros((2, 17, 2)), conf, COCO17)


def test_poses_reject_bad_keypoints_and_shapes() -> None:
    xy = np.zeros((1, 17, 2))
    xy[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="Poses.xy contains NaN"):
        Poses(xy, np.ones((1, 17)), COCO17)
    with pytest.raises(ValueError, match=r"Poses.xy must have shape \(\*, 17, 2\), got \(1, 5, 2\)"):
        Poses(np.zeros((1, 5, 2)), np.ones((1, 5)), COCO17)
    with pytest.raises(ValueError, match=r"Poses.box must have shape \(1, 4\)"):
        Poses(np.zeros((1, 17, 2)), np.ones((1, 17)), COCO17, box=np.zeros((2, 4)))


def test_box_iou_by_hand() -> None:
    a = np.array([[0.0, 0.0, 10.0, 10.0]])
    b = np.array([[5.0, 5.0, 15.0, 15.0], [20.0, 20.0, 30.0, 30.0], [0.0, 0.0, 10.0, 10.0], [3, 3, 3, 3]])
    np.testing.assert_allclose(box_iou(a, b), [[25 / 175, 0.0, 1.0, 0.0]])
    assert box_iou(np.zeros((0, 4)), b).shape == (0, 4)


def test_center_conversions_round_trip() -> None:
    xyxy = np.array([[10.0, 20.0, 50.0, 100.0]])
    np.testing.assert_array_equal(xyxy_to_xywh_center(xyxy), [[30.0, 60.0, 40.0, 80.0]])
    np.testing.assert_array_equal(xywh_center_to_xyxy(xyxy_to_xywh_center(xyxy)), xyxy)


def test_center_to_corners_is_the_exact_subtraction_and_addition() -> None:
    rng = np.random.default_rng(0)
    xywh = np.concatenate([rng.uniform(-1e4, 1e4, (500, 2)), rng.uniform(0, 1e3, (500, 2))], axis=1)
    half = xywh[:, 2:] / 2
    expected = np.concatenate([xywh[:, :2] - half, xywh[:, :2] + half], axis=1)
    np.testing.assert_array_equal(xywh_center_to_xyxy(xywh), expected)
    np.testing.assert_array_equal(xywh_center_to_xyxy(xywh[:, None, :][:, 0]), expected)  # strided input


def test_poses_of_checked_holds_what_the_constructor_would_make() -> None:
    rng = np.random.default_rng(0)
    xy, conf = rng.uniform(0, 50, (3, 17, 2)), rng.uniform(0, 1, (3, 17))
    box = rng.uniform(0, 50, (3, 4))
    box[:, 2:] += box[:, :2]
    ids, estimated = np.array([4, 7, 9], dtype=np.int64), np.array([True, False, True])
    age = np.array([66.7, 0.0, 33.3])
    checked = Poses(xy, conf, COCO17, box, ids, estimated, age)
    trusted = Poses.of_checked(xy, conf, COCO17, box, ids, estimated, age)
    for name in ("xy", "confidence", "box", "track_id", "estimated", "age_ms", "score"):
        got, want = getattr(trusted, name), getattr(checked, name)
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    assert trusted.layout is COCO17 and len(trusted) == 3
    assert trusted.measured.tolist() == [False, True, False]


def test_poses_refuse_a_negative_or_nan_age() -> None:
    xy, conf = np.zeros((1, 17, 2)), np.ones((1, 17))
    for bad in (-1.0, np.nan):
        with pytest.raises(ValueError, match="age_ms"):
            Poses(xy, conf, COCO17, age_ms=np.array([bad]))


def test_a_poses_score_is_its_mean_confidence_unless_given_and_travels_with_it() -> None:
    conf = np.array([[0.2] * 17, [0.8] * 17])
    poses = Poses(np.ones((2, 17, 2)), conf, COCO17)
    np.testing.assert_allclose(poses.score, [0.2, 0.8])
    given = Poses(np.ones((2, 17, 2)), conf, COCO17, score=np.array([0.1, 0.5]))
    np.testing.assert_array_equal(given[[1]].score, [0.5])
    np.testing.assert_array_equal(Poses.concatenate([given, poses], COCO17).score, [0.1, 0.5, 0.2, 0.8])
    for bad in (1.5, np.nan):
        with pytest.raises(ValueError, match="score"):
            Poses(np.ones((1, 17, 2)), conf[:1], COCO17, score=np.array([bad]))
