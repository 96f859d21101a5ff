"""The tables of docs/results.md, from the bench's results.json files.

    python benchmarks/results_tables.py docs/results/results.json docs/results/30fps/results.json [--curves]

Prints, in markdown: the frontier table of every clip at every rate (heedful's default against the
envelope of the simple schedules and against the clairvoyant frontier, at heedful's compute), a
count of the verdicts, and per clip the main policies' figures. Copy the output into
docs/results.md; every figure there comes from it. ``--curves`` also draws each clip's
``curve_<clip>.png`` again beside its results.json (heedful.bench.report.plot_curves), e.g. after
a change to the plot.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from typing import Any

from heedful.bench.frontier import AXES, envelope_at
from heedful.bench.report import FRONTIER_AXES, _f, plot_curves, yardstick_cells

MAIN = ("heedful", "heedful-paper", "parallel", "interval-3", "diff-0.02", "detect-when-lost", "oracle")


def _verdict(row: dict[str, Any]) -> str:
    delta, tol = row.get("delta"), row.get("tolerance")
    if delta is None:
        return "-"
    if tol is not None and abs(delta) <= tol:
        return "on"
    return "above" if delta > 0 else "below"


def _rate(results: dict[str, Any], path: Path) -> str:
    fps = {c["trace"].get("fps") for c in results["clips"].values()}
    return "30 FPS" if fps == {30.0} else "own rate" if fps == {None} else str(path)


def _violations(runs: list[tuple[Path, dict[str, Any]]]) -> list[str]:
    """Every (clip, rate, policy, axis) where a policy or sweep point is above the oracle frontier."""
    out = []
    for path, res in runs:
        for stem, clip in res["clips"].items():
            frontier = clip.get("curves", {}).get("oracle-frontier") or []
            points = [(n, m) for n, m in clip["policies"].items() if n != "always"]
            points += [
                (c["policy"], c)
                for f, cs in clip.get("curves", {}).items()
                if f != "oracle-frontier"
                for c in cs
            ]
            for key in AXES.values():
                front = [(c["total_ms_per_s"], c[key], 0.0) for c in frontier if c.get(key) is not None]
                for name, m in points:
                    if m.get(key) is None or not front:
                        continue
                    env = envelope_at(front, m["total_ms_per_s"])
                    if env is not None and m[key] > env[0] + 1e-9:
                        out.append(f"{stem} ({_rate(res, path)}) {name} {key} {m[key]:.4f} > {env[0]:.4f}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path)
    ap.add_argument("--curves", action="store_true", help="draw the curve plots again from the JSON")
    args = ap.parse_args()
    runs = [(p, json.loads(p.read_text())) for p in args.results]
    if args.curves:
        for path, res in runs:
            for stem, clip in res["clips"].items():
                if clip.get("curves"):
                    plot_curves(clip, path.parent / f"curve_{stem}.png", f"{stem}: accuracy against compute")
    print("| clip | rate | labels | axis | heedful | compute ms/s | envelope | delta | tolerance | verdict "
          "| oracle frontier | oracle gap |")  # fmt: skip
    print("|---|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|")
    verdicts: Counter[str] = Counter()
    for path, res in runs:
        rate = _rate(res, path)
        for stem, clip in res["clips"].items():
            for axis, label in FRONTIER_AXES:
                row = clip.get("frontier", {}).get(axis)
                if row is None:
                    continue
                v = _verdict(row)
                verdicts[(axis, v)] += 1
                print(
                    f"| {stem} | {rate} | {clip.get('labels')} | {label} | {_f(row['heedful'], 3)} | "
                    f"{_f(row['total_ms_per_s'], 0)} | {_f(row.get('envelope'), 3)} | {_f(row.get('delta'), 3)} | "
                    f"{_f(row.get('tolerance'), 3)} | {'**below**' if v == 'below' else v} | "
                    f"{_f(row.get('oracle_frontier'), 3)} | {_f(row.get('oracle_gap'), 3)} |"
                )
    print()
    for axis, label in FRONTIER_AXES:
        counts = {v: verdicts[(axis, v)] for v in ("above", "on", "below")}
        print(f"- {label}: above {counts['above']}, on {counts['on']}, below {counts['below']}")
    print(f"- oracle frontier below a policy or sweep point (beyond 1e-9): {_violations(runs)}")
    for path, res in runs:
        rate = _rate(res, path)
        for stem, clip in res["clips"].items():
            labelled = clip.get("labels") == "mot15"
            print(f"\n#### {stem}, {rate}\n")
            head = "| policy | total ms/s | box AP | box AP50 | pose AP | pose AP body |"
            if labelled:
                head += " box AP (labels) | MOTA | IDF1 | HOTA |"
            head += " box IoU (matched) | box miss |"
            print(head)
            print("|---" * (head.count("|") - 1) + "|")
            for name in MAIN:
                m = clip["policies"].get(name)
                if m is None:
                    continue
                cells = yardstick_cells(m, labelled)
                cells += [_f(m.get("stream_box_iou"), 3), _f(m.get("stream_box_miss_rate"), 3)]
                print(f"| {name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
