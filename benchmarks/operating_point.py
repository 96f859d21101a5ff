"""heedful's default against candidate operating points, each against the baselines' envelope.

    python benchmarks/operating_point.py [--candidate NAME=JSON ...] [--seeds 1] [--out docs] [--max-frames 600]
        [--split dev|held-out] [--loops 0,frame] [--stem operating_point] [--fps 30 --reference FILE]

Replays each shared clip's trace (as ``benchmarks/hold.py`` does: the shipped cost profile, one
seed, the trace's poses, the modules side by side) under heedful's default and under each
candidate (``NAME=JSON``: a partial config, e.g. ``pose-worth-0.6={"worth": {"pose": 0.6}}``), in
both loops (``--loops``): frames published as soon as decided (hold 0) and held up to a frame
period for the runs expected to land within it (``--hold-ms frame``); ``--seeds N`` > 1 replays
each under N cost-jitter seeds and reports the mean with its 95 % interval (the envelope stays the
reference's one seed). Each figure is put against
the upper envelope of the baselines at the policy's own compute, in that loop, read from
``docs/hold_frame.json`` (written by ``benchmarks/hold.py --hold-ms frame``: rerun it first when
the baselines or the loop changed). Splits as docs/results.md declares them: a candidate is chosen
on the development clips and the others are reported as out of sample. Writes
``<out>/<stem>.json`` and ``.md`` (``--stem``, default ``operating_point``); a ``--split`` run keeps
the other split's cells the file holds when it writes, so both splits may run at once. ``--fps F`` re-times
the clips to F frames per second, against a ``--reference`` written at that rate
(``benchmarks/hold.py --hold-ms 0 --fps F`` writes ``docs/hold_0ms_<F>fps.json``).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Any

from hold import AXES, CLIPS, envelope_of, in_clip_order

from heedful.bench import mot
from heedful.bench.command import default_cache
from heedful.bench.run import bench_trace
from heedful.bench.trace_io import cached_trace
from heedful.config import Config, config_from_data
from heedful.paths import data_root
from heedful.timebase import HOLD_FRAME

LOOPS = {"hold 0 ms": 0.0, "hold a frame": HOLD_FRAME}  # hold_frame.json's labels -> hold_s
REFERENCE = Path(__file__).resolve().parents[1] / "docs" / "hold_frame.json"


def _candidate(text: str) -> tuple[str, dict[str, Any]]:
    name, sep, body = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"--candidate must be NAME=JSON, got {text!r}")
    try:
        return name, json.loads(body)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"--candidate {name}: not JSON ({err})") from err


def _against(figures: dict[str, Any], baselines: dict[str, Any]) -> dict[str, Any]:
    """Each axis: (figure, its difference from the envelope at the policy's compute, its 95 %
    interval over seeds or None)."""
    x = figures["total_ms_per_s"]
    ci = figures.get("ci95") or {}
    out: dict[str, Any] = {
        "total_ms_per_s": x,
        "detector_runs": figures["runs"]["detector"],
        # the modules' compute after the first 3 s: what a budget is held to (docs/budget.md)
        "settled_ms_per_s": figures.get("compute_ms_per_s_settled"),
    }
    for axis, key in AXES.items():
        y = figures.get(key)
        env = envelope_of(baselines, key, x) if y is not None else None
        out[axis] = None if env is None else (y, y - env, ci.get(key))
    return out


def one_clip(
    root: Path,
    cache: Path,
    clip: str,
    configs: dict[str, Config],
    reference: dict[str, Any],
    frames: int,
    seeds: int = 1,
    loops: tuple[str, ...] = tuple(LOOPS),
    fps: float | None = None,
) -> dict[str, Any]:
    labels, _ = CLIPS[clip]
    trace = cached_trace(cache, root / "clips" / clip, "auto", "wholebody", fps, frames, None, False)
    seq = mot.load_mot_sequence(root / "gt" / "mot15" / labels) if labels else None
    out: dict[str, Any] = {}
    for loop in loops:
        hold = LOOPS[loop]
        for name, config in configs.items():
            result, _ = bench_trace(
                trace, ["heedful"], sweeps={}, base=config, device="separate", labels=seq, frontier=False,
                hold_s=hold, seeds=seeds,
            )  # fmt: skip
            out.setdefault(loop, {})[name] = _against(result["policies"]["heedful"], reference[loop])
        print(clip, loop, {n: out[loop][n].get("pose AP") for n in configs}, flush=True)
    return out


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    y, d, *ci = value
    spread = f" ± {ci[0]:.3f}" if ci and ci[0] is not None else ""
    return f"{y:.3f}{spread} ({d:+.3f})"


def render(results: dict[str, Any]) -> str:
    names = results["candidates"]
    rows = [
        "# heedful's default against candidate operating points",
        "",
        "Written by `python benchmarks/operating_point.py` (its docstring says what is run); figures in",
        "the JSON beside it. Each cell: the figure (its difference from the baselines' envelope at the",
        "policy's own compute, in the same loop; positive: above); the compute rows give that compute",
        "(module and loop ms/s). Simulated clock, the trace's poses, the modules side by side;",
        f"{results.get('seeds', 1)} cost-jitter seed(s) a replay (more than one: the mean ± its 95 % interval;",
        "the envelope is the reference's one seed).",
        *([f"Clips re-timed to {results['fps']:g} frames per second."] if results.get("fps") else []),
        "Candidates: " + "; ".join(f"`{n}` = `{json.dumps(c)}`" for n, c in names.items()) + ".",
        "",
        "| clip (split) | loop | axis | " + " | ".join(["default", *names]) + " |",
        "|---|---|---|" + "---|" * (len(names) + 1),
    ]
    for clip, c in results["clips"].items():
        for loop in (k for k in LOOPS if k in c):
            policies = c[loop]
            rows.append(
                f"| {clip} ({c['split']}) | {loop} | compute ms/s | "
                + " | ".join(f"{policies[n]['total_ms_per_s']:.0f}" for n in policies)
                + " |"
            )
            if all(policies[n].get("settled_ms_per_s") is not None for n in policies):
                rows.append(
                    f"| {clip} ({c['split']}) | {loop} | modules ms/s after 3 s | "
                    + " | ".join(f"{policies[n]['settled_ms_per_s']:.0f}" for n in policies)
                    + " |"
                )
            for axis in AXES:
                if all(policies[n][axis] is None for n in policies):
                    continue
                cells = [_cell(policies[n][axis]) for n in policies]
                rows.append(f"| {clip} ({c['split']}) | {loop} | {axis} | " + " | ".join(cells) + " |")
    rows += ["", "Cells below the envelope and their summed shortfall, per split and loop:", ""]
    rows += [
        "| split | loop | " + " | ".join(["default", *names]) + " |",
        "|---|---|" + "---|" * (len(names) + 1),
    ]
    for split in ("dev", "held-out"):
        for loop in LOOPS:
            if not any(c["split"] == split and loop in c for c in results["clips"].values()):
                continue  # not replayed
            cells = []
            for n in ["default", *names]:
                below = [
                    d
                    for c in results["clips"].values()
                    if c["split"] == split and loop in c
                    for axis in AXES
                    if c[loop][n][axis] is not None and (d := c[loop][n][axis][1]) < 0
                ]
                cells.append(f"{len(below)}, {sum(below):+.3f}")
            rows.append(f"| {split} | {loop} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def _kept(previous: Path, results: dict[str, Any]) -> dict[str, Any]:
    """The clips of an earlier ``<stem>.json`` when it holds the same candidates, seeds and rate."""
    if not previous.exists():
        return {}
    old = json.loads(previous.read_text())
    same = (old.get("candidates"), old.get("seeds"), old.get("fps"))
    return old["clips"] if same == (results["candidates"], results["seeds"], results["fps"]) else {}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--candidate", action="append", type=_candidate, default=[], help="NAME=JSON config")
    ap.add_argument(
        "--seeds", type=int, default=1, help="cost-jitter seeds per replay (mean, 95 %% interval)"
    )
    ap.add_argument("--out", type=Path, default=Path("docs"))
    ap.add_argument("--max-frames", type=int, default=600)
    ap.add_argument("--cache", type=Path, default=None, help="trace cache (default: the bench's)")
    ap.add_argument(
        "--split", choices=("dev", "held-out"), default=None, help="only that split's clips (default: all)"
    )
    ap.add_argument(
        "--loops",
        default="0,frame",
        help="the loops to replay: 0 (published at once), frame (held a frame), or both; a loop left "
        "out keeps its cells (of the loops and the split not replayed) from <out>/<stem>.json when that holds "
        "the same candidates and seeds",
    )
    ap.add_argument(
        "--stem", default="operating_point", help="the written files' name (default operating_point)"
    )
    ap.add_argument("--fps", type=float, default=None, help="re-time the clips to F frames per second")
    ap.add_argument(
        "--reference",
        type=Path,
        default=REFERENCE,
        help="the baselines' figures (default docs/hold_frame.json)",
    )
    args = ap.parse_args()
    labels = {"0": "hold 0 ms", "frame": "hold a frame"}
    if not args.loops or any(k not in labels for k in args.loops.split(",")):
        raise SystemExit(f"operating_point: --loops must be 0, frame or 0,frame, got {args.loops!r}")
    loops = tuple(labels[k] for k in args.loops.split(","))
    root = data_root()
    if root is None:
        raise SystemExit(
            "operating_point: ../shared/data not found (HEEDFUL_DATA or the shared folder beside the repo)"
        )
    if not args.reference.exists():
        raise SystemExit(
            f"operating_point: {args.reference} is missing: run python benchmarks/hold.py --hold-ms frame"
            + (f" --fps {args.fps:g}" if args.fps else "")
        )
    warnings.filterwarnings("ignore", category=FutureWarning)
    data = json.loads(args.reference.read_text())
    if data.get("fps") != args.fps:
        raise SystemExit(
            f"operating_point: {args.reference} holds the baselines at fps {data.get('fps')}, not {args.fps}"
        )
    reference = data["clips"]
    missing = [lp for lp in loops if any(lp not in c for c in reference.values())]
    if missing:
        raise SystemExit(f"operating_point: {args.reference} has no {missing[0]!r} loop: choose --loops")
    configs = {"default": Config(), **{n: config_from_data(c) for n, c in args.candidate}}
    results: dict[str, Any] = {
        "candidates": dict(args.candidate),
        "seeds": args.seeds,
        "fps": args.fps,
        "clips": {},
    }
    previous = args.out / f"{args.stem}.json"
    partial = len(loops) < len(LOOPS) or args.split is not None
    kept = _kept(previous, results) if partial else {}
    for clip, (_, split) in CLIPS.items():
        if args.split is not None and split != args.split:
            continue
        stem = Path(clip).stem
        fresh = one_clip(
            root,
            args.cache or default_cache(),
            clip,
            configs,
            reference[stem],
            args.max_frames,
            args.seeds,
            loops,
            args.fps,
        )
        other = {k: v for k, v in kept.get(stem, {}).items() if k in LOOPS and k not in loops}
        results["clips"][stem] = {"split": split, **other, **fresh}
        if args.split is not None:  # the other split's cells, as the file holds them now: a run
            # of the other split at the same time writes them there too
            others = {c: v for c, v in _kept(previous, results).items() if v.get("split") != args.split}
            results["clips"] = in_clip_order({**others, **results["clips"]})
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / f"{args.stem}.json").write_text(json.dumps(results, indent=1) + "\n")
        (args.out / f"{args.stem}.md").write_text(render(results))


if __name__ == "__main__":
    main()
