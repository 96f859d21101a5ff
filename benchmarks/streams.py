"""Many streams on one simulated device: ``heedful bench --streams N`` for N = 2, 4, 8, 16.

Runs the multi-stream comparison (heedful.bench.multistream: shared arbiter, independent heedful
per stream with an equal budget split, round robin, parallel, interval-N at the budget) over the
given clips, at one total budget, and writes every run's ``streams`` section to
docs/results/streams.json and the table of docs/streams.md: per N and policy the mean and worst
stream box AP and pose AP, the worst stream's p95 run latency and the total compute.

    python benchmarks/streams.py [--clips a,b,c] [--streams 2,4,8,16] [--budget 50%] [--seeds 3]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from heedful.paths import data_root

ROOT = Path(__file__).resolve().parents[1]
CLIPS = ("bottles-hand.mp4", "one-by-one-person.mp4", "pets09-walking.avi")


def _f(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", default=",".join(CLIPS))
    ap.add_argument("--streams", default="2,4,8,16")
    ap.add_argument("--budget", default="50%")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--max-frames", type=int, default=600)
    args = ap.parse_args()
    root = data_root()
    if root is None:
        print("streams.py: the shared data folder is needed (set HEEDFUL_DATA)", file=sys.stderr)
        return 2
    clips = [c if Path(c).exists() else str(root / "clips" / c) for c in args.clips.split(",")]
    heedful = shutil.which("heedful") or "heedful"
    sections = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.streams.split(",")):
            out = Path(tmp) / f"n{n}"
            cmd = [heedful, "bench", "--streams", str(n), "--budget", args.budget, "--seeds", str(args.seeds)]
            cmd += ["--max-frames", str(args.max_frames), "--out", str(out), "--quiet"]
            for c in clips:
                cmd += ["--source", c]
            subprocess.run(cmd, check=True, capture_output=True, text=True)
            sections[str(n)] = json.loads((out / "results.json").read_text())["streams"]
            print(f"{n} streams done", file=sys.stderr)
    (ROOT / "docs" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "docs" / "results" / "streams.json").write_text(json.dumps(sections, indent=2) + "\n")
    lines = [
        f"# Streams on one simulated device: {args.budget} of it for all",
        "",
        f"`python benchmarks/streams.py --budget {args.budget} --seeds {args.seeds}` (clips: "
        + ", ".join(Path(c).stem for c in clips)
        + f"; the first {args.max_frames} frames traced; {args.seeds} cost-jitter seeds, means). "
        "Box AP and pose AP per stream against its clip's `always` trace, mean and worst over the "
        "streams; latency: the worst stream's p95 time from a frame's arrival to its result; "
        "compute: device ms per second, all streams together (the budget's measure); equal: total "
        "ms/s within 5 % of shared's. Raw: docs/results/streams.json.",
        "",
        "| streams | policy | device ms/s | total ms/s | equal | box AP mean | box AP worst | pose AP mean "
        "| pose AP worst | p95 latency worst (ms) |",
        "|---:|---|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    for n, section in sections.items():
        for r in section["policies"].values():
            lines.append(
                f"| {n} | {r['policy']} | {r['compute_ms_per_s']:.0f} | {r['total_ms_per_s']:.0f} "
                f"| {'yes' if r['comparable'] else 'no'} | {_f(r['stream_ap_mean'])} | {_f(r['stream_ap_worst'])} "
                f"| {_f(r['stream_pose_ap_mean'])} | {_f(r['stream_pose_ap_worst'])} | {_f(r['latency_ms_p95_worst'], 0)} |"
            )
    lines.append("")
    (ROOT / "docs" / "streams.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
