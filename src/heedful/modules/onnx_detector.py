"""COCO object detectors in ONNX, run with onnxruntime on CPU.

Three layouts are supported, each processed exactly as ``<data root>/models/models.json`` says:

* ``yolox`` (``yolox_nano.onnx``): one output (1, N, 85). Raw 0..255 **BGR** input, top-left
  letterbox on a 114 canvas; ``score = obj * cls``; conf 0.3, per-class NMS IoU 0.45.
* ``picodet`` (``picodet_s_320_coco.onnx``): 8 outputs, sigmoided scores and 4 x 8-bin distance
  distributions for strides 8-64. BGR, keep-ratio INTER_AREA resize centred and 0-padded, then
  ``(x - mean) / std``; conf 0.4, per-class NMS IoU 0.5.
* ``fastestdet`` (``FastestDet.onnx``): one stride-16 map (1, 85, H, W). Plain INTER_AREA resize,
  BGR ``x / 255``; ``score = obj**0.6 * max(cls)**0.4``; conf 0.65, NMS IoU 0.45.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from heedful.modules.base import DetectorModule
from heedful.types import Detections

# fmt: off
COCO80_NAMES: tuple[str, ...] = (
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog",
    "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella",
    "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite",
    "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket", "bottle",
    "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple", "sandwich", "orange",
    "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch", "potted plant",
    "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors",
    "teddy bear", "hair drier", "toothbrush",
)
# fmt: on

# layout -> (conf threshold, NMS IoU, default square input size), from models.json
_DEFAULTS: dict[str, tuple[float, float, int]] = {
    "yolox": (0.3, 0.45, 416),
    "picodet": (0.4, 0.5, 320),
    "fastestdet": (0.65, 0.45, 352),
}
_MODEL_FILES = ("yolox_nano.onnx", "picodet_s_320_coco.onnx", "FastestDet.onnx")
_PICO_MEAN = np.array([103.53, 116.28, 123.675])  # BGR order (models.json)
_PICO_STD = np.array([57.375, 57.12, 58.395])


def nms(xyxy: np.ndarray, scores: np.ndarray, iou: float, class_id: np.ndarray | None = None) -> np.ndarray:
    """Greedy NMS: indices of the kept boxes, highest score first.

    With ``class_id`` the suppression is per class (boxes are offset by class so that boxes of
    different classes never overlap).
    """
    boxes = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    if class_id is not None:
        span = float(boxes.max() - boxes.min()) + 1.0
        boxes = boxes + (np.asarray(class_id, dtype=np.float64).reshape(-1, 1) * span)
    area = np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(boxes[:, 3] - boxes[:, 1], 0, None)
    order = np.argsort(-scores, kind="stable")
    keep: list[int] = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        lt = np.maximum(boxes[i, :2], boxes[rest, :2])
        rb = np.minimum(boxes[i, 2:], boxes[rest, 2:])
        inter = np.prod(np.clip(rb - lt, 0, None), axis=1)
        union = area[i] + area[rest] - inter
        overlap = np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)
        order = rest[overlap <= iou]
    return np.asarray(keep, dtype=np.int64)


def _infer_layout(inputs: list[Any], outputs: list[Any], num_classes: int) -> str:
    shapes = [tuple(o.shape) for o in outputs]
    if len(outputs) == 1 and len(shapes[0]) == 3 and shapes[0][2] == 5 + num_classes:
        return "yolox"
    if len(outputs) == 1 and len(shapes[0]) == 4 and shapes[0][1] == 5 + num_classes:
        return "fastestdet"
    if len(outputs) == 8 and all(len(s) == 3 and s[-1] == num_classes for s in shapes[:4]):
        return "picodet"
    found = ", ".join(f"{o.name}{tuple(o.shape)}" for o in outputs)
    raise ValueError(
        f"cannot infer the detector layout: {len(inputs)} input(s) "
        f"{[(i.name, tuple(i.shape)) for i in inputs]}, {len(outputs)} output(s) [{found}]; expected "
        f"yolox (1 output (1,N,{5 + num_classes})), picodet (8 outputs) or fastestdet "
        f"(1 output (1,{5 + num_classes},H,W)); pass layout= explicitly"
    )


def _stripped_model(path: Path) -> bytes | None:
    """The model with initializers removed from ``graph.input`` (models.json speed tip), or None.

    Only done when the optional ``onnx`` package is importable and there is something to remove.
    """
    if importlib.util.find_spec("onnx") is None:
        return None
    import onnx

    model = onnx.load(str(path))
    inits = {t.name for t in model.graph.initializer}
    real = [i for i in model.graph.input if i.name not in inits]
    if len(real) == len(model.graph.input):
        return None
    del model.graph.input[:]
    model.graph.input.extend(real)
    return model.SerializeToString()


class OnnxDetector(DetectorModule):
    """A COCO detector (YOLOX, PicoDet or FastestDet) served by onnxruntime.

    ``conf_threshold`` / ``nms_iou`` / ``input_size`` default per layout (models.json); ``classes``
    keeps only detections of these class names; ``device`` picks the execution provider
    (heedful.modules.accel: the CPU when the one asked for is missing, ``device_note`` says so).
    Images given to :meth:`_detect` are RGB uint8.
    """

    def __init__(
        self,
        model_path: str | Path,
        layout: str = "auto",
        conf_threshold: float | None = None,
        nms_iou: float | None = None,
        input_size: int | tuple[int, int] | None = None,
        class_names: Sequence[str] = COCO80_NAMES,
        classes: Sequence[str] | None = None,
        num_threads: int = 2,
        prior_ms: float = 20.0,
        device: str = "cpu",
    ) -> None:
        super().__init__(prior_ms=prior_ms)
        import onnxruntime as ort

        from heedful.modules.accel import onnx_providers

        path = Path(model_path).expanduser()
        if not path.is_file():
            raise FileNotFoundError(
                f"ONNX detector model not found: {path}. Pass the path of an existing .onnx file, or "
                f"point heedful at the folder holding {', '.join(_MODEL_FILES)} with --models-dir "
                "or the HEEDFUL_MODELS environment variable."
            )
        if layout not in ("auto", *_DEFAULTS):
            raise ValueError(f"layout must be 'auto' or one of {sorted(_DEFAULTS)}, got {layout!r}")
        self.class_names = tuple(class_names)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(num_threads)
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3  # old paddle2onnx exports warn once per initializer input
        providers, self.device, self.device_note = onnx_providers(device)
        session = ort.InferenceSession(str(path), sess_options=opts, providers=providers)
        if layout == "auto":
            layout = _infer_layout(session.get_inputs(), session.get_outputs(), len(self.class_names))
        if layout == "picodet":
            stripped = _stripped_model(path)
            if stripped is not None:
                session = ort.InferenceSession(stripped, sess_options=opts, providers=providers)
        self.session = session
        self.layout = layout
        self.input_name = session.get_inputs()[0].name
        conf, iou, size = _DEFAULTS[layout]
        self.conf_threshold = float(conf if conf_threshold is None else conf_threshold)
        self.nms_iou = float(iou if nms_iou is None else nms_iou)
        if input_size is None:
            shape = session.get_inputs()[0].shape
            static = len(shape) == 4 and all(isinstance(d, int) and d > 0 for d in shape[2:])
            input_size = (int(shape[2]), int(shape[3])) if static else size
        if isinstance(input_size, int):
            input_size = (input_size, input_size)
        self.input_hw = (int(input_size[0]), int(input_size[1]))
        self.keep_ids: np.ndarray | None = None
        if classes is not None:
            unknown = [c for c in classes if c not in self.class_names]
            if unknown:
                raise ValueError(f"unknown class names {unknown}; known: {list(self.class_names)}")
            self.keep_ids = np.array([self.class_names.index(c) for c in classes], dtype=np.int64)
        self.backend = f"onnx:{layout}:{path.name}"
        self.model_files = (path,)
        self._grids: dict[tuple[int, int, int], np.ndarray] = {}

    def _grid(self, h: int, w: int, stride: int) -> np.ndarray:
        """(h*w, 2) cell indices (x, y), row-major (y then x)."""
        key = (h, w, stride)
        if key not in self._grids:
            ys, xs = np.mgrid[0:h, 0:w]
            self._grids[key] = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
        return self._grids[key]

    def _detect(self, image: np.ndarray) -> Detections:
        h, w = image.shape[:2]
        decode = {"yolox": self._yolox, "picodet": self._picodet, "fastestdet": self._fastestdet}
        xyxy, scores, cls = decode[self.layout](image)
        if self.keep_ids is not None:
            mask = np.isin(cls, self.keep_ids)
            xyxy, scores, cls = xyxy[mask], scores[mask], cls[mask]
        xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0, w)
        xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0, h)
        ok = (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1])
        xyxy, scores, cls = xyxy[ok], scores[ok], cls[ok]
        keep = nms(xyxy, scores, self.nms_iou, class_id=cls)
        names = np.array([self.class_names[c] for c in cls[keep]], dtype=object)
        return Detections(xyxy[keep], np.clip(scores[keep], 0.0, 1.0), cls[keep], names)

    def _run(self, rgb_small: np.ndarray, mean: Any = 0.0, scale: Any = 1.0) -> list[np.ndarray]:
        """Run on a resized RGB uint8 image as a (1, 3, H, W) float32 **BGR** blob, ``(x - mean) * scale``.

        Resizing is per channel, so resizing RGB and then swapping to BGR equals resizing BGR.
        """
        import cv2

        blob = np.stack(cv2.split(rgb_small)[::-1]).astype(np.float32)
        blob -= np.reshape(mean, (-1, 1, 1)).astype(np.float32)
        blob *= np.reshape(scale, (-1, 1, 1)).astype(np.float32)
        return self.session.run(None, {self.input_name: blob[None]})

    def _yolox(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Top-left letterbox on 114, raw 0..255; rows are 52x52, 26x26, 13x13 cells (416 input)."""
        import cv2

        ih, iw = self.input_hw
        h, w = image.shape[:2]
        r = min(ih / h, iw / w)
        canvas = np.full((ih, iw, 3), 114, dtype=np.uint8)
        canvas[: int(h * r), : int(w * r)] = cv2.resize(
            image, (int(w * r), int(h * r)), interpolation=cv2.INTER_LINEAR
        )
        out = self._run(canvas)[0][0]
        grids = [self._grid(ih // s, iw // s, s) for s in (8, 16, 32)]
        strides = np.concatenate([np.full((ih // s) * (iw // s), s) for s in (8, 16, 32)])
        cls_scores = out[:, 5:] * out[:, 4:5]
        cls = cls_scores.argmax(axis=1)
        score = cls_scores[np.arange(len(cls)), cls]
        m = score >= self.conf_threshold
        grid, s, reg = np.concatenate(grids)[m], strides[m, None], out[m, :4].astype(np.float64)
        centre = (reg[:, :2] + grid) * s
        half = np.exp(reg[:, 2:]) * s / 2
        xyxy = np.concatenate([centre - half, centre + half], axis=1) / r
        return xyxy, score[m].astype(np.float64), cls[m]

    def _picodet(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Keep-ratio INTER_AREA resize, centred, 0-padded, then (x - mean)/std; GFL decode."""
        import cv2

        ih, iw = self.input_hw
        h, w = image.shape[:2]
        top = left = 0
        nh, nw = ih, iw
        if h != w:
            r = min(ih / h, iw / w)
            nh, nw = int(h * r), int(w * r)
            top, left = int((ih - nh) * 0.5), int((iw - nw) * 0.5)
        canvas = np.zeros((ih, iw, 3), dtype=np.uint8)
        canvas[top : top + nh, left : left + nw] = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
        outs = self._run(canvas, _PICO_MEAN, 1.0 / _PICO_STD)
        boxes, scores, classes = [], [], []
        for level in range(4):
            stride = 8 * 2**level
            cls_scores = outs[level][0]
            cls = cls_scores.argmax(axis=1)
            score = cls_scores[np.arange(len(cls)), cls]
            m = score >= self.conf_threshold
            if not np.any(m):
                continue
            grid = self._grid(-(-ih // stride), -(-iw // stride), stride)[m]
            centre = grid * stride + 0.5 * (stride - 1)
            logits = outs[4 + level][0][m].reshape(-1, 4, 8).astype(np.float64)
            prob = np.exp(logits - logits.max(axis=2, keepdims=True))
            dist = (prob / prob.sum(axis=2, keepdims=True)) @ np.arange(8.0) * stride
            boxes.append(np.concatenate([centre - dist[:, :2], centre + dist[:, 2:]], axis=1))
            scores.append(score[m])
            classes.append(cls[m])
        if not boxes:
            return np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64)
        xyxy = np.concatenate(boxes)
        xyxy[:, [0, 2]] = (xyxy[:, [0, 2]] - left) * (w / nw)
        xyxy[:, [1, 3]] = (xyxy[:, [1, 3]] - top) * (h / nh)
        return xyxy, np.concatenate(scores).astype(np.float64), np.concatenate(classes)

    def _fastestdet(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Plain INTER_AREA resize, x/255; one map: obj, tanh x/y offsets, sigmoid w/h, class probs."""
        import cv2

        ih, iw = self.input_hw
        h, w = image.shape[:2]
        small = cv2.resize(image, (iw, ih), interpolation=cv2.INTER_AREA)
        out = self._run(small, 0.0, 1.0 / 255.0)[0][0]
        gh, gw = out.shape[1:]
        flat = out.reshape(out.shape[0], -1).T.astype(np.float64)  # (gh*gw, 85), row-major y then x
        cls = flat[:, 5:].argmax(axis=1)
        score = np.clip(flat[:, 0], 0, None) ** 0.6 * flat[np.arange(len(cls)), 5 + cls] ** 0.4
        m = score >= self.conf_threshold
        grid, reg = self._grid(gh, gw, 16)[m], flat[m, 1:5]
        cx = (grid[:, 0] + np.tanh(reg[:, 0])) / gw * w
        cy = (grid[:, 1] + np.tanh(reg[:, 1])) / gh * h
        bw = 1 / (1 + np.exp(-reg[:, 2])) * w
        bh = 1 / (1 + np.exp(-reg[:, 3])) * h
        xyxy = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
        return xyxy, score[m], cls[m]


def find_default_model(models_dir: str | Path | None = None) -> Path | None:
    """The preferred COCO detector found in ``models_dir`` (default :func:`heedful.paths.models_dir`).

    YOLOX-Nano first (models.json: best detections for its cost), then PicoDet-S, then FastestDet.
    """
    if models_dir is None:
        from heedful.paths import models_dir as default_models_dir

        models_dir = default_models_dir()
        if models_dir is None:
            return None
    for name in _MODEL_FILES:
        candidate = Path(models_dir) / name
        if candidate.is_file():
            return candidate
    return None
