"""MediaPipeParts: body, hands and face each on its own crop, merged onto COCO-WholeBody-133."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from heedful.layouts import COCO_WHOLEBODY133
from heedful.modules import mediapipe_parts as parts_mod
from heedful.modules.mediapipe_holistic import PART_CONFIDENCE
from heedful.modules.mediapipe_parts import face_box, hand_box
from heedful.types import Frame

cv2 = pytest.importorskip("cv2")
pytest.importorskip("mediapipe")


def _body(**points: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """33 landmarks, all unseen but those given (name: MediaPipe-33 index as ``p<i>``)."""
    xy, vis = np.zeros((33, 2)), np.zeros(33)
    for name, point in points.items():
        xy[int(name[1:])], vis[int(name[1:])] = point, 1.0
    return xy, vis


def test_a_hand_crop_is_placed_from_the_wrist_along_the_palm() -> None:
    # left wrist (15) at (100, 100), pinky (17) and index (19) 20 px below it, elbow (13) above
    xy, vis = _body(p15=(100, 100), p17=(110, 120), p19=(90, 120), p13=(100, 40))
    box = hand_box(xy, vis, "left")
    assert box is not None
    side = parts_mod.HAND_SCALE * 20.0  # the palm vector is (0, 20)
    np.testing.assert_allclose(box, [100 - side / 2, 120 - side / 2, 100 + side / 2, 120 + side / 2])
    assert hand_box(xy, vis, "right") is None  # the right wrist is not seen: no crop
    # the hand points collapsed on the wrist: a quarter of the forearm along it (15 px down)
    xy, vis = _body(p15=(100, 100), p17=(100, 100), p19=(100, 100), p13=(100, 40))
    box = hand_box(xy, vis, "left")
    assert box is not None and (box[:2] + box[2:])[1] / 2 == pytest.approx(115.0)
    assert box[2] - box[0] == pytest.approx(max(parts_mod.HAND_SCALE * 15.0, parts_mod.MIN_CROP_PX))


def test_a_face_crop_is_placed_from_the_head_points() -> None:
    xy, vis = _body(
        p0=(100, 60), p2=(90, 50), p5=(110, 50), p7=(80, 52), p8=(120, 52), p9=(95, 70), p10=(105, 70)
    )
    box = face_box(xy, vis)
    assert box is not None
    centre = np.mean([(100, 60), (90, 50), (110, 50), (95, 70), (105, 70)], axis=0)
    np.testing.assert_allclose((box[:2] + box[2:]) / 2, centre)
    assert box[2] - box[0] == pytest.approx(parts_mod.FACE_SCALE * 40.0)  # the ears' distance
    xy, vis = _body(p0=(100, 60), p2=(90, 50), p5=(110, 50))  # no ear: 2.5 x the eyes' distance
    box = face_box(xy, vis)
    assert box is not None and box[2] - box[0] == pytest.approx(parts_mod.FACE_SCALE * 50.0)
    assert face_box(*_body(p11=(0, 0))) is None


def _first_frame(path: Path) -> np.ndarray:
    cap = cv2.VideoCapture(str(path))
    try:
        ok, bgr = cap.read()
    finally:
        cap.release()
    assert ok, path
    return np.ascontiguousarray(bgr[:, :, ::-1])


@pytest.fixture(scope="module")
def parts() -> parts_mod.MediaPipeParts:
    module = parts_mod.MediaPipeParts()
    yield module
    module.close()


def test_squat_hand_and_face_come_from_their_own_crops(
    parts: parts_mod.MediaPipeParts, shared_data: Path
) -> None:
    frame = _first_frame(shared_data / "gt" / "tfjs_pose_squats" / "pose_squats.mp4")
    h, w = frame.shape[:2]
    poses = parts(Frame(0, 0.0, frame), np.array([[0.0, 0.0, w, h]]))
    assert poses.layout is COCO_WHOLEBODY133 and parts.backend == "mediapipe:pose+hands+face_mesh"
    assert parts.last_parts["body"] and parts.last_parts["face"] and parts.last_parts["right_hand"]
    assert set(parts.last_part_ms) == {"body", "hands", "face"} and min(parts.last_part_ms.values()) > 0
    xy, conf = poses.xy[0], poses.confidence[0]
    np.testing.assert_array_equal(conf[112:133], PART_CONFIDENCE)
    right_wrist, left_wrist = xy[10], xy[9]
    # the right hand's root (112) on the right wrist: the crop came from that side's wrist
    assert np.linalg.norm(xy[112] - right_wrist) < 30 < np.linalg.norm(xy[112] - left_wrist)
    face = xy[23:91]
    assert face[0, 0] < face[8, 0] < face[16, 0] and face[8, 1] > face[30, 1] > face[27, 1]
    # the face model's nose tip (30) by the body model's nose (0): two models, 10 px apart on a 60 px face
    assert np.linalg.norm(face[30] - xy[0]) < 0.25 * np.linalg.norm(face[0] - face[16])
    for part, produced in (("left_hand", slice(91, 112)),):
        if not parts.last_parts[part]:  # a part not produced: confidence 0, on its wrist
            np.testing.assert_array_equal(conf[produced], 0.0)
            assert np.linalg.norm(xy[91] - left_wrist) < 1e-6


def test_hands_out_of_view_are_not_produced(parts: parts_mod.MediaPipeParts, shared_data: Path) -> None:
    frame = _first_frame(shared_data / "clips" / "seated-webcam.mp4")
    h, w = frame.shape[:2]
    poses = parts(Frame(0, 0.0, frame), np.array([[0.0, 0.0, w, h]]))
    assert (
        parts.last_parts["face"] and not parts.last_parts["left_hand"] and not parts.last_parts["right_hand"]
    )
    np.testing.assert_array_equal(poses.confidence[0, 91:133], 0.0)


def test_the_registry_builds_it() -> None:
    from heedful.modules.registry import POSES, build_pose

    assert "parts" in POSES
    module = build_pose("parts")
    assert isinstance(module, parts_mod.MediaPipeParts) and module.layout is COCO_WHOLEBODY133
    module.close()
