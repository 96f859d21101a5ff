"""Time steps from timestamps: repaired to be strictly increasing, repairs recorded."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heedful.timebase import TimeBase


def test_regular_stream() -> None:
    tb = TimeBase()
    assert tb.advance(10.0, 0) == (10.0, None)
    t, dt = tb.advance(10.04, 1)
    assert t == 10.04 and dt == pytest.approx(0.04)
    assert tb.mean_dt == pytest.approx(0.04) and tb.repairs == [] and tb.repair_count == 0


def test_mean_dt_is_median_of_recent_steps_and_fallback() -> None:
    tb = TimeBase(fallback_dt=0.05)
    assert tb.mean_dt == 0.05
    for t in (0.0, 0.1, 0.2, 0.25, 0.35):  # steps 0.1, 0.1, 0.05, 0.1
        tb.advance(t)
    assert tb.mean_dt == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("raw", "reason"),
    [(1.0, "repeated"), (0.5, "backward"), (float("nan"), "not finite"), (float("inf"), "not finite")],
)
def test_bad_timestamp_repaired_and_recorded(raw: float, reason: str) -> None:
    tb = TimeBase()
    tb.advance(0.9, 0)
    tb.advance(1.0, 1)  # step 0.1
    t, dt = tb.advance(raw, 2)
    assert t == pytest.approx(1.1) and dt == pytest.approx(0.1)
    assert tb.repair_count == 1
    rec = tb.repairs[0]
    assert rec["index"] == 2 and rec["reason"] == reason and rec["repaired_t"] == pytest.approx(1.1)
    assert rec["raw_t"] == raw or (math.isnan(raw) and math.isnan(rec["raw_t"]))
    # the stream goes on from the repaired time
    t, dt = tb.advance(1.2, 3)
    assert t == 1.2 and dt == pytest.approx(0.1)


def test_repair_before_any_step_uses_fallback() -> None:
    tb = TimeBase(fallback_dt=1 / 30)
    tb.advance(5.0)
    t, dt = tb.advance(5.0)
    assert dt == pytest.approx(1 / 30) and t == pytest.approx(5.0 + 1 / 30)


def test_non_finite_first_timestamp_starts_at_zero_and_is_recorded() -> None:
    tb = TimeBase()
    assert tb.advance(float("nan"), 0) == (0.0, None)
    assert tb.repair_count == 1 and tb.repairs[0]["reason"] == "not finite"


def test_repairs_list_bounded_count_not() -> None:
    tb = TimeBase(max_repairs=3)
    tb.advance(0.0)
    for i in range(10):
        tb.advance(0.0, i)
    assert tb.repair_count == 10 and len(tb.repairs) == 3


def test_step_below_float_resolution_still_moves_forward() -> None:
    """Tiny earlier steps then a large time: previous + median step would round to previous."""
    tb = TimeBase()
    for t in (0.0, 1e-20, 2e-20, 1e6):
        tb.advance(t)
    t, dt = tb.advance(float("nan"))
    assert t > 1e6 and dt > 0


timestamps = st.one_of(
    st.floats(-1e9, 1e9),
    st.just(float("nan")),
    st.just(float("inf")),
    st.just(float("-inf")),
    st.sampled_from([0.0, 1.0, 1.0 + 1e-12, 1e6]),
)


@settings(max_examples=100, deadline=None)
@given(ts=st.lists(timestamps, min_size=1, max_size=60))
def test_dt_always_positive_and_times_strictly_increase(ts: list[float]) -> None:
    tb = TimeBase()
    prev = None
    for i, raw in enumerate(ts):
        t, dt = tb.advance(raw, i)
        assert math.isfinite(t)
        if prev is None:
            assert dt is None
        else:
            assert dt is not None and dt > 0 and math.isfinite(dt)
            assert t > prev and dt == t - prev
        prev = t
    bad = sum(1 for i, raw in enumerate(ts) if not math.isfinite(raw))
    assert tb.repair_count >= bad
    assert all(r["reason"] in ("repeated", "backward", "not finite") for r in tb.repairs)


def test_a_frame_is_held_at_most_one_frame_period() -> None:
    from heedful.timebase import hold_window

    assert hold_window(0.1, 1 / 30) == pytest.approx(1 / 30)
    assert hold_window(0.01, 1 / 30) == 0.01
    assert hold_window(0.05, float("nan")) == 0.05 and hold_window(0.0, 0.1) == 0.0
    # "frame": the frame period, and no hold while the period is not known
    assert hold_window(float("inf"), 1 / 30) == pytest.approx(1 / 30)
    assert hold_window(float("inf"), float("nan")) == 0.0


def test_a_hold_is_seconds_or_a_frame() -> None:
    from heedful.timebase import check_hold

    assert check_hold(0.03) == 0.03 and check_hold(0) == 0.0
    assert check_hold("frame") == float("inf")
    for bad in (-0.01, float("nan"), "soon", True, None):
        with pytest.raises(ValueError, match="'frame'"):
            check_hold(bad)  # type: ignore[arg-type]


def test_a_held_frame_waits_for_a_run_it_started_only_when_the_hold_allows() -> None:
    from heedful.timebase import waits_for

    period = 1 / 30
    # held for a frame: only a run whose estimate lands within the window
    assert waits_for(float("inf"), period, 0.021) and not waits_for(float("inf"), period, 0.076)
    # a fixed hold: any run, waited out up to the hold
    assert waits_for(0.03, 0.03, 0.076)
    # no window (no hold, or a frame before the period is known): never
    assert not waits_for(0.0, 0.0, 0.001) and not waits_for(float("inf"), 0.0, 0.001)
