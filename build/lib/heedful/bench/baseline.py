"""The benchmark's regression baseline: a short, deterministic slice of ``heedful bench``.

``docs/results.md`` comes from a long run (600 frames of every clip, every policy and sweep); a
test cannot afford it. The baseline is the part of it a test can: the first frames of two
shared clips (people entering and reading; a hand moving bottles), the main policies, a fixed
cost profile without jitter (one seed) and no loop time charged, and the trace's poses for pose
runs (``pose_outputs`` "trace", so that no pose model runs in the test), so that the figures do
not move with the machine's load. It is deterministic given the models' outputs, which the
trace records; what varies between machines is only those outputs' last bits, which the
tolerances absorb.

``python benchmarks/regression_baseline.py --write`` stores the figures in
``docs/results/baseline.json``; ``tests/bench/test_regression_baseline.py`` runs it afresh and
fails on any metric that got worse beyond :data:`TOLERANCES` (better is never a failure).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from heedful.bench.run import bench_trace
from heedful.bench.trace_io import cached_trace

# clip file -> frames traced (the first people enter at frame 61 / the hand at frame 175)
CLIPS: dict[str, int] = {"one-by-one-person.mp4": 240, "bottles-hand.mp4": 250}
POLICIES = ("heedful", "heedful-paper", "parallel", "interval-3", "diff-0.02", "detect-when-lost")
# ms per detector run / per pose crop: the medians of docs/modules.md on a quiet 2-core machine
COSTS: dict[str, float] = {"detector": 21.0, "pose": 76.0}
DETECTOR, POSE = "yolox", "wholebody"

# metric -> (direction, absolute tolerance, relative tolerance); "up" = higher is better. A value
# regresses when it is worse than the baseline by more than max(abs, rel * |baseline|).
TOLERANCES: dict[str, tuple[str, float, float]] = {
    "stream_ap": ("up", 0.02, 0.0),
    "stream_pose_ap": ("up", 0.02, 0.0),
    "total_ms_per_s": ("down", 5.0, 0.10),
    "stream_box_iou": ("up", 0.02, 0.0),
    "stream_pose_oks": ("up", 0.02, 0.0),
    "stream_box_miss_rate": ("down", 0.03, 0.0),
    "compute_ms_per_s": ("down", 5.0, 0.10),
    "latency_ms": ("down", 2.0, 0.10),
    "activation_recall": ("up", 0.05, 0.0),
    "keyframe_accuracy": ("up", 0.05, 0.0),
}


def run_baseline(clips_dir: str | Path, cache_dir: str | Path, progress: bool = False) -> dict[str, Any]:
    """The baseline's figures: ``{"settings": ..., "clips": {stem: {policy: {metric: value}}}}``;
    ``clips_dir`` holds the shared clips, ``cache_dir`` keeps their traces between runs."""
    out: dict[str, Any] = {
        "settings": {
            "clips": CLIPS,
            "policies": list(POLICIES),
            "costs_ms": COSTS,
            "detector": DETECTOR,
            "pose": POSE,
            "device": "shared",
            "charge_scheduler": False,
        },
        "clips": {},
    }
    for name, frames in CLIPS.items():
        clip = Path(clips_dir) / name
        trace = cached_trace(cache_dir, clip, DETECTOR, POSE, None, frames, None, progress)
        result, _ = bench_trace(trace, POLICIES, sweeps={}, costs=COSTS, charge_scheduler=False)
        out["clips"][clip.stem] = {
            policy: {key: metrics.get(key) for key in TOLERANCES}
            for policy, metrics in result["policies"].items()
        }
    return out


def regressions(fresh: dict[str, Any], baseline: dict[str, Any]) -> list[str]:
    """Every metric of ``baseline`` that ``fresh`` misses or does worse on beyond its tolerance,
    as readable lines (empty: no regression)."""
    found: list[str] = []
    for clip, policies in baseline["clips"].items():
        for policy, metrics in policies.items():
            got_all = fresh.get("clips", {}).get(clip, {}).get(policy)
            if got_all is None:
                found.append(f"{clip}/{policy}: missing from the fresh run")
                continue
            for metric, want in metrics.items():
                for key, w, g in _pairs(metric, want, got_all.get(metric)):
                    why = _worse(metric, w, g)
                    if why:
                        found.append(f"{clip}/{policy}/{key}: {why}")
    return found


def _pairs(metric: str, want: Any, got: Any) -> list[tuple[str, Any, Any]]:
    """(key, baseline value, fresh value) per scalar: per-module dicts are split by module."""
    if isinstance(want, dict):
        got = got if isinstance(got, dict) else {}
        return [(f"{metric}.{module}", w, got.get(module)) for module, w in want.items()]
    return [(metric, want, got)]


def _worse(metric: str, want: Any, got: Any) -> str | None:
    if want is None:  # undefined in the baseline (no frame needed the module): nothing to keep
        return None
    if got is None:
        return f"baseline {want:.4g}, fresh run has none"
    direction, abs_tol, rel_tol = TOLERANCES[metric]
    tol = max(abs_tol, rel_tol * abs(want))
    drop = (want - got) if direction == "up" else (got - want)
    if drop > tol:
        return f"{got:.4g} against the baseline's {want:.4g} (tolerance {tol:.3g})"
    return None
