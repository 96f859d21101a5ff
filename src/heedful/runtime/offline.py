"""The main job: run the scheduling loop over a source and write its outputs.

The loop is the live runtime's (:mod:`heedful.runtime.live`), for files too: a file read as fast
as possible processes every frame; a realtime file, a camera or a URL drops the frames the loop had
no time for (counted in ``frames_dropped``). Per frame the log has, besides the pipeline's record,
``arrival_wall`` / ``ready_wall`` (epoch seconds), ``latency_ms`` (ready - arrival), ``age_ms``
(per module, the age of its output in use when the state was ready), ``arrived`` (the modules whose
results were fused on it; ``ran`` are the modules started on it) and ``dropped_before``, and, from
the module guards, ``faults`` (the faults met on the frame) and ``degraded`` (docs/reliability.md).

Outputs in ``out_dir``: ``frames.jsonl`` (one whole line per frame, appended and flushed as it
goes), ``annotated.mp4`` when asked (renamed into place on close), ``summary.json`` (written
atomically on every clean stop, Ctrl-C and SIGTERM included).
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from heedful.interop.sink import FrameSink, close_all, feed
from heedful.io.records import stream_info
from heedful.io.sinks import JsonlWriter, VideoWriter, write_json_atomic
from heedful.io.sources import FrameSource, SourceError
from heedful.layouts import get_layout
from heedful.modules.guard import fault_summary
from heedful.pipeline import Pipeline
from heedful.provenance import provenance
from heedful.runtime.live import LiveRunner, warm_up
from heedful.runtime.live_stats import LiveFrame

logger = logging.getLogger(__name__)


class _Stop(BaseException):  # not an Exception: a sink's own error handling must not swallow a stop
    pass


def _summary(runner: LiveRunner, pipeline: Pipeline, source: FrameSource, frames: int, extra: dict) -> dict:
    """``frames``: the lines written to frames.jsonl (a stop may fall between processing and writing)."""
    names = list(pipeline.stages)
    live = runner.stats.summary(names)
    modules: dict[str, Any] = {}
    for name, stage in pipeline.stages.items():
        module = stage.module
        figures = live["modules"][name]
        modules[name] = {
            "backend": module.backend,
            **figures,
            "share_of_frames": figures["runs"] / frames if frames else 0.0,
            "cost_estimate_ms": module.cost_ms,
            "lambda_final": pipeline.lams.get(name),
        }
    modules.get("pose", {})["crops"] = runner.pose_crops
    sched = runner.scheduler_ms
    live.pop("modules")
    return {
        "source": source.name,
        "frames": frames,
        "status": _status(runner.stopped_by),
        "stopped_by": runner.stopped_by,
        "truncated": bool(getattr(source, "truncated", False)),
        "source_fps": source.fps,
        "wall_s": runner.stats.wall_s,
        "policy": pipeline.policy.name,
        "synchronous": runner.synchronous,
        "device": runner.device,
        **live,
        "modules": modules,
        "scheduler_ms_mean": sched.mean() or 0.0,
        "scheduler_ms_p99": sched.percentile(99) or 0.0,
        "timestamp_repairs": (getattr(source, "repair_count", 0) or 0) + pipeline.timebase.repair_count,
        "faults": fault_summary(pipeline.guards, pipeline.timebase.last_t),
        "config": {"variant": pipeline.config.variant, "pose_mode": pipeline.config.pose_mode},
        "provenance": provenance(pipeline),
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
    device: str = "separate",
    warmup: bool = False,
    log: str = "compact",
    show: bool = False,
    sinks: Sequence[FrameSink] = (),
    device_lock: threading.Lock | None = None,
    stop: threading.Event | None = None,
    on_frame: Callable[[dict], None] | None = None,
    calls: dict[str, Callable[..., Any]] | None = None,
    hold_s: float | str = 0.0,
) -> dict:
    """Run ``pipeline`` over ``source`` with the live runtime (:class:`LiveRunner`: modules in
    their own workers; a live or realtime source drops the frames it has no time for, a file read
    as fast as possible drops none); returns the summary (also on disk). ``warmup``: run each module
    once on a grey frame before the stream starts (:func:`~heedful.runtime.live.warm_up`).
    ``log``: what each line holds, "compact" or "full" (:func:`frame_line`, docs/output.md).
    ``show``: each annotated frame in a window as it is processed (:func:`display_problem` first;
    ``q`` or Esc in the window stops the run). ``sinks``: recordings and publishers (MCAP, Rerun, ROS 2:
    :mod:`heedful.interop`) given each frame's image and its record (at the sink's ``log`` level,
    default ``full``); each is closed at the end, a
    failing one named in the summary's ``sink_errors`` while the run and the other sinks go on.
    ``device_lock``: a device shared with other streams (:class:`LiveRunner`); ``stop``: an event
    that ends the run as an interruption when set (several streams, runtime/streams.py);
    ``on_frame``: called with each frame's line once written (a stream's state, heedful.scale);
    ``calls``: the stages' runs made elsewhere (:class:`LiveRunner`); ``hold_s``: how long a frame
    waits for the runs it started (:class:`LiveRunner`, docs/streaming.md)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runner = LiveRunner(pipeline, device=device, device_lock=device_lock, calls=calls, hold_s=hold_s)
    if warmup and source.width and source.height:
        warm_up(pipeline, source.width, source.height)
    history: deque[list[str]] = deque(maxlen=120)
    modules = list(pipeline.stages)
    writer = VideoWriter(out / "annotated.mp4", fps=source.fps or 30.0) if video_out else None
    bar = _progress(source, progress)
    stops = (signal.SIGINT, signal.SIGTERM)
    old_handlers = {sig: signal.getsignal(sig) for sig in stops}
    # a stop that lands while a line is being written waits for the line and its count, so the
    # summary's frame count is always the number of lines in frames.jsonl
    writing: list[bool] = [False]
    pending: list[int | None] = [None]

    def on_stop(signum: int, frame: Any) -> None:
        if writing[0]:
            pending[0] = signum
        else:
            raise _Stop(signum)

    try:
        for sig in stops:
            signal.signal(sig, on_stop)
    except ValueError:  # not in the main thread: leave signals alone
        old_handlers = {}
    written = 0
    sink_errors: dict[str, str] = {}
    # the summary says "running" from the start: a run killed before its end leaves that behind
    # (heedful.io.outdir reports it as killed), never a summary of another run
    write_json_atomic(
        out / "summary.json",
        {"status": "running", "pid": os.getpid(), "source": source.name, "started_wall": time.time()},
    )
    try:
        with JsonlWriter(out) as lines:
            try:
                for live in runner.frames(source, max_frames):
                    if stop is not None and stop.is_set():
                        runner.stopped_by = "interrupted (Ctrl-C)"
                        break
                    data = frame_line(live, source, pipeline, log, first=written == 0)
                    writing[0] = True
                    lines.write(data)
                    written += 1
                    writing[0] = False
                    if pending[0] is not None:
                        raise _Stop(pending[0])
                    if on_frame is not None:
                        on_frame(data)
                    if sinks and live.image is not None:
                        first = written == 1
                        feed(
                            sinks,
                            live.image,
                            log,
                            data,
                            partial(frame_line, live, source, pipeline, first=first),
                            sink_errors,
                        )
                    if (writer is not None or show) and live.image is not None:
                        annotated = annotated_frame(live.image, data, history, modules)
                        if writer is not None:
                            writer.write(annotated)
                        if show and _show(annotated, source.name):
                            runner.stopped_by = "closed by the user (q)"
                            break
                    live.image = None
                    history.append(live.started)
                    if bar is not None:
                        bar.update(1 + live.dropped_before)
            except SourceError as exc:  # a camera or stream that died for good mid-run
                runner.stopped_by = f"source failed: {exc}"
            except KeyboardInterrupt:
                runner.stopped_by = "interrupted (Ctrl-C)"
            except _Stop as stop:
                sigint = stop.args[0] == signal.SIGINT
                runner.stopped_by = "interrupted (Ctrl-C)" if sigint else "terminated (SIGTERM)"
    finally:
        runner.close()
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        close_all(sinks, sink_errors)
        if show:
            import cv2

            cv2.destroyAllWindows()
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        if runner.stopped_by == "end of source" and getattr(source, "truncated", False):
            runner.stopped_by = "truncated"  # the decoder failed before the container's end
        extra = dict(extra_summary or {})
        if sink_errors:
            extra["sink_errors"] = sink_errors
        summary = _summary(runner, pipeline, source, written, extra)
        write_json_atomic(out / "summary.json", summary)
    return summary


def frame_line(live: LiveFrame, source: FrameSource, pipeline: Pipeline, log: str, first: bool) -> dict:
    """A frame's line of frames.jsonl at ``log`` level; the first carries the ``stream`` object
    (heedful.io.records: the schema version, the source, the image size, the modules)."""
    data = live.to_dict(log)
    if first:
        h, w = live.image.shape[:2] if live.image is not None else (0, 0)
        data = {"stream": stream_info(source.name, source.fps, w, h, pipeline, log), **data}
    return data


def _status(stopped_by: str) -> str:
    """finished (end of source, truncated, max frames), interrupted (a signal, the user) or
    failed (the source died mid-run)."""
    if stopped_by.startswith("source failed"):
        return "failed"
    if stopped_by.startswith(("interrupted", "terminated", "closed by")):
        return "interrupted"
    return "finished"


def display_problem() -> str | None:
    """Why ``--show`` cannot open a window here (None when it can): no display to draw on, or an
    OpenCV built without a GUI."""
    import sys

    import cv2

    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "--show needs a display, and neither DISPLAY nor WAYLAND_DISPLAY is set (a headless machine?)"
    gui = next(
        (line for line in cv2.getBuildInformation().splitlines() if line.strip().startswith("GUI:")), ""
    )
    if gui.split(":", 1)[-1].strip().upper() in ("", "NONE"):
        return "--show needs OpenCV with a GUI, and this one has none (opencv-python-headless?)"
    return None


def _show(image_rgb: np.ndarray, name: str) -> bool:
    """Draw a frame in the window; True when the user asked to stop (q or Esc)."""
    import cv2

    cv2.imshow(f"heedful: {name}", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR))
    return (cv2.waitKey(1) & 0xFF) in (ord("q"), 27)


def annotated_frame(image: np.ndarray, data: dict, history: deque | list, modules: list[str]) -> np.ndarray:
    """The frame as ``--video-out`` draws it: ``data`` its record, ``history`` the modules started on
    the frames before it (oldest first), ``modules`` the strip's rows."""
    from heedful.io.annotate import annotate

    return annotate(
        image,
        data["tracks"],
        data["poses"],
        data["ran"],
        list(history),
        modules,
        lambda name: get_layout(name).skeleton,
        data.get("outputs"),
    )


def _progress(source: FrameSource, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=source.frame_count, unit="frame", desc=source.name, leave=True)
