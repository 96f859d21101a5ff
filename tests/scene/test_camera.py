"""Global camera motion: estimated on known warps, trusted only when it holds, fed to the tracker."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from heedful.bench.policies import IntervalPolicy
from heedful.config import Config
from heedful.modules.base import DetectorModule
from heedful.pipeline import Pipeline
from heedful.runtime.replay import StreamSimulator
from heedful.scene.camera import CameraMotionParams, compose, estimate_camera_motion, to_frame_pixels
from heedful.scene.regions import SceneAnalyzer, SceneParams
from heedful.tracking.flow import FlowParams
from heedful.tracking.tracker import Tracker
from heedful.types import Detections, Frame


def texture(h: int = 240, w: int = 320, seed: int = 0) -> np.ndarray:
    """A grey scene with corners to follow: random blocks, smoothed a little."""
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 255, size=(h // 8, w // 8), dtype=np.uint8)
    image = cv2.resize(blocks, (w, h), interpolation=cv2.INTER_NEAREST)
    return cv2.GaussianBlur(image, (3, 3), 0)


def warp(image: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    return cv2.warpAffine(image, matrix, (image.shape[1], image.shape[0]), borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize(("dx", "dy"), [(3.0, 0.0), (-2.5, 1.5), (0.0, -4.0)])
def test_a_known_shift_is_found(dx: float, dy: float) -> None:
    prev = texture()
    cur = warp(prev, np.array([[1, 0, dx], [0, 1, dy]], float))
    matrix = estimate_camera_motion(prev, cur)
    assert matrix is not None
    np.testing.assert_allclose(matrix[:, 2], [dx, dy], atol=0.2)
    np.testing.assert_allclose(matrix[:, :2], np.eye(2), atol=0.01)


def test_a_zoom_and_a_roll_are_found() -> None:
    prev = texture()
    true = cv2.getRotationMatrix2D((160, 120), 2.0, 1.03)
    matrix = estimate_camera_motion(prev, warp(prev, true))
    assert matrix is not None
    np.testing.assert_allclose(matrix, true, atol=0.05)


def test_a_still_camera_and_a_cut_give_none() -> None:
    prev = texture()
    assert estimate_camera_motion(prev, prev.copy()) is None  # still: the identity
    assert estimate_camera_motion(prev, texture(seed=5)) is None  # another scene: not trusted


def test_people_moving_on_their_own_do_not_move_the_camera() -> None:
    """A still background with a large block moving: RANSAC keeps the background's motion (none)."""
    prev = texture()
    cur = prev.copy()
    cur[60:180, 100:180] = np.roll(prev[60:180, 100:180], 10, axis=1)  # a third of the corners move
    assert estimate_camera_motion(prev, cur) is None


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match="grey images of one size"):
        estimate_camera_motion(texture(), texture(h=120))


def test_params_are_checked() -> None:
    with pytest.raises(ValueError, match="min_inlier_share"):
        CameraMotionParams(min_inlier_share=0.0)


def test_frame_pixels_and_composition() -> None:
    a = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, -1.0]])
    np.testing.assert_allclose(to_frame_pixels(a, 0.5)[:, 2], [4.0, -2.0])
    b = cv2.getRotationMatrix2D((0, 0), 10.0, 1.1)
    point = np.array([3.0, 4.0])
    through = b[:, :2] @ (a[:, :2] @ point + a[:, 2]) + b[:, 2]
    ab = compose(b, a)
    np.testing.assert_allclose(ab[:, :2] @ point + ab[:, 2], through)


def pan(frames: int, step: float, width: int = 640) -> list[np.ndarray]:
    """An RGB view panning right over a wide scene, ``step`` px a frame (the scene moves left)."""
    world = cv2.cvtColor(texture(480, width + int(frames * step) + 8), cv2.COLOR_GRAY2RGB)
    return [
        warp(world, np.array([[1, 0, -k * step], [0, 1, 0]], float))[:, :width].copy() for k in range(frames)
    ]


def test_a_pan_alone_is_no_background_change() -> None:
    views = pan(6, 4.0)
    on, off = SceneAnalyzer(SceneParams()), SceneAnalyzer(SceneParams(camera_motion=False))
    for view in views:
        a, b = on.analyze(view, np.zeros((0, 4))), off.analyze(view, np.zeros((0, 4)))
    assert b.bg_cr > 0.05  # uncompensated, the pan changes much of the frame
    assert a.bg_cr < 0.01 and not a.bg_changed
    assert a.camera is not None
    np.testing.assert_allclose(a.camera[:, 2], [-4.0, 0.0], atol=0.3)  # frame pixels (2x the analysis')


def test_compensate_moves_reported_and_lost_tracks_with_the_view() -> None:
    tr = Tracker()
    box = [[100, 100, 140, 200]]
    tr.update(Detections(np.array(box, float), [0.9], [0], ["person"]), 0.0)
    tr.compensate(np.array([[1.0, 0.0, -10.0], [0.0, 1.0, 5.0]]))
    np.testing.assert_allclose(tr.xyxy, [[90, 105, 130, 205]])
    zoom = cv2.getRotationMatrix2D((0, 0), 0.0, 2.0)
    before = tr.blocks.copy()
    tr.compensate(zoom)
    np.testing.assert_allclose(tr.xyxy, [[180, 210, 260, 410]])
    np.testing.assert_allclose(tr.blocks, before * 4.0)


class PanTruth(DetectorModule):
    """The true box of a still person in a panning view (it moves left by ``step`` a frame)."""

    backend = "test:pan"

    def __init__(self, box: list[float], step: float) -> None:
        super().__init__(prior_ms=20.0, warmup=0)
        self.cost.fixed = True
        self.box, self.step, self._k = np.array(box, float), step, 0

    def truth(self, k: int) -> np.ndarray:
        return self.box - [k * self.step, 0, k * self.step, 0]

    def __call__(self, frame: Frame) -> Detections:
        self._k = frame.index
        return super().__call__(frame)

    def _detect(self, image: np.ndarray) -> Detections:
        return Detections(self.truth(self._k)[None], [0.9], [0], ["person"])


@pytest.mark.parametrize(("compensated", "flow"), [(True, False), (False, False), (False, True)])
def test_a_carried_box_stays_on_a_still_person_while_the_camera_pans(compensated: bool, flow: bool) -> None:
    """The detector runs on the first frame only; the camera pans 4 px a frame. With camera
    motion compensated the carried box follows the person; without, it stays where it was,
    unless the boxes are carried by flow (tracking/flow.py), which sees the person move on screen."""
    step, frames = 4.0, 12
    views = pan(frames, step)
    box = [300.0, 150.0, 360.0, 330.0]
    det = PanTruth(box, step)
    config = Config().replace(scene=SceneParams(camera_motion=compensated), flow=FlowParams(enabled=flow))
    pipe = Pipeline(det, None, config, policy=IntervalPolicy(1000))
    last = None
    for k, view in enumerate(views):
        last = pipe.step(Frame(k, k / 30.0, view))
    assert last is not None and len(last.tracks) == 1 and sum("detector" in r for r in [last.ran]) == 0
    error = np.abs(np.array(last.tracks[0]["xyxy"]) - det.truth(frames - 1)).max()
    if compensated:
        assert error < 3.0
    elif flow:  # 44 px of pan followed from the image alone, from a standing start
        assert error < 6.0
    else:
        assert error > 30.0


@pytest.mark.parametrize("compensated", [True, False])
def test_a_late_detector_result_is_moved_through_the_camera_motion_since_its_frame(compensated: bool) -> None:
    """On the simulated clock the first detector run takes 100 ms (it lands three frames late):
    its boxes, computed where the person was then, are moved with the view since before they are
    predicted on (Pipeline.camera_since); the person is still in the world the camera pans over.
    (The flow, which would carry the box with the person on screen, is off: this is the camera's.)"""
    step, frames = 4.0, 12
    views = pan(frames, step)
    det = PanTruth([300.0, 150.0, 360.0, 330.0], step)
    config = Config().replace(scene=SceneParams(camera_motion=compensated), flow=FlowParams(enabled=False))
    pipe = Pipeline(det, None, config, policy=IntervalPolicy(1000))
    sim = StreamSimulator(pipe, lambda index: 100.0, charge_scheduler=False)
    out = sim.run(Frame(k, k / 30.0, view) for k, view in enumerate(views))
    landed = next(f for f in out if f.record.tracks)
    assert landed.index == 3  # 100 ms at 30 FPS
    error = np.abs(np.array(out[-1].record.tracks[0]["xyxy"]) - det.truth(frames - 1)).max()
    assert (error < 3.0) if compensated else (error > 30.0)


def test_a_scene_cut_is_flagged_and_a_pan_or_a_walker_is_not() -> None:
    """The cut flag (a hard trigger of heedful's policy): another scene fills the view."""
    scene = SceneAnalyzer(SceneParams())
    first = cv2.cvtColor(texture(seed=1), cv2.COLOR_GRAY2RGB)
    other = cv2.cvtColor(texture(seed=9), cv2.COLOR_GRAY2RGB) // 2
    other[..., 0] += 120  # another place: other colours
    assert scene.analyze(first, np.zeros((0, 4))).first
    assert scene.analyze(first, np.zeros((0, 4))).cut is False
    assert scene.analyze(other, np.zeros((0, 4))).cut is True
    panning = SceneAnalyzer(SceneParams())
    assert not any(panning.analyze(view, np.zeros((0, 4))).cut for view in pan(6, 4.0))
