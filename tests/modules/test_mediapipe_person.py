"""MediaPipePersonDetector: the BlazePose detector-only graph on labelled COCO images and real clips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from heedful.modules.mediapipe_person import ROI_SCALE, MediaPipePersonDetector, roi_box_from_keypoints
from heedful.types import Detections, Frame, box_iou

cv2 = pytest.importorskip("cv2")
pytest.importorskip("mediapipe")


def _rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path))
    assert bgr is not None, path
    return np.ascontiguousarray(bgr[:, :, ::-1])


def _clip_frame(root: Path, clip: str, index: int) -> np.ndarray:
    cap = cv2.VideoCapture(str(root / "clips" / clip))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, bgr = cap.read()
    finally:
        cap.release()
    assert ok, f"could not read frame {index} of {clip}"
    return np.ascontiguousarray(bgr[:, :, ::-1])


@pytest.fixture(scope="module")
def detector() -> MediaPipePersonDetector:
    det = MediaPipePersonDetector()
    yield det
    det.close()


def test_roi_box_is_mediapipe_square_clipped() -> None:
    # hips at (100, 120), size point 80 px above: d = 80, half side = 1.25 * 80 = 100
    box = roi_box_from_keypoints(np.array([100.0, 120.0]), np.array([100.0, 40.0]), 1000, 1000)
    np.testing.assert_allclose(box, [0.0, 20.0, 200.0, 220.0])
    assert ROI_SCALE == 1.25
    clipped = roi_box_from_keypoints(np.array([10.0, 10.0]), np.array([10.0, 90.0]), 50, 60)
    np.testing.assert_allclose(clipped, [0.0, 0.0, 50.0, 60.0])
    # rotation does not change the (axis-aligned) square: same distance, other direction
    rotated = roi_box_from_keypoints(np.array([100.0, 120.0]), np.array([180.0, 120.0]), 1000, 1000)
    np.testing.assert_allclose(rotated, box)


def test_bad_parameters_raise() -> None:
    with pytest.raises(ValueError, match="min_score"):
        MediaPipePersonDetector(min_score=1.5)
    with pytest.raises(ValueError, match="roi_scale"):
        MediaPipePersonDetector(roi_scale=0)
    with pytest.raises(ValueError, match="max_detections"):
        MediaPipePersonDetector(max_detections=0)


def test_large_person_coco_image(detector: MediaPipePersonDetector, shared_data: Path) -> None:
    folder = shared_data / "gt" / "coco_wholebody"
    gt = json.loads((folder / "test_coco_wholebody.json").read_text())
    image = _rgb(folder / "000000000785.jpg")  # one skier filling most of the frame
    ann = next(a for a in gt["annotations"] if a["image_id"] == 785)
    x, y, w, h = ann["bbox"]
    gt_box = np.array([[x, y, x + w, y + h]])
    dets = detector(Frame(0, 0.0, image))
    assert isinstance(dets, Detections) and len(dets) == 1
    assert detector.backend == "mediapipe:blazepose-detector"
    assert dets.class_id.tolist() == [0] and dets.class_name.tolist() == ["person"]
    assert 0.6 <= dets.score[0] <= 1.0
    box = dets.xyxy[0]
    assert 0 <= box[0] < box[2] <= image.shape[1] and 0 <= box[1] < box[3] <= image.shape[0]
    # the ROI square contains (almost all of) the labelled person box and overlaps it
    inter = np.prod(np.clip(np.minimum(box[2:], gt_box[0, 2:]) - np.maximum(box[:2], gt_box[0, :2]), 0, None))
    assert inter / (w * h) > 0.95
    assert box_iou(dets.xyxy, gt_box)[0, 0] > 0.35


def test_person_walks_in_and_empty_room(detector: MediaPipePersonDetector, shared_data: Path) -> None:
    person = detector(Frame(0, 0.0, _clip_frame(shared_data, "one-by-one-person.mp4", 100)))
    assert len(person) >= 1 and person.score[0] > 0.9
    b = person.xyxy[0]
    assert (b[2] - b[0]) > 200 and (b[3] - b[1]) > 200  # a full-body square, not the face box
    empty = detector(Frame(1, 0.1, _clip_frame(shared_data, "one-by-one-person.mp4", 0)))
    assert len(empty) == 0  # the table scores ~0.5, below the 0.6 default
    assert np.isfinite(detector.last_ms) and detector.last_ms > 0


def test_seated_webcam_and_blank(detector: MediaPipePersonDetector, shared_data: Path) -> None:
    frame = _clip_frame(shared_data, "seated-webcam.mp4", 0)
    dets = detector(Frame(0, 0.0, frame))
    assert len(dets) == 1
    h, w = frame.shape[:2]
    assert box_iou(dets.xyxy, np.array([[0, 0, w, h]]))[0, 0] > 0.8  # close-up: the ROI fills the frame
    blank = detector(Frame(1, 0.1, np.full((240, 320, 3), 127, dtype=np.uint8)))
    assert len(blank) == 0 and blank.xyxy.shape == (0, 4)
