"""Two heedful variants side by side, from ``dev_split.py --json`` files (docs/results.md).

    python benchmarks/compare_variants.py --before heedful-information --after heedful \
        own=OUT_OWN.json 30fps=OUT_30.json ...

Each file holds dev_split's rows (clip -> policy -> row); ``LABEL=PATH`` names its rate (a label
given twice merges its files' rows: ``dev_split.py --stored`` reads a stored bench's). Prints,
in markdown, every (split, clip, rate, axis) cell with both variants' value, delta to the
baseline envelope and verdict, their compute, and the verdict counts per split and axis.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dev_split import AXES, DEV  # noqa: E402

from heedful.bench.frontier import verdict  # noqa: E402

LABELS = {"box_ap": "box AP", "box_ap_person": "person box AP", "pose_ap": "pose AP", "idf1": "IDF1"}


def _cell(row: dict[str, Any], axis: str) -> tuple[str, str | None]:
    r = row.get(axis)
    if not isinstance(r, dict) or r.get("delta") is None:
        return "-", None
    v = verdict(r)
    return f"{r['heedful']:.3f} ({r['delta']:+.3f}, {'**below**' if v == 'below' else v})", v


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", help="LABEL=dev_split.json")
    ap.add_argument("--before", required=True)
    ap.add_argument("--after", required=True)
    args = ap.parse_args(argv)
    print(f"| split | clip | rate | axis | {args.before} | {args.after} | compute ms/s |")
    print("|---|---|---|---|---|---|---|")
    counts: Counter[tuple[str, str, str, str]] = Counter()
    merged: dict[str, dict[str, dict[str, Any]]] = {}  # label -> clip -> policy -> row
    for spec in args.files:  # a label given twice: its files' rows merged (e.g. two benches)
        label, _, path = spec.partition("=")
        for clip, policies in json.loads(Path(path).read_text()).items():
            merged.setdefault(label, {}).setdefault(clip, {}).update(policies)
    for label, rows in merged.items():
        for clip, policies in rows.items():
            a, b = policies.get(args.before), policies.get(args.after)
            if a is None or b is None:
                continue
            split = "dev" if clip in DEV else "held-out"
            for axis in AXES:
                (ca, va), (cb, vb) = _cell(a, axis), _cell(b, axis)
                if va is None and vb is None:
                    continue
                for who, v in ((args.before, va), (args.after, vb)):
                    if v is not None:
                        counts[(split, axis, who, v)] += 1
                compute = f"{a['total_ms_per_s']:.0f} -> {b['total_ms_per_s']:.0f}"
                print(f"| {split} | {clip} | {label} | {LABELS[axis]} | {ca} | {cb} | {compute} |")
    print()
    print(f"| split | axis | {args.before}: above / on / below | {args.after}: above / on / below |")
    print("|---|---|---|---|")
    for split in ("dev", "held-out"):
        for axis in AXES:
            cells = [
                " / ".join(str(counts[(split, axis, who, v)]) for v in ("above", "on", "below"))
                for who in (args.before, args.after)
            ]
            if any(c != "0 / 0 / 0" for c in cells):
                print(f"| {split} | {LABELS[axis]} | {cells[0]} | {cells[1]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
