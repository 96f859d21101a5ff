"""The live runtime's real-time figures against what the modules' delays predict (docs/live_timing.md)

    python benchmarks/live_timing.py [--seconds 2] [--repeats 3] [--out docs]

The unit tests (tests/runtime/test_live.py) assert only what holds at any machine speed; how many
runs fit in a second, how busy a worker is and how late a frame is ready are real-time figures, and
this script measures them. Modules whose delay is known (the synthetic scene's truth modules, which
sleep) run on a synthetic 30 FPS stream played in real time:

- ``parallel`` with a 100 ms detector and a 60 ms pose module on separate devices: each module
  restarts on the first frame after it is free, so the detector runs every ceil(100 / 33.3) + 1 = 4
  frame periods (busy 100 / 133 ms) and the pose module every 2;
- the same on one shared device (60 + 40 ms): the runs queue behind each other, so at most one
  pair per 100 ms (the prediction is that bound: a run waiting for the next frame adds to it);
- ``always`` (the synchronous loop, 100 + 50 ms a frame): a frame is ready 150 ms after it arrived
  at best, plus up to a period waiting for the newest frame; the rest are dropped;
- ``heedful`` on the same modules, asynchronous: a frame is ready after the loop's own work.

Each scenario runs ``repeats`` times; the table gives the median run and the spread, beside the
prediction and the machine's load average (on a loaded machine sleeps overrun and figures drift
from the prediction in the direction a loaded machine pushes them: fewer runs, later frames).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
from pathlib import Path
from typing import Any

import numpy as np

from heedful.bench.policies import AlwaysPolicy, ParallelPolicy
from heedful.config import Config
from heedful.io.frame_source import ArraySource
from heedful.pipeline import Pipeline
from heedful.policy import HeedfulPolicy, Policy
from heedful.runtime.live import LiveRunner
from heedful.synthetic import Actor, SlowTruthDetector, SlowTruthPose, SyntheticScene

FPS = 30.0
PERIOD_MS = 1000.0 / FPS


def _scene() -> SyntheticScene:
    return SyntheticScene(
        width=640,
        height=360,
        fps=FPS,
        actors=[
            Actor("person", (60, 80), (70, 160), (0.0, 0.0)),
            Actor("cup", (380, 280), (36, 44), class_id=41),
        ],
    )


def _once(policy: Policy, det_ms: float, pose_ms: float, seconds: float, device: str) -> dict[str, Any]:
    scene = _scene()
    pipe = Pipeline(SlowTruthDetector(scene, det_ms), SlowTruthPose(scene, pose_ms), Config(), policy=policy)
    images = [scene.render(i / FPS) for i in range(int(seconds * FPS))]
    runner = LiveRunner(pipe, device=device)
    frames = list(runner.frames(ArraySource(images, source_fps=FPS, realtime=True, name="synthetic")))
    s = runner.stats.summary(["detector", "pose"])
    latency = [f.latency_ms for f in frames[1:]]
    return {
        "detector_runs": s["modules"]["detector"]["runs"],
        "pose_runs": s["modules"]["pose"]["runs"],
        "detector_busy_share": s["modules"]["detector"]["busy_share"],
        "frames_dropped": s["frames_dropped"],
        "latency_ms_median": float(np.median(latency)),
        "latency_ms_p95": float(np.percentile(latency, 95)),
    }


def _predictions(seconds: float) -> dict[str, dict[str, float | None]]:
    frames = seconds * FPS

    def every(ms: float) -> float:  # frame periods between restarts of a module taking ``ms``:
        return math.floor(ms / PERIOD_MS + 1e-9) + 1  # the first frame after it finished

    return {
        "parallel, separate devices (100 ms + 60 ms)": {
            "detector_runs": frames / every(100.0),
            "pose_runs": frames / every(60.0),
            "detector_busy_share": 100.0 / (every(100.0) * PERIOD_MS),
            "frames_dropped": 0,
            "latency_ms_median": None,
            "latency_ms_p95": None,
        },
        "parallel, one shared device (60 ms + 40 ms)": {
            "detector_runs": seconds * 10.0,  # at most: each waits for the other, 100 ms a pair
            "pose_runs": seconds * 10.0,
            "detector_busy_share": 0.6,
            "frames_dropped": 0,
            "latency_ms_median": None,
            "latency_ms_p95": None,
        },
        "always, synchronous (100 ms + 50 ms)": {
            "detector_runs": frames / every(150.0),
            "pose_runs": frames / every(150.0),
            "detector_busy_share": 100.0 / (every(150.0) * PERIOD_MS),
            "frames_dropped": frames - frames / every(150.0),
            "latency_ms_median": 150.0 + PERIOD_MS / 2,
            "latency_ms_p95": 150.0 + PERIOD_MS,
        },
        "heedful, asynchronous (100 ms + 50 ms)": {
            "detector_runs": None,
            "pose_runs": None,
            "detector_busy_share": None,
            "frames_dropped": 0,
            "latency_ms_median": None,
            "latency_ms_p95": None,
        },
    }


SCENARIOS = {
    "parallel, separate devices (100 ms + 60 ms)": (ParallelPolicy, 100.0, 60.0, "separate"),
    "parallel, one shared device (60 ms + 40 ms)": (ParallelPolicy, 60.0, 40.0, "shared"),
    "always, synchronous (100 ms + 50 ms)": (AlwaysPolicy, 100.0, 50.0, "separate"),
    "heedful, asynchronous (100 ms + 50 ms)": (HeedfulPolicy, 100.0, 50.0, "separate"),
}


def _fmt(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("docs"))
    args = ap.parse_args()
    load = os.getloadavg()
    predicted = _predictions(args.seconds)
    results: dict[str, Any] = {}
    for name, (policy, det_ms, pose_ms, device) in SCENARIOS.items():
        runs = [_once(policy(), det_ms, pose_ms, args.seconds, device) for _ in range(args.repeats)]
        keys = runs[0].keys()
        results[name] = {
            "measured_median": {k: statistics.median(r[k] for r in runs) for k in keys},
            "measured_range": {k: [min(r[k] for r in runs), max(r[k] for r in runs)] for k in keys},
            "predicted": predicted[name],
        }
        print(name, results[name]["measured_median"], flush=True)
    out = {
        "seconds": args.seconds,
        "fps": FPS,
        "repeats": args.repeats,
        "loadavg": load,
        "scenarios": results,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "live_timing.json").write_text(json.dumps(out, indent=1) + "\n")
    rows = [
        "# The live runtime's real-time figures",
        "",
        "The unit tests of the live runtime (tests/runtime/test_live.py) assert only what holds at any",
        "machine speed (the policy's restart invariant, one run in flight, drop counts, lower bounds from",
        "sleeps); these are the figures that depend on the machine, for modules whose delay is known.",
        "A module restarts on the first frame after it finished, so a 100 ms module at 30 FPS runs every",
        "4 periods; the prediction counts whole periods and the measured runs include the first frame's.",
        "",
        f"Synthetic 30 FPS stream played in real time, {args.seconds:g} s ({args.seconds * FPS:.0f} frames), "
        f"median of {args.repeats} runs [min, max]; predicted from the delays. Load average at the start: "
        f"{load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f}. Written by `python benchmarks/live_timing.py`.",
        "",
        "| scenario | figure | predicted | measured | range |",
        "|---|---|---:|---:|---|",
    ]
    for name, r in results.items():
        for k, v in r["measured_median"].items():
            lo, hi = r["measured_range"][k]
            digits = 2 if "share" in k else (0 if "runs" in k or "dropped" in k else 1)
            rows.append(
                f"| {name} | {k} | {_fmt(r['predicted'][k], digits)} | {_fmt(v, digits)} | "
                f"[{_fmt(lo, digits)}, {_fmt(hi, digits)}] |"
            )
    table = "\n".join(rows) + "\n"
    (args.out / "live_timing.md").write_text(table)
    print(table)


if __name__ == "__main__":
    main()
