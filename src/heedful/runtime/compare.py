"""The simulator checked against reality: one clip, each policy run live and on the simulated clock.

:func:`live_vs_sim` records (or loads) the clip's trace, replays each policy over it on the
:class:`~heedful.runtime.replay.StreamSimulator` (shared-device model by default: the honest one for
CPU inference on two cores), runs the same policy live with the real models on the clip played in
real time (:class:`~heedful.runtime.live.LiveRunner`), scores both streams with
:func:`heedful.bench.metrics.evaluate` against the same trace, and reports the gap in runs per
module and in staleness. ``always`` live is the synchronous loop; its simulated counterpart is
``parallel`` on the shared device (a loop that wants every module on the newest frame, one module at
a time, is what the shared-device model describes). Tolerances: docs/benchmark.md, "Live runtime".
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from heedful.bench.metrics import MODULES, evaluate
from heedful.bench.needs import compute_needs
from heedful.bench.policies import make_policy
from heedful.bench.run import config_for, replay
from heedful.bench.trace import Trace
from heedful.bench.trace_io import cached_trace
from heedful.config import Config
from heedful.io.sources import open_source
from heedful.pipeline import Pipeline
from heedful.runtime.live import LiveFrame, LiveRunner, warm_up

LIVE_POLICIES = ("heedful", "parallel", "always")
RUNS_TOLERANCE_PCT = 15.0  # runs per module, live against simulated (docs/benchmark.md)


def sim_counterpart(policy: str) -> str:
    """The simulated policy a live one is compared with."""
    return "parallel" if policy == "always" else policy


def run_live(
    clip: str | Path,
    policy: str,
    trace: Trace,
    *,
    detector: str = "auto",
    pose: str = "wholebody",
    models_dir: str | Path | None = None,
    base: Config | None = None,
    device: str = "separate",
) -> tuple[list[LiveFrame], dict[str, Any]]:
    """``policy`` live on ``clip`` in real time (as many frames as ``trace``, timed as it was):
    the frames (images dropped) and the run's live figures."""
    from heedful.modules.registry import build_detector, build_pose

    det = build_detector(detector, models_dir)
    pose_module = build_pose(pose)
    name = policy.partition("@")[0]
    pipe = Pipeline(det, pose_module, config_for(policy, base or Config()), policy=make_policy(name))
    runner = LiveRunner(pipe, device=device)
    frames: list[LiveFrame] = []
    with open_source(clip, fps=trace.meta.get("fps"), realtime=True) as source:
        if source.width and source.height:
            warm_up(pipe, source.width, source.height)
        for frame in runner.frames(source, max_frames=len(trace)):
            frame.image = None
            frames.append(frame)
    names = ["detector"] + (["pose"] if pose_module is not None else [])
    return frames, runner.stats.summary(names)


def _gap(live: float | None, sim: float | None) -> float | None:
    if live is None or sim is None:
        return None
    return 100.0 * abs(live - sim) / max(abs(sim), 1.0)


def live_vs_sim(
    clip: str | Path,
    policies: tuple[str, ...] | list[str] = LIVE_POLICIES,
    *,
    cache_dir: str | Path = ".heedful-traces",
    detector: str = "auto",
    pose: str = "wholebody",
    models_dir: str | Path | None = None,
    fps: float | None = None,
    max_frames: int | None = None,
    device: str = "shared",
    progress: bool = False,
) -> dict[str, Any]:
    """Per policy: ``runs`` {module: (live, sim)}, ``staleness_ms_mean`` {module: (live, sim)},
    ``gap_pct`` {module: |live - sim| / sim of the runs, %}, ``staleness_gap_pct``, ``within_tolerance``
    (every module's runs within :data:`RUNS_TOLERANCE_PCT`), the simulated policy compared with, the
    live figures (latency, drops, CPU) and each side's streaming box IoU."""
    trace = cached_trace(cache_dir, clip, detector, pose, fps, max_frames, models_dir, progress)
    needs = compute_needs(trace)
    results: dict[str, Any] = {}
    for policy in policies:
        sim_name = sim_counterpart(policy)
        sim = evaluate(replay(trace, sim_name, needs, device=device), trace, needs)
        frames, figures = run_live(clip, policy, trace, detector=detector, pose=pose, models_dir=models_dir)
        live = evaluate(frames, trace, needs)
        mods = [m for m in MODULES if (live["runs"][m] or sim["runs"][m])]
        runs = {m: (live["runs"][m], sim["runs"][m]) for m in mods}
        stale = {m: (live["staleness_ms_mean"][m], sim["staleness_ms_mean"][m]) for m in mods}
        gap = {m: _gap(*runs[m]) for m in mods}
        results[policy] = {
            "sim_policy": sim_name,
            "device": device,
            "runs": runs,
            "staleness_ms_mean": stale,
            "gap_pct": gap,
            "staleness_gap_pct": {m: _gap(*stale[m]) for m in mods},
            "within_tolerance": all(g is not None and g <= RUNS_TOLERANCE_PCT for g in gap.values()),
            "stream_box_iou": (live["stream_box_iou"], sim["stream_box_iou"]),
            "live": {k: v for k, v in figures.items() if k != "modules"} | {"modules": figures["modules"]},
        }
    return results


def markdown(clips: dict[str, dict[str, Any]]) -> str:
    """A table per clip: runs and staleness, live against simulated, and the live latency."""
    lines = ["# Live against simulated", ""]
    for clip, policies in clips.items():
        lines += [
            f"## {clip}",
            "",
            "| policy (sim) | detector runs live / sim (gap) | pose runs live / sim (gap) | "
            "detector staleness ms live / sim | pose staleness ms live / sim | latency p95 ms | dropped |",
            "|---|---|---|---|---|---:|---:|",
        ]
        for name, r in policies.items():
            cells = [f"{name} ({r['sim_policy']})"]
            for m in MODULES:
                live, sim = r["runs"].get(m, (0, 0))
                gap = r["gap_pct"].get(m)
                cells.append(f"{live} / {sim} ({gap:.0f} %)" if gap is not None else f"{live} / {sim}")
            for m in MODULES:
                live_s, sim_s = r["staleness_ms_mean"].get(m, (None, None))
                cells.append(f"{_num(live_s)} / {_num(sim_s)}")
            cells += [_num(r["live"]["latency_ms_p95"]), str(r["live"]["frames_dropped"])]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


def bench_live(
    sources: list[str],
    out_dir: str | Path,
    policies: list[str] | tuple[str, ...] | None = None,
    *,
    cache_dir: str | Path,
    detector: str = "auto",
    pose: str = "wholebody",
    models_dir: str | Path | None = None,
    fps: float | None = None,
    max_frames: int | None = None,
    device: str = "shared",
    progress: bool = False,
) -> dict[str, Any]:
    """``heedful bench --live``: :func:`live_vs_sim` on every clip (the oracle, which needs the
    trace, is not run live); writes ``live.json`` and ``live.md`` in ``out_dir``."""
    from heedful.io.sinks import write_bytes_atomic, write_json_atomic

    chosen = [p for p in policies if p != "oracle"] if policies else list(LIVE_POLICIES)
    out = Path(out_dir)
    clips: dict[str, Any] = {}
    for src in sources:
        clips[Path(src).stem] = live_vs_sim(
            src, chosen, cache_dir=cache_dir, detector=detector, pose=pose, models_dir=models_dir,
            fps=fps, max_frames=max_frames, device=device, progress=progress,
        )  # fmt: skip
        write_json_atomic(out / "live.json", {"tolerance_runs_pct": RUNS_TOLERANCE_PCT, "clips": clips})
        write_bytes_atomic(out / "live.md", markdown(clips).encode())
    return clips
