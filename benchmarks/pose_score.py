"""Does a pose's score say how far it still holds? ``Poses.score`` against the mean confidence.

    python benchmarks/pose_score.py [--out docs] [--max-frames 600] [--plot seated-webcam]

Each shared clip with people is replayed as ``benchmarks/hold.py`` replays it (the trace's poses,
the shipped cost profile, one seed, hold 0) under heedful's default; on every frame each reference
person's pose in use (matched by box IoU 0.5) gives its OKS against the every-frame pose, its
``score`` (the yardstick's ranking: mean keypoint confidence times the carry's trust) and its mean
keypoint confidence (the ranking before 2026-12-25). Spearman's rank correlation of OKS with each
says which ranks the poses as keypoint AP needs them ranked; the means show the calibration (a
score is not an OKS, but a user reads it as how far to trust the pose). Writes
``<out>/pose_score.json``, ``.md`` and ``.png`` (one clip's series).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from hold import CLIPS
from scipy.stats import spearmanr

from heedful.bench.command import default_cache
from heedful.bench.metrics import PERSON_IOU, _Reference, match
from heedful.bench.needs import NeedParams, compute_needs, pair_oks
from heedful.bench.run import bench_trace
from heedful.bench.trace_io import cached_trace
from heedful.config import Config
from heedful.io.sinks import write_bytes_atomic, write_json_atomic
from heedful.paths import data_root
from heedful.types import box_iou


def series(clip: str, max_frames: int) -> dict[str, list[float]] | None:
    trace = cached_trace(
        default_cache(), data_root() / "clips" / clip, "auto", "wholebody", None, max_frames, None, False
    )
    if trace.layout is None:
        return None
    rows = _Reference(trace, compute_needs(trace, NeedParams())).rows
    assert rows is not None
    _, frames = bench_trace(trace, ["heedful"], sweeps={}, base=Config(), device="separate", frontier=False)
    out: dict[str, list[float]] = {"t": [], "oks": [], "score": [], "confidence": [], "age_ms": []}
    for f in frames["heedful"]:
        people, poses = rows.people(f.index), f.record.poses
        if not people or poses is None or not len(poses):
            continue
        r = np.fromiter(people.values(), dtype=int, count=len(people))
        i, j = match(box_iou(trace.crop_xyxy[r], poses.box), PERSON_IOU)
        if not len(i):
            continue
        pred = np.where(poses.confidence[j][..., None] > 0, poses.xy[j], np.nan)
        oks = np.nan_to_num(
            pair_oks(pred, trace.pose_xy[r[i]], rows.visible[r[i]], rows.area[r[i]], rows.sigmas)
        )
        out["t"] += [f.t] * len(i)
        out["oks"] += oks.tolist()
        out["score"] += poses.score[j].tolist()
        out["confidence"] += poses.confidence[j].mean(axis=1).tolist()
        out["age_ms"] += poses.age_ms[j].tolist()
    return out


def summarise(clip: str, split: str, s: dict[str, list[float]]) -> dict:
    def rho(key: str) -> float | None:
        return float(spearmanr(s["oks"], s[key]).statistic) if len(s["oks"]) >= 20 else None

    return {
        "clip": clip,
        "split": split,
        "poses": len(s["oks"]),
        "rho_score": rho("score"),
        "rho_confidence": rho("confidence"),
        "mean_oks": float(np.mean(s["oks"])),
        "mean_score": float(np.mean(s["score"])),
        "mean_confidence": float(np.mean(s["confidence"])),
    }


def markdown(entries: list[dict]) -> str:
    def cell(v: float | None) -> str:
        return "-" if v is None else f"{v:+.2f}"

    lines = [
        "# Does a pose's score say how far it still holds?",
        "",
        "Written by `python benchmarks/pose_score.py` (its docstring says what is measured); figures in",
        "`pose_score.json`. Spearman's rank correlation of each pose in use's OKS (against the",
        "every-frame pose) with its score and with its mean keypoint confidence, heedful's default, hold 0.",
        "",
        "| clip (split) | poses | OKS ~ score | OKS ~ mean confidence | mean OKS | mean score | mean confidence |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for e in entries:
        lines.append(
            f"| {e['clip']} ({e['split']}) | {e['poses']} | {cell(e['rho_score'])} | {cell(e['rho_confidence'])} | "
            f"{e['mean_oks']:.3f} | {e['mean_score']:.3f} | {e['mean_confidence']:.3f} |"
        )
    return "\n".join(lines) + "\n\n![one clip's series](pose_score.png)\n"


def plot(clip: str, s: dict[str, list[float]], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.plot(s["t"], s["oks"], label="OKS against the every-frame pose", lw=1.5)
    ax.plot(s["t"], s["score"], label="Poses.score (mean confidence x carried trust)", lw=1.2)
    ax.plot(s["t"], s["confidence"], label="mean confidence (the ranking before)", lw=1, ls="--")
    ax.set_xlabel("s (source time)")
    ax.set_ylim(0, 1.05)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"{clip}, heedful's default, hold 0: each frame's pose in use")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    ap.add_argument("--max-frames", type=int, default=600)
    ap.add_argument("--plot", default="seated-webcam")
    args = ap.parse_args(argv)
    entries = []
    for clip, (_labels, split) in CLIPS.items():
        s = series(clip, args.max_frames)
        if s is None or not s["oks"]:
            continue
        name = Path(clip).stem
        entries.append(summarise(name, split, s))
        if name == args.plot:
            plot(name, s, args.out / "pose_score.png")
    write_json_atomic(args.out / "pose_score.json", {"clips": entries})
    write_bytes_atomic(args.out / "pose_score.md", markdown(entries).encode())
    print(markdown(entries))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
