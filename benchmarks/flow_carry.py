"""Boxes carried by optical flow between detector runs, on the benchmark's clock (docs/tracking.md).

    python benchmarks/flow_carry.py [--out docs] [--max-frames 795]

Each clip's detector trace (YOLOX-Nano on every frame, no pose: the cached trace of
``heedful bench --pose none``) is replayed on the simulated clock (heedful.bench.run.bench_trace:
the shipped cost profile, one cost seed, the shared device) under each policy twice: with the
tracker carried by flow between detector runs (tracking/flow.py, heedful's default) and by its
motion model alone (``FlowParams(enabled=False)``). Figures per policy: detector runs, box AP
against the ``always`` trace (class mean, and the people alone), and on the labelled clips box AP
against the human labels, MOTA, IDF1, HOTA and identity switches (TrackEval, as the bench
scores them); the loop time the clock charged per second (the flow's share of it: 1 ms a box).

Clips: the two labelled ones (``pets09-walking`` is the development split, where the flow's
settings were chosen; ``tud-campus`` is held out) and three development clips without labels
(``bottles-hand``, ``seated-webcam``, ``street-cuts``: a hand and objects, a large seated person,
scene cuts), where the question is only whether carrying by flow costs box AP. The flow's own
time per box is measured on the labelled clips' first 200 frames (this machine). Writes
``<out>/flow_carry.json`` and ``<out>/flow_carry.md``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from heedful.bench import mot
from heedful.bench.command import default_cache
from heedful.bench.run import bench_trace
from heedful.bench.trace_io import cached_trace
from heedful.config import Config
from heedful.io.sources import open_source
from heedful.paths import data_root
from heedful.tracking.flow import FlowParams, box_flow

CLIPS = {  # file -> (labels, split)
    "pets09-walking.avi": ("PETS09-S2L1", "dev"),
    "tud-campus.mp4": ("TUD-Campus", "held-out"),
    "bottles-hand.mp4": (None, "dev"),
    "seated-webcam.mp4": (None, "dev"),
    "street-cuts.mp4": (None, "dev"),
}
POLICIES = ("always", "heedful", "interval-2", "interval-3", "interval-4", "interval-6")
KEYS = ("stream_ap", "stream_ap_person", "stream_ap_gt", "mota", "idf1", "hota", "loop_ms_per_s")


def flow_ms_per_box(root: Path, clip: str, seq: mot.MotSequence, frames: int = 200) -> float:
    """Median ms per box worked on of :func:`box_flow` on the labelled boxes of consecutive frames."""
    per_box = []
    with open_source(str(root / "clips" / clip)) as source:
        prev = None
        for k, frame in enumerate(source):
            if k >= frames:
                break
            if prev is not None and len(seq.frames[k - 1].xyxy):
                t0 = time.perf_counter()
                m = box_flow(prev, frame.image, seq.frames[k - 1].xyxy, FlowParams(), 1.0 / 30)
                if m.tried:
                    per_box.append((time.perf_counter() - t0) * 1000.0 / m.tried)
            prev = frame.image
    return float(np.median(per_box))


def one_clip(root: Path, cache: Path, clip: str, labels: str | None, max_frames: int) -> dict[str, Any]:
    trace = cached_trace(cache, root / "clips" / clip, "auto", "none", None, max_frames, None, False)
    seq = mot.load_mot_sequence(root / "gt" / "mot15" / labels) if labels else None
    out: dict[str, Any] = {"frames": len(trace)}
    for name, flow in (("flow", FlowParams()), ("motion model only", FlowParams(enabled=False))):
        result, _ = bench_trace(
            trace, POLICIES, sweeps={}, base=Config().replace(flow=flow), labels=seq, frontier=False
        )
        out[name] = {
            policy: {"detector_runs": m["runs"]["detector"], **{k: m.get(k) for k in KEYS}}
            | ({"idsw": m["tracking"]["idsw"]} if m.get("tracking") else {})
            for policy, m in result["policies"].items()
        }
        print(clip, name, {p: round(v["stream_ap"], 3) for p, v in out[name].items()}, flush=True)
    return out


def _cell(value: Any) -> str:
    return "-" if value is None else f"{value:.3f}"


def render(results: dict[str, Any]) -> str:
    rows = [
        "# Boxes carried by flow between detector runs",
        "",
        "Written by `python benchmarks/flow_carry.py` (its docstring says what is run); figures in",
        "`flow_carry.json`. Simulated clock, shipped cost profile, one seed, no pose module. Each cell:",
        "motion model only -> carried by flow. `pets09-walking` is where the flow's settings were",
        "chosen (development split), `tud-campus` is held out.",
        "",
        "| clip (split) | policy | detector runs | box AP | person box AP | box AP (labels) | MOTA | IDF1 | HOTA | ID switches | loop ms/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for clip, c in results["clips"].items():
        off, on = c["motion model only"], c["flow"]
        for policy in on:
            a, b = off[policy], on[policy]
            cells = [f"{a['detector_runs']} -> {b['detector_runs']}"]
            for key in ("stream_ap", "stream_ap_person", "stream_ap_gt", "mota", "idf1", "hota"):
                cells.append("-" if b.get(key) is None else f"{_cell(a.get(key))} -> {_cell(b.get(key))}")
            cells.append(f"{a['idsw']} -> {b['idsw']}" if "idsw" in b else "-")
            cells.append(f"{a['loop_ms_per_s']:.0f} -> {b['loop_ms_per_s']:.0f}")
            rows.append(f"| {clip} ({c['split']}) | {policy} | " + " | ".join(cells) + " |")
    rows += [
        "",
        "The flow's own time (median ms per box worked on, this machine): "
        + ", ".join(f"{clip} {ms:.2f}" for clip, ms in results["flow_ms_per_box"].items())
        + ".",
    ]
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs"))
    ap.add_argument("--max-frames", type=int, default=795)
    ap.add_argument("--cache", type=Path, default=None, help="trace cache (default: the bench's)")
    args = ap.parse_args()
    root = data_root()
    if root is None:
        raise SystemExit(
            "flow_carry: ../shared/data not found (HEEDFUL_DATA or the shared folder beside the repo)"
        )
    warnings.filterwarnings("ignore", category=FutureWarning)
    cache = args.cache or default_cache()
    results: dict[str, Any] = {
        "machine": {"python": platform.python_version()},
        "clips": {},
        "flow_ms_per_box": {},
    }
    for clip, (labels, split) in CLIPS.items():
        results["clips"][Path(clip).stem] = {
            "split": split,
            **one_clip(root, cache, clip, labels, args.max_frames),
        }
        if labels:
            seq = mot.load_mot_sequence(root / "gt" / "mot15" / labels)
            results["flow_ms_per_box"][Path(clip).stem] = flow_ms_per_box(root, clip, seq)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "flow_carry.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "flow_carry.md").write_text(render(results))


if __name__ == "__main__":
    main()
