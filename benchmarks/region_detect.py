"""Is region-restricted detection worth it for small detectors? (docs/region_detect.md)

    python benchmarks/region_detect.py [--runs 25] [--warmup 5] [--max-frames N] [--out docs]
    python benchmarks/region_detect.py --render-only   # rewrite the .md from the .json

Region-restricted detection would run the detector on a crop around the fast or changing regions
only, instead of on the whole frame. It can only save compute if a smaller crop costs less, and it
can only keep recall if what it does not look at is already tracked. This script measures both, in
one run:

1. **Cost of the shared ONNX detectors** (YOLOX-Nano, PicoDet-S, FastestDet, built with
   :func:`heedful.modules.registry.build_detector`) end to end and network only, on a full frame
   and on crops of 1/4 and 1/16 of its area (the frame's aspect ratio, centred on the largest
   detection) of real frames. Conditions are interleaved round by round on the same frame; the
   ms are medians over the rounds after warm-up, the ratios medians of the per-round ratios.
   Whether each model's input is fixed is read from the ONNX file; a smaller input is tried with
   the declared dims relaxed (``onnx`` package, in memory). Where that runs (YOLOX-Nano), the
   relaxed model is timed on the square, on a rectangle holding the full frame, and on the crops at
   the full frame's pixel scale.
2. **Cost vs input area of a dynamic-input detector** (ultralytics YOLO11n from ``yolo11n.yaml``,
   random weights, class biases -10 so that no box reaches NMS), when the extra is installed: the
   full frame at imgsz 640, 320, 160, the crops at the imgsz that keeps the full frame's pixel
   scale (320, 160), and the 1/4 crop at 640 (the adapter's one imgsz).
3. **The potential on real clips** (:func:`trace_clip`): YOLOX-Nano on every frame;
   :class:`heedful.scene.regions.SceneAnalyzer` on frame k with frame k-1's boxes says which move.
   A crop frame runs on the bounding rectangle of the moving boxes grown by ``--margin``; counted:
   its area, the detections outside it that no recent box carries, and the new objects that appear
   outside it (the discovery problem, which the paper's background trigger G1 is for).

Writes ``<out>/region_detect.json`` and ``<out>/region_detect.md``. onnxruntime and OpenCV use 2
threads; ultralytics picks torch's thread count itself.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from heedful.io.sources import open_source
from heedful.modules.registry import ONNX_FILES, build_detector
from heedful.paths import data_root, models_dir
from heedful.scene.regions import SceneAnalyzer, SceneParams
from heedful.types import Detections

CLIPS = ("one-by-one-person.mp4", "pets09-walking.avi")
MODELS = ("yolox", "picodet", "fastestdet")
LABELS = {"yolox": "YOLOX-Nano", "picodet": "PicoDet-S 320", "fastestdet": "FastestDet"}
CROP_SIDES = {"full": 1, "1/4": 2, "1/16": 4}  # side divisor: area divided by its square
SAMPLE_EVERY = 25  # frames kept in memory as timing candidates
SAMPLES_PER_CLIP = 3
NEW_SCORE = 0.5  # a "new object" must be at least this confident
MATCH_IOU = 0.3
PERIODIC = 5  # a full frame every this many crop frames, for discovery (an estimate)
CARRY = 3  # frames a track outlives without a matching detection (tracker.max_misses)
INSIDE = 0.5  # a box with less than this share of its area inside the crop counts as missed


# -- geometry ----------------------------------------------------------------------------------


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a.reshape(-1, 1, 4), b.reshape(1, -1, 4)
    lt = np.maximum(a[..., :2], b[..., :2])
    rb = np.minimum(a[..., 2:], b[..., 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(a[..., 2:] - a[..., :2], axis=2)
    area_b = np.prod(b[..., 2:] - b[..., :2], axis=2)
    return inter / np.maximum(area_a + area_b - inter, 1e-9)


def grow(boxes: np.ndarray, margin: float, w: int, h: int) -> np.ndarray:
    """Boxes grown by ``margin`` of their width / height on every side, clipped to the frame."""
    boxes = boxes.reshape(-1, 4).astype(np.float64)
    size = boxes[:, 2:] - boxes[:, :2]
    out = np.concatenate([boxes[:, :2] - margin * size, boxes[:, 2:] + margin * size], axis=1)
    return np.clip(out, 0, [w, h, w, h])


def matched(cur: Detections, other: Detections) -> np.ndarray:
    """Which of ``cur`` overlap a box of ``other`` at IoU >= MATCH_IOU."""
    if not len(cur) or not len(other):
        return np.zeros(len(cur), dtype=bool)
    return iou_matrix(cur.xyxy, other.xyxy).max(axis=1) >= MATCH_IOU


def bounding_rect(boxes: np.ndarray) -> np.ndarray | None:
    if not len(boxes):
        return None
    return np.array([boxes[:, 0].min(), boxes[:, 1].min(), boxes[:, 2].max(), boxes[:, 3].max()])


def union_area(boxes: np.ndarray, w: int, h: int) -> float:
    mask = np.zeros((h, w), dtype=bool)
    for x1, y1, x2, y2 in np.round(boxes).astype(int).tolist():
        mask[y1:y2, x1:x2] = True
    return float(mask.sum())


def inside_share(boxes: np.ndarray, rect: np.ndarray | None) -> np.ndarray:
    """Share of each box's area that lies inside ``rect`` (0 for no rect)."""
    boxes = boxes.reshape(-1, 4)
    if rect is None or not len(boxes):
        return np.zeros(len(boxes))
    lt = np.maximum(boxes[:, :2], rect[:2])
    rb = np.minimum(boxes[:, 2:], rect[2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=1)
    return inter / np.maximum(np.prod(boxes[:, 2:] - boxes[:, :2], axis=1), 1e-9)


def crop_rect(image: np.ndarray, centre: tuple[float, float], divisor: int) -> tuple[int, int, int, int]:
    """(x1, y1, x2, y2) of a crop 1/divisor of the frame's width and height, around ``centre``."""
    h, w = image.shape[:2]
    cw, ch = w // divisor, h // divisor
    x1 = int(np.clip(centre[0] - cw / 2, 0, w - cw))
    y1 = int(np.clip(centre[1] - ch / 2, 0, h - ch))
    return x1, y1, x1 + cw, y1 + ch


# -- timing ------------------------------------------------------------------------------------


def timed_rounds(
    conditions: dict[str, Callable[[int], Any]], rounds: int, warmup: int
) -> tuple[dict[str, list[float]], dict[str, Any]]:
    """Each condition called once per round (the order rotated), with the round index; ms per call
    and the last result of each."""
    names = list(conditions)
    ms: dict[str, list[float]] = {n: [] for n in names}
    last: dict[str, Any] = {}
    for r in range(warmup + rounds):
        shift = r % len(names)
        for name in names[shift:] + names[:shift]:
            start = time.perf_counter()
            last[name] = conditions[name](r)
            elapsed = (time.perf_counter() - start) * 1000.0
            if r >= warmup:
                ms[name].append(elapsed)
    return ms, last


def summarise(ms: dict[str, list[float]], base: str) -> dict[str, dict[str, float]]:
    out = {}
    for name, values in ms.items():
        v = np.array(values)
        paired = v / np.array(ms[base])
        out[name] = {
            "median_ms": float(np.median(v)),
            "p25_ms": float(np.percentile(v, 25)),
            "p75_ms": float(np.percentile(v, 75)),
            "ratio_to_full": float(np.median(paired)),
            "runs": len(v),
        }
    return out


def relax_input(path: Path) -> bytes:
    """The model with its declared input and output dims made symbolic (and the initializers taken
    out of ``graph.input``), serialised; needs the ``onnx`` package. Whether it then runs at another
    size depends on the graph: a reshape with a feature-map size baked in fails."""
    import onnx

    model = onnx.load(str(path))
    inits = {t.name for t in model.graph.initializer}
    real = [i for i in model.graph.input if i.name not in inits]
    del model.graph.input[:]
    model.graph.input.extend(real)
    for k, dim in enumerate(model.graph.input[0].type.tensor_type.shape.dim):
        if k >= 2:
            dim.ClearField("dim_value")
            dim.dim_param = f"d{k}"
    for out in model.graph.output:
        for dim in out.type.tensor_type.shape.dim:
            dim.ClearField("dim_value")
            dim.dim_param = "o"
    del model.graph.value_info[:]
    return model.SerializeToString()


def input_shape_probe(path: Path) -> tuple[dict[str, Any], bytes | None]:
    """The declared input shape, and whether the graph runs at half its side once the declared dims
    are relaxed (the relaxed model is returned when it does)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    opts.log_severity_level = 4  # the failing run below would log an error
    session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    inp = session.get_inputs()[0]
    shape = list(inp.shape)
    fixed = all(isinstance(d, int) and d > 0 for d in shape[2:])
    probe: dict[str, Any] = {"declared_input": shape, "fixed": fixed}
    if not fixed:
        probe["smaller_input"] = "dynamic as exported"
        return probe, None
    if importlib.util.find_spec("onnx") is None:
        probe["smaller_input"] = "not tried: the onnx package is not installed"
        return probe, None
    half = max((shape[2] // 2) // 32 * 32, 32)
    relaxed = relax_input(path)
    try:
        s = ort.InferenceSession(relaxed, sess_options=opts, providers=["CPUExecutionProvider"])
        s.run(None, {inp.name: np.zeros((1, 3, half, half), dtype=np.float32)})
    except Exception as exc:  # onnxruntime raises its own exception types
        first = str(exc).splitlines()[0]
        node = first.split("Name:'")[1].split("'")[0] if "Name:'" in first else "?"
        op = first.split("running ")[1].split(" node")[0] if "running " in first else "?"
        probe["smaller_input"] = (
            f"no: with the dims relaxed, {op} node `{node}` fails at {half}x{half} (a size baked in)"
        )
        probe["smaller_input_runs"] = False
        return probe, None
    probe["smaller_input"] = (
        f"yes: with the declared dims relaxed it runs at {half}x{half} and any multiple of 32"
    )
    probe["smaller_input_runs"] = True
    return probe, relaxed


def ceil32(x: float) -> int:
    return max(int(np.ceil(x / 32.0)) * 32, 32)


def same_scale_hw(sample: dict[str, Any], crop: str, side: int) -> tuple[int, int]:
    """Input (h, w) holding ``crop`` at the scale the full frame gets in a ``side`` square."""
    h, w = sample["image"].shape[:2]
    x1, y1, x2, y2 = sample["crops"][crop]
    r = side / max(h, w)
    return ceil32((y2 - y1) * r), ceil32((x2 - x1) * r)


def cropped(sample: dict[str, Any], crop: str) -> np.ndarray:
    x1, y1, x2, y2 = sample["crops"][crop]
    return np.ascontiguousarray(sample["image"][y1:y2, x1:x2])


def count_detections(
    det: Any, samples: list[dict[str, Any]], setup: Callable[[dict[str, Any], str], None]
) -> dict[str, Any]:
    """Detections on each crop of the samples, and the full-frame run's boxes centred in it."""
    on_crop = {c: 0 for c in CROP_SIDES}
    full_in_crop = {c: 0 for c in CROP_SIDES}
    for s in samples:
        setup(s, "full")
        full = det._detect(s["image"])
        centres = (full.xyxy[:, :2] + full.xyxy[:, 2:]) / 2
        for c, (x1, y1, x2, y2) in s["crops"].items():
            setup(s, c)
            on_crop[c] += len(det._detect(cropped(s, c)))
            inside = (
                (centres[:, 0] >= x1) & (centres[:, 0] < x2) & (centres[:, 1] >= y1) & (centres[:, 1] < y2)
            )
            full_in_crop[c] += int(inside.sum())
    return {"on_crop_run": on_crop, "full_run_centred_in_crop": full_in_crop}


def onnx_costs(samples: list[dict[str, Any]], rounds: int, warmup: int) -> dict[str, Any]:
    from heedful.modules.onnx_detector import OnnxDetector

    folder = models_dir()
    assert folder is not None
    out: dict[str, Any] = {}
    for name in MODELS:
        det = build_detector(name)
        probe, relaxed = input_shape_probe(folder / ONNX_FILES[name])
        ih, iw = det.input_hw
        blob = np.zeros((1, 3, ih, iw), dtype=np.float32)
        conds: dict[str, Callable[[int], Any]] = {
            c: (lambda r, c=c, det=det: det._detect(cropped(samples[r % len(samples)], c)))
            for c in CROP_SIDES
        }
        conds["network only"] = lambda r, det=det, blob=blob: det.session.run(None, {det.input_name: blob})
        ms, _ = timed_rounds(conds, rounds, warmup)
        entry: dict[str, Any] = {
            "label": LABELS[name],
            "backend": det.backend,
            "input_hw": [ih, iw],
            **probe,
            "cost": summarise(ms, "full"),
            "detections": count_detections(det, samples, lambda s, c: None),
        }
        if relaxed is not None:
            entry["dynamic"] = dynamic_costs(OnnxDetector, relaxed, det, samples, rounds, warmup)
        out[name] = entry
        print(
            f"  {LABELS[name]}: "
            + ", ".join(f"{c} {v['median_ms']:.1f} ms" for c, v in entry["cost"].items())
        )
    return out


def dynamic_costs(
    factory: Any, relaxed: bytes, det: Any, samples: list[dict[str, Any]], rounds: int, warmup: int
) -> dict[str, Any]:
    """The relaxed model at inputs that follow the crop: the full frame in a rectangle instead of the
    square, and the crops at the full frame's pixel scale."""
    side = max(det.input_hw)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "relaxed.onnx"
        path.write_bytes(relaxed)
        dyn = factory(path, layout=det.layout, input_size=det.input_hw)
    plan = {
        "square full": ("full", None),
        "rect full": ("full", side),
        "1/4 crop": ("1/4", side),
        "1/16 crop": ("1/16", side),
    }

    def setup(s: dict[str, Any], cond: str) -> None:
        crop, scale_side = plan[cond]
        dyn.input_hw = det.input_hw if scale_side is None else same_scale_hw(s, crop, scale_side)

    def run(cond: str, r: int) -> Detections:
        s = samples[r % len(samples)]
        setup(s, cond)
        return dyn._detect(cropped(s, plan[cond][0]))

    conds: dict[str, Callable[[int], Any]] = {c: (lambda r, c=c: run(c, r)) for c in plan}
    conds["as exported (416x416)"] = lambda r: det._detect(samples[r % len(samples)]["image"])
    ms, _ = timed_rounds(conds, rounds, warmup)
    exported = ms.pop("as exported (416x416)")
    ms = {"square full": ms.pop("square full"), **ms}
    cost = summarise(ms, "rect full")
    square = summarise(ms, "square full")
    relaxed_vs_exported = float(np.median(np.array(ms["square full"]) / np.array(exported)))
    base = {id(s): same_scale_hw(s, "full", side) for s in samples}
    for c, (crop, scale_side) in plan.items():
        hws = [det.input_hw if scale_side is None else same_scale_hw(s, crop, scale_side) for s in samples]
        cost[c]["ratio_to_square"] = square[c]["ratio_to_full"]
        cost[c]["input_hw"] = sorted({tuple(hw) for hw in hws})
        cost[c]["pixels_share_of_rect"] = float(
            np.mean(
                [
                    hw[0] * hw[1] / (base[id(s)][0] * base[id(s)][1])
                    for hw, s in zip(hws, samples, strict=True)
                ]
            )
        )
    counts = {"on_crop_run": {}, "full_run_centred_in_crop": {}}
    conds = {"full": "rect full", "1/4": "1/4 crop", "1/16": "1/16 crop"}
    found = count_detections(dyn, samples, lambda s, c: setup(s, conds[c]))
    counts.update(found)
    print("    relaxed: " + ", ".join(f"{c} {v['median_ms']:.1f} ms" for c, v in cost.items()))
    return {"cost": cost, "detections": counts, "square_relaxed_vs_exported": relaxed_vs_exported}


def ultralytics_costs(samples: list[dict[str, Any]], rounds: int, warmup: int) -> dict[str, Any]:
    if not all(importlib.util.find_spec(m) for m in ("torch", "ultralytics")):
        return {"skipped": "ultralytics / torch not installed (bash scripts/install-extras.sh yolo)"}
    import torch

    from heedful.modules.ultralytics_detector import UltralyticsDetector, _import_yolo

    yolo = _import_yolo()
    torch.manual_seed(0)
    model = yolo("yolo11n.yaml")
    with torch.no_grad():
        for branch in model.model.model[-1].cv3:
            branch[-1].bias.fill_(-10.0)  # no class passes: the cost is the network's, not NMS's
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "yolo11n_random.pt"
        model.save(str(path))
        det = UltralyticsDetector(path, imgsz=640)
    # condition -> (crop, imgsz); imgsz 320 / 160 keep the full frame's pixel scale for the crops
    plan = {
        "full@640": ("full", 640),
        "full@320": ("full", 320),
        "full@160": ("full", 160),
        "1/4 crop@320": ("1/4", 320),
        "1/16 crop@160": ("1/16", 160),
        "1/4 crop@640": ("1/4", 640),
    }

    def run(cond: str, r: int) -> Any:
        crop, imgsz = plan[cond]
        det.imgsz = imgsz
        return det._detect(cropped(samples[r % len(samples)], crop))

    ms, _ = timed_rounds({c: (lambda r, c=c: run(c, r)) for c in plan}, rounds, warmup)
    cost = summarise(ms, "full@640")
    s0 = samples[0]
    full_hw = same_scale_hw(s0, "full", 640)
    for c, (crop, imgsz) in plan.items():  # the tensor ultralytics' letterbox builds (stride 32)
        x1, y1, x2, y2 = s0["crops"][crop]
        scale = imgsz / max(y2 - y1, x2 - x1)
        hw = [ceil32(round((y2 - y1) * scale)), ceil32(round((x2 - x1) * scale))]
        cost[c]["input_hw"] = hw
        cost[c]["pixels_share_of_rect"] = hw[0] * hw[1] / (full_hw[0] * full_hw[1])
    print("  YOLO11n: " + ", ".join(f"{c} {v['median_ms']:.1f} ms" for c, v in cost.items()))
    return {
        "model": "yolo11n.yaml, random weights, class biases -10",
        "torch_threads": torch.get_num_threads(),
        "ultralytics": importlib.import_module("ultralytics").__version__,
        "torch": torch.__version__,
        "input_hw_of_sample": {"clip": s0["clip"], "index": s0["index"]},
        "cost": cost,
    }


# -- traces ------------------------------------------------------------------------------------


def trace_clip(
    path: Path, margin: float, max_frames: int | None
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """YOLOX on every frame and what a crop scheme would do on each; the stats and timing samples.

    The scheme: on frame k, when frame k-1 has boxes that move and the background trigger (G1) has
    not fired, the detector runs on the crop around the moving boxes (a *crop frame*); otherwise on
    the full frame. A detection outside the crop is *carried* when a box of one of the previous
    ``CARRY`` frames overlaps it (a track outlives ``tracker.max_misses`` = 3 missed runs).
    """
    det = build_detector("yolox")
    params = SceneParams()
    scene = SceneAnalyzer(params)
    dets: list[Detections] = []
    rows: list[dict[str, Any]] = []
    kept: list[tuple[int, np.ndarray]] = []
    w = h = 0
    for frame in open_source(path):
        if max_frames is not None and frame.index >= max_frames:
            break
        image = frame.image
        h, w = image.shape[:2]
        prev = dets[-1].xyxy if dets else np.zeros((0, 4))
        analysis = scene.analyze(image, prev)
        cur = det(frame)
        dets.append(cur)
        if frame.index % SAMPLE_EVERY == 0:
            kept.append((frame.index, image))
        if analysis.first:
            rows.append({})
            continue
        moving = grow(prev[analysis.moving], margin, w, h)
        rect_m, rect_t = bounding_rect(moving), bounding_rect(grow(prev, margin, w, h))
        row: dict[str, Any] = {
            "prev_boxes": len(prev),
            "moving": int(analysis.moving.sum()),
            "bg_changed": bool(analysis.bg_changed),
            "dets": len(cur),
            "share_tracked": 0.0 if rect_t is None else float(np.prod(rect_t[2:] - rect_t[:2])) / (w * h),
        }
        row["crop"] = bool(row["moving"] and not row["bg_changed"])
        if row["crop"]:
            assert rect_m is not None
            outside = inside_share(cur.xyxy, rect_m) < INSIDE
            carried = np.zeros(len(cur), dtype=bool)
            for back in dets[-1 - CARRY : -1]:
                carried |= matched(cur, back)
            row |= {
                "rect": rect_m,
                "share": float(np.prod(rect_m[2:] - rect_m[:2])) / (w * h),
                "share_union": union_area(moving, w, h) / (w * h),
                "outside": int(outside.sum()),
                "outside_uncarried": int((outside & ~carried).sum()),
            }
        rows.append(row)
    # new objects: confident, unmatched in k-1, still there in k+1 and k+2
    new_total = new_on_crop = new_missed = 0
    for k in range(1, len(dets) - 2):
        cur = dets[k]
        new = (
            (cur.score >= NEW_SCORE)
            & ~matched(cur, dets[k - 1])
            & matched(cur, dets[k + 1])
            & matched(cur, dets[k + 2])
        )
        if not new.any() or not rows[k]:
            continue
        new_total += int(new.sum())
        if rows[k]["crop"]:
            new_on_crop += int(new.sum())
            new_missed += int((new & (inside_share(cur.xyxy, rows[k]["rect"]) < INSIDE)).sum())
    valid = [r for r in rows if r]
    crop = [r for r in valid if r["crop"]]
    with_prev = [r for r in valid if r["prev_boxes"]]

    def pct(values: list[float]) -> dict[int, float | None]:
        return {q: (float(np.percentile(values, q)) if values else None) for q in (50, 75, 90)}

    stats = {
        "clip": path.name,
        "size": [w, h],
        "frames": len(dets),
        "margin": margin,
        "epsilon": params.epsilon,
        "carry_frames": CARRY,
        "frames_analysed": len(valid),
        "frames_with_previous_boxes": len(with_prev),
        "frames_with_moving_region": sum(1 for r in valid if r["moving"]),
        "frames_bg_changed": sum(r["bg_changed"] for r in valid),
        "crop_frames": len(crop),
        "detections": sum(r["dets"] for r in valid),
        "crop_share": pct([r["share"] for r in crop]),
        "union_share": pct([r["share_union"] for r in crop]),
        "crop_share_all_boxes": pct([r["share_tracked"] for r in with_prev]),
        "detections_on_crop_frames": sum(r["dets"] for r in crop),
        "outside_crop": sum(r["outside"] for r in crop),
        "outside_crop_uncarried": sum(r["outside_uncarried"] for r in crop),
        "new_objects": new_total,
        "new_objects_on_crop_frames": new_on_crop,
        "new_objects_outside_crop": new_missed,
        "_share_per_frame": [r["share"] for r in crop],
        "detector_median_ms": float(np.median(det.cost.recent)) if det.cost.recent else None,
    }
    # timing samples: the kept frames with the most detections, spread over the clip
    scored = sorted(kept, key=lambda item: -len(dets[item[0]]))[: max(SAMPLES_PER_CLIP * 3, 1)]
    scored = sorted(scored, key=lambda item: item[0])
    step = max(len(scored) // SAMPLES_PER_CLIP, 1)
    samples = []
    for index, image in scored[::step][:SAMPLES_PER_CLIP]:
        d = dets[index]
        if len(d):
            big = int(np.argmax(np.prod(d.xyxy[:, 2:] - d.xyxy[:, :2], axis=1)))
            centre = tuple((d.xyxy[big, :2] + d.xyxy[big, 2:]) / 2)
        else:
            centre = (image.shape[1] / 2, image.shape[0] / 2)
        crops = {c: crop_rect(image, centre, k) for c, k in CROP_SIDES.items()}
        samples.append({"clip": path.name, "index": index, "image": image, "crops": crops})
    return stats, samples


# -- report ------------------------------------------------------------------------------------


def interp_cost(share: float, points: list[tuple[float, float]]) -> float:
    """Cost ratio at input-area ``share``, log-log interpolated between measured points (clamped
    to the end points: below the smallest input measured, its ratio)."""
    xs, ys = zip(*sorted(points), strict=True)
    return float(np.exp(np.interp(np.log(max(share, 1e-6)), np.log(xs), np.log(ys))))


BUILD_MAX_COST = 0.5  # build only if a crop run costs at most this share of the best full-frame run ...
BUILD_MAX_LOST = 0.02  # ... and loses at most this share of the detections (none carried by a track)


def curves(report: dict[str, Any]) -> dict[str, list[tuple[float, float]]]:
    """Per detector whose cost can follow the crop: (input pixels / full-frame rectangle, cost ratio)."""
    out = {}
    for o in report["onnx"].values():
        if "dynamic" in o:
            c = o["dynamic"]["cost"]
            out[f"{o['label']} (relaxed input)"] = [
                (c[k]["pixels_share_of_rect"], c[k]["ratio_to_full"])
                for k in ("rect full", "1/4 crop", "1/16 crop")
            ]
    u = report["ultralytics"].get("cost")
    if u:
        out["YOLO11n (ultralytics)"] = [
            (u[k]["pixels_share_of_rect"], u[k]["ratio_to_full"])
            for k in ("full@640", "1/4 crop@320", "1/16 crop@160")
        ]
    return out


def verdict(report: dict[str, Any]) -> dict[str, Any]:
    onnx = report["onnx"]
    out: dict[str, Any] = {
        "fixed_only": [o["label"] for o in onnx.values() if "dynamic" not in o],
        "fixed_best_crop_ratio": min(
            o["cost"][c]["ratio_to_full"] for o in onnx.values() for c in ("1/4", "1/16")
        ),
        "build_if": {"max_cost_ratio": BUILD_MAX_COST, "max_lost_share": BUILD_MAX_LOST},
    }
    estimates: dict[str, dict[str, dict[str, float]]] = {}
    for label, pts in curves(report).items():
        estimates[label] = {}
        for clip in report["clips"]:
            ratios = [interp_cost(x, pts) for x in clip["_share_per_frame"]]
            if ratios:
                per, n, crops = float(np.mean(ratios)), clip["frames_analysed"], len(ratios)
                estimates[label][clip["clip"]] = {
                    "per_crop_run": per,  # a crop run against a rect full run
                    "all_frames": (crops * per + n - crops) / n,
                    # every PERIODIC-th crop frame run on the full frame instead, for discovery
                    "all_frames_periodic_full": (crops * (per + (1 - per) / PERIODIC) + n - crops) / n,
                }
    out["crop_cost_ratio_vs_rect_full"] = estimates
    lost = {
        c["clip"]: c["outside_crop_uncarried"] / max(c["detections_on_crop_frames"], 1)
        for c in report["clips"]
    }
    new = {c["clip"]: c["new_objects_outside_crop"] / max(c["new_objects"], 1) for c in report["clips"]}
    out["lost_share"], out["new_missed_share"] = lost, new
    cheap = any(e["per_crop_run"] <= BUILD_MAX_COST for d in estimates.values() for e in d.values())
    out["cheap_enough"] = bool(cheap)
    out["build"] = bool(
        cheap and max(lost.values()) <= BUILD_MAX_LOST and max(new.values()) <= BUILD_MAX_LOST
    )
    return out


def fmt_pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def fmt_share(x: float | None) -> str:
    return "-" if x is None else (f"{100 * x:.1f}%" if x < 0.1 else f"{100 * x:.0f}%")


def markdown(report: dict[str, Any]) -> str:
    m, v = report["machine"], report["verdict"]
    onnx = report["onnx"]
    L = [
        "# Region-restricted detection: is a crop cheaper for small detectors?",
        "",
        "`python benchmarks/region_detect.py` (figures in `region_detect.json`). The question: run the",
        "detector only on a crop around the fast or changing regions instead of on the whole frame.",
        f"All figures come from one run on a shared {m['cpu_count']}-core machine (load average",
        f"{m['load_average_at_start'][0]:.1f} at start), so read the **ratios**, not the milliseconds: the",
        "conditions are interleaved round by round on the same frame, each ratio is the median of the",
        f"per-round ratios, the ms are medians; {report['runs']} rounds after {report['warmup']} warm-up, cycling over",
        f"{len(report['samples'])} real frames ("
        + ", ".join(f"{s['clip']} #{s['index']}" for s in report["samples"])
        + "), the crops centred on the frame's largest detection with the frame's aspect ratio.",
        "",
        "## 1. The shared ONNX detectors",
        "",
        "End to end through the adapter (`OnnxDetector._detect`: resize, network, decoding, NMS), and the",
        "network alone on its input tensor:",
        "",
        "| detector | declared input | full frame ms | 1/4-area crop ms | 1/16-area crop ms | 1/4 / full | 1/16 / full | network only / full | smaller input? |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for o in onnx.values():
        c = o["cost"]
        L.append(
            f"| {o['label']} | {'x'.join(map(str, o['declared_input'][2:]))} ({'fixed' if o['fixed'] else 'dynamic'}) | "
            f"{c['full']['median_ms']:.1f} | {c['1/4']['median_ms']:.1f} | {c['1/16']['median_ms']:.1f} | "
            f"{c['1/4']['ratio_to_full']:.2f} | {c['1/16']['ratio_to_full']:.2f} | "
            f"{c['network only']['ratio_to_full']:.2f} | {o['smaller_input']} |"
        )
    L += [
        "",
        "All three declare a fixed input and the adapter resizes whatever it gets to it, so a crop is",
        "*upsampled* to the same tensor and the network costs the same: the network alone is "
        + ", ".join(f"{o['cost']['network only']['ratio_to_full']:.2f}" for o in onnx.values()),
        "of a full run (in the order above), the floor a crop run cannot go below. What a crop saves is",
        "the resize of fewer source pixels, most visibly for FastestDet, whose INTER_AREA resize of a",
        "full frame is a large part of its small end-to-end time (cheaper pre-processing, not a crop,",
        "would be the fix for that). Relaxing the declared input dims (in memory, with the `onnx`",
        "package) tells which graphs could take a smaller input.",
    ]
    dyn = {k: o for k, o in onnx.items() if "dynamic" in o}
    fixed_labels = [o["label"] for k, o in onnx.items() if k not in dyn]
    if fixed_labels:
        L += [
            "",
            f"{' and '.join(fixed_labels)} cannot: their graphs carry reshapes with the export size baked",
            "in (channel shuffles, flattened heads), so each input size would need its own re-export.",
        ]
    for o in dyn.values():
        d = o["dynamic"]
        c = d["cost"]
        L += [
            "",
            f"{o['label']} can: its graph is size-agnostic (the box decoding is outside it). Relaxed, it gives the",
            "same detections at 416x416 and runs on a rectangle holding the full frame, or on a crop at the",
            f"full frame's pixel scale (the relaxed model at 416x416 costs {d['square_relaxed_vs_exported']:.2f} of the exported one):",
            "",
            "| input | tensor(s) | pixels / rect full | ms | ratio to the square run | ratio to rect full |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for name, x in c.items():
            shapes = ", ".join(f"{h}x{w}" for h, w in x["input_hw"])
            L.append(
                f"| {name} | {shapes} | {x['pixels_share_of_rect']:.3f} | {x['median_ms']:.1f} | "
                f"{x['ratio_to_square']:.2f} | {x['ratio_to_full']:.2f} |"
            )
        L += [
            "",
            "For this model the cost follows the input area closely. The rectangle alone (the frame",
            "letterboxed into its own aspect ratio, rounded up to 32, instead of a square) saves",
            f"{1 - c['rect full']['ratio_to_square']:.0%} of a run on every frame at no cost in recall; a crop saves more, at a",
            "cost in recall (section 3).",
        ]
    L += [
        "",
        "Detections on the sampled frames: the full-frame run's boxes centred inside each crop, and what",
        "a run on the crop finds. Upsampled to a fixed input, a crop can find more small objects (an",
        "accuracy effect, not a compute one); at the full frame's scale, boxes cut by the crop's border",
        "can be lost:",
        "",
        "| detector | full frame | full-run boxes in the 1/4 crop | 1/4 crop run | full-run boxes in the 1/16 crop | 1/16 crop run |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for o in onnx.values():
        rows = [(o["label"], o["detections"])]
        if "dynamic" in o:
            rows.append((f"{o['label']} relaxed (rect full; crops at its scale)", o["dynamic"]["detections"]))
        for label, dct in rows:
            f, c = dct["full_run_centred_in_crop"], dct["on_crop_run"]
            L.append(f"| {label} | {f['full']} | {f['1/4']} | {c['1/4']} | {f['1/16']} | {c['1/16']} |")
    u = report["ultralytics"]
    L += ["", "## 2. A dynamic-input detector (ultralytics)", ""]
    if "cost" in u:
        L += [
            f"Ultralytics {u['ultralytics']} YOLO11n (`yolo11n.yaml`, random weights, class biases -10 so",
            f"that no box reaches NMS), torch {u['torch']} on {u['torch_threads']} CPU thread(s) (ultralytics' own",
            "choice here), the same frames through `UltralyticsDetector` with `imgsz` set per condition",
            f"(the long side; tensors as letterboxed for {u['input_hw_of_sample']['clip']}):",
            "",
            "| condition | input tensor | pixels / full@640 | ms | ratio to full@640 |",
            "|---|---|---:|---:|---:|",
        ]
        for name, c in u["cost"].items():
            L.append(
                f"| {name} | {c['input_hw'][0]}x{c['input_hw'][1]} | {c['pixels_share_of_rect']:.3f} | "
                f"{c['median_ms']:.1f} | {c['ratio_to_full']:.2f} |"
            )
        L += [
            "",
            "A crop pays only when the input shrinks with it (imgsz scaled to the crop, the full frame's",
            "pixel scale): at the adapter's one imgsz the 1/4 crop is letterboxed up to the same tensor",
            f"and costs about as much ({u['cost']['1/4 crop@640']['ratio_to_full']:.2f}). The cost falls less than the area:",
            "per-call costs stay.",
        ]
    else:
        L.append(f"Not measured: {u['skipped']}.")
    c0 = report["clips"][0]
    L += [
        "",
        "## 3. The potential on real clips: crop size and the discovery problem",
        "",
        "YOLOX-Nano on every frame. The crop scheme measured: on frame k, when frame k-1 has boxes that",
        f"`SceneAnalyzer` marks moving (change ratio > epsilon = {c0['epsilon']}) and the background trigger",
        "(G1) has not fired, the detector would run on the bounding rectangle of those boxes, each grown",
        f"by {report['margin']:.0%} of its size on every side (a *crop frame*); otherwise on the full frame. It is the",
        "best case: real previous boxes, not predicted tracks. A detection of a crop frame is *outside*",
        f"when less than {INSIDE:.0%} of it lies in the crop (lenient), *lost* when, in addition, no box of the",
        f"previous {c0['carry_frames']} frames overlaps it (IoU >= {MATCH_IOU}), so that no track would stand in for it. A",
        f"*new object* has score >= {NEW_SCORE}, no box of frame k-1 at IoU >= {MATCH_IOU}, and is still there on the",
        "next two frames; *missed* when it appears outside the crop of a crop frame.",
        "",
        "| clip | frames | with a moving region | G1 fired | crop frames | crop area, median / p90 | union of the grown boxes, median | rectangle around all boxes, median | detections on crop frames | outside the crop | lost | new objects | missed |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in report["clips"]:
        n, fr = max(c["detections_on_crop_frames"], 1), max(c["frames_analysed"], 1)
        L.append(
            f"| {c['clip']} | {c['frames_analysed']} | {fmt_pct(c['frames_with_moving_region'] / fr)} | "
            f"{fmt_share(c['frames_bg_changed'] / fr)} | {fmt_pct(c['crop_frames'] / fr)} | "
            f"{fmt_share(c['crop_share'][50])} / {fmt_share(c['crop_share'][90])} | {fmt_share(c['union_share'][50])} | "
            f"{fmt_share(c['crop_share_all_boxes'][50])} | {c['detections_on_crop_frames']} | "
            f"{fmt_pct(c['outside_crop'] / n)} | {c['outside_crop_uncarried']} ({fmt_share(c['outside_crop_uncarried'] / n)}) | "
            f"{c['new_objects']} | {c['new_objects_outside_crop']} ({fmt_pct(c['new_objects_outside_crop'] / max(c['new_objects'], 1))}) |"
        )
    est = v["crop_cost_ratio_vs_rect_full"]
    L += [
        "",
        "Most detections outside the crop belong to still objects that a track already holds; a crop",
        "need not see them. The lost ones and the missed new objects it cannot recover. The paper's",
        "detector has its background trigger (G1) for this discovery, and the scheme above already runs",
        "a full frame on every G1 frame, but G1 fired on "
        + " and ".join(
            f"{fmt_share(c['frames_bg_changed'] / max(c['frames_analysed'], 1))} of the frames of {c['clip']}"
            for c in report["clips"]
        )
        + ": people who walk in while others move elsewhere change too little of the background to",
        "trigger it.",
        "",
    ]
    if est:
        L += [
            "Cost of the scheme against full-frame runs in a rectangle (per crop frame, the crop's area",
            "share interpolated, log-log, on the measured cost curve, clamped at the smallest crop",
            "measured): a crop run on average, all frames (full runs on the others), and all frames when",
            f"every {PERIODIC}th crop frame runs on the full frame instead, so that a new object outside the",
            f"crops is found at most {PERIODIC - 1} frames late.",
            "",
            "| detector | clip | per crop run | all frames | all frames, with a full run every "
            f"{PERIODIC}th crop frame |",
            "|---|---|---:|---:|---:|",
        ]
        for label, e in est.items():
            for clip, x in e.items():
                L.append(
                    f"| {label} | {clip} | {x['per_crop_run']:.2f} | {x['all_frames']:.2f} | "
                    f"{x['all_frames_periodic_full']:.2f} |"
                )
    L += ["", "## Conclusion", ""]
    L += conclusion(report)
    L += [
        "",
        f"Machine: {m['platform']}, {m['cpu_count']} CPUs, Python {m['python']}, onnxruntime {m['onnxruntime']},",
        f"OpenCV {m['opencv']}, numpy {m['numpy']}; the whole script took {report['wall_s']:.0f} s.",
        "",
    ]
    return "\n".join(L)


def conclusion(report: dict[str, Any]) -> list[str]:
    """The verdict, from the figures: which criterion held, and where a crop could pay."""
    v, onnx, clips = report["verdict"], report["onnx"], report["clips"]
    est = v["crop_cost_ratio_vs_rect_full"]
    dyn = [o for o in onnx.values() if "dynamic" in o]
    fixed = [o for o in onnx.values() if "dynamic" not in o]
    lost, new = v["lost_share"], v["new_missed_share"]
    L = [
        f"The criterion: build it if a crop run costs at most {BUILD_MAX_COST:.0%} of the best full-frame run",
        f"and loses at most {BUILD_MAX_LOST:.0%} of the detections and of the new objects (the *lost* and *missed*",
        "columns of section 3).",
        "",
        "**Worth it: the criterion holds.**"
        if v["build"]
        else "**Not worth it for these small detectors, and not built.**",
        "",
    ]
    if fixed:
        L.append(
            f"- {' and '.join(o['label'] for o in fixed)}: a fixed input that cannot be relaxed; a crop run "
            "costs "
            + ", ".join(f"{min(o['cost'][c]['ratio_to_full'] for c in ('1/4', '1/16')):.2f}" for o in fixed)
            + " of a full run at best, the resize of fewer pixels, never below the network alone. A crop "
            "saves next to nothing and misses what is outside it."
        )
    for o in dyn:
        label = f"{o['label']} (relaxed input)"
        e = est.get(label, {})
        per = ", ".join(f"{x['per_crop_run']:.2f} on {k}" for k, x in e.items())
        allf = ", ".join(f"{x['all_frames']:.2f} on {k}" for k, x in e.items())
        per5 = ", ".join(f"{x['all_frames_periodic_full']:.2f} on {k}" for k, x in e.items())
        L.append(
            f"- {o['label']}: once its declared input dims are relaxed its cost follows the input area, and a "
            f"crop run would cost {per} of a full-frame run in a rectangle"
            + (": the cost half of the criterion holds. " if v["cheap_enough"] else ", above the criterion. ")
            + f"Over all frames that is {allf} (where nothing moves the scheme runs full frames; on such "
            "frames heedful mostly skips the detector already). "
            + ("Recall is where it fails: " if not v["build"] else "Recall: ")
            + "; ".join(
                f"on {c['clip']} the crop loses {fmt_share(lost[c['clip']])} of the detections and misses "
                f"{c['new_objects_outside_crop']} of {c['new_objects']} new objects ({fmt_pct(new[c['clip']])}), "
                f"the background trigger firing on {fmt_share(c['frames_bg_changed'] / max(c['frames_analysed'], 1))} "
                "of its frames"
                for c in clips
            )
            + ". "
            + (
                "New people walk in outside the crop while others move elsewhere, and G1 does not fire for "
                "them. "
                if any(c["new_objects_outside_crop"] for c in clips)
                else ""
            )
            + f"A full-frame run on every {PERIODIC}th crop frame would turn such misses into delays of up "
            f"to {PERIODIC - 1} frames and bring the cost to {per5} of rectangle runs."
        )
        sq = o["dynamic"]["cost"]["rect full"]["ratio_to_square"]
        L.append(
            f"- The saving that needs no crop: the same relaxed {o['label']} on a rectangle instead of the "
            f"416x416 square costs {sq:.2f} of today's run, on every frame, with the same recall. That is "
            "the change worth making first (a separate item: it touches the adapter)."
        )
    u = report["ultralytics"].get("cost")
    curve = (
        f" (YOLO11n: {u['1/4 crop@320']['ratio_to_full']:.2f} of a full run at 1/4 of the pixels, "
        f"{u['1/16 crop@160']['ratio_to_full']:.2f} at 1/16)"
        if u
        else ""
    )
    L += [
        "",
        "Where it could pay: a detector whose cost follows its input area, a dynamic-input export or one",
        f"fixed export per crop size{curve}, and more so a larger one, where the per-call overhead is small",
        "against the network, on a high-resolution camera that sees one or two movers in a large still",
        "scene, so that the crop is small. What it costs in recall is what section 3 counts: detections",
        "outside the crop that no track carries, and new objects entering outside every moving region,",
        "which the background trigger rarely catches. Any such scheme needs full-frame runs for",
        "discovery, on G1 frames and periodically in between, and those take back part of the saving.",
    ]
    return L


def machine_info() -> dict[str, Any]:
    import onnxruntime

    try:
        load = list(os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        load = [float("nan")]
    return {
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "onnxruntime": onnxruntime.__version__,
        "load_average_at_start": load,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=25, help="timed rounds per condition (>= 20)")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--margin", type=float, default=0.25, help="growth of each box on every side")
    ap.add_argument("--max-frames", type=int, default=None, help="frames per clip for the traces")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    ap.add_argument(
        "--render-only",
        action="store_true",
        help="rewrite region_detect.md from region_detect.json, measure nothing",
    )
    args = ap.parse_args(argv)
    if args.render_only:
        report = json.loads((args.out / "region_detect.json").read_text())
        for clip in report["clips"]:  # JSON turned the percentile keys into strings
            for key in ("crop_share", "union_share", "crop_share_all_boxes"):
                clip[key] = {int(q): x for q, x in clip[key].items()}
        (args.out / "region_detect.md").write_text(markdown(report))
        print(f"rewrote {args.out / 'region_detect.md'} from {args.out / 'region_detect.json'}")
        return 0
    root, folder = data_root(), models_dir()
    if root is None or folder is None:
        print("needs the shared data (clips and models): set HEEDFUL_DATA", file=sys.stderr)
        return 2
    cv2.setNumThreads(2)
    start = time.perf_counter()
    report: dict[str, Any] = {"runs": args.runs, "warmup": args.warmup, "margin": args.margin}
    report["machine"] = machine_info()
    clips, samples = [], []
    phases: dict[str, float] = {}
    for name in CLIPS:
        print(f"trace {name}")
        t0 = time.perf_counter()
        stats, s = trace_clip(root / "clips" / name, args.margin, args.max_frames)
        phases[f"trace {name}"] = time.perf_counter() - t0
        clips.append(stats)
        samples += s
    report["clips"] = clips
    report["samples"] = [{"clip": s["clip"], "index": s["index"], "crops": s["crops"]} for s in samples]
    print("ONNX detectors")
    t0 = time.perf_counter()
    report["onnx"] = onnx_costs(samples, args.runs, args.warmup)
    phases["onnx costs"] = time.perf_counter() - t0
    print("ultralytics")
    t0 = time.perf_counter()
    report["ultralytics"] = ultralytics_costs(samples, args.runs, args.warmup)
    phases["ultralytics costs"] = time.perf_counter() - t0
    report["phases_s"] = phases
    report["verdict"] = verdict(report)
    report["wall_s"] = time.perf_counter() - start
    text = markdown(report)
    for clip in report["clips"]:
        del clip["_share_per_frame"]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "region_detect.json").write_text(json.dumps(report, indent=1, default=_json) + "\n")
    (args.out / "region_detect.md").write_text(text)
    print(
        f"wrote {args.out / 'region_detect.json'} and {args.out / 'region_detect.md'} in {report['wall_s']:.0f} s"
    )
    return 0


def _json(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


if __name__ == "__main__":
    raise SystemExit(main())
