"""``results.md`` (tables in the layout of the paper's Tables I and II) and the plots.

- ``timeline_<clip>.png``: per policy, on which frames each module started (the paper's Fig. 2);
- ``curve_<clip>.png``: streaming accuracy against module compute, one line per policy family
  over its knob (worth for heedful, N for interval, the threshold for diff-threshold).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from heedful.runtime.replay import SimFrame

TABLE_POLICIES = ("parallel", "oracle", "heedful")


def _f(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _get(policy: dict[str, Any], key: str, module: str | None = None) -> Any:
    value = policy.get(key)
    return value.get(module) if module is not None and isinstance(value, dict) else value


def markdown(results: dict[str, Any]) -> str:
    """Tables I and II of the paper, then every metric of every policy, per clip."""
    lines = ["# Benchmark results", ""]
    clips = results["clips"]
    lines += ["## Table I: latency and activation recall", ""]
    lines += [
        "| clip | metric | " + " | ".join(TABLE_POLICIES) + " |",
        "|---|---|" + "---|" * len(TABLE_POLICIES),
    ]
    for stem, clip in clips.items():
        pol = clip["policies"]
        rows = (
            ("Latency (ms)", "latency_ms", None),
            ("Detector recall", "activation_recall", "detector"),
            ("Pose recall", "activation_recall", "pose"),
        )
        for label, key, module in rows:
            cells = [_f(_get(pol[p], key, module)) if p in pol else "-" for p in TABLE_POLICIES]
            lines.append(f"| {stem} | {label} | " + " | ".join(cells) + " |")
    lines += ["", "## Table II: keyframe accuracy of heedful", ""]
    lines += ["| clip | detector keyframe accuracy | pose keyframe accuracy |", "|---|---|---|"]
    for stem, clip in clips.items():
        h = clip["policies"].get("heedful", {})
        det, pose = _get(h, "keyframe_accuracy", "detector"), _get(h, "keyframe_accuracy", "pose")
        lines.append(f"| {stem} | {_f(det)} | {_f(pose)} |")
    for stem, clip in clips.items():
        lines += [
            "",
            f"## {stem}",
            "",
            f"{clip['frames']} frames at {_f(clip['fps'], 1)} FPS, device model `{clip['device']}`."
            + _relevance_line(clip.get("relevance")),
            "",
        ]
        head = (
            "| policy | latency ms | compute ms/s | det runs | pose runs | det recall | pose recall | "
            "det keyframe | pose keyframe | det precision | person recall | det stale ms | pose stale ms | "
            "box IoU | box miss | box IoU relevant | pose OKS |"
        )
        lines += [head, "|" + "---|" * 17]
        for name, m in clip["policies"].items():
            cells = [
                _f(m.get("latency_ms"), 1),
                _f(m.get("compute_ms_per_s"), 0),
                _f(_get(m, "runs", "detector")),
                _f(_get(m, "runs", "pose")),
                _f(_get(m, "activation_recall", "detector")),
                _f(_get(m, "activation_recall", "pose")),
                _f(_get(m, "keyframe_accuracy", "detector")),
                _f(_get(m, "keyframe_accuracy", "pose")),
                _f(_get(m, "activation_precision", "detector")),
                _f(m.get("person_activation_recall")),
                _f(_get(m, "staleness_ms_mean", "detector"), 0),
                _f(_get(m, "staleness_ms_mean", "pose"), 0),
                _f(m.get("stream_box_iou"), 3),
                _f(m.get("stream_box_miss_rate"), 3),
                _f(m.get("stream_box_iou_relevant"), 3),
                _f(m.get("stream_pose_oks"), 3),
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        if clip.get("plots"):
            lines += [""] + [f"![{p}]({p})" for p in clip["plots"]]
    return "\n".join(lines) + "\n"


def _relevance_line(rel: dict[str, Any] | None) -> str:
    """`` Objective `reading`: 40% of the reference boxes relevant (person 440/440, tv 0/3).``"""
    if not rel or rel.get("relevant_share") is None:
        return ""
    classes = ", ".join(f"{c} {n}/{total}" for c, (n, total) in rel["by_class"].items())
    return (
        f" Objective `{rel['objective']}`: {100 * rel['relevant_share']:.0f}% of the reference boxes "
        f"relevant ({classes})."
    )


def plot_timeline(timelines: dict[str, list[SimFrame]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(timelines)
    fig, ax = plt.subplots(figsize=(12, 0.5 + 0.45 * len(names)))
    for row, name in enumerate(names):
        frames = timelines[name]
        t = np.array([f.t for f in frames])
        for offset, module, colour in ((0.15, "detector", "tab:green"), (-0.15, "pose", "tab:orange")):
            on = np.array([module in f.started for f in frames])
            ax.scatter(t[on], np.full(on.sum(), row + offset), marker="|", s=40, c=colour, linewidths=0.8)
    ax.set_yticks(range(len(names)), names)
    ax.invert_yaxis()
    ax.set_xlabel("time (s)   [green: detector started, orange: pose started]")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_curves(clip: dict[str, Any], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for ax, key, label in (
        (axes[0], "stream_box_iou", "streaming box IoU"),
        (axes[1], "stream_pose_oks", "streaming pose OKS"),
    ):
        for family, points in clip.get("curves", {}).items():
            pts = [(p["compute_ms_per_s"], p[key]) for p in points if p.get(key) is not None]
            if pts:
                x, y = zip(*sorted(pts))
                ax.plot(x, y, marker="o", label=family)
        for name, marker in (("parallel", "s"), ("detect-when-lost", "^"), ("oracle", "*")):
            m = clip["policies"].get(name)
            if m and m.get(key) is not None:
                ax.scatter([m["compute_ms_per_s"]], [m[key]], marker=marker, s=60, label=name, zorder=3)
        ax.set_xlabel("module compute (ms per s of video)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
