"""``results.md`` (the frontier table first, then the paper's Tables I and II) and the plots.

- ``timeline_<clip>.png``: per policy, on which frames each module started (the paper's Fig. 2);
- ``curve_<clip>.png``: streaming box AP, keypoint AP (and IDF1 where labelled) against the total
  compute (modules and loop, ms per second of video), one line per policy family over its knob
  (worth for heedful, N for interval, the threshold for diff, N and T for detect-when-lost) and
  the clairvoyant oracle frontier.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from heedful.bench.frontier import pareto, verdict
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


FRONTIER_AXES = (
    ("box_ap", "box AP"),
    ("box_ap_person", "person box AP"),
    ("pose_ap", "pose AP"),
    ("idf1", "IDF1"),
)


def frontier_markdown(clips: dict[str, Any]) -> list[str]:
    """The frontier table: per clip and axis, heedful against the baselines' envelope and the
    oracle frontier at heedful's compute (heedful.bench.frontier)."""
    lines = [
        "| clip | labels | axis | heedful | compute ms/s | envelope | delta | tolerance | verdict | oracle frontier | oracle gap |",
        "|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for stem, clip in clips.items():
        for axis, label in FRONTIER_AXES:
            row = (clip.get("frontier") or {}).get(axis)
            if row is None:
                continue
            delta, tol = row.get("delta"), row.get("tolerance")
            v = verdict(row)
            trunc = " (truncated)" if clip.get("truncated") else ""
            lines.append(
                f"| {stem}{trunc} | {clip.get('labels', 'reference')} | {label} | {_f(row['heedful'], 3)} | "
                f"{_f(row['total_ms_per_s'], 0)} | {_f(row.get('envelope'), 3)} | {_f(delta, 3)} | "
                f"{_f(tol, 3)} | {'**below**' if v == 'below' else v} | {_f(row.get('oracle_frontier'), 3)} | {_f(row.get('oracle_gap'), 3)} |"
            )
    return lines


def yardstick_cells(m: dict[str, Any], labelled: bool) -> list[str]:
    """A policy's compute and yardstick figures as table cells: total ms/s, box AP, AP50, pose AP,
    its body part, and with labels box AP against them, MOTA, IDF1, HOTA."""
    parts = m.get("stream_pose_ap_parts") or {}
    cells = [_f(m.get("total_ms_per_s"), 0)]
    cells += [
        _f(v, 3)
        for v in (m.get("stream_ap"), m.get("stream_ap50"), m.get("stream_pose_ap"), parts.get("body"))
    ]
    if labelled:
        cells += [_f(m.get(k), 3) for k in ("stream_ap_gt", "mota", "idf1", "hota")]
    return cells


def markdown(results: dict[str, Any]) -> str:
    """The frontier table, Tables I and II of the paper, then every metric of every policy, per clip."""
    lines = ["# Benchmark results", ""]
    clips = results["clips"]
    lines += ["## Frontier: heedful against the simple schedules at its compute", ""]
    lines += frontier_markdown(clips)
    lines += ["", "## Table I: latency and activation recall", ""]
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
            f"{clip['frames']} frames at {_f(clip['fps'], 1)} FPS, device model `{clip['device']}`, "
            f"labels: {clip.get('labels', 'reference')}, {clip.get('seeds', 1)} cost seed(s), pose outputs: "
            f"{clip.get('pose_outputs', 'trace')}{', **truncated source**' if clip.get('truncated') else ''}"
            + _hold_line(clip.get("hold_ms"))
            + _relevance_line(clip.get("relevance")),
            "",
        ]
        labelled = clip.get("labels") == "mot15"
        head = (
            "| policy | total ms/s | box AP | box AP50 | pose AP | pose AP body | "
            + ("box AP (labels) | MOTA | IDF1 | HOTA | " if labelled else "")
            + "latency ms | det runs | pose runs | det recall | pose recall | "
            "det keyframe | pose keyframe | det precision | person recall | det stale ms | pose stale ms | "
            "box IoU | box miss | box IoU relevant | pose OKS |"
        )
        lines += [head, "|" + "---|" * (head.count("|") - 1)]
        for name, m in clip["policies"].items():
            cells = yardstick_cells(m, labelled)
            cells += [
                _f(m.get("latency_ms"), 1),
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

    panels = [
        ("stream_ap", "streaming box AP [.5:.95], class mean"),
        ("stream_ap_person", "streaming box AP [.5:.95], people"),
        ("stream_pose_ap", "streaming keypoint AP"),
    ]
    if clip.get("labels") == "mot15":
        panels.append(("idf1", "IDF1 (vs human labels)"))
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.2))
    x_key = "total_ms_per_s"
    for ax, (key, label) in zip(axes, panels):
        for family, points in clip.get("curves", {}).items():
            pts = [(p[x_key], p[key]) for p in points if p.get(key) is not None and p.get(x_key) is not None]
            if not pts:
                continue
            x, y = zip(*sorted(pts))
            if family == "oracle-frontier":  # its envelope on this axis, as the frontier table reads it
                front = pareto([(px, py, 0.0) for px, py in pts])
                fx, fy = [0.0] + [q[0] for q in front], [0.0] + [q[1] for q in front]
                ax.plot(fx, fy, color="black", linestyle="--", label=family, zorder=4)
            else:
                ax.plot(x, y, marker="o", markersize=4, label=family)
        for name, marker in (("heedful", "D"), ("parallel", "s"), ("oracle", "*")):
            m = clip["policies"].get(name)
            if m and m.get(key) is not None:
                ax.scatter([m[x_key]], [m[key]], marker=marker, s=70, label=name, zorder=5)
        ax.set_xlabel("total compute: modules + loop (ms per s of video)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _hold_line(hold_ms: float | str | None) -> str:
    """The clip line's end: how its frames were held (``heedful bench --hold-ms``)."""
    if not hold_ms:
        return "."
    if isinstance(hold_ms, str):
        return ", each frame held up to a frame period for its own runs expected to land within it."
    return f", each frame held up to {hold_ms:g} ms for its own runs."
