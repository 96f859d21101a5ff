"""The main job: run the scheduling loop over a source and write its outputs.

Outputs in ``out_dir``: ``frames.jsonl`` (one whole line per frame, appended and flushed as it
goes), ``annotated.mp4`` when asked (renamed into place on close), ``summary.json`` (written
atomically on every clean stop, Ctrl-C and SIGTERM included).
"""

from __future__ import annotations

import signal
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from heedful.io.sinks import JsonlWriter, VideoWriter, write_json_atomic
from heedful.io.sources import FrameSource
from heedful.layouts import get_layout
from heedful.pipeline import Pipeline


class _Stop(Exception):
    pass


@dataclass
class RunStats:
    frames: int = 0
    runs: dict[str, int] = field(default_factory=dict)
    module_ms: dict[str, list[float]] = field(default_factory=dict)
    scheduler_ms: list[float] = field(default_factory=list)
    pose_crops: int = 0
    stopped_by: str = "end of source"

    def add(self, record: Any) -> None:
        self.frames += 1
        self.scheduler_ms.append(record.scheduler_ms)
        for name in record.ran:
            self.runs[name] = self.runs.get(name, 0) + 1
            self.module_ms.setdefault(name, []).append(record.module_ms.get(name, 0.0))
        self.pose_crops += len(record.pose_targets)


def _summary(stats: RunStats, pipeline: Pipeline, source: FrameSource, wall_s: float, extra: dict) -> dict:
    modules: dict[str, Any] = {}
    for name, module in (("detector", pipeline.detector), ("pose", pipeline.pose)):
        if module is None:
            continue
        ms = stats.module_ms.get(name, [])
        runs = stats.runs.get(name, 0)
        modules[name] = {
            "backend": module.backend,
            "runs": runs,
            "share_of_frames": runs / stats.frames if stats.frames else 0.0,
            "inference_ms_mean": float(np.mean(ms)) if ms else None,
            "cost_estimate_ms": module.cost_ms,
            "lambda_final": pipeline.lams.get(name),
        }
    modules.get("pose", {})["crops"] = stats.pose_crops
    sched = np.asarray(stats.scheduler_ms) if stats.scheduler_ms else np.zeros(1)
    return {
        "source": source.name,
        "frames": stats.frames,
        "stopped_by": stats.stopped_by,
        "truncated": bool(getattr(source, "truncated", False)),
        "source_fps": source.fps,
        "wall_s": wall_s,
        "modules": modules,
        "scheduler_ms_mean": float(sched.mean()),
        "scheduler_ms_p99": float(np.percentile(sched, 99)),
        "timestamp_repairs": (getattr(source, "repair_count", 0) or 0) + pipeline.timebase.repair_count,
        "config": {"variant": pipeline.config.variant, "pose_mode": pipeline.config.pose_mode},
        **extra,
    }


def run_source(
    pipeline: Pipeline,
    source: FrameSource,
    out_dir: str | Path,
    *,
    video_out: bool = False,
    max_frames: int | None = None,
    progress: bool = True,
    extra_summary: dict | None = None,
) -> dict:
    """Run ``pipeline`` over every frame of ``source``; returns the summary (also on disk)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stats = RunStats()
    history: deque[list[str]] = deque(maxlen=120)
    modules = ["detector"] + (["pose"] if pipeline.pose is not None else [])
    writer = VideoWriter(out / "annotated.mp4", fps=source.fps or 30.0) if video_out else None
    bar = _progress(source, progress)
    old_term = signal.getsignal(signal.SIGTERM)

    def on_term(signum: int, frame: Any) -> None:
        raise _Stop("SIGTERM")

    start = time.perf_counter()
    try:
        signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not in the main thread: leave signals alone
        old_term = None
    try:
        with JsonlWriter(out) as log:
            try:
                for frame in source:
                    record = pipeline.step(frame)
                    data = record.to_dict()
                    log.write(data)
                    stats.add(record)
                    if writer is not None:
                        writer.write(_annotated(frame.image, data, history, modules))
                    history.append(record.ran)
                    if bar is not None:
                        bar.update(1)
                    if max_frames is not None and stats.frames >= max_frames:
                        stats.stopped_by = "max frames"
                        break
            except KeyboardInterrupt:
                stats.stopped_by = "interrupted (Ctrl-C)"
            except _Stop:
                stats.stopped_by = "terminated (SIGTERM)"
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        summary = _summary(stats, pipeline, source, time.perf_counter() - start, extra_summary or {})
        write_json_atomic(out / "summary.json", summary)
    return summary


def _annotated(image: np.ndarray, data: dict, history: deque, modules: list[str]) -> np.ndarray:
    from heedful.io.annotate import annotate

    return annotate(
        image,
        data["tracks"],
        data["poses"],
        data["ran"],
        list(history),
        modules,
        lambda name: get_layout(name).skeleton,
    )


def _progress(source: FrameSource, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=source.frame_count, unit="frame", desc=source.name, leave=True)
