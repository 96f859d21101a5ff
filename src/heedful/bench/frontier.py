"""The frontier table: heedful's default against the best the simple schedules reach at its compute.

Per clip and accuracy axis (``box_ap``: ``stream_ap``, COCO's mean over classes; ``box_ap_person``:
``stream_ap_person``, the people alone; ``pose_ap``: ``stream_pose_ap``; ``idf1`` where the clip has
human labels), at heedful's ``total_ms_per_s`` (module compute plus the loop's
time, per second of video):

- ``envelope``: the upper envelope of every baseline sweep point (``interval-N``, ``diff-T``,
  ``detect-when-lost-T``, and ``parallel``): the Pareto points (none other has less or equal
  compute and more or equal accuracy) joined by straight lines, anchored at (0, 0) (no compute,
  nothing found), flat beyond the most expensive one;
- ``delta``: heedful's accuracy minus the envelope's there (positive: heedful is above);
- ``oracle_frontier``: the clairvoyant frontier (``curves["oracle-frontier"]``, heedful.bench.oracle)
  at the same compute, by the same interpolation, and ``oracle_gap`` = it minus heedful's;
- ``tolerance``: the half-width of the 95 % interval of ``delta`` over the cost-jitter seeds,
  ``sqrt(ci_heedful^2 + ci_envelope^2)``, where ``ci_envelope`` is the interval of the envelope's
  points interpolated like the envelope (None with one seed: no spread measured). ``delta`` within
  ``-tolerance`` counts as on the envelope.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

AXES = {
    "box_ap": "stream_ap",
    "box_ap_person": "stream_ap_person",
    "pose_ap": "stream_pose_ap",
    "idf1": "idf1",
}
BASELINE_FAMILIES = ("interval", "diff", "detect-when-lost")
BASELINE_POLICIES = ("parallel",)
X = "total_ms_per_s"


def pareto(points: Sequence[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
    """The Pareto points of ``(x, y, ci)`` (lower x, higher y better), by increasing x; ties on x
    keep the highest y."""
    best: list[tuple[float, float, float]] = []
    for x, y, ci in sorted(points, key=lambda p: (p[0], -p[1])):
        if not best or y > best[-1][1]:
            best.append((x, y, ci))
    return best


def envelope_at(points: Sequence[tuple[float, float, float]], x: float) -> tuple[float, float] | None:
    """``(y, ci)`` of the envelope of ``points`` at compute ``x`` (module docstring); None when
    there is no point."""
    front = pareto([p for p in points if np.isfinite(p[0]) and np.isfinite(p[1])])
    if not front:
        return None
    xs = [0.0] + [p[0] for p in front]
    ys = [0.0] + [p[1] for p in front]
    cs = [0.0] + [p[2] for p in front]
    if front[0][0] <= 0.0:  # a point at zero compute replaces the anchor
        xs, ys, cs = xs[1:], ys[1:], cs[1:]
    return float(np.interp(x, xs, ys)), float(np.interp(x, xs, cs))


def compute_to_reach(points: Sequence[tuple[float, float, float]], y: float) -> float | None:
    """The least compute at which the envelope of ``points`` (:func:`envelope_at`: the same Pareto
    front, anchored at zero) reaches accuracy ``y``; None when it never does."""
    front = pareto([p for p in points if np.isfinite(p[0]) and np.isfinite(p[1])])
    if not front or y > front[-1][1]:
        return None
    xs = [0.0] + [p[0] for p in front]
    ys = [0.0] + [p[1] for p in front]
    if front[0][0] <= 0.0:  # a point at zero compute replaces the anchor
        xs, ys = xs[1:], ys[1:]
    return float(np.interp(y, ys, xs))  # the front's accuracy rises with compute: invertible


def _point(m: dict[str, Any], key: str) -> tuple[float, float, float] | None:
    x, y = m.get(X), m.get(key)
    if x is None or y is None:
        return None
    ci = (m.get("ci95") or {}).get(key)
    return float(x), float(y), float(ci) if ci is not None else 0.0


def baseline_points(clip: dict[str, Any], key: str) -> list[tuple[float, float, float]]:
    """The baselines' ``(compute, accuracy, ci)`` points of ``clip`` on metric ``key``."""
    metrics = [clip["policies"][p] for p in BASELINE_POLICIES if p in clip["policies"]]
    for family in BASELINE_FAMILIES:
        metrics += clip.get("curves", {}).get(family, [])
    names = {p for p in clip["policies"] if p.startswith(BASELINE_FAMILIES)}
    metrics += [clip["policies"][p] for p in names]
    return [pt for m in metrics if (pt := _point(m, key)) is not None]


def frontier_row(clip: dict[str, Any], key: str, policy: str = "heedful") -> dict[str, Any] | None:
    """One axis of the table (module docstring) for ``policy``; None when it has no figure."""
    m = clip["policies"].get(policy)
    if m is None or (pt := _point(m, key)) is None:
        return None
    x, y, ci = pt
    env = envelope_at(baseline_points(clip, key), x)
    oracle = [
        q for c in clip.get("curves", {}).get("oracle-frontier", []) if (q := _point(c, key)) is not None
    ]
    orc = envelope_at(oracle, x) if oracle else None
    seeded = (m.get("ci95") is not None) and env is not None
    return {
        "heedful": y,
        "total_ms_per_s": x,
        "envelope": None if env is None else env[0],
        "delta": None if env is None else y - env[0],
        "oracle_frontier": None if orc is None else orc[0],
        "oracle_gap": None if orc is None else orc[0] - y,
        "tolerance": float(np.hypot(ci, env[1])) if seeded and env is not None else None,
    }


def verdict(row: dict[str, Any]) -> str:
    """A frontier row's verdict: "on" the envelope when its delta is within the tolerance, else
    "above" or "below" by the delta's sign; "-" without a delta."""
    delta, tol = row.get("delta"), row.get("tolerance")
    if delta is None:
        return "-"
    if tol is not None and abs(delta) <= tol:
        return "on"
    return "above" if delta > 0 else "below"


def frontier_table(clip: dict[str, Any], policy: str = "heedful") -> dict[str, Any]:
    """``{axis: row}`` for every axis the clip has a figure on (``idf1`` only where labelled)."""
    out = {}
    for axis, key in AXES.items():
        row = frontier_row(clip, key, policy)
        if row is not None:
            out[axis] = row
    return out


def sweep_drops(points: Sequence[dict[str, Any]]) -> list[str]:
    """Where a knob sweep is not monotone beyond its own tolerance: for each axis, each pair of
    neighbouring ``points`` (sweep points' metrics with ``policy``, ``total_ms_per_s`` and
    ``ci95``; taken by increasing compute) where the dearer one is less accurate by more than the
    larger of the two 95 % intervals, as ``"<axis> <cheaper>-><dearer> <change>"`` (the
    scheduler issue's target: more compute never buys less accuracy)."""
    sweep = sorted(points, key=lambda c: c[X])
    drops = []
    for axis, key in AXES.items():
        for lo, hi in zip(sweep, sweep[1:]):
            a, b = lo.get(key), hi.get(key)
            if a is None or b is None:
                continue
            tol = max(lo.get("ci95", {}).get(key, 0.0), hi.get("ci95", {}).get(key, 0.0))
            if b < a - tol:
                drops.append(f"{axis} {lo['policy']}->{hi['policy']} {b - a:+.3f}")
    return drops
