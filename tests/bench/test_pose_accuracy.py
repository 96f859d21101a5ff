"""Pose accuracy bench: OKS wiring on a perfect fake module, and real MediaPipe figures vs labels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from heedful.bench import pose_accuracy
from heedful.bench.pose_accuracy import (
    POSETRACK_SCORED,
    WHOLEBODY_PARTS,
    _find_image,
    evaluate_posetrack,
    evaluate_wholebody,
)
from heedful.layouts import COCO17, COCO_WHOLEBODY133, KeypointLayout
from heedful.modules.base import PoseModule

pytest.importorskip("cv2")

_WB = ("keypoints", "foot_kpts", "face_kpts", "lefthand_kpts", "righthand_kpts")


class _Oracle(PoseModule):
    """Returns the labels of the person whose box it is given (shifted by ``offset`` px)."""

    backend = "test:oracle"

    def __init__(self, layout: KeypointLayout, labels: dict[tuple, np.ndarray], offset: float = 0.0) -> None:
        super().__init__()
        self.layout, self.labels, self.offset = layout, labels, offset

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy = self.labels[tuple(np.round(box, 3))][:, :2] + self.offset
        return xy, np.ones(len(xy))


def _labels(
    gt_path: Path, fields: tuple[str, ...], take: np.ndarray | None = None
) -> dict[tuple, np.ndarray]:
    gt = json.loads(gt_path.read_text())
    out = {}
    for a in gt["annotations"]:
        x, y, w, h = a["bbox"]
        k = np.concatenate([np.asarray(a[f], dtype=float).reshape(-1, 3) for f in fields])
        out[tuple(np.round([x, y, x + w, y + h], 3))] = k if take is None else k[take]
    return out


@pytest.fixture(scope="module")
def wb_paths(shared_data: Path) -> tuple[Path, Path]:
    folder = shared_data / "gt" / "coco_wholebody"
    return folder / "test_coco_wholebody.json", folder


@pytest.fixture(scope="module")
def pt_paths(shared_data: Path) -> tuple[Path, Path]:
    folder = shared_data / "gt" / "posetrack18"
    return folder / "test_posetrack18_val.json", folder / "images"


def test_perfect_predictions_score_one(wb_paths: tuple[Path, Path]) -> None:
    gt_path, images = wb_paths
    res = evaluate_wholebody(_Oracle(COCO_WHOLEBODY133, _labels(gt_path, _WB)), gt_path, images)
    assert set(res["mean_oks"]) == {"wholebody", *WHOLEBODY_PARTS}
    for key, value in res["mean_oks"].items():
        assert value == pytest.approx(1.0), key
    assert res["num_people"]["wholebody"] == 12  # 14 people, 2 without any visible label
    assert res["num_people"]["face"] == 4 and res["num_people"]["body"] == 12
    assert all("found" in p for p in res["per_person"]) and res["found_fraction"]["face"] == 1.0
    body = evaluate_wholebody(_Oracle(COCO17, _labels(gt_path, ("keypoints",))), gt_path, images)
    assert body["mean_oks"] == {"body": pytest.approx(1.0)}
    shifted = evaluate_wholebody(
        _Oracle(COCO17, _labels(gt_path, ("keypoints",)), offset=5.0), gt_path, images
    )
    assert 0.3 < shifted["mean_oks"]["body"] < 1.0


def test_posetrack_wiring(pt_paths: tuple[Path, Path]) -> None:
    gt_path, images = pt_paths
    assert _find_image(images, "images/val/012834_mpii_test/000000.jpg").name == "012834_mpii_test_000000.jpg"
    res = evaluate_posetrack(_Oracle(COCO17, _labels(gt_path, ("keypoints",))), gt_path, images)
    assert res["mean_oks"]["body"] == pytest.approx(1.0) and res["num_people"]["body"] == 14
    assert 1 not in POSETRACK_SCORED and 2 not in POSETRACK_SCORED and len(POSETRACK_SCORED) == 15


def test_mediapipe_against_labels(wb_paths: tuple[Path, Path], pt_paths: tuple[Path, Path]) -> None:
    pytest.importorskip("mediapipe")
    from heedful.modules.mediapipe_holistic import MediaPipeWholeBody
    from heedful.modules.mediapipe_pose import MediaPipePose

    pose, holistic = MediaPipePose(), MediaPipeWholeBody()
    try:
        body = evaluate_wholebody(pose, *wb_paths)
        assert body["layout"] == "coco17" and body["mean_oks"]["body"] > 0.6  # measured 0.74
        assert body["crop_ms"]["n"] == 11 and body["crop_ms"]["median"] > 0
        wb = evaluate_wholebody(holistic, *wb_paths)
        means = wb["mean_oks"]
        assert means["body"] > 0.6 and means["face"] > 0.6 and means["wholebody"] > 0.4  # 0.74, 0.86, 0.56
        assert all(0.0 <= v <= 1.0 for v in means.values())
        pt = evaluate_posetrack(pose, *pt_paths)
        assert pt["mean_oks"]["body"] > 0.5  # measured 0.64 (crowded 1920x1080 frames)
    finally:
        pose.close()
        holistic.close()


def test_main_writes_json(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = {"coco_wholebody": {"pose": {"mean_oks": {"body": 0.5}, "crop_ms": {"mean": 1.0}}}}
    monkeypatch.setattr(pose_accuracy, "run_all", lambda root: fake)
    out = tmp_path / "docs" / "pose_accuracy.json"
    assert pose_accuracy.main(["--out", str(out), "--data", str(tmp_path)]) == 0
    assert json.loads(out.read_text()) == fake
