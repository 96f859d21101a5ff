"""The ``heedful bench`` command: traces (cached), every policy, results.json, results.md, plots."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from heedful.bench.costs import load_profile
from heedful.bench.crop_poses import cache_path
from heedful.bench.frontier import frontier_table
from heedful.bench.mot import MotSequence, load_mot_sequence, parse_gt_option
from heedful.bench.pool import check_workers, default_workers
from heedful.bench.report import markdown, plot_curves, plot_timeline
from heedful.bench.run import POLICIES, SWEEPS, bench_trace, default_policies, machine
from heedful.bench.trace_io import cached_trace
from heedful.io.outdir import claim
from heedful.io.sinks import write_bytes_atomic, write_json_atomic
from heedful.modules.base import PoseModule
from heedful.timebase import check_hold


def default_cache() -> Path:
    """The trace cache shared by bench runs: ``$HEEDFUL_CACHE`` or ``$XDG_CACHE_HOME/heedful``
    (default ``~/.cache/heedful``), ``traces/`` in it. Traces are keyed by clip content and settings."""
    root = os.environ.get("HEEDFUL_CACHE") or str(
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "heedful"
    )
    return Path(root).expanduser() / "traces"


def load_labels(specs: list[str] | None, stems: list[str]) -> dict[str, MotSequence]:
    """``--gt STEM=MOTDIR`` pairs, loaded and checked: each STEM must be a benchmarked clip's stem."""
    out: dict[str, MotSequence] = {}
    for spec in specs or []:
        stem, folder = parse_gt_option(spec)
        if stem not in stems:
            raise ValueError(
                f"--gt {spec}: no --source clip has the stem {stem!r} (clips: {', '.join(stems)})"
            )
        if stem in out:
            raise ValueError(f"--gt {spec}: the clip {stem!r} already has labels")
        out[stem] = load_mot_sequence(folder)
    return out


def _known_policy(name: str) -> bool:
    """Whether the benchmark can run the policy called ``name`` (checked before any tracing)."""
    from heedful.bench.policies import make_policy
    from heedful.bench.run import TRACKER_YARDSTICKS, config_for
    from heedful.config import Config

    if name in TRACKER_YARDSTICKS:
        return True
    try:
        make_policy(name.partition("@")[0], (set(), set()))
        config_for(name, Config())
    except ValueError:
        return False
    return True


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
    gt: list[str] | None = None,
    seeds: int = 3,
    pose_outputs: str = "model",
    workers: int | None = None,
    exist_ok: bool = False,
    streams: int | None = None,
    budget: float | None = None,
    hold_ms: float = 0.0,
) -> dict[str, Any]:
    """``objective``: the human's task (a profile, an objective file or a sentence), checked here and
    stored in the results as resolved (heedful.scene.objectives); heedful's relevance and the
    reference relevant set of ``stream_box_iou_relevant`` follow it (``heedful-uniform`` does not).
    ``gt``: ``STEM=MOTDIR`` pairs (human labels of a clip); ``seeds``: cost-jitter seeds per policy;
    ``pose_outputs``: ``model`` (the real pose model on each policy's crops, cached) or ``trace``
    (the trace's pose of the best-overlapping crop: cheaper, fresh poses perfect by construction);
    ``workers``: processes replaying policies side by side (default: one per core; the figures do
    not depend on it, heedful.bench.pool); ``streams``: mix the clips into that many streams on one
    device and run the multi-stream comparison only (heedful.bench.multistream), with ``budget``
    the share of the device all streams get together (default 0.5); ``hold_ms``: every policy's
    frames held that long for the runs they started (``heedful run --hold-ms``)."""
    from heedful.scene.objectives import resolve_objective

    if pose_outputs not in ("model", "trace"):
        raise ValueError(f"pose outputs must be 'model' or 'trace', got {pose_outputs!r}")
    task = resolve_objective(objective)
    stems = [Path(s).stem for s in sources]
    dupes = sorted({s for s in stems if stems.count(s) > 1})
    if dupes:
        raise ValueError(f"two --source clips share the stem {dupes[0]!r}: results are keyed by stem")
    n_workers = default_workers() if workers is None else check_workers(workers)  # before any tracing
    labels = load_labels(gt, stems)  # before any tracing: a bad label folder fails at once
    check_hold(hold_ms / 1000.0)
    profile = load_profile(costs_file)
    for src in sources:  # a folder or a missing file is refused before anything is traced
        if not Path(src).is_file() and "://" not in str(src) and not str(src).isdigit():
            raise ValueError(f"--source {src}: not a video file (a folder? a typo?)")
    if streams is not None:
        if hold_ms:
            raise ValueError("--hold-ms holds one stream's frames: leave it out with --streams")
        return _run_streams(
            sources, out, streams, 0.5 if budget is None else budget, policies, cache, detector, pose, fps,
            max_frames, models_dir, progress, task, str(objective), seeds, pose_outputs, profile, exist_ok,
        )  # fmt: skip
    if budget is not None:
        raise ValueError("--budget is the streams' total budget: give --streams N with it")
    if policies:
        unknown = [p for p in policies if not _known_policy(p)]
        if unknown:
            raise ValueError(f"--policies: unknown {', '.join(unknown)}; valid: {', '.join(POLICIES)}")
    out_dir = claim(out, "bench", exist_ok)  # refused before any work; only heedful's files replaced
    cache_dir = Path(cache) if cache else default_cache()
    chosen = tuple(policies) if policies else default_policies()
    sweep_points = SWEEPS if sweeps else {}
    results: dict[str, Any] = {
        "objective": {"spec": str(objective), **task.to_dict()},
        "clips": {},
        "measured": {"machine": machine(), "clips": {}},
    }
    total = len(sources) * (len(chosen) + sum(len(v) for v in sweep_points.values()))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="policy", desc="bench")
    try:
        for src in sources:
            trace = cached_trace(cache_dir, src, detector, pose, fps, max_frames, models_dir, progress)
            stem = Path(src).stem
            factory = None
            if pose_outputs == "model" and trace.layout is not None:
                factory = _pose_factory(pose)
            clip, timelines = bench_trace(
                trace, chosen, sweep_points, device=device, costs=None if costs_file is None else profile,
                progress=bar, objective=task, seeds=seeds, labels=labels.get(stem), pose_factory=factory,
                streams_dir=out_dir / "streams" / stem,
                pose_cache=cache_path(cache_dir, trace, pose) if factory is not None else None,
                workers=n_workers, hold_s=hold_ms / 1000.0,
            )  # fmt: skip
            results["measured"]["clips"][stem] = clip.pop("measured")
            clip["plots"] = [f"timeline_{stem}.png"] + ([f"curve_{stem}.png"] if clip["curves"] else [])
            plot_timeline(timelines, out_dir / f"timeline_{stem}.png", f"{stem}: modules started per policy")
            if clip["curves"]:
                plot_curves(clip, out_dir / f"curve_{stem}.png", f"{stem}: accuracy against compute")
            clip["frontier"] = frontier_table(clip)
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


class _pose_factory:  # noqa: N801 (a picklable stand-in for a closure: sent to bench workers)
    """Builds the traced pose module again, for pose runs on the policies' own crops."""

    def __init__(self, pose_name: str) -> None:
        self.pose_name = pose_name

    def __call__(self) -> PoseModule:
        from heedful.modules.registry import build_pose

        module = build_pose(self.pose_name)
        if module is None:
            raise ValueError(f"pose module {self.pose_name!r} builds nothing")
        return module


def _run_streams(
    sources: list[str], out: str | Path, n: int, budget: float, policies: list[str] | None,
    cache: str | Path | None, detector: str, pose: str, fps: float | None, max_frames: int | None,
    models_dir: str | None, progress: bool, task: Any, objective: str, seeds: int, pose_outputs: str,
    profile: Any, exist_ok: bool,
) -> dict[str, Any]:  # fmt: skip
    """``heedful bench --streams N``: the clips mixed into ``n`` streams on one device, every
    streams policy replayed and scored (heedful.bench.multistream); results.json's ``streams``."""
    from heedful.bench.crop_poses import CropPoseCache, ModelPose
    from heedful.bench.multistream import STREAM_POLICIES, StreamMix, bench_streams, mix, streams_markdown

    if n < 1:
        raise ValueError(f"--streams must be >= 1, got {n}")
    if not 0 < budget <= 1:
        raise ValueError(f"--budget with --streams is a share of the device in (0, 100%], got {budget:g}")
    chosen = tuple(policies) if policies else STREAM_POLICIES
    unknown = [p for p in chosen if p not in STREAM_POLICIES]
    if unknown:
        raise ValueError(
            f"--policies with --streams: unknown {', '.join(unknown)}; valid: {', '.join(STREAM_POLICIES)}"
        )
    out_dir = claim(out, "bench", exist_ok)
    cache_dir = Path(cache) if cache else default_cache()
    traces = {}
    for src in sources:
        traces[Path(src).stem] = cached_trace(
            cache_dir, src, detector, pose, fps, max_frames, models_dir, progress
        )
    crops: dict[str, CropPoseCache] = {}
    factory = _pose_factory(pose) if pose_outputs == "model" else None
    built: list[PoseModule] = []  # the real pose model, built once on the first crop not cached

    def model() -> PoseModule:
        if not built:
            assert factory is not None
            built.append(factory())
        return built[0]

    def pose_for(stem: str) -> ModelPose | None:
        """A stream's pose module: the real model on its own crops (cached per clip), or None
        (the trace's poses)."""
        trace = traces[stem]
        if factory is None or trace.layout is None:
            return None
        if stem not in crops:
            crops[stem] = CropPoseCache(cache_path(cache_dir, trace, pose), trace.layout.num_keypoints)
        return ModelPose(trace, model, crops[stem], cost_ms=profile.pose)

    mixed = StreamMix(mix(traces, n), traces, profile, budget, objective=task, pose_for=pose_for)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(chosen), unit="policy", desc=f"bench --streams {n}")
    try:
        section = bench_streams(mixed, chosen, seeds, bar)
    finally:
        if bar is not None:
            bar.close()
        for c in crops.values():
            c.close()
        for m in built:
            close = getattr(m, "close", None)
            if close is not None:
                close()
    section["pose_outputs"] = "model" if factory is not None else "trace"
    results: dict[str, Any] = {
        "objective": {"spec": objective, **task.to_dict()},
        "streams": section,
        "measured": {"machine": machine()},
    }
    write_json_atomic(out_dir / "results.json", results)
    write_bytes_atomic(out_dir / "results.md", streams_markdown(section).encode())
    return results
