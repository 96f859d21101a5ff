"""Several live streams in one process against each stream alone, at the same total budget.

Each clip is first run alone (``heedful run --realtime --budget B --device-model shared``), then all
together in one process (``--source A --source B ...``, the same total budget B on one device),
under each arbiter (``shared``: one price on device time; ``independent``: B split equally). Per
stream: the p95 end-to-end latency, frames dropped, runs, and the ratio of its p95 latency in the
group to its own alone (the many-cameras issue's target: at most 2). Real models on this machine's
CPU, files played at their own rate (``--realtime``: frames the loop has no time for are dropped).
On two shared cores one run's p95 moves by a factor of two from run to run, so every run is made
``--repeats`` times, in turns (alone, shared, independent, then again), and a stream's p95 is the
median over the repeats (the worst ratio of each repeat is reported too).

    python benchmarks/live_streams.py [--clips a.mp4,b.mp4,...] [--budget 50%] [--frames 240] [--repeats 3]

Writes docs/results/live_streams.json and docs/live_streams.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from heedful.paths import data_root

ROOT = Path(__file__).resolve().parents[1]
ARBITERS = ("shared", "independent")
CLIPS = ("bottles-hand.mp4", "one-by-one-person.mp4", "seated-webcam.mp4", "pets09-walking.avi")


def _run(sources: list[str], out: Path, budget: str, frames: int, arbiter: str = "shared") -> dict:
    cmd = [shutil.which("heedful") or "heedful", "run", "--out", str(out), "--quiet", "--realtime"]
    cmd += ["--device-model", "shared", "--budget", budget, "--max-frames", str(frames), "--arbiter", arbiter]
    for s in sources:
        cmd += ["--source", s]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    if len(sources) == 1:
        summary = json.loads((out / "summary.json").read_text())
        runs = {k: v["runs"] for k, v in summary["modules"].items()}
        return {
            "alone": {k: summary[k] for k in ("frames", "frames_dropped", "latency_ms_p95")} | {"runs": runs}
        }
    return json.loads((out / "streams.json").read_text())


def _median_runs(runs: list[dict]) -> dict:
    """One stream's repeats as one: the median p95 and frames dropped, the median runs per module."""
    out = {k: float(np.median([r[k] for r in runs])) for k in ("latency_ms_p95", "frames_dropped")}
    modules = sorted({m for r in runs for m in r["runs"]})
    out["runs"] = {m: int(np.median([r["runs"].get(m, 0) for r in runs])) for m in modules}
    out["repeats"] = runs
    return out


def _repeat_worst(result: dict, names: list[str], arbiter: str) -> list[float]:
    """Per repeat, the worst stream's p95 ratio to its own alone in that repeat."""
    alone, together = result["alone"], result["together"][arbiter]
    count = len(alone[names[0]]["repeats"])
    return [
        max(
            together[n]["repeats"][k]["latency_ms_p95"] / alone[n]["repeats"][k]["latency_ms_p95"]
            for n in names
        )
        for k in range(count)
    ]


def _table(result: dict, names: list[str], budget: str, frames: int) -> tuple[list[str], dict]:
    lines = [
        f"## Total budget {budget}",
        "",
        "| stream | alone p95 | alone dropped | alone runs | shared p95 | ratio | dropped | runs "
        "| independent p95 | ratio | dropped | runs |",
        "|---|---:|---:|---|---:|---:|---:|---|---:|---:|---:|---|",
    ]

    def runs(r: dict) -> str:
        return ", ".join(f"{k} {v}" for k, v in r["runs"].items())

    worst: dict[str, float] = {}
    for name in names:
        a = result["alone"][name]
        cells = [f"{a['latency_ms_p95']:.0f}", f"{a['frames_dropped']:.0f}", runs(a)]
        for arbiter in ARBITERS:
            g = result["together"][arbiter][name]
            ratio = g["latency_ms_p95"] / a["latency_ms_p95"]
            worst[arbiter] = max(worst.get(arbiter, 0.0), ratio)
            cells += [f"{g['latency_ms_p95']:.0f}", f"{ratio:.2f}", f"{g['frames_dropped']:.0f}", runs(g)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Worst ratio (median p95s): " + ", ".join(f"{k} {v:.2f}" for k, v in worst.items())]
    for arbiter in ARBITERS:
        each = ", ".join(f"{v:.2f}" for v in _repeat_worst(result, names, arbiter))
        lines.append(f"- {arbiter}, the worst ratio in each repeat: {each}")
    lines.append("")
    return lines, worst


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", default=",".join(CLIPS), help="clips in the shared data's clips/ (or paths)")
    ap.add_argument("--budget", default="25%,50%", help="total budgets, comma-separated")
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    root = data_root()
    if root is None:
        print("live_streams.py: the shared data folder is needed (set HEEDFUL_DATA)", file=sys.stderr)
        return 2
    clips = [c if Path(c).exists() else str(root / "clips" / c) for c in args.clips.split(",")]
    names = [Path(c).stem for c in clips]
    out: dict = {"frames": args.frames, "repeats": args.repeats, "budgets": {}}
    lines = [
        f"# {len(clips)} live streams in one process against each alone, at the same total budget",
        "",
        "`python benchmarks/live_streams.py` (real models on this machine's CPU, files played at their",
        f"own rate with `--realtime`, the first {args.frames} frames, `--device-model shared`: one device,",
        "runs queue behind each other). p95: end-to-end latency per processed frame (ms); ratio: the",
        "stream's p95 in the group over its p95 alone with the whole budget; runs: module runs.",
        f"Each run made {args.repeats} times in turns; the figures are the medians over the repeats.",
        "",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for budget in args.budget.split(","):
            alone: dict[str, list[dict]] = {name: [] for name in names}
            together: dict[str, dict[str, list[dict]]] = {a: {n: [] for n in names} for a in ARBITERS}
            for k in range(args.repeats):
                for name, clip in zip(names, clips):
                    folder = Path(tmp) / f"alone-{name}-{budget.rstrip('%')}-{k}"
                    alone[name].append(_run([clip], folder, budget, args.frames)["alone"])
                for arbiter in ARBITERS:
                    folder = Path(tmp) / f"together-{arbiter}-{budget.rstrip('%')}-{k}"
                    streams = _run(clips, folder, budget, args.frames, arbiter)["streams"]
                    for name in names:
                        together[arbiter][name].append(streams[name])
            result: dict = {
                "alone": {n: _median_runs(r) for n, r in alone.items()},
                "together": {a: {n: _median_runs(r) for n, r in t.items()} for a, t in together.items()},
            }
            table, worst = _table(result, names, budget, args.frames)
            result["worst_ratio"] = worst
            result["worst_ratio_each_repeat"] = {a: _repeat_worst(result, names, a) for a in ARBITERS}
            out["budgets"][budget] = result
            lines += table
    out["machine"] = {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }
    (ROOT / "docs" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "docs" / "results" / "live_streams.json").write_text(json.dumps(out, indent=2) + "\n")
    (ROOT / "docs" / "live_streams.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
