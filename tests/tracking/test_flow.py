"""Boxes carried by optical flow between detector runs (heedful.tracking.flow), on images whose
motion is known: a noise-textured patch shifted by a known amount, and a synthetic scene whose
actor circles (not at constant velocity), carried under a detector that runs every 15th frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heedful.bench.policies import IntervalPolicy
from heedful.config import Config
from heedful.pipeline import Pipeline
from heedful.runtime.replay import StreamSimulator
from heedful.synthetic import Actor, SyntheticScene, TruthDetector
from heedful.tracking import kalman
from heedful.tracking.flow import FlowMeasurement, FlowParams, box_flow
from heedful.tracking.tracker import Tracker
from heedful.types import Detections, box_iou

FPS = 30.0


def _noise(h: int, w: int, seed: int) -> np.ndarray:
    """Smooth random texture (4 px blobs), RGB uint8: corners everywhere, no periodicity."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 255, size=(h // 4 + 2, w // 4 + 2, 3), dtype=np.uint8)
    return np.kron(small, np.ones((4, 4, 1), np.uint8))[:h, :w]


def _shifted_patch(dx: float, dy: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two frames: a textured 60x120 patch over a textured background, moved by (dx, dy) px
    (integer and half-pixel parts both: the second frame is resampled)."""
    import cv2

    background = _noise(240, 320, 1)
    patch = _noise(120, 60, 2)
    first = background.copy()
    first[60:180, 100:160] = patch
    matrix = np.float32([[1, 0, dx], [0, 1, dy]])
    moved = cv2.warpAffine(first, matrix, (320, 240), flags=cv2.INTER_LINEAR)
    second = background.copy()
    x1, y1 = 100 + int(math.ceil(dx)), 60 + int(math.ceil(dy))
    second[y1 : y1 + 118, x1 : x1 + 58] = moved[y1 : y1 + 118, x1 : x1 + 58]
    return first, second, np.array([[100.0, 60.0, 160.0, 180.0]])


@pytest.mark.parametrize("shift", [(3.0, -2.0), (6.5, 4.5), (-9.0, 0.5)])
def test_box_flow_measures_a_known_shift(shift: tuple[float, float]) -> None:
    first, second, box = _shifted_patch(*shift)
    m = box_flow(first, second, box, FlowParams(), 1 / FPS)
    assert m.ok.tolist() == [True] and m.tried == 1
    np.testing.assert_allclose(m.shift[0], shift, atol=0.35)
    np.testing.assert_allclose(m.scale[0], [1.0, 1.0], atol=0.02)  # moved, not resized
    floor = FlowParams().noise_floor * 120.0
    assert m.var[0] >= floor**2 / FPS  # at least the floor: a body's flow is not one displacement


def test_box_flow_measures_a_known_scale_change() -> None:
    """A patch that grows by 8 % about its centre (a person walking towards the camera): the
    scale is MedianFlow's median ratio of pairwise distances; the centre does not move."""
    import cv2

    background = _noise(240, 320, 1)
    first = background.copy()
    first[60:180, 100:160] = _noise(120, 60, 2)
    grown = cv2.warpAffine(first, cv2.getRotationMatrix2D((130.0, 120.0), 0.0, 1.08), (320, 240))
    second = background.copy()
    second[56:184, 98:162] = grown[56:184, 98:162]
    m = box_flow(first, second, np.array([[100.0, 60.0, 160.0, 180.0]]), FlowParams(), 1 / FPS)
    assert m.ok.tolist() == [True]
    np.testing.assert_allclose(m.scale[0], [1.08, 1.08], atol=0.02)
    np.testing.assert_allclose(m.shift[0], [0.0, 0.0], atol=0.5)
    measured, var = m.boxes(np.array([[100.0, 60.0, 160.0, 180.0]]))
    np.testing.assert_allclose(
        measured[0], [130.0, 120.0, 60.0 * m.scale[0, 0], 120.0 * m.scale[0, 1]], atol=0.5
    )
    assert (var > 0).all()


def test_box_flow_skips_what_it_cannot_measure() -> None:
    flat = np.full((240, 320, 3), 90, np.uint8)  # no corner anywhere
    m = box_flow(flat, flat, np.array([[100.0, 60.0, 160.0, 180.0]]), FlowParams(), 1 / FPS)
    assert m.ok.tolist() == [False] and np.isnan(m.shift).all()
    first, second, box = _shifted_patch(3.0, 0.0)
    overlapping = np.concatenate([box, box + [20.0, 0.0, 20.0, 0.0]])  # IoU 0.5
    m = box_flow(first, second, overlapping, FlowParams(occlusion_iou=0.3), 1 / FPS)  # gated out
    assert m.ok.tolist() == [False, False] and m.tried == 0
    m = box_flow(first, second, overlapping, FlowParams(), 1 / FPS)  # the gate off: both measured
    assert m.ok.all() and m.tried == 2
    with pytest.raises(ValueError, match="different sizes"):
        box_flow(first, second[:100], box, FlowParams(), 1 / FPS)
    with pytest.raises(ValueError, match="step between the frames"):
        box_flow(first, second, box, FlowParams(), 0.0)


def test_a_box_is_measured_on_its_own_part_never_inside_another_tracks_box() -> None:
    """Two people, one in front of the other: the one behind walks 3 px a frame to the right, the
    one in front stands still and covers most of the walker's inner part. Measured on its whole
    box, the walker's flow would follow the still person in front; on the part no other box
    covers, it follows the walker."""
    import cv2

    background = _noise(240, 320, 1)
    walker, still = _noise(120, 60, 2), _noise(120, 60, 3)
    first, second = background.copy(), background.copy()
    first[60:180, 100:160] = walker
    moved = cv2.warpAffine(first, np.float32([[1, 0, 3], [0, 1, 0]]), (320, 240))
    second[60:180, 103:163] = moved[60:180, 103:163]
    for frame in (first, second):
        frame[60:180, 125:185] = still  # in front, on both frames
    boxes = np.array([[100.0, 60.0, 160.0, 180.0], [125.0, 60.0, 185.0, 180.0]])  # IoU 0.41
    m = box_flow(first, second, boxes, FlowParams(), 1 / FPS)
    assert m.ok.tolist() == [True, True]
    np.testing.assert_allclose(m.shift[0], [3.0, 0.0], atol=0.5)  # the walker's own part
    np.testing.assert_allclose(m.shift[1], [0.0, 0.0], atol=0.5)


def test_flow_params_are_checked() -> None:
    for bad in ({"noise_floor": 0.0}, {"occlusion_iou": 1.5}, {"min_points": 40}, {"window": 4}):
        with pytest.raises(ValueError, match="FlowParams"):
            FlowParams(**bad)


def _one_track(vx: float = 0.0) -> Tracker:
    tr = Tracker()
    box = np.array([[100.0, 100.0, 140.0, 200.0]])
    one = Detections(box, np.array([0.9]), np.array([0]), np.array(["person"], dtype=object))
    tr.update(one, 0.0)
    tr.mean[0, 4] = vx
    return tr


def _measured(var: float) -> FlowMeasurement:
    """1 px right and 10 % larger, of variance ``var`` (px^2 for the centre, squared share for the
    scale)."""
    one = np.ones(1)
    two = np.ones((1, 2))
    return FlowMeasurement(np.array([[1.0, 0.0]]), var * one, 1.1 * two, var * two, np.ones(1, bool), 1)


def test_follow_fuses_the_step_s_displacement() -> None:
    """The flow measures the step, not the position: a sure flow puts the box where it says but
    leaves the position as uncertain as it was before the step (its start's error is in both),
    and teaches the velocity; the value model's covariances are the motion model's; it is not a
    detection."""
    tr = _one_track(vx=0.0)
    box = tr.xyxy.copy()
    with pytest.raises(ValueError, match="predict before following"):
        tr.follow(_measured(0.01), np.array([0]), box, tr.flow_xyxy)
    start_pp = tr.filter_blocks[0, 0].copy()
    tr.predict(1 / FPS)
    value_prior = tr.prior_blocks.copy()
    tr.follow(_measured(1e-9), np.array([0]), box, box)
    np.testing.assert_allclose(tr.mean[0, :4], [121.0, 150.0, 44.0, 110.0], atol=1e-3)
    assert (tr.filter_blocks[0, 0] >= start_pp * (1 - 1e-6)).all()  # no surer than before
    assert tr.mean[0, 4] > 0 and (tr.mean[0, 6:8] > 0).all()  # moving right, growing
    np.testing.assert_array_equal(tr.prior_blocks, value_prior)  # the value model's: the motion model's
    assert tr.hits[0] == 1 and tr.misses[0] == 0
    np.testing.assert_allclose(tr.flow_xyxy[0], [99.0, 95.0, 143.0, 205.0], atol=1e-6)  # the raw flow's box
    # a vague flow barely moves the prediction
    tr = _one_track()
    tr.predict(1 / FPS)
    tr.follow(_measured(1e6), np.array([0]), box, box)
    assert abs(tr.mean[0, 0] - 120.0) < 0.01 and abs(tr.mean[0, 3] - 100.0) < 0.01


def test_the_flow_is_fused_only_while_the_detections_say_it_carries_better() -> None:
    """The trust is learned from the detector's own runs: a track whose flow box ended nearer to
    its next detection than the motion model's keeps the flow; one whose flow led it astray (a
    gesturing arm, the scenery) is carried by the motion model until the detections say otherwise."""
    person = Detections(np.array([[100.0, 100.0, 140.0, 200.0]]), [0.9], [0], ["person"])
    for truth_dx, trusted in ((5.0, True), (-5.0, False)):
        tr = _one_track()
        assert tr.flow_trust[0] == 0.0  # trusted until judged
        box = tr.xyxy.copy()
        tr.predict(1 / FPS)
        moved = FlowMeasurement(
            np.array([[5.0, 0.0]]), np.ones(1), np.ones(1), np.full(1, 1e-4), np.ones(1, bool), 1
        )
        tr.follow(moved, np.array([0]), box, box)  # the flow says: 5 px right
        tr.update(Detections(person.xyxy + [truth_dx, 0.0, truth_dx, 0.0], [0.9], [0], ["person"]), 1 / FPS)
        assert (tr.flow_trust[0] > 0) == trusted and tr.flow_prior != 0.0
        tr.predict(1 / FPS)
        before = tr.mean[0, 0]
        box = tr.xyxy.copy()
        tr.follow(moved, np.array([0]), box, tr.flow_xyxy)
        assert (tr.mean[0, 0] > before + 1.0) == trusted  # fused only where trusted
        assert tr.flowed[0]  # the counterfactual is carried either way


def test_update_displacement_blocks_is_the_conditioning_on_the_step() -> None:
    """Against the joint Gaussian of (start, end) states written out: conditioning the end on
    its box minus the start's box."""
    p = kalman.KalmanParams()
    mean0, cov0 = kalman.initiate(np.array([[50.0, 60.0, 20.0, 40.0]]), p)
    mean0, cov0 = kalman.update(*kalman.predict(mean0, cov0, 0.2, p), np.array([[52.0, 59.0, 20.0, 41.0]]), p)
    dt = 0.1
    mean1, cov1 = kalman.predict(mean0, cov0, dt, p)
    before, prior = kalman.cov_to_blocks(cov0), kalman.cov_to_blocks(cov1)
    assert before is not None and prior is not None
    z = mean1[:, :4] + [[1.5, -0.7, 0.4, -1.0]]
    var = np.array([[0.5, 0.5, 0.2, 0.3]])
    got_mean, got_blocks = kalman.update_displacement_blocks(mean1, prior, before, dt, z, var)
    f = kalman.transition(dt)
    q = cov1[0] - f @ cov0[0] @ f.T
    joint = np.block([[cov0[0], cov0[0] @ f.T], [f @ cov0[0], f @ cov0[0] @ f.T + q]])
    h = np.zeros((4, 16))
    h[range(4), range(8, 12)], h[range(4), range(4)] = 1.0, -1.0  # end box - start box
    s = h @ joint @ h.T + np.diag(var[0])
    gain = joint @ h.T @ np.linalg.inv(s)
    d = z[0] - mean0[0, :4]
    joint_mean = np.concatenate([mean0[0], mean1[0]])
    want = joint_mean + gain @ (d - h @ joint_mean)
    want_cov = joint - gain @ s @ gain.T
    np.testing.assert_allclose(got_mean[0], want[8:], rtol=1e-9)
    np.testing.assert_allclose(kalman.blocks_to_cov(got_blocks)[0], want_cov[8:, 8:], rtol=1e-7, atol=1e-9)


def _circling_scene() -> SyntheticScene:
    """One 60x80 actor circling (radius 30 px, a turn in 3 s): its velocity always changes."""

    def circle(s: float) -> tuple[float, float]:
        a = 2 * math.pi * s / 3.0
        return 30.0 * math.cos(a), 30.0 * math.sin(a)

    return SyntheticScene(actors=[Actor("cup", (250, 180), (60, 80), class_id=41, path=circle)])


def _carried_iou(config: Config, seconds: float = 6.0) -> tuple[float, list[int]]:
    scene = _circling_scene()
    pipe = Pipeline(TruthDetector(scene, prior_ms=20.0), None, config, policy=IntervalPolicy(15))
    ious, flowed = [], []
    for frame in scene.frames(seconds):
        record = pipe.step(frame)
        flowed.append(record.flow_boxes)
        if "detector" not in record.ran and record.tracks:
            truth = scene.truth(frame.t).xyxy
            ious.append(float(box_iou(np.array([record.tracks[0]["xyxy"]]), truth)[0, 0]))
    return float(np.mean(ious)), flowed


def test_flow_carries_a_turning_box_that_the_motion_model_loses() -> None:
    with_flow, flowed = _carried_iou(Config())
    without, none = _carried_iou(Config().replace(flow=FlowParams(enabled=False)))
    assert with_flow > 0.8 and with_flow > without + 0.3, (with_flow, without)
    assert sum(flowed) >= len(flowed) - 2 and not any(none)
    paper, paper_flowed = _carried_iou(Config(variant="paper"))  # the paper's tracker predicts only
    assert not any(paper_flowed) and paper < with_flow


def test_the_simulated_clock_charges_the_flow_per_box() -> None:
    scene = SyntheticScene(actors=[Actor("cup", (100, 100), (60, 80), (40.0, 0.0), class_id=41),
                                   Actor("box", (400, 250), (80, 80), (-30.0, 10.0), class_id=1)])  # fmt: skip
    pipe = Pipeline(TruthDetector(scene, prior_ms=20.0), None, Config(), policy=IntervalPolicy(4))
    sim = StreamSimulator(pipe, lambda index: 20.0, loop_ms=1.0, flow_ms=2.5)
    frames = sim.run(scene.frames(1.0))
    charged = [f.loop_ms for f in frames]
    boxes = [f.record.flow_boxes for f in frames]
    assert max(boxes) == 2
    np.testing.assert_allclose(charged, [1.0 + 2.5 * b for b in boxes])
    with pytest.raises(ValueError, match="flow_ms"):
        StreamSimulator(pipe, lambda index: 20.0, flow_ms=-1.0)


def test_a_late_detector_result_is_carried_forward_through_the_logged_flow() -> None:
    """A detection landing frames after its own frame is fused there and brought to now by the
    flow measured in between (not by one constant-velocity step), so the box is where the actor is."""
    scene = _circling_scene()
    late_ious = {}
    for name, config in (("flow", Config()), ("no flow", Config().replace(flow=FlowParams(enabled=False)))):
        pipe = Pipeline(TruthDetector(scene, prior_ms=20.0), None, config, policy=IntervalPolicy(15))
        sim = StreamSimulator(pipe, lambda index: 150.0)  # lands 5 frames late
        ious = []
        for f in sim.run(scene.frames(6.0)):
            if "detector" in f.arrived and f.record.tracks:
                truth = scene.truth(f.t).xyxy
                ious.append(float(box_iou(np.array([f.record.tracks[0]["xyxy"]]), truth)[0, 0]))
        late_ious[name] = ious[1:]
    # on every arrival after the first: carried by the flow, the box is on the actor; by one
    # constant-velocity step along the circle it lags (0.72-0.79 without the flow, the track kept:
    # the association's velocity buffer holds it, where plain IoU lost it every third arrival)
    assert min(late_ious["flow"]) > 0.9 > 0.85 > max(late_ious["no flow"]), late_ious
