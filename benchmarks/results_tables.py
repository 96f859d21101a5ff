"""The tables of docs/results.md, from the bench's results.json files.

    python benchmarks/results_tables.py docs/results/results.json docs/results/30fps/results.json [--curves]

Prints, in markdown: the frontier table of every clip at every rate (heedful's default against the
envelope of the simple schedules and against the clairvoyant frontier, at heedful's compute), a
count of the verdicts, the scheduler issue's targets (budget tracking once settled, the worth
sweep's monotonicity, heedful's compute over the oracle's at equal accuracy, the labelled clips'
MOTA and IDF1 against ``always``), and per clip the main policies' figures. Copy the output into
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

from heedful.bench.frontier import AXES, compute_to_reach, envelope_at, sweep_drops, verdict
from heedful.bench.report import FRONTIER_AXES, _f, plot_curves, yardstick_cells

MAIN = ("heedful", "heedful-paper", "parallel", "interval-3", "diff-0.02", "detect-when-lost", "oracle")


def _rate(results: dict[str, Any], path: Path) -> str:
    fps = {c["trace"].get("fps") for c in results["clips"].values()}
    return "30 FPS" if fps == {30.0} else "own rate" if fps == {None} else str(path)


def _violations(runs: list[tuple[Path, dict[str, Any]]]) -> list[str]:
    """Every (clip, rate, policy, axis) where a schedule (a policy or sweep point) is above the oracle
    frontier. The offline references (``always`` and the tracker yardsticks such as ``always-bytetrack``:
    detections fused on their own frame, with no streaming delay) are not schedules: left out."""
    from heedful.bench.run import OFFLINE

    out = []
    for path, res in runs:
        for stem, clip in res["clips"].items():
            frontier = clip.get("curves", {}).get("oracle-frontier") or []
            points = [(n, m) for n, m in clip["policies"].items() if n not in OFFLINE]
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


BUDGETS = (25, 50, 75)  # heedful-budget-P: P % of the device, judged on the settled compute


def _sweep_point(clip: dict[str, Any], name: str) -> dict[str, Any] | None:
    for family in clip.get("curves", {}).values():
        for point in family:
            if point.get("policy") == name:
                return point
    return clip["policies"].get(name)


def _targets(runs: list[tuple[Path, dict[str, Any]]]) -> None:
    """The scheduler issue's targets, per clip and rate: the budget points' settled compute
    against their targets, the worth sweep's monotonicity, the compute the oracle needs for
    heedful's accuracy, and on the labelled clips MOTA / IDF1 against ``always``."""
    print("\n| clip | rate | budget 25 / 50 / 75 %: settled ms/s (error; a budget above ``always``'s compute against it) | sweep drops beyond tolerance "
          "| heedful / oracle compute at heedful's box AP, pose AP | detector frames | MOTA, IDF1 (always) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for path, res in runs:
        rate = _rate(res, path)
        for stem, clip in res["clips"].items():
            cells = []
            # no schedule can start more than every module on every frame (``always``'s compute):
            # a budget above it is judged against it (city-empty at 75 %: a detector on every
            # frame is 529 ms/s, and no person to pose)
            cap = clip["policies"].get("always", {}).get("compute_ms_per_s")
            for share in BUDGETS:
                m = _sweep_point(clip, f"heedful-budget-{share}")
                got = None if m is None else m.get("compute_ms_per_s_settled")
                target = 10.0 * share
                capped = cap is not None and cap < target
                target = min(target, cap) if capped else target
                note = f", of a cap of {target:.0f}" if capped else ""
                cells.append("-" if got is None else f"{got:.0f} ({100 * (got / target - 1):+.0f} %{note})")
            drops = sweep_drops(clip.get("curves", {}).get("heedful", []))
            h = clip["policies"]["heedful"]
            ratios = []
            oracle = clip.get("curves", {}).get("oracle-frontier", [])
            for key in ("stream_ap", "stream_pose_ap"):
                need = None
                if h.get(key) is not None:
                    points = [(c["total_ms_per_s"], c[key], 0.0) for c in oracle if c.get(key) is not None]
                    need = compute_to_reach(points, h[key])
                ratios.append("-" if need is None or need <= 0 else f"{h['total_ms_per_s'] / need:.2f}x")
            runs_ = h.get("runs", {}).get("detector")
            det = "-" if runs_ is None else f"{runs_:.0f} / {clip['frames']}"
            always = clip["policies"].get("always", {})
            mot = "-"
            if h.get("mota") is not None:
                mot = (
                    f"{h['mota']:.3f}, {h['idf1']:.3f} ({always.get('mota', float('nan')):.3f}, "
                    f"{always.get('idf1', float('nan')):.3f})"
                )
            print(
                f"| {stem} | {rate} | {' / '.join(cells)} | {'; '.join(drops) or 'none'} | "
                f"{', '.join(ratios)} | {det} | {mot} |"
            )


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
                v = verdict(row)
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
    _targets(runs)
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
