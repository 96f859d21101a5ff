"""Build modules from short names, as the command line and config files give them.

Detector names: ``auto`` (the COCO detector when a model is found, else the embedded person
detector), ``yolox`` / ``picodet`` / ``fastestdet`` (the ONNX files in the models directory),
``onnx:PATH`` (any YOLOX/PicoDet/FastestDet-layout ONNX file), ``mediapipe`` (BlazePose person
detector, pip only), ``yolo:MODEL`` (ultralytics, ``bash scripts/install-extras.sh yolo``).
Pose names: ``wholebody`` (MediaPipe Holistic mapped to COCO-WholeBody-133), ``body`` (MediaPipe
Pose mapped to COCO-17), ``rtm:POSE_ONNX`` (an rtmlib RTMW/DWPose/RTMPose ONNX file, ``heedful[rtm]``),
``none``.
"""

from __future__ import annotations

from pathlib import Path

from heedful.modules.base import DetectorModule, PoseModule
from heedful.paths import models_dir as default_models_dir

ONNX_FILES = {
    "yolox": "yolox_nano.onnx",
    "picodet": "picodet_s_320_coco.onnx",
    "fastestdet": "FastestDet.onnx",
}
DETECTORS = ("auto", *ONNX_FILES, "onnx:PATH", "mediapipe", "yolo:MODEL")
POSES = ("wholebody", "body", "rtm:PATH", "none")


def build_detector(name: str, models_dir: str | Path | None = None) -> DetectorModule:
    """The detector module called ``name`` (see the module docstring)."""
    folder = Path(models_dir) if models_dir else default_models_dir()
    if name == "auto":
        from heedful.modules.onnx_detector import find_default_model

        found = find_default_model(folder) if folder else None
        if found is not None:
            return _onnx(found)
        return build_detector("mediapipe")
    if name in ONNX_FILES:
        if folder is None:
            raise FileNotFoundError(
                f"detector {name!r} needs {ONNX_FILES[name]} but no models directory was found: "
                "pass --models-dir DIR or set HEEDFUL_MODELS"
            )
        return _onnx(folder / ONNX_FILES[name])
    if name.startswith("onnx:"):
        return _onnx(Path(name[5:]))
    if name == "mediapipe":
        from heedful.modules.mediapipe_person import MediaPipePersonDetector

        return MediaPipePersonDetector()
    if name.startswith("yolo:"):
        from heedful.modules.ultralytics_detector import UltralyticsDetector

        return UltralyticsDetector(name[5:])
    raise ValueError(f"unknown detector {name!r}; valid: {', '.join(DETECTORS)}")


def _onnx(path: Path) -> DetectorModule:
    from heedful.modules.onnx_detector import OnnxDetector

    return OnnxDetector(path)


def build_pose(name: str) -> PoseModule | None:
    """The pose module called ``name``, or None for ``none``."""
    if name == "none":
        return None
    if name == "wholebody":
        from heedful.modules.mediapipe_holistic import MediaPipeWholeBody

        return MediaPipeWholeBody()
    if name == "body":
        from heedful.modules.mediapipe_pose import MediaPipePose

        return MediaPipePose()
    if name.startswith("rtm:"):
        from heedful.modules.rtm_pose import RtmWholeBody

        return RtmWholeBody(name[4:])
    raise ValueError(f"unknown pose module {name!r}; valid: {', '.join(POSES)}")
