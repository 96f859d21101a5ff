"""The synthetic scene and the truth modules that the pipeline tests stand on."""

from __future__ import annotations

import numpy as np
import pytest

from heedful.scene.regions import SceneAnalyzer, SceneParams
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Frame, box_iou


def scene() -> SyntheticScene:
    return SyntheticScene(
        actors=[
            Actor("cup", (100, 80), (60, 80), class_id=41, color=(200, 60, 60)),
            Actor("person", (300, 120), (90, 220), velocity=(30.0, -10.0), class_id=0, color=(60, 200, 60)),
            Actor("person", (500, 300), (80, 160), t_in=1.0, t_out=2.0, class_id=0, color=(60, 60, 200)),
        ]
    )


def inside_mask(boxes: np.ndarray, h: int, w: int) -> np.ndarray:
    mask = np.zeros((h, w), bool)
    for x1, y1, x2, y2 in np.round(boxes).astype(int):
        mask[max(y1, 0) : y2, max(x1, 0) : x2] = True
    return mask


@pytest.mark.parametrize("t", [0.0, 0.5, 1.5, 2.5])
def test_actors_are_rendered_where_their_truth_boxes_are(t: float) -> None:
    sc = scene()
    image = sc.render(t)
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    truth = sc.truth(t)
    assert len(truth) == (3 if 1.0 <= t < 2.0 else 2)
    inside = inside_mask(truth.xyxy, sc.height, sc.width)
    # outside every box: the background, untouched
    np.testing.assert_array_equal(image[~inside], sc.background[~inside])
    for actor, box in zip([a for a in sc.actors if a.box(t) is not None], truth.xyxy):
        x1, y1, x2, y2 = np.round(box).astype(int)
        patch = image[y1:y2, x1:x2].reshape(-1, 3)
        colors = {tuple(c) for c in np.unique(patch, axis=0)}
        # a two-colour checkerboard of the actor's colour and its contrast colour
        assert len(colors) == 2 and tuple(actor.color) in colors
        assert 0.4 < np.mean(np.all(patch == actor.color, axis=1)) < 0.6


def test_truth_boxes_follow_the_actor_and_its_time_window() -> None:
    sc = scene()
    np.testing.assert_allclose(sc.truth(0.0).xyxy[1], [300, 120, 390, 340])
    np.testing.assert_allclose(sc.truth(2.0).xyxy[1], [360, 100, 450, 320])
    assert list(sc.truth(1.5).class_name) == ["cup", "person", "person"]
    assert list(sc.truth(2.0).class_name) == ["cup", "person"]  # t_out is exclusive
    np.testing.assert_array_equal(sc.truth(0.0).class_id, [41, 0])


def test_actor_partly_outside_the_frame_is_clipped() -> None:
    sc = SyntheticScene(actors=[Actor("box", (-50, 400), (100, 120), class_id=1)])
    np.testing.assert_allclose(sc.truth(0.0).xyxy, [[0, 400, 50, 480]])
    image = sc.render(0.0)
    assert not np.array_equal(image[400:480, 0:50], sc.background[400:480, 0:50])
    np.testing.assert_array_equal(image[:400], sc.background[:400])
    gone = SyntheticScene(actors=[Actor("box", (-150, 10), (100, 100), class_id=1)])
    assert len(gone.truth(0.0)) == 0
    np.testing.assert_array_equal(gone.render(0.0), gone.background)


def test_frames_are_timestamped_at_the_scene_rate() -> None:
    frames = list(scene().frames(1.0))
    assert len(frames) == 30
    assert [f.index for f in frames] == list(range(30))
    np.testing.assert_allclose([f.t for f in frames], np.arange(30) / 30.0)


def test_still_actor_renders_identically_and_motion_is_visible_to_frame_differencing() -> None:
    """The checkerboard moves with its actor: a still actor changes no pixel between frames, and
    horizontal motion of 2 px a frame makes its patch 'moving' at the default thresholds."""
    still = SyntheticScene(actors=[Actor("cup", (100, 80), (60, 80), class_id=41)])
    np.testing.assert_array_equal(still.render(0.0), still.render(3.0))
    mover = SyntheticScene(actors=[Actor("box", (100, 150), (80, 80), velocity=(60.0, 0.0), class_id=1)])
    analyzer = SceneAnalyzer(SceneParams())
    moving = []
    for frame in mover.frames(1.0):
        result = analyzer.analyze(
            frame.image, mover.truth(frame.t - 1 / 30).xyxy if frame.index else np.zeros((0, 4))
        )
        if frame.index:
            moving.append(bool(result.moving[0]))
    assert all(moving)


def test_truth_detector_returns_the_truth_at_the_frame_time() -> None:
    sc = scene()
    det = TruthDetector(sc, prior_ms=25.0)
    for t in (0.0, 1.2, 2.4):
        out = det(Frame(0, t, sc.render(t)))
        truth = sc.truth(t)
        np.testing.assert_allclose(out.xyxy, truth.xyxy)
        assert list(out.class_name) == list(truth.class_name)
        np.testing.assert_array_equal(out.class_id, truth.class_id)
        assert np.all(out.score == 0.9)
    assert det.calls == 3
    assert det.cost_ms == 25.0 and det.cost.fixed  # the simulated cost, whatever is measured
    empty = TruthDetector(SyntheticScene())
    assert len(empty(Frame(0, 0.0, np.zeros((480, 640, 3), np.uint8)))) == 0


def test_truth_pose_keypoints_lie_inside_the_true_box() -> None:
    sc = scene()
    pose = TruthPose(sc, prior_ms=30.0)
    t = 1.5
    truth = sc.truth(t)
    people = truth.xyxy[truth.class_name == "person"]
    # crops as a tracker would give them: the true boxes, a little off
    crops = people + np.array([[4.0, -3.0, 6.0, 2.0], [-5.0, 5.0, -2.0, 3.0]])
    out = pose(Frame(0, t, sc.render(t)), crops, np.array([7, 9]))
    assert len(out) == 2 and out.xy.shape == (2, 17, 2)
    np.testing.assert_array_equal(out.track_id, [7, 9])
    np.testing.assert_array_equal(out.box, crops)
    assert np.all(out.confidence == 0.9)
    for xy, box in zip(out.xy, people):
        assert np.all(xy >= box[:2]) and np.all(xy <= box[2:])
        # spread over the box, not collapsed onto a point
        assert np.ptp(xy[:, 0]) > 0.5 * (box[2] - box[0]) and np.ptp(xy[:, 1]) > 0.5 * (box[3] - box[1])
    # each crop is matched to the person it overlaps most
    assert np.all(np.argmax(box_iou(crops, people), axis=1) == [0, 1])
    # the same relative layout in both people
    rel = [(xy - b[:2]) / (b[2:] - b[:2]) for xy, b in zip(out.xy, people)]
    np.testing.assert_allclose(rel[0], rel[1])
    assert pose.crops == 2 and pose.cost_ms == 30.0


def test_truth_pose_without_people_reports_zero_confidence() -> None:
    sc = SyntheticScene(actors=[Actor("cup", (100, 80), (60, 80), class_id=41)])
    out = TruthPose(sc)(Frame(0, 0.0, sc.render(0.0)), np.array([[100.0, 80.0, 160.0, 160.0]]))
    assert len(out) == 1 and np.all(out.confidence == 0.0)
