"""The scheduling loop's own cost per frame, without model inference (docs/loop_cost.md).

    python benchmarks/loop_cost.py [--frames 300] [--warmup 20] [--repeats 3] [--out docs]

Each case runs :class:`heedful.pipeline.Pipeline` on a 640x480 synthetic scene with 1, 5 or 20
moving actors (half of them people) and the truth modules (:class:`TruthDetector`,
:class:`TruthPose`), whose inference is trivial and is excluded anyway: the figure reported is
``FrameRecord.scheduler_ms``, the step's time less the time spent inside module calls (scene
analysis, tracker predict and update, relevance, rewards, selector, pose carrying, budgets).
``step_ms`` is the same measured from outside ``step`` (it also holds building the record's
track list). Frames are rendered before they are timed. The loop is single-threaded Python and
numpy; OpenCV's own threads are left at their default. Every case runs twice: modules on the
guard's thread (the default) and in the loop's own thread (``guard.timeout_s: null``).

Writes ``<out>/loop_cost.json`` (per case: mean, p50, p99 ms per frame, plus machine info) and
``<out>/loop_cost.md`` (a table). Target: mean < 2 ms, p99 < 5 ms per frame.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from heedful.config import Config
from heedful.modules.guard import GuardParams
from heedful.pipeline import Pipeline
from heedful.synthetic import Actor, SyntheticScene, TruthDetector, TruthPose
from heedful.types import Frame

TARGET_MEAN_MS = 2.0
TARGET_P99_MS = 5.0
TRACK_COUNTS = (1, 5, 20)
VARIANTS = ("heedful", "paper")
# where the modules run: on the guard's thread, with a deadline (the default), or in the loop's
# own thread (``guard.timeout_s: null``: no hang protection, no handoff)
MODULE_THREADS = ("guard", "loop")
MODULE_LABELS = {"guard": "guard thread (default)", "loop": "loop thread"}


def config(variant: str, modules: str) -> Config:
    if modules not in MODULE_THREADS:
        raise ValueError(f"modules must be one of {MODULE_THREADS}, got {modules!r}")
    guard = GuardParams() if modules == "guard" else GuardParams(timeout_s=None)
    return Config(variant=variant, guard=guard)


def scene_with(n: int, seed: int = 0) -> SyntheticScene:
    """``n`` actors on a 5 x 4 grid of 128 x 120 px cells, each drifting slowly inside its cell
    (so the track count stays ``n``); even-numbered actors are people."""
    rng = np.random.default_rng(seed)
    actors = []
    for i in range(n):
        col, row = i % 5, i // 5
        person = i % 2 == 0
        size = (44.0, 100.0) if person else (60.0, 60.0)
        x0 = col * 128 + 8 + rng.uniform(0, 8)
        y0 = row * 120 + 6 + rng.uniform(0, 6)
        speed = rng.uniform(6.0, 9.0)  # px/s: about 70 px over the 11 s run, inside the cell
        angle = rng.uniform(0.0, 0.5 * np.pi)
        velocity = (speed * np.cos(angle), speed * np.sin(angle) * 0.1)
        color = tuple(int(c) for c in rng.integers(40, 230, size=3))
        actors.append(
            Actor(
                "person" if person else "box",
                (x0, y0),
                size,
                velocity=velocity,
                color=color,  # type: ignore[arg-type]
                class_id=0 if person else 1,
            )
        )
    return SyntheticScene(640, 480, 30.0, actors)


def cpu_pass(n: int, variant: str, modules: str, frames: int, warmup: int) -> np.ndarray:
    """``scheduler_ms`` again with the pipeline clocked by this thread's CPU time
    (:func:`time.thread_time`): the work the loop does, insensitive to other processes taking the
    CPU (OpenCV's worker threads are not counted)."""
    scene = scene_with(n)
    pipeline = Pipeline(
        TruthDetector(scene), TruthPose(scene), config(variant, modules), clock=time.thread_time
    )
    out = []
    for i in range(warmup + frames):
        record = pipeline.step(Frame(i, i / scene.fps, scene.render(i / scene.fps), "synthetic"))
        if i >= warmup:
            out.append(record.scheduler_ms)
    return np.array(out)


PHASES = {  # what the loop's time goes to: (owner attribute of the pipeline or stage:NAME, method) -> label
    ("scene", "analyze"): "scene analysis",
    ("tracker", "predict"): "tracker predict",
    ("policy", "detector"): "detector decision",
    ("stage:detector", "apply"): "tracker update",
    ("policy", "pose"): "pose decision",
    ("stage:pose", "apply"): "pose memory",
    ("stage:pose", "_carried_poses"): "carried poses",
}


def phase_pass(n: int, variant: str, modules: str, frames: int, warmup: int) -> dict[str, float]:
    """Mean ms per frame inside each of :data:`PHASES` (timed by wrapping the pipeline's methods,
    in a pass of its own so that the wrappers do not touch the figures of the table), and the rest
    of ``scheduler_ms`` as "other"."""
    scene = scene_with(n)
    pipeline = Pipeline(TruthDetector(scene), TruthPose(scene), config(variant, modules))
    spent = dict.fromkeys(PHASES.values(), 0.0)

    def timed(fn, label):  # type: ignore[no-untyped-def]
        def call(*args, **kwargs):  # type: ignore[no-untyped-def]
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                if counting:
                    spent[label] += (time.perf_counter() - t0) * 1000.0

        return call

    for (owner, name), label in PHASES.items():
        if owner.startswith("stage:"):
            obj: object = pipeline.stages[owner.removeprefix("stage:")]
        else:
            obj = getattr(pipeline, owner) if owner else pipeline
        setattr(obj, name, timed(getattr(obj, name), label))
    counting, total = False, 0.0
    images = [scene.render(i / scene.fps) for i in range(warmup + frames)]  # as run_case: before timing
    for i, image in enumerate(images):
        counting = i >= warmup
        record = pipeline.step(Frame(i, i / scene.fps, image, "synthetic"))
        total += record.scheduler_ms if counting else 0.0
    out = {label: ms / frames for label, ms in spent.items()}
    out["other"] = total / frames - sum(out.values())
    return out


def run_case(n: int, variant: str, modules: str, frames: int, warmup: int) -> dict:
    scene = scene_with(n)
    pipeline = Pipeline(TruthDetector(scene), TruthPose(scene), config(variant, modules))
    total = warmup + frames
    images = [scene.render(i / scene.fps) for i in range(total)]
    sched, step, tracks, det_runs, pose_crops = [], [], [], 0, 0
    for i, image in enumerate(images):
        frame = Frame(i, i / scene.fps, image, "synthetic")
        start = time.perf_counter()
        record = pipeline.step(frame)
        outer = (time.perf_counter() - start) * 1000.0 - sum(record.module_ms.values())
        if i < warmup:
            continue
        sched.append(record.scheduler_ms)
        step.append(outer)
        tracks.append(len(record.tracks))
        det_runs += "detector" in record.ran
        pose_crops += len(record.pose_targets)
    s, o = np.array(sched), np.array(step)
    c = cpu_pass(n, variant, modules, frames, warmup)
    return {
        "tracks": n,
        "variant": variant,
        "modules": modules,
        "frames": frames,
        "mean_tracks": float(np.mean(tracks)),
        "detector_runs": det_runs,
        "pose_crops": pose_crops,
        "scheduler_ms": {
            "mean": float(s.mean()),
            "p50": float(np.percentile(s, 50)),
            "p99": float(np.percentile(s, 99)),
            "max": float(s.max()),
        },
        "step_ms": {
            "mean": float(o.mean()),
            "p50": float(np.percentile(o, 50)),
            "p99": float(np.percentile(o, 99)),
        },
        "scheduler_cpu_ms": {
            "mean": float(c.mean()),
            "p50": float(np.percentile(c, 50)),
            "p99": float(np.percentile(c, 99)),
        },
    }


def reference_ms(reps: int = 200) -> float:
    """Median ms of a fixed reference kernel, the loop's kind of work without heedful: a 640x480 ->
    320x240 area downscale, a batched 8x8 log-determinant, 60 small numpy operations and 2,000
    dict operations. The machine's speed drifts (a shared host: every phase of the loop was
    measured 1.5x slower at one time than at another on the same code), so each run reports it
    beside the loop's figures; compare loop costs between runs by their ratio to it."""
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    a = rng.normal(size=(20, 8, 8))
    cov = a @ np.transpose(a, (0, 2, 1)) + 8.0 * np.eye(8)
    v = rng.normal(size=20)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        cv2.resize(image, (320, 240), interpolation=cv2.INTER_AREA)
        np.linalg.slogdet(cov)
        x = v
        for _ in range(20):
            x = np.maximum(np.minimum(x * 1.0001 + 0.5, 10.0), -10.0)
        d = {}
        for i in range(1000):
            d[i] = i
            d.get(i + 1)
        times.append((time.perf_counter() - t0) * 1000.0)
    return float(np.median(times))


def machine_info() -> dict:
    try:
        load = list(os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        load = None
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": sys.version.split()[0],
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "opencv_threads": cv2.getNumThreads(),
        "load_average_at_start": load,
    }


def best_of(results: list[dict]) -> dict:
    """Of repeated runs of one case, the one with the lowest mean (least disturbed by other load)."""
    return min(results, key=lambda r: r["scheduler_ms"]["mean"])


def markdown(report: dict) -> str:
    m = report["machine"]
    lines = [
        "# Loop cost per frame (no model inference)",
        "",
        "`python benchmarks/loop_cost.py` — `FrameRecord.scheduler_ms` (the step less the time inside",
        f"module calls) on a 640x480 synthetic scene, {report['frames']} frames after {report['warmup']} warm-up",
        f"frames, best of {report['repeats']} runs per case (the cases taken in turn, so that the machine's",
        "drift spreads over all of them); half the actors are people, all drift slowly.",
        f"Target: mean < {TARGET_MEAN_MS:g} ms, p99 < {TARGET_P99_MS:g} ms.",
        "",
        "| variant | modules on | tracks | mean ms | p50 ms | p99 ms | CPU mean ms | CPU p99 ms | step mean ms | detector runs | pose crops | target met |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for c in report["cases"]:
        s, o, u = c["scheduler_ms"], c["step_ms"], c["scheduler_cpu_ms"]
        ok = s["mean"] < TARGET_MEAN_MS and s["p99"] < TARGET_P99_MS
        lines.append(
            f"| {c['variant']} | {MODULE_LABELS[c['modules']]} | {c['tracks']} | {s['mean']:.3f} | {s['p50']:.3f} | {s['p99']:.3f} | "
            f"{u['mean']:.3f} | {u['p99']:.3f} | {o['mean']:.3f} | {c['detector_runs']} | {c['pose_crops']} | "
            f"{'yes' if ok else 'no'} |"
        )
    phases = report.get("phases", {})
    if phases:
        labels = list(next(iter(phases.values())))
        lines += [
            "",
            "Where the time goes (ms per frame, modules on the guard thread, "
            f"{max(TRACK_COUNTS)} tracks; a separate pass with the phases timed):",
            "",
            "| variant | " + " | ".join(labels) + " |",
            "|---|" + "---:|" * len(labels),
        ]
        for variant, ms in phases.items():
            lines.append(f"| {variant} | " + " | ".join(f"{ms[k]:.3f}" for k in labels) + " |")
    load = m["load_average_at_start"]
    lines += [
        "",
        "mean / p50 / p99: wall-clock `scheduler_ms`, which the target is about. CPU: the same with the",
        "pipeline clocked by the main thread's CPU time (`time.thread_time`), which other processes on",
        "the machine do not inflate. `step`: wall clock around `Pipeline.step` from outside, less module",
        "time (it also holds building the record's track list).",
        "",
        "modules on: the default runs each module call on the guard's thread, with a deadline",
        "(docs/reliability.md): the OS places the two threads, and each call wakes one from the other",
        "and back; the truth modules here take a fraction of a millisecond, so that handoff is most of",
        "the difference from `loop` thread (`guard.timeout_s: null`: called in the loop's thread, no",
        "hang protection). Real models take 20-100 ms a call, against which the handoff is noise.",
        "",
        f"Reference kernel (`reference_ms`: the loop's kind of work without heedful; lower is a faster "
        f"machine state) {report['reference_ms'][0]:.3f} ms before the cases and {report['reference_ms'][1]:.3f} ms after.",
        "The same code runs up to 1.5x slower in a slow state of the shared host; instructions per",
        "frame, which do not drift: docs/loop_instructions.md (`benchmarks/loop_instructions.py`).",
        "",
        f"Machine: {m['platform']}, {m['processor']}, {m['cpu_count']} CPUs, Python {m['python']}, "
        f"numpy {m['numpy']}, OpenCV {m['opencv']} ({m['opencv_threads']} threads)"
        + (f", load average {load[0]:.1f} at start." if load else "."),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3, help="runs per case; the least disturbed is kept")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    args = ap.parse_args(argv)
    report = {
        "frames": args.frames,
        "warmup": args.warmup,
        "repeats": args.repeats,
        "machine": machine_info(),
        "reference_ms": [reference_ms()],
        "cases": [],
    }
    cases = [(v, m, n) for v in VARIANTS for m in MODULE_THREADS for n in TRACK_COUNTS]
    # round robin: every case once, then every case again, so that the machine's drift over the
    # run (docs/loop_cost.md, reference kernel) spreads over all cases instead of the last ones
    runs: dict[tuple[str, str, int], list[dict]] = {key: [] for key in cases}
    for _ in range(args.repeats):
        for variant, modules, n in cases:
            runs[(variant, modules, n)].append(run_case(n, variant, modules, args.frames, args.warmup))
    for variant, modules, n in cases:
        case = best_of(runs[(variant, modules, n)])
        report["cases"].append(case)
        s = case["scheduler_ms"]
        print(
            f"{variant:8s} {modules:14s} {n:3d} tracks: mean {s['mean']:.3f} ms  p50 {s['p50']:.3f}"
            f"  p99 {s['p99']:.3f}  (tracks {case['mean_tracks']:.1f}, detector {case['detector_runs']},"
            f" pose crops {case['pose_crops']})"
        )
    report["phases"] = {
        variant: phase_pass(max(TRACK_COUNTS), variant, "guard", args.frames, args.warmup)
        for variant in VARIANTS
    }
    report["reference_ms"].append(reference_ms())
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "loop_cost.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out / "loop_cost.md").write_text(markdown(report))
    met = {
        modules: all(
            c["scheduler_ms"]["mean"] < TARGET_MEAN_MS and c["scheduler_ms"]["p99"] < TARGET_P99_MS
            for c in report["cases"]
            if c["modules"] == modules
        )
        for modules in MODULE_THREADS
    }
    verdict = ", ".join(
        f"modules on the {MODULE_LABELS[m]}: {'met' if ok else 'missed'}" for m, ok in met.items()
    )
    print(f"target {verdict}; wrote {args.out / 'loop_cost.json'} and {args.out / 'loop_cost.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
