"""Build modules from short names, as the command line and config files give them.

Detector names: ``auto`` (the COCO detector when a model is found, else the embedded person
detector), ``yolox`` / ``picodet`` / ``fastestdet`` (the ONNX files in the models directory),
``onnx:PATH`` (any YOLOX/PicoDet/FastestDet-layout ONNX file), ``mediapipe`` (BlazePose person
detector, pip only), ``yolo:MODEL`` (ultralytics, ``bash scripts/install-extras.sh yolo``).
Pose names: ``wholebody`` (MediaPipe Holistic mapped to COCO-WholeBody-133), ``parts`` (MediaPipe
Pose, Hands and Face Mesh, each on its own crop, merged onto COCO-WholeBody-133), ``body`` (MediaPipe
Pose mapped to COCO-17), ``rtm:POSE_ONNX`` (an rtmlib RTMW/DWPose/RTMPose ONNX file, ``heedful[rtm]``),
``none``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from heedful.modules.accel import parse_device
from heedful.modules.base import DetectorModule, PoseModule
from heedful.paths import models_dir as default_models_dir

ONNX_FILES = {
    "yolox": "yolox_nano.onnx",
    "picodet": "picodet_s_320_coco.onnx",
    "fastestdet": "FastestDet.onnx",
}
DETECTORS = ("auto", *ONNX_FILES, "onnx:PATH", "mediapipe", "yolo:MODEL")
POSES = ("wholebody", "parts", "body", "rtm:PATH", "none")


def build_detector(
    name: str,
    models_dir: str | Path | None = None,
    *,
    device: str = "cpu",
    conf: float | None = None,
    classes: Sequence[str] | None = None,
    threads: int | None = None,
) -> DetectorModule:
    """The detector module called ``name`` (see the module docstring), on ``device`` (cpu,
    cuda[:N], tensorrt[:N], openvino: heedful.modules.accel), keeping detections of score >=
    ``conf`` (default: the model's own threshold) and of the class names ``classes`` (default
    all); ``threads``: an ONNX model's intra-op CPU threads (default the module's own, 2)."""
    if threads is not None and not (isinstance(threads, int) and threads >= 1):
        raise ValueError(f"threads must be a whole number >= 1, got {threads!r}")
    if conf is not None and not 0.0 <= conf <= 1.0:
        raise ValueError(f"conf must be within [0, 1], got {conf}")
    kind, index = parse_device(device)  # checked before any model loads
    folder = Path(models_dir) if models_dir else default_models_dir()
    if name == "auto":
        from heedful.modules.onnx_detector import find_default_model

        found = find_default_model(folder) if folder else None
        if found is not None:
            return _onnx(found, device, conf, classes, threads)
        fallback = build_detector("mediapipe", device=device, conf=conf, classes=classes)
        where = f"in {folder}" if folder else "(no models directory: --models-dir or HEEDFUL_MODELS)"
        fallback.choice_note = (
            f"no COCO ONNX detector found {where}: MediaPipe's person detector, people only"
        )
        return fallback
    if name in ONNX_FILES:
        if folder is None:
            raise FileNotFoundError(
                f"detector {name!r} needs {ONNX_FILES[name]} but no models directory was found: "
                "pass --models-dir DIR or set HEEDFUL_MODELS"
            )
        return _onnx(folder / ONNX_FILES[name], device, conf, classes, threads)
    if name.startswith("onnx:"):
        return _onnx(Path(name[5:]), device, conf, classes, threads)
    if name == "mediapipe":
        from heedful.modules.mediapipe_person import MediaPipePersonDetector

        if classes is not None and list(classes) != ["person"]:
            raise ValueError(f"the mediapipe detector finds people only; classes {list(classes)} asked for")
        detector = MediaPipePersonDetector() if conf is None else MediaPipePersonDetector(min_score=conf)
        if kind != "cpu":
            detector.device_note = f"{device} requested: MediaPipe's person detector runs on the CPU"
        return detector
    if name.startswith("yolo:"):
        from heedful.modules.ultralytics_detector import UltralyticsDetector

        if kind in ("tensorrt", "openvino"):
            raise ValueError(
                f"--device {device}: the yolo: detector takes cpu or cuda[:N] (export the model for {kind})"
            )
        options: dict = {"device": "cpu" if kind == "cpu" else f"cuda:{index}", "classes": classes}
        if conf is not None:
            options["conf"] = conf
        yolo = UltralyticsDetector(name[5:], **options)
        yolo.device = options["device"]
        if str(name).lower().endswith((".pt", ".pth")):
            # ultralytics loads its checkpoints with torch.load(weights_only=False): a pickle
            yolo.choice_note = (
                "its .pt weights were unpickled (a weights file can run code: load only files you trust)"
            )
        return yolo
    raise ValueError(f"unknown detector {name!r}; valid: {', '.join(DETECTORS)}")


def _onnx(
    path: Path, device: str, conf: float | None, classes: Sequence[str] | None, threads: int | None = None
) -> DetectorModule:
    from heedful.modules.onnx_detector import OnnxDetector

    if threads is None:
        return OnnxDetector(path, conf_threshold=conf, classes=classes, device=device)
    return OnnxDetector(path, conf_threshold=conf, classes=classes, device=device, num_threads=threads)


def build_pose(name: str, *, device: str = "cpu") -> PoseModule | None:
    """The pose module called ``name``, or None for ``none``; ``device`` as for
    :func:`build_detector` (MediaPipe's solutions run on the CPU whatever is asked, and say so)."""
    kind, _ = parse_device(device)
    if name == "none":
        return None
    module: PoseModule
    if name == "wholebody":
        from heedful.modules.mediapipe_holistic import MediaPipeWholeBody

        module = MediaPipeWholeBody()
    elif name == "parts":
        from heedful.modules.mediapipe_parts import MediaPipeParts

        module = MediaPipeParts()
    elif name == "body":
        from heedful.modules.mediapipe_pose import MediaPipePose

        module = MediaPipePose()
    elif name.startswith("rtm:"):
        from heedful.modules.rtm_pose import RtmWholeBody

        return RtmWholeBody(name[4:], device=device)
    else:
        raise ValueError(f"unknown pose module {name!r}; valid: {', '.join(POSES)}")
    if kind != "cpu":
        module.device_note = f"{device} requested: MediaPipe's Python solutions run on the CPU"
    return module
