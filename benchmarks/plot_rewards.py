"""Plot the detector and pose rewards of both variants over a real clip (docs/rewards_plot.png).

python benchmarks/plot_rewards.py [--clip PATH] [--frames N] [--out docs/rewards_plot.png]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("GLOG_minloglevel", "2")

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from heedful.config import Config  # noqa: E402
from heedful.io.sources import open_source  # noqa: E402
from heedful.modules.registry import build_detector, build_pose  # noqa: E402
from heedful.paths import data_root  # noqa: E402
from heedful.pipeline import Pipeline  # noqa: E402


def trace(clip: str, frames: int, variant: str) -> dict[str, np.ndarray]:
    pipeline = Pipeline(build_detector("auto"), build_pose("wholebody"), Config(variant=variant))
    rows = []
    with open_source(clip) as source:
        for frame in source:
            if frame.index >= frames:
                break
            rec = pipeline.step(frame)
            d, p = rec.decisions["detector"], rec.decisions["pose"]
            rows.append(
                (rec.t, d.gain, d.lam * d.cost_ms, d.run, d.g1, p.gain, p.lam * p.cost_ms, p.run, p.g1)
            )
    a = np.array(rows, dtype=float)
    keys = (
        "t",
        "det_gain",
        "det_price",
        "det_run",
        "det_g1",
        "pose_gain",
        "pose_price",
        "pose_run",
        "pose_g1",
    )
    return {k: a[:, i] for i, k in enumerate(keys)}


def main() -> None:
    root = data_root()
    default = str(root / "clips" / "one-by-one-person.mp4") if root else None
    ap = argparse.ArgumentParser()
    ap.add_argument("--clip", default=default)
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--out", default="docs/rewards_plot.png")
    args = ap.parse_args()
    if not args.clip:
        raise SystemExit("no clip: pass --clip PATH or set HEEDFUL_DATA")
    fig, axes = plt.subplots(4, 1, figsize=(13, 10), sharex=True)
    for col, variant in enumerate(("heedful", "paper")):
        r = trace(args.clip, args.frames, variant)
        for row, (mod, label) in enumerate((("det", "detector"), ("pose", "pose"))):
            ax = axes[2 * col + row]
            unit = "frames of AP" if variant == "heedful" else "nats"  # docs/rewards.md
            ax.plot(r["t"], r[f"{mod}_gain"], label=f"gain G ({unit})", lw=1)
            ax.plot(r["t"], r[f"{mod}_price"], label=f"price lambda C ({unit})", lw=1, ls="--")
            run = r[f"{mod}_run"] > 0
            g1 = r[f"{mod}_g1"] > 0
            top = np.nanmax(np.r_[r[f"{mod}_gain"], r[f"{mod}_price"], 1.0])
            ax.scatter(r["t"][run], np.full(run.sum(), top * 1.05), s=6, marker="|", c="g", label="ran")
            ax.scatter(r["t"][g1], np.full(g1.sum(), top * 1.12), s=10, marker="v", c="r", label="G1")
            ax.set_ylabel(f"{variant}\n{label}")
            ax.set_ylim(top=top * 1.2)
            ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7)
    axes[-1].set_xlabel(f"time (s) of {Path(args.clip).name}")
    fig.suptitle("Rewards over a real clip: the module runs where gain > price or G1")
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
