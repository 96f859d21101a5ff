"""Each frame held for the runs it started (``--hold-ms``) against the asynchronous loop, on every
shared clip and the benchmark's yardstick (docs/streaming.md, "Holding a frame").

    python benchmarks/hold.py [--hold-ms 30] [--out docs] [--max-frames 600] [--fps 30]

Each clip's trace (``heedful bench``'s: YOLOX-Nano and MediaPipe Holistic on every frame, its
first 600 frames) is replayed on the simulated clock (heedful.bench.run.bench_trace: the shipped
cost profile, 21 ms a detection and 76 ms a pose crop; one seed; the trace's poses; the modules
side by side, ``--device-model separate``, as ``heedful run`` runs them by default) under each
policy twice: the loop publishing a frame as soon as it is decided (hold 0) and
each frame held up to ``--hold-ms`` for the runs it started (30 ms holds a detection, not a pose
crop). Figures per policy: box AP, person box AP and keypoint AP against the ``always`` trace,
compute (ms of module time per second), how long a frame waited for its own runs (mean and 95th
percentile: what the hold adds to its latency), the mean age of the boxes in use (since the frame
of the detection they come from), and on the labelled clips (PETS09-S2L1, TUD-Campus) MOTA and
IDF1 against the human labels. A second table puts heedful against the upper envelope of the baselines at its own
compute (``heedful.bench.frontier.envelope_at`` on ``total_ms_per_s``: the Pareto points of
``parallel`` and the bench's baseline sweeps, ``interval-N``, ``diff-T``, ``detect-when-lost-*``,
joined by lines from (0, 0)) in each loop, each loop's baselines replayed in that loop; one seed,
so no tolerance. Replayed in two worker processes (the figures do not depend on it). Splits as
docs/results.md declares them. ``--fps F`` re-times each clip to F frames per second (the bench's
second rate; its own trace); ``--hold-ms 0`` replays the one loop. Writes ``<out>/hold_<H>ms.json``
and ``.md`` (``hold_frame`` for ``--hold-ms frame``; ``_<F>fps`` appended under ``--fps``).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from heedful.bench import mot
from heedful.bench.command import default_cache
from heedful.bench.frontier import BASELINE_FAMILIES, envelope_at
from heedful.bench.run import SWEEPS, bench_trace
from heedful.bench.trace_io import cached_trace
from heedful.paths import data_root
from heedful.timebase import HOLD_FRAME

CLIPS = {  # file -> (labels, split)
    "pets09-walking.avi": ("PETS09-S2L1", "dev"),
    "bottles-hand.mp4": (None, "dev"),
    "seated-webcam.mp4": (None, "dev"),
    "street-cuts.mp4": (None, "dev"),
    "one-by-one-person.mp4": (None, "held-out"),
    "carphone-seated.mp4": (None, "held-out"),
    "city-empty.mpg": (None, "held-out"),
    "tud-campus.mp4": ("TUD-Campus", "held-out"),
}
POLICIES = ("heedful", "interval-2", "interval-3", "diff-0.02", "detect-when-lost")
KEYS = (
    "stream_ap", "stream_ap_person", "stream_pose_ap", "compute_ms_per_s", "hold_wait_ms_mean",
    "hold_wait_ms_p95", "staleness_ms_mean", "total_ms_per_s", "mota", "idf1",
)  # fmt: skip
# the baselines' sweeps (the bench's, heedful.bench.run.SWEEPS) and parallel: the envelope heedful is put against
ENVELOPE = ("parallel", *(q for family in BASELINE_FAMILIES for q in SWEEPS[family]))
AXES = {
    "box AP": "stream_ap",
    "person box AP": "stream_ap_person",
    "pose AP": "stream_pose_ap",
    "IDF1": "idf1",
}


def one_clip(
    root: Path,
    cache: Path,
    clip: str,
    labels: str | None,
    hold_ms: float,
    frames: int,
    fps: float | None = None,
) -> dict[str, Any]:
    trace = cached_trace(cache, root / "clips" / clip, "auto", "wholebody", fps, frames, None, False)
    seq = mot.load_mot_sequence(root / "gt" / "mot15" / labels) if labels else None
    out: dict[str, Any] = {"frames": len(trace)}
    for hold in (0.0, hold_ms) if hold_ms else (0.0,):
        names = (*POLICIES, *(q for q in ENVELOPE if q not in POLICIES))
        result, _ = bench_trace(
            trace,
            names,
            sweeps={},
            device="separate",
            labels=seq,
            frontier=False,
            hold_s=hold / 1000.0,
            workers=2,
        )
        out[_label(hold)] = {
            policy: {"detector_runs": m["runs"]["detector"], **{k: m.get(k) for k in KEYS}}
            for policy, m in result["policies"].items()
        }
        print(
            clip,
            hold,
            {p: round(v["stream_ap"] or 0, 3) for p, v in out[_label(hold)].items()},
            flush=True,
        )
    return out


def _cell(a: Any, b: Any, digits: int = 3) -> str:
    if a is None or b is None:
        return "-"
    return f"{a:.{digits}f}" if a is b else f"{a:.{digits}f} -> {b:.{digits}f}"


def render(results: dict[str, Any]) -> str:
    h = float("inf") if results["hold_ms"] == HOLD_FRAME else float(results["hold_ms"])
    held = _label(h)
    how = f"{h:g} ms" if np.isfinite(h) else "up to a frame period (the runs expected to land within it)"
    rows = [
        f"# Frames held {how} for their own runs, against the asynchronous loop",
        "",
        "Written by `python benchmarks/hold.py` (its docstring says what is run); figures in the JSON beside it.",
        "Simulated clock, 21 ms a detection, 76 ms a pose crop, one seed, the trace's poses, the modules",
        f"side by side. Each cell: no hold -> held {how}."
        if h
        else "side by side. Frames not held (one loop).",
        *([f"Clips re-timed to {results['fps']:g} frames per second."] if results.get("fps") else []),
        "",
        "| clip (split) | policy | detector runs | box AP | person box AP | pose AP | compute ms/s | wait ms, mean / p95 | box age ms | MOTA | IDF1 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for clip, c in results["clips"].items():
        a_all, b_all = c["hold 0 ms"], c[held]
        for policy in POLICIES:
            a, b = a_all[policy], b_all[policy]
            cells = [f"{a['detector_runs']}" if a is b else f"{a['detector_runs']} -> {b['detector_runs']}"]
            cells += [_cell(a.get(k), b.get(k)) for k in ("stream_ap", "stream_ap_person", "stream_pose_ap")]
            cells.append(_cell(a.get("compute_ms_per_s"), b.get("compute_ms_per_s"), 0))
            cells.append(f"{b['hold_wait_ms_mean']:.0f} / {b['hold_wait_ms_p95']:.0f}")
            cells.append(_cell(a["staleness_ms_mean"]["detector"], b["staleness_ms_mean"]["detector"], 0))
            cells += [_cell(a.get(k), b.get(k)) for k in ("mota", "idf1")]
            rows.append(f"| {clip} ({c['split']}) | {policy} | " + " | ".join(cells) + " |")
    rows += [
        "",
        "Heedful against the baselines' envelope at its own compute (module and loop ms/s), each loop's",
        "baselines in that loop: heedful's figure / the envelope's there (their difference; positive: above).",
        "",
        "| clip (split) | axis | no hold | held |" if h else "| clip (split) | axis | no hold |",
        "|---|---|---|---|" if h else "|---|---|---|",
    ]
    for clip, c in results["clips"].items():
        for axis, key in AXES.items():
            cells = [_against_envelope(c[loop], key) for loop in dict.fromkeys(("hold 0 ms", held))]
            if any(cell != "-" for cell in cells):
                rows.append(f"| {clip} ({c['split']}) | {axis} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def _label(hold: float) -> str:
    return f"hold {hold:g} ms" if np.isfinite(hold) else "hold a frame"


def in_clip_order(clips: dict[str, Any]) -> dict[str, Any]:
    """``clips`` (by clip stem) in :data:`CLIPS`'s order, any other after them."""
    order = [Path(c).stem for c in CLIPS]
    return {c: clips[c] for c in sorted(clips, key=lambda c: order.index(c) if c in order else len(order))}


def envelope_of(baselines: dict[str, Any], key: str, x: float | None) -> float | None:
    """The upper envelope of the ENVELOPE policies among ``baselines`` (figures by name) on
    ``key`` at compute ``x`` (total ms/s); None where there is nothing to read."""
    points = [
        (m["total_ms_per_s"], m[key], 0.0)
        for name, m in baselines.items()
        if name in ENVELOPE and m.get(key) is not None and m.get("total_ms_per_s") is not None
    ]
    env = envelope_at(points, x) if points and x is not None else None
    return None if env is None else env[0]


def _against_envelope(policies: dict[str, Any], key: str) -> str:
    x, y = policies["heedful"].get("total_ms_per_s"), policies["heedful"].get(key)
    env = envelope_of(policies, key, x) if y is not None else None
    return "-" if env is None else f"{y:.3f} / {env:.3f} ({y - env:+.3f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs"))
    ap.add_argument("--hold-ms", default="30", help="ms, or 'frame' (heedful run --hold-ms)")
    ap.add_argument("--max-frames", type=int, default=600)
    ap.add_argument("--cache", type=Path, default=None, help="trace cache (default: the bench's)")
    ap.add_argument("--fps", type=float, default=None, help="re-time the clips to F frames per second")
    args = ap.parse_args()
    root = data_root()
    if root is None:
        raise SystemExit("hold: ../shared/data not found (HEEDFUL_DATA or the shared folder beside the repo)")
    warnings.filterwarnings("ignore", category=FutureWarning)
    cache = args.cache or default_cache()
    hold = float("inf") if args.hold_ms == HOLD_FRAME else float(args.hold_ms)
    results: dict[str, Any] = {
        "hold_ms": args.hold_ms if hold == float("inf") else hold,
        "fps": args.fps,
        "clips": {},
    }
    for clip, (labels, split) in CLIPS.items():
        results["clips"][Path(clip).stem] = {
            "split": split,
            **one_clip(root, cache, clip, labels, hold, args.max_frames, args.fps),
        }
        args.out.mkdir(parents=True, exist_ok=True)
        stem = f"hold_{hold:g}ms" if np.isfinite(hold) else "hold_frame"
        stem += f"_{args.fps:g}fps" if args.fps else ""
        (args.out / f"{stem}.json").write_text(json.dumps(results, indent=1) + "\n")
        (args.out / f"{stem}.md").write_text(render(results))


if __name__ == "__main__":
    main()
