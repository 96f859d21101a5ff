"""Camera-motion compensation on real clips: the change trigger and the carried boxes (docs/tracking.md).

    python benchmarks/camera_motion.py [--max-frames 300] [--out docs]

For each clip, YOLOX-Nano runs on every frame once (its boxes are the scene analysis's foreground
and the reference below), and the pipeline's scene analysis (heedful.scene.regions) runs with
camera-motion compensation on and off. Counted per clip:

* **change triggers**: frames whose background change fires the detector's hard trigger
  (``SceneAnalysis.bg_changed``), and of those the ones on a frame where the camera was found to
  move (``camera`` not None): the triggers a pan alone causes;
* **frames with camera motion**, the median translation (frame px per frame), and the estimate's
  cost (median ms per frame of :class:`heedful.scene.camera.CameraMotion`, on the 320-px copy);
* **a pan alone**: 30 frames of a pure pan made by moving an 80 % view of the clip's middle frame
  8, 16, 32 and 48 px a frame to and fro (no border comes into view), and the change triggers on
  it;
* **carried boxes under a schedule**: the pipeline with ``interval-5`` (the detector on one frame
  in five) with compensation on and off, and the mean IoU of each confident detection of the
  every-frame run (score >= 0.5) with the best carried track of its class on the same frame, over
  the frames the interval schedule did not detect on.

Clips: ``city-empty.mpg`` (a pan, no people) and ``street-cuts.mp4`` (a street, cuts and camera
motion) are the targets; ``pets09-walking.avi`` and ``seated-webcam.mp4`` (still cameras) check
that a still camera is left alone. Writes ``<out>/camera_motion.json`` and ``<out>/camera_motion.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from heedful.bench.policies import IntervalPolicy
from heedful.config import Config
from heedful.io.sources import open_source
from heedful.modules.base import DetectorModule
from heedful.modules.registry import build_detector
from heedful.paths import data_root
from heedful.pipeline import Pipeline
from heedful.scene.camera import CameraMotion
from heedful.scene.regions import SceneAnalyzer, SceneParams
from heedful.types import Detections, Frame, box_iou

CLIPS = (
    "city-empty.mpg", "street-cuts.mp4", "carphone-seated.mp4", "bottles-hand.mp4", "one-by-one-person.mp4",
    "seated-webcam.mp4", "pets09-walking.avi", "tud-campus.mp4",
)  # fmt: skip
INTERVAL = 5
PAN_PX = (8.0, 16.0, 32.0, 48.0)  # the pans made from one frame: px a frame


class ReplayedDetector(DetectorModule):
    """The every-frame detections, answered again by frame index (no second model run)."""

    backend = "replay"

    def __init__(self, detections: list[Detections]) -> None:
        super().__init__(prior_ms=20.0, warmup=0)
        self.cost.fixed = True
        self.detections = detections
        self._k = 0

    def __call__(self, frame: Frame) -> Detections:
        self._k = frame.index
        return super().__call__(frame)

    def _detect(self, image: np.ndarray) -> Detections:
        return self.detections[self._k]


def triggers(frames: list[Frame], detections: list[Detections]) -> dict[str, Any]:
    """Change triggers with compensation on and off, on the previous frame's detections as the
    foreground, and on the frames where the compensated analysis found the camera moving."""
    on, off = SceneAnalyzer(SceneParams()), SceneAnalyzer(SceneParams(camera_motion=False))
    counts = {"compensated": [0, 0], "uncompensated": [0, 0]}
    boxes = np.zeros((0, 4))
    for f, d in zip(frames, detections):
        a, b = on.analyze(f.image, boxes), off.analyze(f.image, boxes)
        boxes = d.xyxy
        moving = a.camera is not None
        for label, analysis in (("compensated", a), ("uncompensated", b)):
            if not analysis.first and analysis.bg_changed:
                counts[label][0] += 1
                counts[label][1] += moving
    return {k: {"change_triggers": v[0], "on_moving_frames": v[1]} for k, v in counts.items()}


def estimates(frames: list[Frame]) -> dict[str, Any]:
    """How often, how far and at what cost :class:`CameraMotion` finds the camera moving."""
    camera, shifts, ms = CameraMotion(), [], []
    scale = 320 / frames[0].image.shape[1]
    size = (320, round(frames[0].image.shape[0] * scale))
    for f in frames:
        small = cv2.resize(f.image, size, interpolation=cv2.INTER_AREA)
        t0 = time.perf_counter()
        _, matrix = camera.step(small, scale)
        ms.append((time.perf_counter() - t0) * 1000)
        if matrix is not None:
            shifts.append(float(np.hypot(*matrix[:, 2])))
    return {
        "moving_frames": len(shifts),
        "median_shift_px": float(np.median(shifts)) if shifts else 0.0,
        "estimate_ms_median": float(np.median(ms[1:])),
    }


def carried_iou(frames: list[Frame], detections: list[Detections], compensated: bool) -> float | None:
    """Mean IoU of each confident every-frame detection with the best same-class track that the
    interval schedule carries, on the frames it did not detect on."""
    config = Config().replace(scene=SceneParams(camera_motion=compensated))
    pipe = Pipeline(ReplayedDetector(detections), None, config, policy=IntervalPolicy(INTERVAL))
    ious = []
    for f, d in zip(frames, detections):
        record = pipe.step(f)
        if "detector" in record.ran:
            continue
        for j in np.flatnonzero(d.score >= 0.5).tolist():
            same = [t["xyxy"] for t in record.tracks if t["class"] == d.class_name[j]]
            ious.append(float(box_iou(d.xyxy[j : j + 1], np.array(same)).max()) if same else 0.0)
    return float(np.mean(ious)) if ious else None


def pan_alone(image: np.ndarray, px: float, steps: int = 30) -> dict[str, int]:
    """Change triggers on a pure pan made from one real frame: a view of 80 % of it, moved ``px`` a
    frame sideways and turned back at the frame's edge (a camera sweeping to and fro), so that no
    border ever comes into view: whatever fires here, the pan alone fired. (Before 2026-12-24 the
    view kept going one way: past 20 % of the width a black border entered, new content that the
    trigger rightly fired on, and the fast pans' figures counted it.)"""
    h, w = image.shape[:2]
    cw, ch = int(0.8 * w), int(0.8 * h)
    out = {}
    for label, on in (("compensated", True), ("uncompensated", False)):
        scene, fires, x, step = SceneAnalyzer(SceneParams(camera_motion=on)), 0, 0.0, px
        for _ in range(steps):
            shift = np.array([[1, 0, -x], [0, 1, 0]], float)
            view = cv2.warpAffine(image, shift, (w, h), flags=cv2.INTER_LINEAR)[:ch, :cw].copy()
            a = scene.analyze(view, np.zeros((0, 4)))
            fires += int(not a.first and a.bg_changed)
            if not 0 <= x + step <= w - cw:
                step = -step
            x = min(max(x + step, 0.0), float(w - cw))
        out[label] = fires
    return out


def clip_figures(path: Path, max_frames: int) -> dict[str, Any]:
    frames: list[Frame] = []
    with open_source(str(path)) as source:
        for frame in source:
            if len(frames) >= max_frames:
                break
            frames.append(frame)
    detector = build_detector("yolox")
    detections = [detector(f) for f in frames]
    out: dict[str, Any] = {"frames": len(frames), **triggers(frames, detections), **estimates(frames)}
    middle = frames[len(frames) // 2].image
    out["pan_alone_triggers"] = {f"{px:g}px": pan_alone(middle, px) for px in PAN_PX}
    out["carried_iou"] = {
        "compensated": carried_iou(frames, detections, True),
        "uncompensated": carried_iou(frames, detections, False),
    }
    return out


def render(results: dict[str, Any]) -> str:
    rows = [
        "# Camera-motion compensation on real clips",
        "",
        "Written by `python benchmarks/camera_motion.py` (its docstring says what is counted); figures in",
        "`camera_motion.json`.",
        "",
        "| clip | frames | frames with camera motion (median px a frame) | change triggers off -> on | of them on moving frames off -> on | "
        f"on a pan alone of {' / '.join(f'{px:g}' for px in PAN_PX)} px a frame (30 frames) off -> on | "
        "carried-box IoU, interval-5, off -> on | estimate ms a frame |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for clip, c in results["clips"].items():
        off, on = c["uncompensated"], c["compensated"]
        iou_off, iou_on = c["carried_iou"]["uncompensated"], c["carried_iou"]["compensated"]
        iou = "-" if iou_off is None else f"{iou_off:.3f} -> {iou_on:.3f}"
        pans = " / ".join(
            f"{p['uncompensated']} -> {p['compensated']}" for p in c["pan_alone_triggers"].values()
        )
        rows.append(
            f"| {clip} | {c['frames']} | {c['moving_frames']} ({c['median_shift_px']:.2f}) | "
            f"{off['change_triggers']} -> {on['change_triggers']} | {off['on_moving_frames']} -> "
            f"{on['on_moving_frames']} | {pans} | {iou} | {c['estimate_ms_median']:.2f} |"
        )
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-frames", type=int, default=300)
    ap.add_argument("--out", type=Path, default=Path("docs"))
    args = ap.parse_args()
    root = data_root()
    if root is None:
        raise SystemExit(
            "camera_motion: ../shared/data not found (HEEDFUL_DATA or the shared folder beside the repo)"
        )
    results: dict[str, Any] = {"max_frames": args.max_frames, "clips": {}}
    for clip in CLIPS:
        results["clips"][Path(clip).stem] = c = clip_figures(root / "clips" / clip, args.max_frames)
        print(clip, c, flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "camera_motion.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "camera_motion.md").write_text(render(results))


if __name__ == "__main__":
    main()
