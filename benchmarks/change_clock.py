"""What predicts how far a carried pose has gone stale: its age, or the change its patch showed.

    python benchmarks/change_clock.py [--out docs] [--max-frames 600]

The data behind ``pose.drift_clock`` (docs/rewards.md, "A pose clock that runs with the change").
On each shared clip's trace (the every-frame poses of the cache the benchmark replays), every
track posed at frames k and k + lag (lag 2..12 frames) gives a pair: the pose of frame k carried
to frame k + lag's box as heedful carries it (box-relative coordinates), against the pose the
model gave there; the residual is the mean squared keypoint error over the keypoints confident
(> 0.3) in both, over the box's area. Each pair is put against two clocks: the seconds since k
(the pose's age, what ``drift_clock: time`` integrates the drift over) and the track's
:class:`~heedful.rewards.learned.ChangeClock` advanced from k to k + lag by heedful's own scene
analysis (the change ratio of the track's patch on each frame, on the previous frame's box, as the
loop measures it). The figure is Spearman's rank correlation of residual and clock, pooled over
lags and within a lag. Clips are split as docs/results.md declares. Writes
``<out>/change_clock.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from hold import CLIPS
from scipy.stats import spearmanr

from heedful.bench.command import default_cache
from heedful.bench.run import frames_of
from heedful.bench.trace import Trace
from heedful.bench.trace_io import cached_trace
from heedful.io.sinks import write_bytes_atomic, write_json_atomic
from heedful.paths import data_root
from heedful.rewards.learned import ChangeClock
from heedful.scene.regions import SceneAnalyzer, SceneParams

LAGS = range(2, 13)  # frames
CONF = 0.3
WITHIN = (3, 6, 10)  # lags reported on their own


def clocks(trace: Trace) -> tuple[dict[int, dict[int, int]], dict[tuple[int, int], float]]:
    """Each track's crop rows by frame, and its change clock on each frame it is on."""
    rows = trace.crop_rows_by_track()
    params = SceneParams()
    scene, clock = SceneAnalyzer(params), ChangeClock(params.epsilon)
    read: dict[tuple[int, int], float] = {}
    prev_ids: list[int] = []
    prev_boxes = np.zeros((0, 4))
    for frame in frames_of(trace):
        k = frame.index
        analysis = scene.analyze(frame.image, prev_boxes)  # the previous frame's boxes, as the loop
        if k > 0 and prev_ids:
            clock.advance(prev_ids, analysis.patch_cr, float(trace.t[k] - trace.t[k - 1]), set(prev_ids))
        ids = [tid for tid, by in rows.items() if k in by]
        for tid, value in zip(ids, clock.read(ids).tolist()):
            read[(tid, k)] = value
        prev_ids, prev_boxes = ids, np.array([trace.crop_xyxy[rows[tid][k]] for tid in ids]).reshape(-1, 4)
    return rows, read


def pairs(trace: Trace) -> np.ndarray:
    """(n, 4) rows of (lag in frames, residual / area, age s, change clock s)."""
    rows, read = clocks(trace)
    out = []
    for tid, by in rows.items():
        for a, ja in by.items():
            for lag in LAGS:
                jb = by.get(a + lag)
                if jb is None or (tid, a) not in read or (tid, a + lag) not in read:
                    continue
                ok = (trace.pose_conf[ja] > CONF) & (trace.pose_conf[jb] > CONF)
                if ok.sum() < 5:
                    continue
                ba, bb = trace.crop_xyxy[ja], trace.crop_xyxy[jb]
                rel = (trace.pose_xy[ja] - ba[:2]) / np.maximum(ba[2:] - ba[:2], 1.0)
                carried = rel * (bb[2:] - bb[:2]) + bb[:2]
                area = max(float((bb[2] - bb[0]) * (bb[3] - bb[1])), 1.0)
                resid = float(((carried - trace.pose_xy[jb])[ok] ** 2).sum(axis=1).mean() / area)
                age = float(trace.t[a + lag] - trace.t[a])
                out.append((lag, resid, age, read[(tid, a + lag)] - read[(tid, a)]))
    return np.array(out).reshape(-1, 4)


def _rho(x: np.ndarray, y: np.ndarray) -> float | None:
    if len(x) < 20 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(spearmanr(x, y).statistic)


def summarise(clip: str, split: str, rows: np.ndarray) -> dict:
    entry = {
        "clip": clip,
        "split": split,
        "pairs": len(rows),
        "pooled": {"age": _rho(rows[:, 1], rows[:, 2]), "change": _rho(rows[:, 1], rows[:, 3])},
        "within_lag": {},
    }
    for lag in WITHIN:
        m = rows[:, 0] == lag
        entry["within_lag"][str(lag)] = {"pairs": int(m.sum()), "change": _rho(rows[m, 1], rows[m, 3])}
    return entry


def _cell(v: float | None) -> str:
    return "-" if v is None else f"{v:+.2f}"


def markdown(entries: list[dict]) -> str:
    lines = [
        "# What predicts a carried pose's staleness: its age or its patch's change",
        "",
        "Written by `python benchmarks/change_clock.py` (its docstring says what is measured);",
        "figures in `change_clock.json`. Spearman's rank correlation of the carried pose's residual",
        "with each clock; within a lag the age is one value, so only the change clock can rank.",
        "",
        "| clip (split) | pairs | age, pooled | change clock, pooled | "
        + " | ".join(f"change clock, lag {lag}" for lag in WITHIN)
        + " |",
        "|---|---:|---:|---:|" + "---:|" * len(WITHIN),
    ]
    for e in entries:
        within = " | ".join(_cell(e["within_lag"][str(lag)]["change"]) for lag in WITHIN)
        lines.append(
            f"| {e['clip']} ({e['split']}) | {e['pairs']} | {_cell(e['pooled']['age'])} | "
            f"{_cell(e['pooled']['change'])} | {within} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    ap.add_argument("--max-frames", type=int, default=600)
    args = ap.parse_args(argv)
    entries = []
    for clip, (_labels, split) in CLIPS.items():
        trace = cached_trace(
            default_cache(),
            data_root() / "clips" / clip,
            "auto",
            "wholebody",
            None,
            args.max_frames,
            None,
            False,
        )
        rows = pairs(trace)
        if len(rows):
            entries.append(summarise(Path(clip).stem, split, rows))
            print(markdown(entries[-1:]).splitlines()[-1], flush=True)
    write_json_atomic(
        args.out / "change_clock.json", {"lags": list(LAGS), "confidence": CONF, "clips": entries}
    )
    write_bytes_atomic(args.out / "change_clock.md", markdown(entries).encode())
    print(markdown(entries))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
