"""The frontier table (heedful.bench.frontier) on hand-made points and clips; every number by hand."""

from __future__ import annotations

import math
from typing import Any

import pytest

from heedful.bench.frontier import (
    baseline_points,
    compute_to_reach,
    envelope_at,
    frontier_row,
    frontier_table,
    pareto,
    sweep_drops,
    verdict,
)

# -- pareto / envelope_at ---------------------------------------------------------------------------


def test_pareto_keeps_the_undominated_points_by_increasing_compute() -> None:
    points = [
        (300.0, 0.8, 0.03),
        (100.0, 0.5, 0.01),
        (200.0, 0.4, 0.02),
        (100.0, 0.3, 0.05),
        (400.0, 0.8, 0.0),
    ]
    # (200, 0.4) is dominated by (100, 0.5); of the two at x=100 the higher y stays; (400, 0.8)
    # costs more for no more accuracy than (300, 0.8)
    assert pareto(points) == [(100.0, 0.5, 0.01), (300.0, 0.8, 0.03)]
    assert pareto([]) == []


def test_envelope_is_anchored_at_zero_and_interpolates() -> None:
    points = [(100.0, 0.5, 0.02), (300.0, 0.9, 0.06)]
    # from the anchor (0, 0, 0) to (100, 0.5, 0.02)
    assert envelope_at(points, 0.0) == pytest.approx((0.0, 0.0))
    assert envelope_at(points, 50.0) == pytest.approx((0.25, 0.01))
    assert envelope_at(points, 100.0) == pytest.approx((0.5, 0.02))
    # between the two Pareto points: a quarter of the way
    assert envelope_at(points, 150.0) == pytest.approx((0.6, 0.03))
    # flat beyond the most expensive one
    assert envelope_at(points, 300.0) == pytest.approx((0.9, 0.06))
    assert envelope_at(points, 1000.0) == pytest.approx((0.9, 0.06))


def test_a_dominated_point_does_not_change_the_envelope() -> None:
    points = [(100.0, 0.5, 0.02), (300.0, 0.9, 0.06)]
    dominated = [*points, (200.0, 0.5, 0.5), (250.0, 0.4, 0.0)]  # below the line between the two
    for x in (50.0, 150.0, 200.0, 250.0, 400.0):
        assert envelope_at(dominated, x) == pytest.approx(envelope_at(points, x))
    assert envelope_at(dominated, 200.0) == pytest.approx((0.7, 0.04))


def test_compute_to_reach_inverts_the_envelope_and_ignores_dominated_points() -> None:
    """The least compute at which the envelope reaches an accuracy: a dominated point in between
    (150, 0.3) must not move it (0.6 is reached at 125 on the line from (100, 0.5) to (200, 0.9),
    not at 175 on a segment from the dominated point)."""
    points = [(100.0, 0.5, 0.0), (150.0, 0.3, 0.0), (200.0, 0.9, 0.0)]
    assert compute_to_reach(points, 0.6) == pytest.approx(125.0)
    assert compute_to_reach(points, 0.25) == pytest.approx(50.0)  # on the anchor's segment
    assert envelope_at(points, compute_to_reach(points, 0.8))[0] == pytest.approx(0.8)
    assert compute_to_reach(points, 0.95) is None and compute_to_reach([], 0.1) is None
    assert compute_to_reach([(0.0, 0.2, 0.0), (100.0, 0.6, 0.0)], 0.1) == pytest.approx(0.0)


def test_a_point_at_zero_compute_replaces_the_anchor() -> None:
    points = [(0.0, 0.2, 0.01), (100.0, 0.6, 0.03)]
    assert envelope_at(points, 0.0) == pytest.approx((0.2, 0.01))
    assert envelope_at(points, 50.0) == pytest.approx((0.4, 0.02))
    assert envelope_at(points, 200.0) == pytest.approx((0.6, 0.03))


def test_no_point_gives_none_and_non_finite_points_are_skipped() -> None:
    assert envelope_at([], 10.0) is None
    assert envelope_at([(math.nan, 0.9, 0.0), (10.0, math.inf, 0.0)], 10.0) is None
    assert envelope_at([(math.nan, 0.9, 0.0), (100.0, 0.5, 0.0)], 50.0) == pytest.approx((0.25, 0.0))


# -- frontier_row / frontier_table ------------------------------------------------------------------


def _m(x: float, **metrics: Any) -> dict[str, Any]:
    """A policy's metrics: compute ``x`` and the given figures (``ci95`` as given, default None)."""
    return {"total_ms_per_s": x, "ci95": metrics.pop("ci95", None), **metrics}


def _clip(heedful: dict[str, Any], **extra: Any) -> dict[str, Any]:
    # the envelope: (0, 0) - (100, 0.4) - (300, 0.8) (interval-4's point is dominated)
    return {
        "policies": {
            "heedful": heedful,
            "parallel": _m(300.0, stream_ap=0.8, stream_pose_ap=0.6, ci95={"stream_ap": 0.04}),
            "always": _m(1000.0, stream_ap=1.0),  # the offline reference: no baseline
        },
        "curves": {
            "interval": [
                _m(100.0, stream_ap=0.4, stream_pose_ap=0.3, ci95={"stream_ap": 0.02}),
                _m(200.0, stream_ap=0.3, ci95={"stream_ap": 0.5}),
            ],
            **extra,
        },
    }


def test_baseline_points_are_the_sweeps_and_parallel() -> None:
    clip = _clip(_m(200.0, stream_ap=0.7))
    clip["policies"]["diff-0.1"] = _m(50.0, stream_ap=0.1)
    points = sorted(baseline_points(clip, "stream_ap"))
    assert points == [(50.0, 0.1, 0.0), (100.0, 0.4, 0.02), (200.0, 0.3, 0.5), (300.0, 0.8, 0.04)]
    assert sorted(baseline_points(clip, "stream_pose_ap")) == [(100.0, 0.3, 0.0), (300.0, 0.6, 0.0)]


def test_delta_is_positive_above_the_envelope_and_negative_below() -> None:
    # at x = 200 the envelope is halfway from 0.4 to 0.8: 0.6
    above = frontier_row(_clip(_m(200.0, stream_ap=0.7)), "stream_ap")
    assert above is not None
    assert above["heedful"] == 0.7 and above["total_ms_per_s"] == 200.0
    assert above["envelope"] == pytest.approx(0.6) and above["delta"] == pytest.approx(0.1)
    below = frontier_row(_clip(_m(200.0, stream_ap=0.5)), "stream_ap")
    assert below is not None and below["delta"] == pytest.approx(-0.1)


def test_tolerance_is_the_hypot_of_the_two_intervals() -> None:
    # the envelope's interval at x = 200: halfway from 0.02 to 0.04, 0.03; heedful's: 0.04
    row = frontier_row(_clip(_m(200.0, stream_ap=0.7, ci95={"stream_ap": 0.04})), "stream_ap")
    assert row is not None and row["tolerance"] == pytest.approx(0.05)
    # one seed (ci95 None): no spread measured
    one = frontier_row(_clip(_m(200.0, stream_ap=0.7)), "stream_ap")
    assert one is not None and one["tolerance"] is None


def test_oracle_gap_from_the_oracle_frontier_curve() -> None:
    oracle = [_m(100.0, stream_ap=0.8), _m(400.0, stream_ap=1.0), _m(300.0, stream_ap=0.5)]
    row = frontier_row(_clip(_m(200.0, stream_ap=0.7), **{"oracle-frontier": oracle}), "stream_ap")
    assert row is not None
    # oracle envelope: (0, 0) - (100, 0.8) - (400, 1.0); at 200: 0.8 + 0.2 / 3
    assert row["oracle_frontier"] == pytest.approx(0.8 + 0.2 / 3)
    assert row["oracle_gap"] == pytest.approx(0.8 + 0.2 / 3 - 0.7)
    # the oracle frontier is no baseline: the envelope is unchanged
    assert row["envelope"] == pytest.approx(0.6)
    plain = frontier_row(_clip(_m(200.0, stream_ap=0.7)), "stream_ap")
    assert plain is not None and plain["oracle_frontier"] is None and plain["oracle_gap"] is None


def test_no_figure_gives_no_row() -> None:
    clip = _clip(_m(200.0, stream_ap=0.7))
    assert frontier_row(clip, "idf1") is None
    assert frontier_row(clip, "stream_ap", policy="nobody") is None
    no_baseline = {"policies": {"heedful": _m(200.0, stream_ap=0.7)}}
    row = frontier_row(no_baseline, "stream_ap")
    assert row is not None and row["envelope"] is None and row["delta"] is None and row["tolerance"] is None


def test_frontier_table_has_idf1_only_when_the_policy_has_it() -> None:
    unlabelled = frontier_table(_clip(_m(200.0, stream_ap=0.7, stream_pose_ap=0.5)))
    assert set(unlabelled) == {"box_ap", "pose_ap"}
    assert unlabelled["box_ap"]["envelope"] == pytest.approx(0.6)
    # pose envelope: (100, 0.3) - (300, 0.6): 0.45 at 200
    assert unlabelled["pose_ap"]["envelope"] == pytest.approx(0.45)
    clip = _clip(_m(200.0, stream_ap=0.7, stream_pose_ap=0.5, idf1=0.9))
    clip["policies"]["parallel"]["idf1"] = 0.6
    labelled = frontier_table(clip)
    assert set(labelled) == {"box_ap", "pose_ap", "idf1"}
    # idf1 envelope: (0, 0) - (300, 0.6): 0.4 at 200
    assert labelled["idf1"]["envelope"] == pytest.approx(0.4)
    assert labelled["idf1"]["delta"] == pytest.approx(0.5)
    box_only = frontier_table(_clip(_m(200.0, stream_ap=0.7)))
    assert set(box_only) == {"box_ap"}


def test_verdict_is_on_within_the_tolerance_else_the_deltas_sign() -> None:
    assert verdict({"delta": 0.03, "tolerance": 0.05}) == "on"
    assert verdict({"delta": -0.05, "tolerance": 0.05}) == "on"  # the boundary is on
    assert verdict({"delta": 0.06, "tolerance": 0.05}) == "above"
    assert verdict({"delta": -0.06, "tolerance": 0.05}) == "below"
    assert verdict({"delta": 0.01, "tolerance": None}) == "above"  # no interval: the sign decides
    assert verdict({"delta": None, "tolerance": 0.05}) == "-"


def test_sweep_drops_name_each_dearer_point_less_accurate_beyond_the_intervals() -> None:
    """By increasing compute whatever the order given; a drop within the larger 95 % interval of
    the pair is not one; an axis a point lacks is skipped."""
    points = [
        {"policy": "k@2", "total_ms_per_s": 300.0, "stream_ap": 0.50, "ci95": {"stream_ap": 0.01}},
        {"policy": "k@1", "total_ms_per_s": 200.0, "stream_ap": 0.60, "stream_pose_ap": 0.3, "ci95": {}},
        {"policy": "k@4", "total_ms_per_s": 400.0, "stream_ap": 0.49, "ci95": {"stream_ap": 0.02}},
    ]
    assert sweep_drops(points) == ["box_ap k@1->k@2 -0.100"]
    assert sweep_drops(points[:1]) == [] and sweep_drops([]) == []
