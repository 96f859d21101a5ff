"""MediaPipeWholeBody: Holistic mapped onto COCO-WholeBody-133 (tables, handedness, face order)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from heedful.layouts import COCO_WHOLEBODY133, MEDIAPIPE33_TO_COCO17
from heedful.modules.mediapipe_holistic import (
    BODY_FROM_MEDIAPIPE33,
    FACE68_FROM_MESH468,
    FOOT_FROM_MEDIAPIPE33,
    HAND21_FROM_MEDIAPIPE21,
    PART_CONFIDENCE,
    MediaPipeWholeBody,
    face68_from_mesh,
    holistic_to_wholebody,
)
from heedful.types import Frame

cv2 = pytest.importorskip("cv2")
pytest.importorskip("mediapipe")


def _first_frame(path: Path) -> np.ndarray:
    cap = cv2.VideoCapture(str(path))
    try:
        ok, bgr = cap.read()
    finally:
        cap.release()
    assert ok, path
    return np.ascontiguousarray(bgr[:, :, ::-1])


@pytest.fixture(scope="module")
def holistic() -> MediaPipeWholeBody:
    module = MediaPipeWholeBody()
    yield module
    module.close()


def test_mapping_tables() -> None:
    assert BODY_FROM_MEDIAPIPE33 == tuple(MEDIAPIPE33_TO_COCO17) and len(BODY_FROM_MEDIAPIPE33) == 17
    assert len(FOOT_FROM_MEDIAPIPE33) == 6
    assert FOOT_FROM_MEDIAPIPE33 == (31, None, 29, 32, None, 30)
    assert len(FACE68_FROM_MESH468) == 68
    assert all(1 <= len(idx) <= 2 and all(0 <= i < 468 for i in idx) for idx in FACE68_FROM_MESH468)
    assert len({idx for idx in FACE68_FROM_MESH468}) == 68
    assert HAND21_FROM_MEDIAPIPE21 == tuple(range(21))
    assert all(
        0 <= i < 33 for i in BODY_FROM_MEDIAPIPE33 + tuple(i for i in FOOT_FROM_MEDIAPIPE33 if i is not None)
    )
    mesh = np.arange(468 * 2, dtype=float).reshape(468, 2)
    face = face68_from_mesh(mesh)
    assert face.shape == (68, 2)
    np.testing.assert_allclose(face[3], (mesh[132] + mesh[58]) / 2)
    with pytest.raises(ValueError, match="468"):
        face68_from_mesh(np.zeros((68, 2)))


def test_holistic_to_wholebody_missing_parts() -> None:
    xy, conf = holistic_to_wholebody(None, None, None, None, None, np.array([5.0, 6.0]))
    assert xy.shape == (133, 2) and conf.shape == (133,)
    np.testing.assert_array_equal(conf, 0.0)
    np.testing.assert_allclose(xy, np.tile([5.0, 6.0], (133, 1)))
    pose_xy = np.arange(66, dtype=float).reshape(33, 2)
    vis = np.linspace(0.2, 1.0, 33)
    left = np.full((21, 2), 7.0)
    xy, conf = holistic_to_wholebody(pose_xy, vis, None, left, None, np.zeros(2))
    np.testing.assert_allclose(xy[:17], pose_xy[list(MEDIAPIPE33_TO_COCO17)])
    np.testing.assert_allclose(conf[:17], vis[list(MEDIAPIPE33_TO_COCO17)])
    assert conf[17] == vis[31] and conf[19] == vis[29] and conf[20] == vis[32] and conf[22] == vis[30]
    assert conf[18] == 0 and conf[21] == 0  # small toes are not produced
    np.testing.assert_array_equal(conf[23:91], 0.0)  # no face
    np.testing.assert_array_equal(conf[91:112], PART_CONFIDENCE)
    np.testing.assert_allclose(xy[91:112], 7.0)
    np.testing.assert_array_equal(conf[112:133], 0.0)  # no right hand
    np.testing.assert_allclose(xy[112:133], np.tile(pose_xy[16], (21, 1)))  # parked on the pose wrist


def test_model_complexity_not_bundled() -> None:
    with pytest.raises(ValueError, match="bundles only"):
        MediaPipeWholeBody(model_complexity=2)


def test_squat_hands_follow_the_subjects_sides(holistic: MediaPipeWholeBody, shared_data: Path) -> None:
    frame = _first_frame(shared_data / "gt" / "tfjs_pose_squats" / "pose_squats.mp4")
    h, w = frame.shape[:2]
    poses = holistic(Frame(0, 0.0, frame), np.array([[0.0, 0.0, w, h]]))
    assert poses.layout is COCO_WHOLEBODY133 and poses.xy.shape == (1, 133, 2)
    assert holistic.backend == "mediapipe:holistic"
    assert holistic.last_parts == {"body": True, "face": True, "left_hand": True, "right_hand": True}
    xy, conf = poses.xy[0], poses.confidence[0]
    np.testing.assert_array_equal(conf[[18, 21]], 0.0)
    np.testing.assert_array_equal(conf[23:133], PART_CONFIDENCE)
    left_wrist, right_wrist = xy[9], xy[10]
    assert np.linalg.norm(left_wrist - right_wrist) > 100  # the wrists are well apart in this frame
    # left hand root (91) on the left wrist, right hand root (112) on the right wrist
    assert np.linalg.norm(xy[91] - left_wrist) < 30 < np.linalg.norm(xy[91] - right_wrist)
    assert np.linalg.norm(xy[112] - right_wrist) < 30 < np.linalg.norm(xy[112] - left_wrist)


def test_face_order_on_seated_webcam(holistic: MediaPipeWholeBody, shared_data: Path) -> None:
    frame = _first_frame(shared_data / "clips" / "seated-webcam.mp4")
    h, w = frame.shape[:2]
    poses = holistic(Frame(0, 0.0, frame), np.array([[0.0, 0.0, w, h]]))
    assert holistic.last_parts["face"]
    face = poses.xy[0, 23:91]
    assert face[0, 0] < face[8, 0] < face[16, 0]  # jaw runs left to right of the image via the chin
    assert face[8, 1] > face[30, 1] > face[27, 1]  # chin below nose tip below nose bridge
    assert face[36:42, 0].mean() < face[42:48, 0].mean()  # image-left eye first
    assert face[17:27, 1].mean() < face[36:48, 1].mean() < face[48:68, 1].mean()  # brows, eyes, mouth
    assert face[48, 0] < face[54, 0]  # mouth corners
    nose = poses.xy[0, 0]
    assert np.linalg.norm(face[30] - nose) < 0.1 * np.linalg.norm(face[0] - face[16])
    # hands are out of view here: not produced -> confidence 0
    np.testing.assert_array_equal(poses.confidence[0, 91:133], 0.0)
