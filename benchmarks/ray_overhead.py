"""What Ray costs per frame, against the same streams in one process (docs/scale.md).

1. Simulated clock: the streams of ``heedful bench --streams N`` replayed in one process
   (``StreamMix.replay``) and by Ray actors (``heedful.scale.sim.replay_on_ray``: an actor per
   stream, a device actor, the driver stepping them in the device clock's order); the decisions
   are checked equal, and the wall time per frame of each is reported.
2. Live: the same files through ``heedful run --source A --source B`` (threads in one process) and
   ``heedful serve`` (an actor per stream on a local Ray), read as fast as possible: frames per
   second of wall time and the p95 latency per stream.

    python benchmarks/ray_overhead.py [--clips a,b] [--streams 4] [--frames 150] [--budget 50%]

Writes docs/results/ray_overhead.json and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from heedful.bench.command import default_cache
from heedful.bench.costs import DEFAULT_PROFILE
from heedful.bench.multistream import StreamMix, mix
from heedful.bench.trace_io import cached_trace
from heedful.paths import data_root

ROOT = Path(__file__).resolve().parents[1]
CLIPS = ("bottles-hand.mp4", "one-by-one-person.mp4")


def _live(cmd: list[str], out: Path) -> dict:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    streams = json.loads((out / "streams.json").read_text())["streams"]
    frames = sum(s["frames"] for s in streams.values())
    summaries = {k: json.loads((out / k / "summary.json").read_text()) for k in streams}
    return {
        "command_wall_s": wall,  # Ray's start and the models' included
        "frames": frames,
        # each stream's own time from its first frame to its last: the wall per frame while streaming
        "ms_per_frame": {k: 1000 * s["wall_s"] / max(s["frames"], 1) for k, s in summaries.items()},
        "latency_ms_mean": {k: s.get("latency_ms_mean") for k, s in summaries.items()},
        "latency_ms_p95": {k: s.get("latency_ms_p95") for k, s in summaries.items()},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", default=",".join(CLIPS))
    ap.add_argument("--streams", type=int, default=4)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--budget", default="50%")
    args = ap.parse_args()
    root = data_root()
    if root is None:
        print("ray_overhead.py: the shared data folder is needed (set HEEDFUL_DATA)", file=sys.stderr)
        return 2
    clips = [c if Path(c).exists() else str(root / "clips" / c) for c in args.clips.split(",")]
    from heedful.scale import init
    from heedful.scale.sim import replay_on_ray

    traces = {
        Path(c).stem: cached_trace(default_cache(), c, "auto", "wholebody", None, 600, None, False)
        for c in clips
    }
    mixed = StreamMix(
        mix(traces, args.streams), traces, DEFAULT_PROFILE, float(args.budget.rstrip("%")) / 100
    )
    rt = init(num_cpus=os.cpu_count())
    t0 = time.perf_counter()
    here = mixed.replay("shared")
    in_process_s = time.perf_counter() - t0
    there, timing = replay_on_ray(mixed, "shared")
    rt.shutdown()
    frames = sum(len(s) for s in here)
    same = [[(f.index, f.started, f.pose_started) for f in s] for s in here] == [
        [(f.index, f.started, f.pose_started) for f in s] for s in there
    ]
    sim = {
        "streams": args.streams,
        "frames": frames,
        "same_decisions": same,
        "in_process_ms_per_frame": 1000 * in_process_s / frames,
        "ray_ms_per_frame": 1000 * timing["wall_s"] / frames,
    }
    heedful = shutil.which("heedful") or "heedful"
    live: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        common = [
            "--max-frames",
            str(args.frames),
            "--budget",
            args.budget,
            "--device-model",
            "shared",
            "--quiet",
        ]
        sources = [x for c in clips for x in ("--source", c)]
        out = Path(tmp) / "threads"
        live["threads"] = _live([heedful, "run", *sources, *common, "--out", str(out)], out)
        out = Path(tmp) / "ray"
        cmd = [
            heedful,
            "serve",
            *sources,
            "--max-frames",
            str(args.frames),
            "--budget",
            args.budget,
            "--out",
            str(out),
        ]
        live["ray"] = _live([*cmd, "--port", "8765"], out)
    result = {"simulated": sim, "live": live, "clips": [Path(c).stem for c in clips]}
    (ROOT / "docs" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "docs" / "results" / "ray_overhead.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
