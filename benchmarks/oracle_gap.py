"""heedful's default against the clairvoyant oracle frontier: the compute it needs for its accuracy.

    python benchmarks/oracle_gap.py [--clips one-by-one-person.mp4,...] [--out docs] [--max-frames 600]

Replays each clip's trace (as ``benchmarks/hold.py`` does: the shipped cost profile, one seed, the
trace's poses, the modules side by side, frames published as soon as decided) under heedful's
default and the bench's sweeps, and searches the oracle frontier (``heedful.bench.oracle``: the
best schedule at each compute, knowing the future). For box AP, person box AP and pose AP, the
gap is heedful's compute over the oracle's at heedful's accuracy (the frontier joined by lines
from (0, 0); 1.0: on the frontier). Issue 15 aims at 1.3x on the one- and two-person clips.
Each clip's figures are merged into ``<out>/oracle_gap.json`` (a run on other clips keeps them)
and the table ``<out>/oracle_gap.md`` is written from it.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Any

from hold import CLIPS, in_clip_order

from heedful.bench.command import default_cache
from heedful.bench.frontier import compute_to_reach
from heedful.bench.run import bench_trace
from heedful.bench.trace_io import cached_trace
from heedful.config import Config
from heedful.paths import data_root

KEYS = {"box AP": "stream_ap", "person box AP": "stream_ap_person", "pose AP": "stream_pose_ap"}
ONE_OR_TWO = ("one-by-one-person.mp4", "carphone-seated.mp4", "seated-webcam.mp4", "bottles-hand.mp4")


def one_clip(root: Path, cache: Path, clip: str, frames: int) -> dict[str, Any]:
    trace = cached_trace(cache, root / "clips" / clip, "auto", "wholebody", None, frames, None, False)
    result, _ = bench_trace(trace, ["heedful"], base=Config(), device="separate", hold_s=0.0, workers=2)
    heedful, curve = result["policies"]["heedful"], result["curves"].get("oracle-frontier", [])
    x = heedful["total_ms_per_s"]
    out: dict[str, Any] = {"split": CLIPS[clip][1], "heedful_ms_per_s": x, "oracle_points": len(curve)}
    for axis, key in KEYS.items():
        y = heedful.get(key)
        points = [(p["total_ms_per_s"], p[key], 0.0) for p in curve if p.get(key) is not None]
        need = compute_to_reach(points, y) if y is not None else None
        out[axis] = (
            None
            if need is None
            else {"heedful": y, "oracle_ms_per_s": need, "gap": x / need if need else None}
        )
    return out


def render(clips: dict[str, Any]) -> str:
    rows = [
        "# heedful's default against the oracle frontier",
        "",
        "Written by `python benchmarks/oracle_gap.py` (its docstring says what is run); figures in the JSON",
        "beside it. Own rate, no hold, one seed, the trace's poses. Each cell: heedful's figure, the oracle's",
        "compute for it (ms/s) and heedful's compute over that (the gap; 1.0: on the frontier).",
        "",
        "| clip (split) | heedful ms/s | box AP | person box AP | pose AP |",
        "|---|---|---|---|---|",
    ]
    for clip, c in clips.items():
        cells = [
            "-"
            if c[a] is None
            else f"{c[a]['heedful']:.3f}: {c[a]['oracle_ms_per_s']:.0f} ms/s, {c[a]['gap']:.2f}x"
            for a in KEYS
        ]
        rows.append(f"| {clip} ({c['split']}) | {c['heedful_ms_per_s']:.0f} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", default=",".join(ONE_OR_TWO), help="comma-separated clip files")
    ap.add_argument("--out", type=Path, default=Path("docs"))
    ap.add_argument("--max-frames", type=int, default=600)
    ap.add_argument("--cache", type=Path, default=None, help="trace cache (default: the bench's)")
    args = ap.parse_args()
    root = data_root()
    if root is None:
        raise SystemExit(
            "oracle_gap: ../shared/data not found (HEEDFUL_DATA or the shared folder beside the repo)"
        )
    unknown = [c for c in args.clips.split(",") if c not in CLIPS]
    if unknown:
        raise SystemExit(f"oracle_gap: unknown clip {unknown[0]!r}; clips: {', '.join(CLIPS)}")
    warnings.filterwarnings("ignore", category=FutureWarning)
    path = args.out / "oracle_gap.json"
    for clip in args.clips.split(","):
        fresh = one_clip(root, args.cache or default_cache(), clip, args.max_frames)
        clips = json.loads(path.read_text())["clips"] if path.exists() else {}
        clips = in_clip_order({**clips, Path(clip).stem: fresh})
        args.out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"clips": clips}, indent=1) + "\n")
        (args.out / "oracle_gap.md").write_text(render(clips))
        print(clip, {a: fresh[a] and round(fresh[a]["gap"] or 0, 2) for a in KEYS}, flush=True)


if __name__ == "__main__":
    main()
