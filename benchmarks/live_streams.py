"""Several live streams in one process against each stream alone, at the same total budget.

Each clip is first run alone (``heedful run --realtime --budget B --device-model shared``), then all
together in one process (``--source A --source B ...``, the same total budget B on one device),
under each arbiter (``shared``: one price on device time; ``independent``: B split equally). Per
stream: the p95 end-to-end latency, frames dropped, runs, and the ratio of its p95 latency in the
group to its own alone (the many-cameras issue's target: at most 2). Real models on this machine's
CPU, files played at their own rate (``--realtime``: frames the loop has no time for are dropped).

    python benchmarks/live_streams.py [--clips a.mp4,b.mp4,...] [--budget 50%] [--frames 240]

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

from heedful.paths import data_root

ROOT = Path(__file__).resolve().parents[1]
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
        cells = [f"{a['latency_ms_p95']:.0f}", str(a["frames_dropped"]), runs(a)]
        for arbiter in ("shared", "independent"):
            g = result["together"][arbiter][name]
            ratio = g["latency_ms_p95"] / a["latency_ms_p95"]
            worst[arbiter] = max(worst.get(arbiter, 0.0), ratio)
            cells += [f"{g['latency_ms_p95']:.0f}", f"{ratio:.2f}", str(g["frames_dropped"]), runs(g)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Worst ratio: " + ", ".join(f"{k} {v:.2f}" for k, v in worst.items()), ""]
    return lines, worst


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", default=",".join(CLIPS), help="clips in the shared data's clips/ (or paths)")
    ap.add_argument("--budget", default="25%,50%", help="total budgets, comma-separated")
    ap.add_argument("--frames", type=int, default=240)
    args = ap.parse_args()
    root = data_root()
    if root is None:
        print("live_streams.py: the shared data folder is needed (set HEEDFUL_DATA)", file=sys.stderr)
        return 2
    clips = [c if Path(c).exists() else str(root / "clips" / c) for c in args.clips.split(",")]
    names = [Path(c).stem for c in clips]
    out: dict = {"frames": args.frames, "budgets": {}}
    lines = [
        f"# {len(clips)} live streams in one process against each alone, at the same total budget",
        "",
        "`python benchmarks/live_streams.py` (real models on this machine's CPU, files played at their",
        f"own rate with `--realtime`, the first {args.frames} frames, `--device-model shared`: one device,",
        "runs queue behind each other). p95: end-to-end latency per processed frame (ms); ratio: the",
        "stream's p95 in the group over its p95 alone with the whole budget; runs: module runs.",
        "",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for budget in args.budget.split(","):
            result: dict = {"alone": {}, "together": {}}
            for name, clip in zip(names, clips):
                folder = Path(tmp) / f"alone-{name}-{budget.rstrip('%')}"
                result["alone"][name] = _run([clip], folder, budget, args.frames)["alone"]
            for arbiter in ("shared", "independent"):
                folder = Path(tmp) / f"together-{arbiter}-{budget.rstrip('%')}"
                result["together"][arbiter] = _run(clips, folder, budget, args.frames, arbiter)["streams"]
            table, worst = _table(result, names, budget, args.frames)
            result["worst_ratio"] = worst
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
