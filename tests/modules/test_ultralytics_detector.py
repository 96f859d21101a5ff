"""UltralyticsDetector: plumbing on an untrained YOLO11n built offline from the YAML ultralytics ships.

Random weights detect nothing meaningful, so these tests check the mapping, not accuracy. To get
boxes deterministically, the classification bias of one class ("cls7") is raised so that every
anchor scores it near 1; the model is saved as a local ``.pt`` and loaded through the adapter as a
user's real weights would be. Tests that need ultralytics/torch are skipped without the extra
(``bash scripts/install-extras.sh yolo``).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from heedful.modules.ultralytics_detector import UltralyticsDetector, resolve_model
from heedful.types import Detections, Frame

HAVE_YOLO = all(importlib.util.find_spec(m) is not None for m in ("torch", "ultralytics"))
needs_yolo = pytest.mark.skipif(
    not HAVE_YOLO, reason="needs heedful[yolo] (torch, ultralytics): bash scripts/install-extras.sh yolo"
)
IMGSZ = 320
PLANTED = 7  # the class whose score is forced high
NAMES = {i: f"cls{i}" for i in range(80)}


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A YOLO11n checkpoint with random weights, class names cls0..cls79 and class 7 planted."""
    if not HAVE_YOLO:  # not importorskip: the adapter must import ultralytics first (offline settings)
        pytest.skip("needs heedful[yolo] (torch, ultralytics): bash scripts/install-extras.sh yolo")
    import torch

    from heedful.modules.ultralytics_detector import _import_yolo

    yolo = _import_yolo()
    torch.manual_seed(0)
    model = yolo("yolo11n.yaml")
    head = model.model.model[-1]
    with torch.no_grad():
        for branch in head.cv3:
            bias = branch[-1].bias
            bias.fill_(-10.0)
            bias[PLANTED] = 10.0
    model.model.names = dict(NAMES)
    path = tmp_path_factory.mktemp("yolo") / "planted11n.pt"
    model.save(str(path))
    return path


@pytest.fixture(scope="module")
def detector(weights: Path) -> UltralyticsDetector:
    return UltralyticsDetector(weights, conf=0.25, imgsz=IMGSZ)


def _image(h: int = 200, w: int = 300, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


# -- model resolution: no ultralytics needed -------------------------------------------------------


def test_resolve_model_paths_names_and_yaml(tmp_path: Path) -> None:
    local = tmp_path / "mine.pt"
    local.write_bytes(b"x")
    assert resolve_model(local) == str(local)
    assert resolve_model("yolo11n.yaml") == "yolo11n.yaml"  # left to ultralytics' shipped configs
    weights_dir = tmp_path / "weights"
    weights_dir.mkdir()
    (weights_dir / "yolo11s.pt").write_bytes(b"x")
    assert resolve_model("yolo11s.pt", weights_dir) == str(weights_dir / "yolo11s.pt")
    with pytest.raises(ValueError, match="got ''"):
        resolve_model("  ")


@pytest.mark.parametrize("model", ["yolo11n.pt", "https://example.com/yolo11n.pt", "models/yolo11n.onnx"])
def test_missing_weights_say_how_to_get_them(
    model: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError) as info:
        resolve_model(model, tmp_path / "weights")
    msg = str(info.value)
    assert "never downloads" in msg and "internet" in msg
    assert f"--detector yolo:/path/to/{Path(model).name}" in msg


def test_bad_parameters_raise_before_loading() -> None:
    with pytest.raises(ValueError, match="conf"):
        UltralyticsDetector("yolo11n.yaml", conf=1.5)
    with pytest.raises(ValueError, match="iou"):
        UltralyticsDetector("yolo11n.yaml", iou=-0.1)
    with pytest.raises(ValueError, match="imgsz"):
        UltralyticsDetector("yolo11n.yaml", imgsz=8)


# -- the adapter on a real (untrained) model ------------------------------------------------------


def test_missing_extra_names_the_install_command(monkeypatch: pytest.MonkeyPatch) -> None:
    from heedful.modules.base import MissingDependencyError

    monkeypatch.setitem(sys.modules, "ultralytics", None)  # import ultralytics -> ImportError
    with pytest.raises(MissingDependencyError, match="bash scripts/install-extras.sh yolo"):
        UltralyticsDetector("yolo11n.yaml")


@needs_yolo
def test_import_is_offline_without_autoinstall(
    detector: UltralyticsDetector, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ultralytics.utils as uu
    import ultralytics.utils.checks as uc

    from heedful.modules.ultralytics_detector import _import_yolo

    if os.environ.get("YOLO_OFFLINE") == "1":
        assert uu.ONLINE is False
    # as if ultralytics had been imported before the adapter, with auto-install on
    monkeypatch.setenv("YOLO_AUTOINSTALL", "false")
    monkeypatch.setattr(uc, "AUTOINSTALL", True)
    _import_yolo()
    assert uc.AUTOINSTALL is False
    assert uc.check_requirements("heedful-no-such-package>=1") is False  # warns, installs nothing


@needs_yolo
def test_missing_named_weights_never_download(
    detector: UltralyticsDetector, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ultralytics.utils.downloads as downloads
    from ultralytics.utils import SETTINGS

    if (Path(SETTINGS["weights_dir"]) / "yolo11n.pt").exists():
        pytest.skip("yolo11n.pt is present in ultralytics' weights_dir")

    def no_download(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("a download was attempted")

    monkeypatch.setattr(downloads, "safe_download", no_download)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"--detector yolo:/path/to/yolo11n\.pt"):
        UltralyticsDetector("yolo11n.pt")


@needs_yolo
def test_detections_are_valid_boxes_in_the_image(detector: UltralyticsDetector) -> None:
    image = _image(200, 300)
    det = detector(Frame(0, 0.0, image))
    assert isinstance(det, Detections)
    assert 0 < len(det) <= 300
    assert det.xyxy.shape == (len(det), 4) and det.xyxy.dtype == np.float64
    assert np.all(det.xyxy[:, [0, 2]] >= 0) and np.all(det.xyxy[:, [0, 2]] <= 300)
    assert np.all(det.xyxy[:, [1, 3]] >= 0) and np.all(det.xyxy[:, [1, 3]] <= 200)
    assert np.all(det.xyxy[:, 2:] >= det.xyxy[:, :2])
    assert np.all(det.score >= 0.25) and np.all(det.score <= 1.0)
    assert set(det.class_id.tolist()) == {PLANTED}
    assert set(det.class_name.tolist()) == {NAMES[PLANTED]}
    assert np.all(det.track_id == -1)
    assert detector.backend == "ultralytics:planted11n.pt"
    assert detector.names == NAMES
    assert np.isfinite(detector.last_ms) and detector.last_ms > 0


@needs_yolo
def test_rgb_frames_reach_the_network_as_rgb(
    detector: UltralyticsDetector, monkeypatch: pytest.MonkeyPatch
) -> None:
    image = np.zeros((160, 224, 3), dtype=np.uint8)
    image[..., 0], image[..., 1], image[..., 2] = 200, 100, 50  # R, G, B
    sources: list[np.ndarray] = []
    predict = detector.model.predict

    def spy(source: np.ndarray, **kwargs: Any) -> Any:
        sources.append(source.copy())
        return predict(source, **kwargs)

    detector(Frame(0, 0.0, image))  # sets the predictor up, then hook the network it runs
    inputs: list[Any] = []
    hook = detector.model.predictor.model.register_forward_pre_hook(
        lambda module, args: inputs.append(args[0].detach().cpu().clone())
    )
    monkeypatch.setattr(detector.model, "predict", spy)
    try:
        detector(Frame(1, 0.1, image))
    finally:
        hook.remove()
    # ultralytics reads numpy arrays as BGR: the adapter hands it B, G, R ...
    assert len(sources) == 1
    np.testing.assert_array_equal(sources[0], image[:, :, ::-1])
    # ... and the tensor the network sees has R, G, B in channels 0, 1, 2 (0..1 scaled)
    assert len(inputs) == 1
    centre = inputs[0][0, :, inputs[0].shape[2] // 2, inputs[0].shape[3] // 2].float().numpy() * 255
    np.testing.assert_allclose(centre, [200, 100, 50], atol=1)


@needs_yolo
def test_classes_filter(weights: Path) -> None:
    frame = Frame(0, 0.0, _image(seed=1))
    only_planted = UltralyticsDetector(weights, imgsz=IMGSZ, classes=[NAMES[PLANTED]])
    assert only_planted.keep_ids == [PLANTED]
    kept = only_planted(frame)
    assert len(kept) > 0 and set(kept.class_name.tolist()) == {NAMES[PLANTED]}
    other = UltralyticsDetector(weights, imgsz=IMGSZ, classes=["cls3", "cls5"])
    assert other.keep_ids == [3, 5]
    assert len(other(frame)) == 0
    with pytest.raises(ValueError, match="unknown class names \\['person'\\]"):
        UltralyticsDetector(weights, classes=["person"])
    with pytest.raises(ValueError, match="at least one class"):
        UltralyticsDetector(weights, classes=[])


@needs_yolo
def test_registry_builds_it(weights: Path) -> None:
    from heedful.modules.registry import build_detector

    det = build_detector(f"yolo:{weights}")
    assert isinstance(det, UltralyticsDetector)
    assert det.name == "detector" and det.kind == "detector"
    assert det.backend == "ultralytics:planted11n.pt"
