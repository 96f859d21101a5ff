"""``heedful bench``: trace each clip once, replay every policy on the simulated clock, score it.

For each clip: the trace (cached by clip content and settings) is the offline ``always``
reference; every policy runs through the same :class:`~heedful.pipeline.Pipeline` with
trace-backed modules on a :class:`~heedful.runtime.replay.StreamSimulator`; its frames are scored
by ``bench.metrics`` against the frames that need each module (``bench.needs``). Knob sweeps
(worth for heedful, N for interval, the threshold for diff) give the accuracy-compute curves.

Relevance: ``heedful`` and its variants weight their gains by a
:class:`~heedful.scene.relevance.TaskRelevance` of the bench's objective (a fresh model per replay);
``heedful-uniform`` is the same policy with r = 1 for every track; the baselines decide without it.
The reference relevant set (``stream_box_iou_relevant``) is the objective's relevance over the
``always`` trace (:func:`~heedful.scene.trace_relevance.relevance_over_trace`), one for every policy.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from heedful.bench.metrics import evaluate, relevant_references
from heedful.bench.needs import NeedParams, Needs, compute_needs
from heedful.bench.policies import make_policy
from heedful.bench.trace import Trace
from heedful.bench.trace_modules import TraceDetector, TracePose
from heedful.config import Config
from heedful.io.sources import open_source
from heedful.pipeline import Pipeline
from heedful.runtime.replay import SimFrame, StreamSimulator
from heedful.scene.objectives import Objective, resolve_objective
from heedful.scene.relevance import RelevanceModel, TaskRelevance, UniformRelevance
from heedful.scene.trace_relevance import relevance_over_trace
from heedful.types import Frame

POLICIES = (
    "heedful",
    "heedful-uniform",
    "heedful-paper",
    "heedful-frame",
    "parallel",
    "oracle",
    "always",
    "interval-3",
    "diff-0.02",
    "detect-when-lost",
)
SWEEPS: dict[str, list[str]] = {
    "heedful": [f"heedful@{w:g}" for w in (1.0, 2.0, 4.0, 8.0, 16.0)],
    "heedful-uniform": [f"heedful-uniform@{w:g}" for w in (1.0, 2.0, 4.0, 8.0, 16.0)],
    "interval": [f"interval-{n}" for n in (1, 2, 3, 5, 10)],
    "diff": [f"diff-{x:g}" for x in (0.005, 0.01, 0.02, 0.05, 0.1)],
}


def frames_of(trace: Trace) -> Iterator[Frame]:
    """Decode the traced clip again, timed exactly as the trace was (images are not stored)."""
    clip = trace.meta["clip"]["path"]
    if not clip or not Path(clip).exists():
        raise FileNotFoundError(f"the traced clip {clip!r} is needed to replay policies (its images)")
    with open_source(clip, fps=trace.meta.get("fps")) as source:
        for frame in source:
            if frame.index >= len(trace):
                break
            yield Frame(frame.index, float(trace.t[frame.index]), frame.image, frame.source_id)


def config_for(policy: str, base: Config) -> Config:
    """heedful's variants: ``heedful-paper`` (the paper's rewards), ``heedful-frame`` (whole-frame
    pose decisions), ``heedful@W`` (worth W for both modules: the curve's knob; any heedful variant
    takes it, e.g. ``heedful-uniform@W``). ``heedful-uniform`` changes no parameter, only the
    relevance model (:func:`relevance_for`)."""
    name, _, knob = policy.partition("@")
    cfg = base
    if name == "heedful-paper":
        cfg = cfg.replace(variant="paper")
    elif name == "heedful-frame":
        cfg = cfg.replace(pose_mode="frame")
    if knob:
        scale = float(knob) / base.worth.get("detector", 4.0)
        cfg = cfg.replace(worth={k: v * scale for k, v in base.worth.items()})
    return cfg


def relevance_for(policy: str, objective: Objective | str | None = "generic") -> RelevanceModel | None:
    """The relevance model a policy runs with: a new :class:`TaskRelevance` of ``objective`` for
    ``heedful`` and its variants, :class:`UniformRelevance` (r = 1) for ``heedful-uniform``, None
    (the pipeline's uniform default) for the baselines, whose decisions do not read relevance."""
    name = policy.partition("@")[0]
    if name == "heedful-uniform":
        return UniformRelevance()
    if name.startswith("heedful"):
        return TaskRelevance(objective)
    return None


def replay(
    trace: Trace,
    policy: str,
    needs: Needs,
    base: Config | None = None,
    device: str = "shared",
    costs: dict[str, float] | None = None,
    objective: Objective | str | None = "generic",
    frames: Iterable[Frame] | None = None,
    charge_scheduler: bool = True,
) -> list[SimFrame]:
    """Run one policy over the trace on the simulated clock, with the relevance model of
    :func:`relevance_for`. ``frames``: the trace's images when the clip is not on disk (default:
    :func:`frames_of`); ``charge_scheduler=False`` makes the clock ignore the loop's own time."""
    costs = costs or {}
    det = TraceDetector(trace, cost_ms=costs.get("detector"))
    pose = TracePose(trace, cost_ms=costs.get("pose")) if trace.layout is not None else None
    cfg = config_for(policy, base or Config())
    name = policy.partition("@")[0]
    pipe = Pipeline(
        det,
        pose,
        cfg,
        relevance=relevance_for(policy, objective),
        policy=make_policy(name, needs.oracle_sets()),
        clock=time.thread_time,  # the loop's CPU time, as the simulator charges it (docs/streaming.md)
    )
    sim = StreamSimulator(
        pipe,
        det.run_ms,
        pose.run_ms if pose else None,
        device=device,
        charge_scheduler=charge_scheduler,
        offline=(name == "always"),
    )
    return sim.run(frames_of(trace) if frames is None else frames)


def bench_trace(
    trace: Trace,
    policies: tuple[str, ...] | list[str] = POLICIES,
    sweeps: dict[str, list[str]] | None = None,
    base: Config | None = None,
    device: str = "shared",
    costs: dict[str, float] | None = None,
    need_params: NeedParams | None = None,
    progress: Any = None,
    objective: Objective | str | None = "generic",
    charge_scheduler: bool = True,
) -> tuple[dict[str, Any], dict[str, list[SimFrame]]]:
    """Every policy (and every sweep point) on one trace: ``(clip result, frames per policy)``.
    ``objective`` drives heedful's relevance and the reference relevant set."""
    needs = compute_needs(trace, need_params)
    task = resolve_objective(objective)  # once: a sentence is embedded once, not per replay
    relevant = relevant_references(trace, relevance_over_trace(trace, task))
    results: dict[str, Any] = {}
    timelines: dict[str, list[SimFrame]] = {}
    curves: dict[str, list[dict[str, Any]]] = {}
    names = list(policies)
    for points in (sweeps if sweeps is not None else SWEEPS).values():
        names += [p for p in points if p not in names]
    for name in names:
        frames = replay(trace, name, needs, base, device, costs, task, charge_scheduler=charge_scheduler)
        metrics = evaluate(frames, trace, needs, relevant=relevant)
        if name in policies:
            results[name] = metrics
            timelines[name] = frames
        for family, points in (sweeps if sweeps is not None else SWEEPS).items():
            if name in points:
                curves.setdefault(family, []).append({"policy": name, **_curve_point(metrics)})
        if progress is not None:
            progress.update(1)
    clip = {
        "frames": len(trace),
        "fps": _fps(trace),
        "device": device,
        "costs": costs or "trace",
        "machine": machine(),
        "policies": results,
        "curves": curves,
        "need_params": dataclasses.asdict(need_params or NeedParams()),
        "relevance": reference_relevance(trace, relevant, task, (need_params or NeedParams()).score_hi),
        "trace": {k: trace.meta.get(k) for k in ("detector", "pose", "fps", "clip")},
    }
    return clip, timelines


def reference_relevance(
    trace: Trace, relevant: np.ndarray, objective: Objective, score_hi: float
) -> dict[str, Any]:
    """The reference relevant set of a clip: its objective, and per class the confident reference
    detections (object-frames) that are relevant, ``[relevant, all]``, with the share over all."""
    confident = trace.det_score >= score_hi
    names = trace.class_names[trace.det_class[confident]] if confident.any() else np.zeros(0, object)
    rel = relevant[confident]
    by_class = {
        str(c): [int(rel[names == c].sum()), int((names == c).sum())] for c in sorted(set(names.tolist()))
    }
    return {
        "objective": objective.name,
        "boxes": int(confident.sum()),
        "relevant_boxes": int(rel.sum()),
        "relevant_share": float(rel.mean()) if len(rel) else None,
        "by_class": by_class,
    }


def _curve_point(m: dict[str, Any]) -> dict[str, Any]:
    keys = (
        "compute_ms_per_s",
        "stream_box_iou",
        "stream_box_miss_rate",
        "stream_box_iou_relevant",
        "stream_pose_oks",
        "latency_ms",
    )
    return {k: m.get(k) for k in keys}


def _fps(trace: Trace) -> float:
    steps = np.diff(trace.t)
    return float(1.0 / np.median(steps)) if len(steps) else float("nan")


def machine() -> dict[str, Any]:
    return {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version()}
