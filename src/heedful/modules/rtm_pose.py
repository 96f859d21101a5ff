"""Top-down SimCC pose models from rtmlib (RTMW, DWPose, RTMPose ONNX files), run with onnxruntime.

Why rtmlib is not imported: the ``rtmlib`` package declares both ``opencv-python`` and
``opencv-contrib-python`` as dependencies, while heedful's environment must hold exactly one OpenCV
distribution (mediapipe brings ``opencv-contrib-python``; two distributions overwrite each other's
``cv2``). So the ``heedful[rtm]`` extra installs nothing beyond the core (onnxruntime, OpenCV) and
this module re-implements rtmlib's pre- and post-processing on the ONNX files rtmlib uses
(transcribed from Tau-J/rtmlib ``rtmlib/tools/pose_estimation/rtmpose.py``, ``pre_processings.py``
and ``post_processings.py``; the same code as mmpose ``projects/rtmpose/examples/onnxruntime``):

* box ``xyxy`` -> ``center = (x1 + x2, y1 + y2) / 2``, ``scale = (x2 - x1, y2 - y1) * 1.25``
  (``bbox_xyxy2cs(bbox, padding=1.25)``);
* the scale is widened to the model's input ``w / h`` ratio (``top_down_affine``: if
  ``sw > sh * w / h`` then ``(sw, sw * h / w)`` else ``(sh * w / h, sh)``);
* the rotation-free affine that maps ``center`` to the input centre and ``scale`` to the input size
  (``get_warp_matrix`` with ``rot=0``; built here in closed form, the same matrix), applied with
  ``cv2.warpAffine(..., flags=cv2.INTER_LINEAR)`` (constant black border);
* ``(crop - mean) / std`` per channel, HWC -> 1x3xHxW float32;
* decoding (``get_simcc_maximum``): per keypoint ``argmax`` of ``simcc_x`` and of ``simcc_y``, the
  score is the *smaller* of the two maxima, and a keypoint whose score is <= 0 gets the location
  -1 (in SimCC bins); bins / ``simcc_split_ratio`` = input pixels, mapped back with
  ``kp / input_size * scale + center - scale / 2`` (the inverse of the warp above).

Colour order: heedful frames are RGB and the crop is fed as RGB by default. rtmlib (and mmpose's
ONNX example) feed OpenCV's BGR frames unchanged, but the models were trained with mmpose's
``PoseDataPreprocessor(mean=[123.675, 116.28, 103.53], std=[58.395, 57.12, 57.375],
bgr_to_rgb=True)``, i.e. on RGB; ``channels="bgr"`` reproduces rtmlib's input bit for bit.

Confidence: SimCC scores are raw maxima of unnormalised 1-D logits (the codec's target is a
Gaussian with peak 1, ``SimCCLabel(normalize=False)``), not probabilities; they are mostly in
[0, 1] and sometimes above 1. heedful uses ``clip(score, 0, 1)``: monotone, so rtmlib's usual
thresholds (0.3-0.5) keep their meaning, a score of 1 or more is full confidence, and a keypoint
rtmlib marks missing (score <= 0) gets confidence 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from heedful.layouts import COCO17, COCO_WHOLEBODY133, KeypointLayout, get_layout
from heedful.modules.base import PoseModule

#: Layout inferred from the number of keypoints the model outputs.
LAYOUT_BY_K: dict[int, KeypointLayout] = {133: COCO_WHOLEBODY133, 17: COCO17}
RTM_PADDING = 1.25
RTM_MEAN = (123.675, 116.28, 103.53)
RTM_STD = (58.395, 57.12, 57.375)


def box_center_scale(box: np.ndarray, padding: float = RTM_PADDING) -> tuple[np.ndarray, np.ndarray]:
    """rtmlib ``bbox_xyxy2cs``: box ``xyxy`` -> center (x, y) and padded scale (w, h)."""
    x1, y1, x2, y2 = np.asarray(box, dtype=np.float64).reshape(4)
    return np.array([x1 + x2, y1 + y2]) * 0.5, np.array([x2 - x1, y2 - y1]) * padding


def fix_aspect_ratio(scale: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """rtmlib ``top_down_affine``: widen ``scale`` (w, h) to the input's ``w / h`` ratio."""
    aspect = input_size[0] / input_size[1]
    sw, sh = float(scale[0]), float(scale[1])
    return np.array([sw, sw / aspect]) if sw > sh * aspect else np.array([sh * aspect, sh])


def warp_matrix(center: np.ndarray, scale: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """The 2x3 affine taking ``center`` to the input centre and ``scale[0]`` to the input width.

    Equal to rtmlib's ``get_warp_matrix(center, scale, rot=0, output_size=input_size)``, which
    builds it from three point pairs with ``cv2.getAffineTransform``.
    """
    w, h = input_size
    s = w / float(scale[0])
    return np.array([[s, 0.0, w / 2 - s * center[0]], [0.0, s, h / 2 - s * center[1]]])


def simcc_maximum(simcc_x: np.ndarray, simcc_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """rtmlib ``get_simcc_maximum`` for one instance: (K, 2) bin locations and (K,) scores.

    The score is ``min(max_x, max_y)``; where it is <= 0 the location is -1 (both axes).
    """
    sx = np.asarray(simcc_x, dtype=np.float32).reshape(-1, np.shape(simcc_x)[-1])
    sy = np.asarray(simcc_y, dtype=np.float32).reshape(-1, np.shape(simcc_y)[-1])
    locs = np.stack([sx.argmax(axis=1), sy.argmax(axis=1)], axis=-1).astype(np.float64)
    vals = np.minimum(sx.max(axis=1), sy.max(axis=1)).astype(np.float64)
    locs[vals <= 0.0] = -1.0
    return locs, vals


def score_to_confidence(scores: np.ndarray) -> np.ndarray:
    """SimCC scores (not probabilities, may exceed 1) -> confidence in [0, 1] by clipping."""
    return np.clip(np.nan_to_num(np.asarray(scores, dtype=np.float64), nan=0.0), 0.0, 1.0)


def _static(dim: Any) -> int | None:
    return int(dim) if isinstance(dim, int) and dim > 0 else None


class RtmWholeBody(PoseModule):
    """An rtmlib SimCC ONNX pose model (RTMW / DWPose: COCO-WholeBody-133, RTMPose: COCO-17).

    ``layout="auto"`` picks the layout from the number of keypoints K the model outputs (133 or
    17); a layout name is checked against K. ``input_size`` (w, h) is read from the model's input
    shape (1x3xHxW) and only needs to be given when that shape is dynamic. Images are RGB uint8.
    """

    name = "pose"

    def __init__(
        self,
        model_path: str | Path,
        layout: str = "auto",
        input_size: tuple[int, int] | None = None,
        padding: float = RTM_PADDING,
        mean: Sequence[float] = RTM_MEAN,
        std: Sequence[float] = RTM_STD,
        simcc_split_ratio: float = 2.0,
        channels: str = "rgb",
        num_threads: int = 2,
        prior_ms: float = 60.0,
        warmup: int = 2,
        device: str = "cpu",
    ) -> None:
        super().__init__(prior_ms=prior_ms, warmup=warmup)
        import onnxruntime as ort

        from heedful.modules.accel import onnx_providers

        path = Path(model_path).expanduser()
        if not path.is_file():
            hint = (
                " (rtm: takes one pose ONNX file; choose the detector with --detector)"
                if "," in str(model_path)
                else ""
            )
            raise FileNotFoundError(
                f"rtmlib pose model not found: {path}{hint}. Pass the path of an RTMW / DWPose / "
                "RTMPose .onnx file (unzip rtmlib's onnx_sdk archive: end2end.onnx)."
            )
        if channels not in ("rgb", "bgr"):
            raise ValueError(f"channels must be 'rgb' or 'bgr', got {channels!r}")
        if not (padding > 0 and simcc_split_ratio > 0):
            raise ValueError(f"padding and simcc_split_ratio must be > 0, got {padding}, {simcc_split_ratio}")
        self.backend = f"rtm:{path.name}"
        self.model_path = path
        self.model_files = (path,)
        self.padding = float(padding)
        self.simcc_split_ratio = float(simcc_split_ratio)
        self.channels = channels
        self.mean = np.asarray(mean, dtype=np.float32).reshape(3)
        self.std = np.asarray(std, dtype=np.float32).reshape(3)
        self.last_scores = np.zeros(0)  # raw rtmlib scores of the last crop (before clipping)

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(num_threads)
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        providers, self.device, self.device_note = onnx_providers(device)
        self.session = ort.InferenceSession(str(path), sess_options=opts, providers=providers)
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.input_size = self._input_size(inp.shape, input_size)
        outputs = self.session.get_outputs()
        if len(outputs) < 2:
            raise ValueError(f"{path.name}: expected two outputs (simcc_x, simcc_y), got {len(outputs)}")
        names = [o.name for o in outputs]
        # rtmlib reads the outputs in order (simcc_x, simcc_y); the names are used when present.
        pair = ("simcc_x", "simcc_y") if {"simcc_x", "simcc_y"} <= set(names) else tuple(names[:2])
        self.output_names = list(pair)
        x_shape = outputs[names.index(pair[0])].shape
        k = _static(x_shape[1]) if len(x_shape) == 3 else None
        if k is None:  # dynamic K: run once on a blank crop to read it
            k = int(self._run(np.zeros((self.input_size[1], self.input_size[0], 3), np.float32))[0].shape[1])
        self.layout = self._layout(layout, k, path.name)

    @staticmethod
    def _input_size(shape: Sequence[Any], given: tuple[int, int] | None) -> tuple[int, int]:
        h, w = (_static(shape[2]), _static(shape[3])) if len(shape) == 4 else (None, None)
        if given is not None:
            gw, gh = int(given[0]), int(given[1])
            if (w is not None and w != gw) or (h is not None and h != gh):
                raise ValueError(f"input_size {given} (w, h) disagrees with the model input shape {shape}")
            return gw, gh
        if h is None or w is None:
            raise ValueError(f"the model input shape {shape} is not static 1x3xHxW: pass input_size=(w, h)")
        return w, h

    @staticmethod
    def _layout(layout: str, k: int, model: str) -> KeypointLayout:
        if layout == "auto":
            if k not in LAYOUT_BY_K:
                raise ValueError(
                    f"{model} outputs K={k} keypoints; layout 'auto' knows K=133 (coco_wholebody133) "
                    "and K=17 (coco17)"
                )
            return LAYOUT_BY_K[k]
        chosen = get_layout(layout)
        if chosen.num_keypoints != k:
            raise ValueError(
                f"{model} outputs K={k} keypoints but layout {layout!r} has {chosen.num_keypoints}"
            )
        return chosen

    def _run(self, crop: np.ndarray) -> list[np.ndarray]:
        """Normalise an HxWx3 crop and run the model; returns [simcc_x, simcc_y]."""
        x = (np.asarray(crop, dtype=np.float32) - self.mean) / self.std
        blob = np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32)
        return list(self.session.run(self.output_names, {self.input_name: blob}))

    def preprocess(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The warped HxWx3 crop (uint8, model channel order), the box center and the fixed scale."""
        center, scale = box_center_scale(box, self.padding)
        scale = np.maximum(scale, 1.0)  # a degenerate box would make the warp singular
        scale = fix_aspect_ratio(scale, self.input_size)
        img = image[:, :, ::-1] if self.channels == "bgr" else image
        crop = cv2.warpAffine(
            np.ascontiguousarray(img),
            warp_matrix(center, scale, self.input_size),
            self.input_size,
            flags=cv2.INTER_LINEAR,
        )
        return crop, center, scale

    def decode(
        self, simcc_x: np.ndarray, simcc_y: np.ndarray, center: np.ndarray, scale: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """SimCC outputs -> (K, 2) image pixels and (K,) raw rtmlib scores."""
        locs, scores = simcc_maximum(simcc_x, simcc_y)
        kp = locs / self.simcc_split_ratio / np.asarray(self.input_size, dtype=np.float64) * scale
        return kp + center - scale / 2, scores

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        crop, center, scale = self.preprocess(image, box)
        simcc_x, simcc_y = self._run(crop)[:2]
        xy, scores = self.decode(simcc_x, simcc_y, center, scale)
        self.last_scores = scores
        return xy, score_to_confidence(scores)
