"""OnnxDetector on the three shared COCO models, real clip frames and labelled COCO images."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from heedful.modules.onnx_detector import (
    COCO80_NAMES,
    OnnxDetector,
    _infer_layout,
    find_default_model,
    nms,
)
from heedful.types import Detections, Frame, box_iou

cv2 = pytest.importorskip("cv2")

MODELS = {
    "yolox_nano.onnx": "yolox",
    "picodet_s_320_coco.onnx": "picodet",
    "FastestDet.onnx": "fastestdet",
}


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
def detectors(shared_data: Path) -> dict[str, OnnxDetector]:
    return {name: OnnxDetector(shared_data / "models" / name) for name in MODELS}


@pytest.fixture(scope="module")
def frames(shared_data: Path) -> dict[str, np.ndarray]:
    # one-by-one-person: frame 0 is the empty room, frame 300 a man standing mid-frame;
    # bottles-hand frame 100 shows three bottles on a table.
    return {
        "empty": _clip_frame(shared_data, "one-by-one-person.mp4", 0),
        "person": _clip_frame(shared_data, "one-by-one-person.mp4", 300),
        "bottles": _clip_frame(shared_data, "bottles-hand.mp4", 100),
    }


@pytest.fixture(scope="module")
def coco(shared_data: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    folder = shared_data / "gt" / "coco_wholebody"
    labels = json.loads((folder / "test_coco_wholebody.json").read_text())
    out = []
    for im in labels["images"]:
        boxes = np.array([a["bbox"] for a in labels["annotations"] if a["image_id"] == im["id"]], float)
        boxes[:, 2:] += boxes[:, :2]  # xywh -> xyxy
        image = cv2.imread(str(folder / im["file_name"]))[:, :, ::-1]
        out.append((im["file_name"], np.ascontiguousarray(image), boxes))
    return out


def _check_valid(det: Detections, image: np.ndarray, conf: float) -> None:
    h, w = image.shape[:2]
    assert np.all(det.xyxy[:, 0] >= 0) and np.all(det.xyxy[:, 1] >= 0)
    assert np.all(det.xyxy[:, 2] <= w) and np.all(det.xyxy[:, 3] <= h)
    assert np.all(det.xyxy[:, 2] > det.xyxy[:, 0]) and np.all(det.xyxy[:, 3] > det.xyxy[:, 1])
    assert np.all((det.score >= conf) & (det.score <= 1.0))
    assert list(det.class_name) == [COCO80_NAMES[c] for c in det.class_id]
    assert np.all(det.track_id == -1)


@pytest.mark.parametrize("name", list(MODELS))
def test_auto_layout_and_backend(detectors: dict[str, OnnxDetector], name: str) -> None:
    det = detectors[name]
    assert det.layout == MODELS[name]
    assert det.backend == f"onnx:{MODELS[name]}:{name}"
    assert det.name == "detector"


def test_defaults_follow_models_json(detectors: dict[str, OnnxDetector]) -> None:
    got = {d.layout: (d.conf_threshold, d.nms_iou, d.input_hw) for d in detectors.values()}
    assert got == {
        "yolox": (0.3, 0.45, (416, 416)),
        "picodet": (0.4, 0.5, (320, 320)),
        "fastestdet": (0.65, 0.45, (352, 352)),
    }


@pytest.mark.parametrize("name", list(MODELS))
def test_people_match_coco_labels(detectors: dict[str, OnnxDetector], coco: list, name: str) -> None:
    det = detectors[name]
    for file_name, image, gt in coco:
        out = det._detect(image)
        _check_valid(out, image, det.conf_threshold)
        people = out.xyxy[out.class_name == "person"]
        assert len(people), f"{name}: no person in {file_name}"
        best = box_iou(gt, people).max(axis=1)
        assert best.max() > 0.5, f"{name}: best person IoU {best.max():.2f} in {file_name}"


def test_yolox_matches_most_labelled_people(detectors: dict[str, OnnxDetector], coco: list) -> None:
    det = detectors["yolox_nano.onnx"]
    matched = total = 0
    for _, image, gt in coco:
        out = det._detect(image)
        people = out.xyxy[out.class_name == "person"]
        matched += int(np.sum(box_iou(gt, people).max(axis=1) > 0.5)) if len(people) else 0
        total += len(gt)
    assert matched >= 10, f"yolox matched only {matched} of {total} labelled people"  # 11 of 14 seen


@pytest.mark.parametrize("name", list(MODELS))
def test_clip_frames(detectors: dict[str, OnnxDetector], frames: dict[str, np.ndarray], name: str) -> None:
    det = detectors[name]
    for image in frames.values():
        _check_valid(det._detect(image), image, det.conf_threshold)
    bottles = det._detect(frames["bottles"])
    assert np.sum(bottles.class_name == "bottle") >= 1
    person = det._detect(frames["person"])
    assert np.sum(person.class_name == "person") == 1
    (box,) = person.xyxy[person.class_name == "person"]
    h = frames["person"].shape[0]
    assert box[3] - box[1] > 0.5 * h  # the man fills most of the frame height


def test_yolox_counts_bottles_and_empty_room(
    detectors: dict[str, OnnxDetector], frames: dict[str, np.ndarray]
) -> None:
    det = detectors["yolox_nano.onnx"]
    assert np.sum(det._detect(frames["bottles"]).class_name == "bottle") == 3
    assert "person" not in set(det._detect(frames["empty"]).class_name)


def test_classes_filter(shared_data: Path, coco: list, frames: dict[str, np.ndarray]) -> None:
    only = OnnxDetector(shared_data / "models" / "yolox_nano.onnx", classes=["person"])
    everything = OnnxDetector(shared_data / "models" / "yolox_nano.onnx")
    image = coco[1][1]  # people with cars, an umbrella and a chair
    assert set(everything._detect(image).class_name) > {"person"}
    out = only._detect(image)
    assert len(out) and set(out.class_name) == {"person"}
    assert len(everything._detect(frames["bottles"])) and len(only._detect(frames["bottles"])) == 0
    bottles = OnnxDetector(shared_data / "models" / "FastestDet.onnx", classes=["bottle", "cup"])
    assert set(bottles._detect(frames["bottles"]).class_name) == {"bottle"}
    with pytest.raises(ValueError, match="unknown class"):
        OnnxDetector(shared_data / "models" / "yolox_nano.onnx", classes=["unicorn"])


def test_missing_model_path(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "yolox_nano.onnx"
    with pytest.raises(FileNotFoundError) as info:
        OnnxDetector(missing)
    assert str(missing) in str(info.value)
    assert "--models-dir" in str(info.value) and "HEEDFUL_MODELS" in str(info.value)


def test_unknown_layout_is_reported() -> None:
    outs = [SimpleNamespace(name="logits", shape=[1, 1000])]
    ins = [SimpleNamespace(name="data", shape=[1, 3, 224, 224])]
    with pytest.raises(ValueError, match=r"logits\(1, 1000\)"):
        _infer_layout(ins, outs, 80)
    assert _infer_layout(ins, [SimpleNamespace(name="o", shape=[1, 3549, 85])], 80) == "yolox"
    assert _infer_layout(ins, [SimpleNamespace(name="o", shape=[1, 85, 22, 22])], 80) == "fastestdet"


def test_nms_hand_made_boxes() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.8, 0.7])
    assert list(nms(boxes, scores, 0.5)) == [0, 2]
    assert list(nms(boxes, scores, 0.5, class_id=np.array([0, 1, 0]))) == [0, 1, 2]
    assert list(nms(boxes, scores, 0.5, class_id=np.array([3, 3, 3]))) == [0, 2]
    assert list(nms(boxes[::-1], scores, 0.5)) == [0, 1]  # highest score first, overlap suppressed
    assert list(nms(boxes, scores, 0.9)) == [0, 1, 2]  # IoU 0.68 is below 0.9
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5).shape == (0,)


def test_cost_estimate_updates(shared_data: Path, frames: dict[str, np.ndarray]) -> None:
    det = OnnxDetector(shared_data / "models" / "FastestDet.onnx", prior_ms=123.0)
    assert det.cost_ms == 123.0 and det.cost.count == 0
    frame = Frame(0, 0.0, frames["person"])
    for _ in range(det.cost.warmup):  # warm-up runs, not counted
        det(frame)
    assert det.cost.count == 0
    det(frame)
    det(frame)
    assert det.cost.count == 2
    assert det.cost_ms != 123.0 and det.last_ms > 0


def test_registry_sets_the_onnx_threads(shared_data: Path) -> None:
    """``build_detector(threads=)`` (several streams in one process) reaches the ONNX session."""
    from heedful.modules.registry import build_detector

    models = shared_data / "models"
    assert build_detector("auto", models, threads=1).session.get_session_options().intra_op_num_threads == 1
    assert build_detector("auto", models).session.get_session_options().intra_op_num_threads == 2
    with pytest.raises(ValueError, match="threads must be"):
        build_detector("auto", models, threads=0)
    from heedful.scale.serve import StreamSpec  # heedful serve's stream actors build theirs so

    make_det, _ = StreamSpec("clip.mp4", "out", models_dir=str(models), threads=1).factories()
    assert make_det().session.get_session_options().intra_op_num_threads == 1


def test_find_default_model(shared_data: Path, tmp_path: Path) -> None:
    assert find_default_model(shared_data / "models") == shared_data / "models" / "yolox_nano.onnx"
    assert find_default_model(tmp_path) is None
    (tmp_path / "FastestDet.onnx").write_bytes(b"")
    assert find_default_model(tmp_path) == tmp_path / "FastestDet.onnx"
    (tmp_path / "picodet_s_320_coco.onnx").write_bytes(b"")
    assert find_default_model(tmp_path) == tmp_path / "picodet_s_320_coco.onnx"
