"""The ``heedful bench`` command: traces (cached), every policy, results.json, results.md, plots."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from heedful.bench.report import markdown, plot_curves, plot_timeline
from heedful.bench.run import POLICIES, SWEEPS, bench_trace
from heedful.bench.trace_io import cached_trace
from heedful.io.sinks import write_bytes_atomic, write_json_atomic


def load_costs(path: str | None) -> dict[str, float] | None:
    """A cost profile {"detector": ms, "pose": ms per crop} (or {"costs_ms": {...}}), e.g. a GPU's."""
    if not path:
        return None
    data = json.loads(Path(path).read_text())
    costs = data.get("costs_ms", data)
    bad = [
        k
        for k, v in costs.items()
        if k not in ("detector", "pose") or not isinstance(v, int | float) or v <= 0
    ]
    if bad:
        raise ValueError(f"cost profile {path}: entries {bad} must be detector/pose with a positive ms value")
    return {k: float(v) for k, v in costs.items()}


def run_bench(
    sources: list[str],
    out: str | Path,
    *,
    fps: float | None = None,
    device: str = "shared",
    costs_file: str | None = None,
    policies: list[str] | None = None,
    sweeps: bool = True,
    cache: str | Path | None = None,
    detector: str = "auto",
    pose: str = "wholebody",
    models_dir: str | None = None,
    max_frames: int | None = None,
    progress: bool = True,
    objective: str = "generic",
    live: bool = False,
) -> dict[str, Any]:
    """``objective``: the human's task (a profile, an objective file or a sentence), checked here and
    stored in the results as resolved (heedful.scene.objectives); heedful's relevance and the
    reference relevant set of ``stream_box_iou_relevant`` follow it (``heedful-uniform`` does not)."""
    from heedful.scene.objectives import resolve_objective

    task = resolve_objective(objective)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    cache_dir = Path(cache) if cache else out_dir / "traces"
    costs = load_costs(costs_file)
    chosen = tuple(policies) if policies else POLICIES
    sweep_points = SWEEPS if sweeps else {}
    results: dict[str, Any] = {"objective": {"spec": str(objective), **task.to_dict()}, "clips": {}}
    total = len(sources) * (len(chosen) + sum(len(v) for v in sweep_points.values()))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="policy", desc="bench")
    try:
        for src in sources:
            trace = cached_trace(cache_dir, src, detector, pose, fps, max_frames, models_dir, progress)
            clip, timelines = bench_trace(
                trace, chosen, sweep_points, device=device, costs=costs, progress=bar, objective=task
            )
            stem = Path(src).stem
            clip["plots"] = [f"timeline_{stem}.png"] + ([f"curve_{stem}.png"] if clip["curves"] else [])
            plot_timeline(timelines, out_dir / f"timeline_{stem}.png", f"{stem}: modules started per policy")
            if clip["curves"]:
                plot_curves(clip, out_dir / f"curve_{stem}.png", f"{stem}: accuracy against compute")
            results["clips"][stem] = clip
            write_json_atomic(out_dir / "results.json", results)  # each finished clip is kept
            write_bytes_atomic(out_dir / "results.md", markdown(results).encode())
        if live:  # each policy live against its simulation: live.json, live.md (heedful.runtime.compare)
            from heedful.runtime.compare import bench_live

            results["live"] = bench_live(
                sources, out_dir, policies, cache_dir=cache_dir, detector=detector, pose=pose,
                models_dir=models_dir, fps=fps, max_frames=max_frames, device=device, progress=progress,
                objective=task,
            )  # fmt: skip
            write_json_atomic(out_dir / "results.json", results)
    finally:
        if bar is not None:
            bar.close()
    return results
