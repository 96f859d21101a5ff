"""The benchmark's regression baseline (heedful.bench.baseline).

    python benchmarks/regression_baseline.py [--write] [--cache DIR]

Runs the baseline slice (the first frames of two shared clips, the main policies, a fixed cost
profile) and prints any metric that is worse than ``docs/results/baseline.json``; ``--write``
stores the fresh figures there instead (after a change that is meant to move them: say why in
the commit).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from heedful.bench.baseline import regressions, run_baseline
from heedful.io.sinks import write_json_atomic
from heedful.paths import data_root

BASELINE = Path(__file__).resolve().parents[1] / "docs" / "results" / "baseline.json"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="store the fresh figures as the baseline")
    ap.add_argument("--cache", type=Path, default=Path("out/baseline-traces"), help="trace cache folder")
    args = ap.parse_args(argv)
    root = data_root()
    if root is None:
        print("the shared data folder is missing: set HEEDFUL_DATA", file=sys.stderr)
        return 2
    fresh = run_baseline(root / "clips", args.cache, progress=True)
    if args.write:
        write_json_atomic(BASELINE, fresh)
        print(f"wrote {BASELINE}")
        return 0
    found = regressions(fresh, json.loads(BASELINE.read_text()))
    print("\n".join(found) if found else "no regression")
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(main())
