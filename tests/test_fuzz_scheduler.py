"""Property-based fuzzing of the selector and the budget controller (scheduler.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heedful.scheduler import BudgetController, Decision, decide, decide_targets, select_within_budget

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # overflow, log(0): bugs too

FUZZ = settings(max_examples=100, deadline=None)
finite = st.floats(-1e12, 1e12)


@FUZZ
@given(
    gains=st.lists(finite, max_size=50),
    cost=st.floats(0.0, 1e6),
    lam=st.floats(0.0, 1e6),
    g1=st.lists(st.booleans()),
)
def test_per_target_selection(gains: list[float], cost: float, lam: float, g1: list[bool]) -> None:
    n = len(gains)
    hard = np.array((g1 + [False] * n)[:n], dtype=bool)
    chosen = decide_targets(np.array(gains), np.full(n, cost), lam, hard)
    assert chosen.shape == (n,) and chosen.dtype == bool
    assert np.all(chosen[hard]), "a hard trigger always runs"
    rewards = np.array(gains) - lam * cost
    assert np.array_equal(chosen, hard | (rewards > 0))
    for g, h in zip(gains, hard):
        assert decide(g - lam * cost, bool(h)) == bool(h or g - lam * cost > 0)


@st.composite
def decisions(draw: st.DrawFn) -> list[Decision]:
    out = []
    for i in range(draw(st.integers(0, 8))):
        cost = draw(st.floats(0.0, 1e4))
        reward = draw(finite)
        out.append(Decision(f"m{i}", draw(st.booleans()), "", 0.0, cost, 1.0, reward, False))
    return out


@FUZZ
@given(ds=decisions(), budget=st.floats(0.0, 1e5))
def test_budgeted_selection_respects_the_budget(ds: list[Decision], budget: float) -> None:
    out = select_within_budget(ds, budget)
    assert out is ds
    hard = [d for d in ds if d.g1]
    assert all(d.run for d in hard)
    optional = [d for d in ds if d.run and not d.g1]
    assert all(d.reward > 0 for d in optional)
    used = sum(d.cost_ms for d in hard)
    assert not optional or used + sum(d.cost_ms for d in optional) <= budget + 1e-9


@FUZZ
@given(
    target=st.floats(1e-6, 1e6),
    lam=st.floats(1e-6, 1e6),
    steps=st.lists(
        st.tuples(st.one_of(st.floats(-1.0, 3600.0), st.sampled_from([0.0, 1e-9])), st.floats(0.0, 1e9)),
        max_size=60,
    ),
)
def test_budget_controller_keeps_lambda_finite_and_bounded(
    target: float, lam: float, steps: list[tuple[float, float]]
) -> None:
    ctrl = BudgetController(target_ms_per_s=target, lam=lam)
    for dt, ms in steps:
        before = ctrl.lam
        after = ctrl.update(dt, ms)
        assert math.isfinite(after) and ctrl.lam_min <= after <= ctrl.lam_max or after == before
        if dt <= 0:
            assert after == before, "a step that does not move time changes nothing"
        assert math.isfinite(ctrl.rate) or math.isnan(ctrl.rate)
