"""``heedful profile``: each module's measured cost on this machine, warm-up excluded.

The output is also a benchmark cost profile (``heedful bench --costs``, heedful.bench.costs): its
``costs_ms`` holds the detector's median ms a frame, the pose module's median ms a crop, the
scheduling loop's median own time a frame (``heedful run``'s loop with these modules, module
calls and the optical flow excluded), ``flow``, the median ms a box of the flow that carries the
tracks between detector runs (tracking/flow.py, on each frame's detections into the next), and
``jitter``, the robust coefficient of variation of the module times
(interquartile range / 1.349 / median, pooled over both modules' runs relative to their medians).
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from heedful.paths import data_root


def _default_clip() -> str:
    root = data_root()
    if root is None or not (root / "clips" / "one-by-one-person.mp4").exists():
        raise FileNotFoundError("no clip given and no shared data found: pass --source PATH")
    return str(root / "clips" / "one-by-one-person.mp4")


def _stats(ms: list[float]) -> dict[str, Any]:
    if not ms:
        return {"runs": 0}
    a = np.asarray(ms)
    return {
        "runs": len(ms),
        "ms_mean": float(a.mean()),
        "ms_median": float(np.median(a)),
        "ms_p95": float(np.percentile(a, 95)),
    }


def _loop_ms(detector: Any, pose: Any, clip: str, frames: int) -> float:
    """The median per-frame own time of the scheduling loop (module calls excluded) with these
    modules, over the first ``frames`` frames of ``clip``."""
    from heedful.config import Config
    from heedful.io.sources import open_source
    from heedful.pipeline import Pipeline
    from heedful.tracking.flow import FlowParams

    pipe = Pipeline(detector, pose, Config().replace(flow=FlowParams(enabled=False)))  # (the flow: apart)
    ms: list[float] = []
    with open_source(clip) as src:
        for i, frame in enumerate(src):
            if i >= frames + 2:
                break
            record = pipe.step(frame)
            if i >= 2:
                ms.append(record.scheduler_ms)
    return float(np.median(ms)) if ms else 0.0


def profile_modules(
    detector_name: str,
    pose_name: str,
    models_dir: str | None,
    source: str | None,
    frames: int,
    device: str = "cpu",
) -> dict[str, Any]:
    """Run the detector on ``frames`` frames and the pose module on each detected person
    (``warnings``: a module that never ran, so its cost is missing)."""
    from heedful.io.sources import open_source
    from heedful.modules.registry import build_detector, build_pose
    from heedful.tracking.flow import FlowParams, box_flow

    detector = build_detector(detector_name, models_dir, device=device)
    pose = build_pose(pose_name, device=device)
    clip = source or _default_clip()
    det_ms: list[float] = []
    crop_ms: list[float] = []
    flow_ms: list[float] = []
    prev: Any = None
    with open_source(clip) as src:
        for i, frame in enumerate(src):
            if i >= frames + 2:
                break
            if prev is not None and len(prev[1]) and frame.t > prev[2]:
                t0 = time.perf_counter()
                flow = box_flow(prev[0], frame.image, prev[1], FlowParams(), frame.t - prev[2])
                if flow.tried:
                    flow_ms.append((time.perf_counter() - t0) * 1000.0 / flow.tried)
            dets = detector(frame)
            prev = (frame.image, np.asarray(dets.xyxy, np.float64).reshape(-1, 4), frame.t)
            if i >= 2:  # the first runs warm the model up
                det_ms.append(detector.last_ms)
            people = dets[dets.class_name == "person"]
            if pose is not None and len(people):
                pose(frame, people.xyxy[:3])
                if i >= 2:
                    crop_ms.extend(pose.last_crop_ms)
    loop_ms = _loop_ms(detector, pose, clip, frames)
    rel = [m / float(np.median(det_ms)) for m in det_ms] if det_ms else []
    rel += [m / float(np.median(crop_ms)) for m in crop_ms] if crop_ms else []
    jitter = float((np.percentile(rel, 75) - np.percentile(rel, 25)) / 1.349) if len(rel) >= 4 else 0.0
    costs: dict[str, Any] = {"loop": loop_ms, "jitter": min(jitter, 1.0)}
    if flow_ms:
        costs["flow"] = float(np.median(flow_ms))
    if det_ms:
        costs["detector"] = float(np.median(det_ms))
    if crop_ms:
        costs["pose"] = float(np.median(crop_ms))
    warnings = []
    if not det_ms:
        warnings.append(f"the detector never ran past its warm-up: profile more than {frames} frames")
    if pose is not None and not crop_ms:
        warnings.append(
            f"pose never ran: no person was detected in the {frames} frames profiled (pass --source with "
            "people in it, or more --frames); its cost is not in costs_ms"
        )
    return {
        "costs_ms": costs,
        "warnings": warnings,
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "processor": platform.processor(),
        },
        "clip": Path(clip).name,
        "modules": {
            "detector": {"backend": detector.backend, "device": detector.device, **_stats(det_ms)},
            **(
                {
                    "pose": {
                        "backend": pose.backend,
                        "device": pose.device,
                        "per_crop": True,
                        **_stats(crop_ms),
                    }
                }
                if pose
                else {}
            ),
        },
    }
