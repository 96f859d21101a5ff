"""How fast a carried pose goes stale, measured on traces: the data behind ``pose.drift_*``.

    python benchmarks/pose_drift.py TRACE_DIR [TRACE_DIR ...] [--out docs]

heedful's held-pose variance grows by (drift x L)^2 per second (L = sqrt(w h), the person's box
scale; docs/rewards.md). This script measures that growth where the trace has the same track
posed at frames k and k + lag: the pose of frame k is carried to frame k + lag's box exactly as
heedful carries it (box-relative coordinates, translation and scale), compared with the pose the
model gave there, and the per-coordinate mean squared error over keypoints confident (> 0.3) in
both is divided by L^2 and by the lag: drift = sqrt(mse / L^2 / lag). Pairs are split by the box
centre's speed: *moving* above 0.2 body scales per second. The error includes the model's own
frame-to-frame jitter, which dominates at the shortest lags.

Writes ``<out>/pose_drift.json`` and ``<out>/pose_drift.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from heedful.bench.trace import Trace
from heedful.bench.trace_io import load_trace
from heedful.io.sinks import write_bytes_atomic, write_json_atomic

LAGS = (1, 2, 3, 5, 10, 20)  # frames
MOVING = 0.2  # body scales per second
MIN_PAIRS = 20


def pairs(trace: Trace) -> np.ndarray:
    """(n, 3) rows of (lag s, mse / L^2, speed in body scales per s) over every usable pose pair."""
    rows = []
    for frames in trace.crop_rows_by_track().values():
        for a, ja in frames.items():
            for lag in LAGS:
                jb = frames.get(a + lag)
                if jb is None:
                    continue
                ok = (trace.pose_conf[ja] > 0.3) & (trace.pose_conf[jb] > 0.3)
                if ok.sum() < 5:
                    continue
                ba, bb = trace.crop_xyxy[ja], trace.crop_xyxy[jb]
                scale = float(np.sqrt(max((ba[2] - ba[0]) * (ba[3] - ba[1]), 1.0)))
                rel = (trace.pose_xy[ja] - ba[:2]) / np.maximum(ba[2:] - ba[:2], 1.0)
                carried = rel * (bb[2:] - bb[:2]) + bb[:2]
                mse = float(((carried - trace.pose_xy[jb])[ok] ** 2).sum(axis=1).mean() / 2)
                dt = float(trace.t[a + lag] - trace.t[a])
                shift = np.linalg.norm((bb[:2] + bb[2:]) / 2 - (ba[:2] + ba[2:]) / 2)
                rows.append((dt, mse / scale**2, shift / dt / scale))
    return np.array(rows).reshape(-1, 3)


def summarise(name: str, rows: np.ndarray) -> list[dict]:
    out = []
    for moving in (False, True):
        sel = rows[:, 2] > MOVING if moving else rows[:, 2] <= MOVING
        for lag in sorted(set(np.round(rows[sel, 0], 2).tolist())):
            m = sel & (np.round(rows[:, 0], 2) == lag)
            if m.sum() < MIN_PAIRS:
                continue
            v = rows[m, 1]
            out.append(
                {
                    "clip": name,
                    "motion": "moving" if moving else "still",
                    "lag_s": lag,
                    "pairs": int(m.sum()),
                    "drift_median": float(np.sqrt(np.median(v) / lag)),
                    "drift_mean": float(np.sqrt(v.mean() / lag)),
                }
            )
    return out


def markdown(rows: list[dict]) -> str:
    lines = [
        "# Pose drift measured on traces",
        "",
        "`python benchmarks/pose_drift.py` — drift = sqrt(carried-pose MSE / L^2 / lag), the growth",
        "rate of the held-pose variance that `pose.drift_still` (0.05) and `pose.drift_moving` (0.25)",
        "model (docs/rewards.md). *mean* is the root of the mean square (what a variance adds up), *median*",
        "the typical pair.",
        "",
        "| clip | motion | lag s | pairs | drift (mean) | drift (median) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['clip']} | {r['motion']} | {r['lag_s']:.2f} | {r['pairs']} | "
            f"{r['drift_mean']:.3f} | {r['drift_median']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("traces", nargs="+", type=Path, help="trace folders (heedful trace / bench cache)")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    args = ap.parse_args(argv)
    rows: list[dict] = []
    for folder in args.traces:
        trace = load_trace(folder)
        if trace.layout is None:
            continue
        rows += summarise(trace.meta["clip"]["name"], pairs(trace))
    write_json_atomic(args.out / "pose_drift.json", {"moving_above": MOVING, "rows": rows})
    write_bytes_atomic(args.out / "pose_drift.md", markdown(rows).encode())
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
