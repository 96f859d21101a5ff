"""MediaPipePose: crops, mapping to COCO-17, model_complexity guard, per-track instances."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from heedful.layouts import COCO17, MEDIAPIPE33
from heedful.modules.mediapipe_pose import MediaPipePose, check_model_complexity, padded_crop_box
from heedful.types import Frame, Poses

cv2 = pytest.importorskip("cv2")
pytest.importorskip("mediapipe")


def _rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path))
    assert bgr is not None, path
    return np.ascontiguousarray(bgr[:, :, ::-1])


def _video_frames(path: Path, n: int) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    try:
        for _ in range(n):
            ok, bgr = cap.read()
            assert ok
            frames.append(np.ascontiguousarray(bgr[:, :, ::-1]))
    finally:
        cap.release()
    return frames


@pytest.fixture(scope="module")
def pose() -> MediaPipePose:
    module = MediaPipePose()
    yield module
    module.close()


@pytest.fixture(scope="module")
def skier(shared_data: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    folder = shared_data / "gt" / "coco_wholebody"
    gt = json.loads((folder / "test_coco_wholebody.json").read_text())
    ann = next(a for a in gt["annotations"] if a["image_id"] == 785)
    x, y, w, h = ann["bbox"]
    return (
        _rgb(folder / "000000000785.jpg"),
        np.array([x, y, x + w, y + h]),
        np.array(ann["keypoints"]).reshape(17, 3),
    )


@pytest.mark.parametrize("complexity", [0, 2])
def test_model_complexity_not_bundled(complexity: int) -> None:
    with pytest.raises(ValueError, match="bundles only .*model_complexity=1"):
        MediaPipePose(model_complexity=complexity)
    with pytest.raises(ValueError, match="downloaded"):
        check_model_complexity(complexity)
    assert check_model_complexity(1) == 1


def test_bad_layout_and_padding() -> None:
    with pytest.raises(ValueError, match="layout"):
        MediaPipePose(layout="coco133")
    with pytest.raises(ValueError, match="padding"):
        MediaPipePose(padding=-0.1)


def test_padded_crop_box_stays_in_image() -> None:
    assert padded_crop_box(np.array([10.0, 10.0, 110.0, 210.0]), 640, 480, 0.2) == (0, 0, 130, 250)
    assert padded_crop_box(np.array([600.0, 400.0, 640.0, 480.0]), 640, 480, 0.5) == (580, 360, 640, 480)


def test_skier_coco17(pose: MediaPipePose, skier: tuple) -> None:
    image, box, kpts = skier
    before = image.copy()
    poses = pose(Frame(0, 0.0, image), box[None])
    assert isinstance(poses, Poses) and poses.layout is COCO17 and poses.xy.shape == (1, 17, 2)
    assert pose.backend == "mediapipe:pose" and pose.layout is COCO17
    np.testing.assert_array_equal(image, before)  # the grey mask is painted on a copy
    xy, conf = poses.xy[0], poses.confidence[0]
    assert np.all((conf >= 0) & (conf <= 1)) and conf.mean() > 0.5
    x0, y0, x1, y1 = padded_crop_box(box, image.shape[1], image.shape[0], pose.padding)
    assert np.all(
        (xy[:, 0] >= x0 - 10) & (xy[:, 0] <= x1 + 10) & (xy[:, 1] >= y0 - 10) & (xy[:, 1] <= y1 + 10)
    )
    diag = np.hypot(box[2] - box[0], box[3] - box[1])
    for k in (9, 10):  # wrists near the labelled wrists (subject's left / right kept apart)
        assert kpts[k, 2] > 0
        assert np.linalg.norm(xy[k] - kpts[k, :2]) < 0.06 * diag
    assert np.linalg.norm(xy[9] - kpts[9, :2]) < np.linalg.norm(xy[9] - kpts[10, :2])
    assert len(pose.last_crop_ms) == 1 and pose.last_crop_ms[0] > 0


def test_no_person_and_degenerate_box(pose: MediaPipePose) -> None:
    blank = np.full((200, 200, 3), 90, dtype=np.uint8)
    poses = pose(Frame(0, 0.0, blank), np.array([[20.0, 20.0, 180.0, 180.0], [50.0, 50.0, 50.5, 50.5]]))
    assert poses.xy.shape == (2, 17, 2)
    np.testing.assert_array_equal(poses.confidence, 0.0)
    np.testing.assert_allclose(poses.xy[0], np.tile([100.0, 100.0], (17, 1)))  # box centre
    assert len(pose(Frame(1, 0.1, blank), np.zeros((0, 4)))) == 0


def test_squats_match_reference_blazepose(shared_data: Path) -> None:
    folder = shared_data / "gt" / "tfjs_pose_squats"
    ref = np.asarray(json.loads((folder / "pose_squats.full.json").read_text()))[..., :2]
    frames = _video_frames(folder / "pose_squats.mp4", 4)
    module = MediaPipePose(layout="mediapipe33", per_track_instances=True, max_instances=2)
    try:
        errors = []
        for i, frame in enumerate(frames):
            h, w = frame.shape[:2]
            boxes = np.array([[0.0, 0.0, w, h]] * 3)
            poses = module(Frame(i, i / 5, frame), boxes, track_ids=np.array([3, 4, 5 if i % 2 else 3]))
            assert poses.layout is MEDIAPIPE33 and poses.xy.shape == (3, 33, 2)
            np.testing.assert_array_equal(poses.track_id, [3, 4, 5 if i % 2 else 3])
            errors.append(np.linalg.norm(poses.xy[0] - ref[i], axis=1))
            assert module.num_track_instances <= 2  # bounded LRU
        assert np.median(errors) < 15.0  # measured ~5 px on this 720x1280 video
    finally:
        module.close()
