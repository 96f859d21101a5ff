"""heedful variants against the baselines already benchmarked, on the development split.

Scheduler work changes heedful's decisions only: the baselines' sweep points (and the oracle
frontier) of a full ``heedful bench`` run stay valid. This script replays only the given heedful
variants on the clips of such a run, with that run's settings (trace, rate, cost profile, seeds,
labels, real pose outputs), and prints each variant's frontier row against the stored baselines,
so that a change can be judged on the development split in minutes instead of a full bench.

    python benchmarks/dev_split.py docs/results/results.json --policies heedful,heedful@8 \
        [--clips pets09-walking,...] [--split dev|held-out|all] [--json OUT.json]

The development split is the one docs/results.md declares (:data:`DEV`); a figure on any other
clip is out of sample and is read only once a change is settled.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path
from typing import Any

from heedful.bench.command import _pose_factory, default_cache
from heedful.bench.crop_poses import cache_path
from heedful.bench.frontier import frontier_row, sweep_drops, verdict
from heedful.bench.mot import load_mot_sequence
from heedful.bench.pool import default_workers
from heedful.bench.run import bench_trace
from heedful.bench.trace_io import cached_trace

DEV = ("pets09-walking", "bottles-hand", "seated-webcam", "street-cuts")
AXES = {
    "box_ap": "stream_ap",
    "box_ap_person": "stream_ap_person",
    "pose_ap": "stream_pose_ap",
    "idf1": "idf1",
}


def _clips(results: dict[str, Any], split: str, names: str | None) -> list[str]:
    if names:
        wanted = names.split(",")
        missing = [c for c in wanted if c not in results["clips"]]
        if missing:
            raise SystemExit(f"clips not in the results: {missing} (have {sorted(results['clips'])})")
        return wanted
    have = list(results["clips"])
    if split == "dev":
        return [c for c in have if c in DEV]
    if split == "held-out":
        return [c for c in have if c not in DEV]
    return have


def run_clip(
    stem: str, stored: dict[str, Any], policies: list[str], cache: Path, workers: int, max_frames: int | None
) -> dict[str, Any]:
    meta = stored["trace"]
    src = meta["clip"]["path"]
    fps = meta.get("fps")
    trace = cached_trace(cache, src, "auto", "wholebody", fps, max_frames, None, False)
    if len(trace) != stored["frames"]:
        raise SystemExit(f"{stem}: traced {len(trace)} frames, the stored run has {stored['frames']}")
    labels = None
    if stored.get("labels_source"):
        labels = load_mot_sequence(stored["labels_source"]["folder"])
    costs = None if stored["costs"].get("default") else stored["costs"]
    factory = _pose_factory("wholebody") if stored.get("pose_outputs") == "model" else None
    clip, _ = bench_trace(
        trace, policies, sweeps={}, costs=costs, seeds=stored["seeds"], labels=labels, pose_factory=factory,
        pose_cache=cache_path(cache, trace, "wholebody") if factory is not None else None, frontier=False,
        workers=workers,
    )  # fmt: skip
    merged = copy.deepcopy(stored)
    merged["policies"].update(clip["policies"])
    return stored_rows(merged, policies), sweeps_of(merged, policies)


def sweeps_of(clip: dict[str, Any], policies: list[str]) -> dict[str, list[str]]:
    """Per knob family among ``policies`` (``heedful@0.25``, ``heedful@1``, ...: the name before
    the ``@``, two points or more), where its sweep drops beyond tolerance (frontier.sweep_drops)."""
    families: dict[str, list[dict[str, Any]]] = {}
    for p in policies:
        name, at, _ = p.partition("@")
        if at and p in clip["policies"]:
            families.setdefault(name, []).append({"policy": p, **clip["policies"][p]})
    return {name: sweep_drops(points) for name, points in families.items() if len(points) > 1}


def _row(clip: dict[str, Any], policy: str) -> dict[str, Any]:
    """One policy's row: its compute and runs, its frontier row on every axis against the clip's
    baselines, and its tracking figures against the human labels where the clip has them."""
    m = clip["policies"][policy]
    row: dict[str, Any] = {
        "total_ms_per_s": m["total_ms_per_s"],
        "settled_ms_per_s": m.get("compute_ms_per_s_settled"),
        "runs": m.get("runs"),
    }
    for axis, key in AXES.items():
        r = frontier_row(clip, key, policy)
        if r is not None:
            row[axis] = {k: r[k] for k in ("heedful", "envelope", "delta", "tolerance", "oracle_gap")}
    if m.get("mota") is not None:  # against the human labels
        row["labels"] = {k: m.get(k) for k in ("mota", "idf1", "hota")}
    return row


def stored_rows(
    stored: dict[str, Any], policies: list[str], rename: dict[str, str] | None = None
) -> dict[str, Any]:
    """The rows of the policies a clip's results hold (a replay's merged into the stored bench, or
    the stored bench's own: no replay), named as ``rename`` says: e.g. the previous default's
    ``heedful`` from an older results.json, beside a new one."""
    rename = rename or {}
    return {rename.get(p, p): _row(stored, p) for p in policies if p in stored["policies"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", help="a full bench's results.json (its baselines are kept)")
    ap.add_argument("--policies", required=True, help="comma-separated heedful variants")
    ap.add_argument("--clips", default=None)
    ap.add_argument("--split", choices=("dev", "held-out", "all"), default="dev")
    ap.add_argument("--cache", default=None)
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--max-frames", type=int, default=600, help="the frames the bench traced (default 600)")
    ap.add_argument("--json", default=None, help="also write the rows here")
    ap.add_argument("--stored", action="store_true", help="read the rows the results hold (no replay)")
    ap.add_argument("--rename", default="", help="with --stored: OLD=NEW,... names for the rows")
    args = ap.parse_args(argv)
    results = json.loads(Path(args.results).read_text())
    cache = Path(args.cache) if args.cache else default_cache()
    out: dict[str, Any] = {}
    drops: dict[str, dict[str, list[str]]] = {}
    policies = args.policies.split(",")
    rename = dict(item.split("=", 1) for item in args.rename.split(",") if item)
    for stem in _clips(results, args.split, args.clips):
        stored = results["clips"][stem]
        if args.stored:
            out[stem] = rows = stored_rows(stored, policies, rename)
            sweeps = sweeps_of(stored, policies)
        else:
            rows, sweeps = run_clip(stem, stored, policies, cache, args.workers, args.max_frames)
            out[stem] = rows
        drops[stem] = sweeps
        for policy, row in rows.items():
            cells = [
                f"{axis} {r['heedful']:.3f} {r['delta']:+.3f} {v.upper() if v == 'below' else v}"
                for axis, r in row.items()
                if isinstance(r, dict) and r.get("delta") is not None
                for v in (verdict(r),)
            ]
            print(
                f"{stem:18s} {policy:22s} {row['total_ms_per_s']:7.0f} ms/s | " + " | ".join(cells),
                flush=True,
            )
        for name, found in sweeps.items():
            print(f"{stem:18s} {name + '@W':22s} sweep drops beyond tolerance: {'; '.join(found) or 'none'}")
    if args.json:
        Path(args.json).write_text(json.dumps({**out, "sweep_drops": drops}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
