"""Ultralytics YOLO detectors (``--detector yolo:MODEL``), the ``heedful[yolo]`` extra.

Install with ``bash scripts/install-extras.sh yolo``, not ``pip install ultralytics``: ultralytics
declares ``opencv-python``, a second cv2 distribution beside mediapipe's
``opencv-contrib-python``, so the script installs ultralytics with ``--no-deps`` and its other
requirements through the extra.

``MODEL`` is a local weights file or exported model (``.pt``, ``.onnx``, ...), a model name that
ultralytics has in its weights folder (``yolo settings`` shows ``weights_dir``), or a model YAML
such as ``yolo11n.yaml`` (ultralytics ships these; the model is built with random weights, which
is only useful to test the plumbing). heedful never downloads weights: a name like ``yolo11n.pt``
that is not found locally raises :class:`FileNotFoundError` saying how to get the file.

Before ultralytics is first imported the adapter sets (unless already set):

* ``YOLO_OFFLINE=1``: ultralytics' import-time online check (DNS look-ups of public resolvers)
  is skipped, so it never tries a download or sends usage events;
* ``YOLO_AUTOINSTALL=false``: its ``check_requirements`` only warns about a missing package
  instead of running ``pip install`` at run time (which could bring in ``opencv-python``).

Set them differently in the environment to override. Both are read when ultralytics is imported;
if it was imported before this module, only auto-install is still turned off (in
``ultralytics.utils.checks``). ultralytics also sets ``OMP_NUM_THREADS=1`` on import when unset;
the adapter removes it again so that it does not leak into child processes (torch's CPU thread
count is set by ultralytics on the first prediction anyway: ``min(8, cpu_count - 1)``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from heedful.modules.base import DetectorModule, require
from heedful.types import Detections

INSTALL_COMMAND = "bash scripts/install-extras.sh yolo"
_REMOTE_PREFIXES = ("http://", "https://", "ul://", "gs://", "s3://")
_YAML_SUFFIXES = (".yaml", ".yml")
_TRUE = {"1", "true", "yes", "on", "y", "t"}  # ultralytics.utils.env_bool


def _import_yolo() -> Any:
    """``ultralytics.YOLO``, imported offline and without auto-install."""
    require("torch", "yolo", command=INSTALL_COMMAND)
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_AUTOINSTALL", "false")
    omp_unset = "OMP_NUM_THREADS" not in os.environ
    try:
        require("ultralytics", "yolo", command=INSTALL_COMMAND)
        import ultralytics.utils.checks as checks
        from ultralytics import YOLO
    finally:
        if omp_unset:
            os.environ.pop("OMP_NUM_THREADS", None)
    if os.environ["YOLO_AUTOINSTALL"].strip().lower() not in _TRUE:
        checks.AUTOINSTALL = False  # read at import: force it if ultralytics was imported before us
    return YOLO


def _missing_weights(model: str) -> FileNotFoundError:
    name = Path(model).name or model
    return FileNotFoundError(
        f"YOLO model {model!r} not found locally, and heedful never downloads weights at run time "
        f"(this machine may be offline). Download the weights on a machine with internet, e.g. "
        f"`python -c \"from ultralytics import YOLO; YOLO('{name}')\"` saves {name} in the working "
        f"folder, copy the file here and pass its path: --detector yolo:/path/to/{name}. A model "
        f"YAML such as 'yolo11n.yaml' builds an untrained model offline (random weights, for tests)."
    )


def resolve_model(model: str | Path, weights_dir: str | Path | None = None) -> str:
    """What to give ``YOLO(...)`` for ``model``, or raise if that would need a download.

    An existing path is returned as is (``~`` expanded); a YAML name is left to ultralytics, which
    looks it up among the configs it ships; a bare name is looked up in ``weights_dir``
    (ultralytics' weights folder). Anything else, URLs included, raises
    :class:`FileNotFoundError` naming the way to get the weights.
    """
    text = str(model).strip()
    if not text:
        raise ValueError("the YOLO model must be a weights path, a model name or a YAML, got ''")
    if text.lower().startswith(_REMOTE_PREFIXES):
        raise _missing_weights(text)
    path = Path(text).expanduser()
    if path.exists():
        return str(path)
    if path.suffix.lower() in _YAML_SUFFIXES:
        return text
    if weights_dir is not None and len(path.parts) == 1:
        candidate = Path(weights_dir) / path.name
        if candidate.exists():
            return str(candidate)
    raise _missing_weights(text)


class UltralyticsDetector(DetectorModule):
    """A YOLO detector served by ultralytics (PyTorch, or whatever format ``model`` is in).

    ``conf`` / ``iou`` are the score threshold and NMS IoU, ``imgsz`` the inference size (long
    side), ``device`` a torch device (``"cpu"``, ``"0"``, ``"cuda:0"``, ...). ``classes`` keeps
    only detections of these class names (the model's ``names``). Images given to
    :meth:`_detect` are RGB uint8; ultralytics reads numpy arrays as BGR, so they are converted.
    """

    def __init__(
        self,
        model: str | Path,
        conf: float = 0.25,
        iou: float = 0.45,
        imgsz: int = 640,
        device: str = "cpu",
        classes: Sequence[str] | None = None,
        prior_ms: float = 40.0,
    ) -> None:
        super().__init__(prior_ms=prior_ms)
        if not 0.0 <= conf <= 1.0:
            raise ValueError(f"conf must be within [0, 1], got {conf}")
        if not 0.0 <= iou <= 1.0:
            raise ValueError(f"iou must be within [0, 1], got {iou}")
        if int(imgsz) != imgsz or imgsz < 32:
            raise ValueError(f"imgsz must be an integer >= 32, got {imgsz}")
        yolo = _import_yolo()
        from ultralytics.utils import SETTINGS

        source = resolve_model(model, SETTINGS.get("weights_dir"))
        try:
            self.model = yolo(source)
        except ConnectionError as exc:  # a download ultralytics attempted despite the checks above
            raise _missing_weights(str(model)) from exc
        self.names: dict[int, str] = {int(k): str(v) for k, v in dict(self.model.names).items()}
        self.model_files = (Path(source),) if Path(source).is_file() else ()
        self.conf = float(conf)
        self.iou = float(iou)
        self.imgsz = int(imgsz)
        self.device = str(device)
        self.keep_ids: list[int] | None = None
        if classes is not None:
            if isinstance(classes, str):
                classes = [classes]
            if not classes:
                raise ValueError("classes must name at least one class (or be None for all)")
            ids = {name: i for i, name in sorted(self.names.items(), reverse=True)}  # first id wins
            unknown = [c for c in classes if c not in ids]
            if unknown:
                known = list(self.names.values())
                shown = ", ".join(map(repr, known[:20])) + (", ..." if len(known) > 20 else "")
                raise ValueError(f"unknown class names {unknown}; this model's {len(known)} classes: {shown}")
            self.keep_ids = sorted({ids[c] for c in classes})
        self.backend = f"ultralytics:{Path(str(model)).name}"

    def _detect(self, image: np.ndarray) -> Detections:
        h, w = image.shape[:2]
        bgr = np.ascontiguousarray(image[:, :, ::-1])
        results = self.model.predict(
            bgr,
            conf=self.conf,
            iou=self.iou,
            imgsz=self.imgsz,
            device=self.device,
            classes=self.keep_ids,
            verbose=False,
        )
        boxes = results[0].boxes
        if boxes is None or len(boxes) == 0:
            return Detections.empty()
        xyxy = boxes.xyxy.detach().cpu().numpy().astype(np.float64).reshape(-1, 4)
        score = boxes.conf.detach().cpu().numpy().astype(np.float64).reshape(-1)
        cls = boxes.cls.detach().cpu().numpy().astype(np.int64).reshape(-1)
        xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0, w)
        xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0, h)
        names = np.array([self.names.get(int(c), str(int(c))) for c in cls], dtype=object)
        return Detections(xyxy, np.clip(score, 0.0, 1.0), cls, names)
