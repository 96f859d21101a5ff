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

import bisect
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from heedful.bench.metrics import MODULES, evaluate
from heedful.bench.needs import Needs, compute_needs
from heedful.bench.policies import make_policy
from heedful.bench.run import config_for, frames_of, relevance_for
from heedful.bench.trace import Trace
from heedful.bench.trace_io import cached_trace
from heedful.bench.trace_modules import TraceDetector, TracePose
from heedful.config import Config
from heedful.io.sources import open_source
from heedful.pipeline import Pipeline
from heedful.runtime.live import LiveFrame, LiveRunner, warm_up
from heedful.runtime.replay import SimFrame, StreamSimulator
from heedful.scene.objectives import Objective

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
    objective: Objective | str | None = "generic",
) -> tuple[list[LiveFrame], dict[str, Any]]:
    """``policy`` live on ``clip`` in real time (as many frames as ``trace``, timed as it was):
    the frames (images dropped) and the run's live figures. The modules are priced with the trace's
    median times, fixed, as in the simulation, so both sides take the same decisions for the same
    state and differ only in their clocks."""
    from heedful.modules.registry import build_detector, build_pose

    det = build_detector(detector, models_dir)
    pose_module = build_pose(pose)
    # priced as the simulation prices them: the trace's median times, fixed (as TraceDetector/TracePose)
    det.cost.prior_ms, det.cost.fixed = float(np.median(trace.det_ms)), True
    if pose_module is not None and len(trace.crop_ms):
        pose_module.cost.prior_ms, pose_module.cost.fixed = float(np.median(trace.crop_ms)), True
    name = policy.partition("@")[0]
    cfg = config_for(policy, base or Config())
    pipe = Pipeline(
        det, pose_module, cfg, relevance=relevance_for(policy, objective), policy=make_policy(name)
    )
    runner = LiveRunner(pipe, device=device)
    frames: list[LiveFrame] = []
    with open_source(clip, fps=trace.meta.get("fps"), realtime=True) as source:
        if source.width and source.height:
            warm_up(pipe, source.width, source.height)
        for frame in runner.frames(source, max_frames=len(trace)):
            frame.image = None
            frames.append(frame)
    names = ["detector"] + (["pose"] if pose_module is not None else [])
    figures = runner.stats.summary(names)
    figures["ms_per_item"] = {m: s.ms_per_item for m, s in runner.stats.modules.items()}
    return frames, figures


def simulate(
    trace: Trace,
    policy: str,
    needs: Needs,
    device: str = "shared",
    clock_ms: dict[str, float | None] | None = None,
    base: Config | None = None,
    objective: Objective | str | None = "generic",
) -> list[SimFrame]:
    """``policy`` on the simulated clock over ``trace``, as ``heedful bench`` replays it; with
    ``clock_ms`` ({detector: ms per run, pose: ms per crop}) the runs take those times instead of
    the trace's, while the policy still prices the modules with the trace's medians."""
    det = TraceDetector(trace)
    pose = TracePose(trace) if trace.layout is not None else None
    name = policy.partition("@")[0]
    pipe = Pipeline(
        det,
        pose,
        config_for(policy, base or Config()),
        relevance=relevance_for(policy, objective),
        policy=make_policy(name, needs.oracle_sets()),
    )
    det_ms: Callable[[int], float] = det.run_ms
    pose_ms: Callable[[int, np.ndarray], float] | None = pose.run_ms if pose else None
    clock = clock_ms or {}
    if clock.get("detector"):
        fixed_det = float(clock["detector"] or 0.0)
        det_ms = lambda k: fixed_det  # noqa: E731
    if pose is not None and clock.get("pose"):
        fixed_crop = float(clock["pose"] or 0.0)
        pose_ms = lambda k, boxes: fixed_crop * len(boxes)  # noqa: E731
    return StreamSimulator(pipe, det_ms, pose_ms, device=device).run(frames_of(trace))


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
    live_device: str = "separate",
    progress: bool = False,
    objective: Objective | str | None = "generic",
) -> dict[str, Any]:
    """Each policy live and simulated on ``clip``. ``device``: the simulator's device model;
    ``live_device``: the live runner's (``separate``: module threads run concurrently; ``shared``:
    one run at a time, the shared model enforced).

    Per policy: ``runs`` {module: (live, sim)}, ``staleness_ms_mean`` {module: (live, sim)},
    ``gap_pct`` {module: |live - sim| / sim of the runs, %}, ``staleness_gap_pct``,
    ``within_tolerance`` (every module's runs within :data:`RUNS_TOLERANCE_PCT`), the simulated
    policy, the live figures (latency, drops, CPU, load average) and each side's streaming box IoU;
    ``live_clock``: the same comparison against a simulation on the live runner's device model whose
    runs take the times measured live (``clock_ms``): it checks the simulated clock apart from how
    the machine's load changed the module times since the trace was recorded. Live staleness is
    sampled on every frame read (:func:`staleness_over_all_frames`), as the simulator samples it."""
    trace = cached_trace(cache_dir, clip, detector, pose, fps, max_frames, models_dir, progress)
    needs = compute_needs(trace)
    results: dict[str, Any] = {}
    for policy in policies:
        sim_name = sim_counterpart(policy)
        sim = evaluate(simulate(trace, sim_name, needs, device, objective=objective), trace, needs)
        load0 = os.getloadavg()[0]
        frames, figures = run_live(
            clip, policy, trace, detector=detector, pose=pose, models_dir=models_dir, device=live_device,
            objective=objective,
        )  # fmt: skip
        figures["load_average"] = (load0, os.getloadavg()[0])
        live = evaluate(frames, trace, needs)
        live["staleness_ms_mean"] = staleness_over_all_frames(frames, trace.t)
        clock_ms = figures.pop("ms_per_item")
        # the synchronous loop runs one module at a time, whatever the live runner's device
        clock_device = "shared" if policy == "always" else live_device
        sim_clock = evaluate(
            simulate(trace, sim_name, needs, clock_device, clock_ms, objective=objective), trace, needs
        )
        results[policy] = {
            "sim_policy": sim_name,
            "device": device,
            "live_device": live_device,
            **_compare(live, sim),
            "live_clock": {"clock_ms": clock_ms, "device": clock_device, **_compare(live, sim_clock)},
            "live": figures,
        }
    return results


def staleness_over_all_frames(frames: list[LiveFrame], t: np.ndarray) -> dict[str, float | None]:
    """Mean age (ms) of each module's output in use over every frame read, dropped ones included
    (the simulator samples every frame): a processed frame's age when its state was ready; a dropped
    frame's, the age at its arrival of the newest state ready by then (its arrival taken from its
    timestamp ``t``, the source being paced). Pose: the mean over the people posed, as in the sim."""
    ready = [f.ready for f in frames]
    ages: dict[str, list[float]] = {m: [] for m in MODULES}

    def sample(f: LiveFrame, extra_ms: float) -> None:
        if "detector" in f.age_ms:
            ages["detector"].append(f.age_ms["detector"] + extra_ms)
        if f.pose_age_ms:
            ages["pose"].append(float(np.mean(list(f.pose_age_ms.values()))) + extra_ms)

    for n, f in enumerate(frames):
        sample(f, 0.0)
        if n + 1 == len(frames):
            break
        for i in range(f.index + 1, frames[n + 1].index):  # dropped
            arrival = f.arrival + float(t[i] - t[f.index])
            k = bisect.bisect_right(ready, arrival) - 1
            if k >= 0:
                sample(frames[k], (arrival - frames[k].ready) * 1000.0)
    return {m: float(np.mean(v)) if v else None for m, v in ages.items()}


def _compare(live: dict[str, Any], sim: dict[str, Any]) -> dict[str, Any]:
    mods = [m for m in MODULES if (live["runs"][m] or sim["runs"][m])]
    runs = {m: (live["runs"][m], sim["runs"][m]) for m in mods}
    stale = {m: (live["staleness_ms_mean"][m], sim["staleness_ms_mean"][m]) for m in mods}
    gap = {m: _gap(*runs[m]) for m in mods}
    return {
        "runs": runs,
        "staleness_ms_mean": stale,
        "gap_pct": gap,
        "staleness_gap_pct": {m: _gap(*stale[m]) for m in mods},
        "within_tolerance": all(g is not None and g <= RUNS_TOLERANCE_PCT for g in gap.values()),
        "stream_box_iou": (live["stream_box_iou"], sim["stream_box_iou"]),
    }


def markdown(clips: dict[str, dict[str, Any]]) -> str:
    """A table per clip: runs and staleness live, simulated with the trace's times and simulated
    with the times measured live (gaps in %), and the live latency and drops."""
    lines = ["# Live against simulated", ""]
    head = "| policy (sim: device; live device) |"
    for m in MODULES:
        head += f" {m} runs live / sim / sim live-clock (gaps %) |"
    for m in MODULES:
        head += f" {m} staleness ms live / sim / sim live-clock |"
    head += " latency p95 ms | dropped | load avg |"
    for clip, policies in clips.items():
        lines += [f"## {clip}", "", head, "|---|" + "---|" * (2 * len(MODULES)) + "---:|---:|---:|"]
        for name, r in policies.items():
            c = r["live_clock"]
            cells = [f"{name} ({r['sim_policy']}: {r['device']}; {r['live_device']})"]
            for m in MODULES:
                live, sim = r["runs"].get(m, (0, 0))
                sim2 = c["runs"].get(m, (0, 0))[1]
                cells.append(
                    f"{live} / {sim} / {sim2} ({_num(r['gap_pct'].get(m))} / {_num(c['gap_pct'].get(m))})"
                )
            for m in MODULES:
                live_s, sim_s = r["staleness_ms_mean"].get(m, (None, None))
                sim2_s = c["staleness_ms_mean"].get(m, (None, None))[1]
                cells.append(f"{_num(live_s)} / {_num(sim_s)} / {_num(sim2_s)}")
            lv = r["live"]
            load = "-".join(f"{x:.1f}" for x in lv.get("load_average", ()))
            cells += [_num(lv["latency_ms_p95"]), str(lv["frames_dropped"]), load]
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
    live_device: str = "separate",
    progress: bool = False,
    objective: Objective | str | None = "generic",
) -> dict[str, Any]:
    """``heedful bench --live``: :func:`live_vs_sim` on every clip (the oracle, which needs the
    trace, is not run live): the live runtime as ``heedful run`` runs it (module threads at once)
    against the simulator on ``device``; writes ``live.json`` and ``live.md`` in ``out_dir``."""
    from heedful.io.sinks import write_bytes_atomic, write_json_atomic

    chosen = [p for p in policies if p != "oracle"] if policies else list(LIVE_POLICIES)
    out = Path(out_dir)
    clips: dict[str, Any] = {}
    for src in sources:
        clips[Path(src).stem] = live_vs_sim(
            src, chosen, cache_dir=cache_dir, detector=detector, pose=pose, models_dir=models_dir,
            fps=fps, max_frames=max_frames, device=device, live_device=live_device,
            progress=progress, objective=objective,
        )  # fmt: skip
        write_json_atomic(out / "live.json", {"tolerance_runs_pct": RUNS_TOLERANCE_PCT, "clips": clips})
        write_bytes_atomic(out / "live.md", markdown(clips).encode())
    return clips
