"""Selector (paper Eq. "selector"), per-target and budgeted selection, and the lambda controller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heedful.scheduler import (
    BudgetController,
    Decision,
    cap_targets,
    decide,
    decide_targets,
    priced_out,
    select_within_budget,
)


@pytest.mark.parametrize(
    ("reward", "g1", "run"),
    [(1.0, False, True), (1e-12, False, True), (0.0, False, False), (-3.0, False, False), (-3.0, True, True)],
)
def test_decide(reward: float, g1: bool, run: bool) -> None:
    assert decide(reward, g1) is run


def test_decide_targets() -> None:
    gains = np.array([5.0, 1.0, 3.0, 0.0])
    cost = np.array([2.0, 2.0, 2.0, 2.0])
    # lambda 1: rewards 3, -1, 1, -2; target 3 hard-triggered
    got = decide_targets(gains, cost, 1.0, np.array([False, False, False, True]))
    np.testing.assert_array_equal(got, [True, False, True, True])
    assert decide_targets(np.zeros(0), np.zeros(0), 1.0, np.zeros(0, bool)).shape == (0,)


@pytest.mark.parametrize(
    ("cap", "want"),
    [
        (None, [True, False, True, True, True]),
        (10, [True, False, True, True, True]),
        (4, [True, False, True, True, True]),
        (2, [False, False, True, False, True]),  # the two highest priorities among the chosen
        (1, [False, False, False, False, True]),
        (0, [False, False, False, False, False]),
    ],
)
def test_cap_targets_keeps_the_highest_priorities(cap: int | None, want: list[bool]) -> None:
    run = np.array([True, False, True, True, True])
    priority = np.array([1.0, 99.0, 5.0, 2.0, 7.0])  # the unchosen one is never added
    np.testing.assert_array_equal(cap_targets(run, priority, cap), want)


def test_cap_targets_breaks_ties_by_order() -> None:
    got = cap_targets(np.ones(4, bool), np.array([1.0, 3.0, 3.0, 3.0]), 2)
    np.testing.assert_array_equal(got, [False, True, True, False])


def _d(name: str, reward: float, cost: float, g1: bool = False) -> Decision:
    return Decision(name, g1, "why" if g1 else "", reward + cost, cost, 1.0, reward, False)


def test_select_within_budget_g1_first_then_reward_per_ms() -> None:
    decisions = [
        _d("a", reward=10.0, cost=10.0),  # 1 per ms
        _d("b", reward=6.0, cost=2.0),  # 3 per ms
        _d("c", reward=-1.0, cost=1.0),  # negative: never optional
        _d("g", reward=-5.0, cost=5.0, g1=True),  # hard trigger: always
        _d("e", reward=4.0, cost=4.0),  # 1 per ms
    ]
    out = select_within_budget(decisions, budget_ms=12.0)
    # g (5 ms) then b (2 ms, 7 total); a (10 ms) does not fit; e (4 ms, 11 total) fits
    assert {d.module: d.run for d in out} == {"a": False, "b": True, "c": False, "g": True, "e": True}
    assert out is decisions


def test_select_within_budget_hard_triggers_exceed_budget() -> None:
    out = select_within_budget([_d("g", -1.0, 50.0, g1=True), _d("b", 5.0, 1.0)], budget_ms=10.0)
    assert [d.run for d in out] == [True, False]


def test_select_within_budget_resets_previous_run_flags() -> None:
    d = _d("x", -1.0, 1.0)
    d.run = True
    assert select_within_budget([d], 100.0)[0].run is False


def test_decision_to_dict() -> None:
    d = Decision("pose", True, "person entered", 2.0, 10.0, 0.5, -3.0, True, {7: {"gain": 2.0}})
    out = d.to_dict()
    assert out["lambda"] == 0.5 and out["run"] is True and out["targets"] == {"7": {"gain": 2.0}}
    assert "targets" not in _d("a", 1.0, 1.0).to_dict()


# --- budget controller --------------------------------------------------------------------------------


def _simulate(target: float, lam0: float, seconds: float, cost: float = 20.0, slope: float = 10.0):
    """A module whose gain grows linearly with the time since it last ran (slope nats/s) and that
    runs when gain > lambda cost, at 30 FPS. Returns per-frame usage (ms) and the lambdas."""
    ctrl = BudgetController(target_ms_per_s=target, lam=lam0)
    dt = 1.0 / 30
    last = 0.0
    used, lams = [], []
    for k in range(1, int(seconds * 30) + 1):
        t = k * dt
        run = slope * (t - last) > ctrl.lam * cost
        if run:
            last = t
        ms = cost if run else 0.0
        used.append(ms)
        lams.append(ctrl.update(dt, ms))
    return np.array(used), np.array(lams)


@pytest.mark.parametrize("target", [60.0, 200.0, 400.0])
@pytest.mark.parametrize("lam0", [1.0, 50.0, 1e-4])
def test_budget_controller_converges(target: float, lam0: float) -> None:
    used, lams = _simulate(target, lam0, seconds=20.0)
    assert np.all(lams > 0)
    rate_late = used[10 * 30 :].sum() / 10.0  # ms per s over seconds 10-20
    assert rate_late == pytest.approx(target, rel=0.1)
    # the price settles near the one that gives the target: period T = cost / target * 1000 ms,
    # lambda* = slope T / cost (up to frame quantisation)
    lam_star = 10.0 * (20.0 / target) / 20.0
    assert lams[-1] == pytest.approx(lam_star, rel=0.4)


def test_budget_controller_converges_within_a_few_seconds() -> None:
    used, _ = _simulate(200.0, 1.0, seconds=8.0)
    assert used[5 * 30 :].sum() / 3.0 == pytest.approx(200.0, rel=0.1)


def test_budget_controller_direction_and_first_rate() -> None:
    c = BudgetController(target_ms_per_s=100.0, lam=1.0)
    lam = c.update(0.1, 50.0)  # 500 ms/s: too much compute raises the price
    # the rate starts at the target (the prior) and moves by a = dt / window = 0.1 toward 500
    assert c.rate == pytest.approx(100.0 + 0.1 * (500.0 - 100.0))
    assert lam == pytest.approx(math.exp(c.gain_per_s * 0.1 * (140.0 / 100.0 - 1.0)))  # the relative error
    c2 = BudgetController(target_ms_per_s=100.0, lam=1.0)
    assert c2.update(0.1, 1.0) < 1.0  # 10 ms/s: too little lowers it
    c2.update(0.1, 50.0)
    assert c2.rate == pytest.approx(91.0 + 0.1 * (500.0 - 91.0))


def test_budget_controller_caps_the_error_of_a_burst() -> None:
    c = BudgetController(target_ms_per_s=10.0, lam=1.0, window_s=0.1)
    lam = c.update(0.1, 100.0)  # a = 1: the rate jumps to 1000 ms/s, 99 times the target's error
    assert c.rate == pytest.approx(1000.0)
    assert lam == pytest.approx(math.exp(c.gain_per_s * 0.1 * 4.0))  # capped at 4


def test_budget_controller_holds_the_mean_rate_not_the_geometric_one() -> None:
    """A module whose compute swings (runs are lumpy) is held at the budget in the mean: the price
    a run must beat is lambda times its cost, and the module's rate falls as lambda rises."""
    rng = np.random.default_rng(0)
    c = BudgetController(target_ms_per_s=100.0, lam=1.0)
    spent = []
    for _ in range(30_000):  # 1000 s at 30 FPS: a run of 40 ms when its random gain beats the price
        ms = 40.0 if rng.exponential(1.0) > 3.0 * c.lam else 0.0
        spent.append(ms)
        c.update(1.0 / 30.0, ms)
    rate = sum(spent[3000:]) / (len(spent[3000:]) / 30.0)
    assert rate == pytest.approx(100.0, rel=0.03)


def test_budget_controller_ignores_non_positive_dt_and_clips() -> None:
    c = BudgetController(target_ms_per_s=10.0, lam=2.0)
    assert c.update(0.0, 100.0) == 2.0 and c.update(-1.0, 100.0) == 2.0
    assert math.isnan(c.rate)
    c = BudgetController(target_ms_per_s=10.0, lam=1.0, lam_min=0.5, lam_max=1.5)
    for _ in range(1000):
        c.update(1.0, 0.0)
    assert c.lam == 0.5
    for _ in range(1000):
        c.update(1.0, 1e6)
    assert c.lam == 1.5


def test_budget_controller_holds_an_under_spend_nothing_more_could_buy() -> None:
    """Anti-windup: under budget with no run declined by the price (everything wanted ran) for a
    whole rate window, the price holds; one declined run lets it fall again; over budget it rises
    either way."""
    c = BudgetController(target_ms_per_s=100.0, lam=1.0, window_s=0.5)
    lams = [c.update(0.1, 1.0, priced_out=False) for _ in range(10)]
    assert all(b < a for a, b in zip(lams[:3], lams[1:4]))  # saturated for less than a window: falls
    assert len(set(lams[5:])) == 1  # then held
    low = c.update(0.1, 1.0, priced_out=True)
    assert low < lams[-1] and c.update(0.1, 1.0, priced_out=False) < low
    before = c.lam
    assert c.update(0.1, 1000.0, priced_out=False) > before  # over budget: rises


def test_budget_controller_as_a_ceiling_never_prices_below_its_start() -> None:
    c = BudgetController(target_ms_per_s=100.0, lam=0.5, ceiling=True)
    assert min(c.update(0.1, 0.0) for _ in range(50)) == 0.5  # an under-spend leaves the base price
    assert c.update(0.1, 100.0) > 0.5  # an over-spend still raises it


def _decision(module: str, gain: float, lam: float, run: bool, per: dict | None = None) -> Decision:
    return Decision(module, False, "", gain, 10.0, lam, gain - lam * 10.0, run, per or {})


def test_priced_out_is_a_positive_gain_the_price_declined() -> None:
    assert priced_out([_decision("detector", 2.0, 1.0, run=False)])  # 2 < 10: declined by the price
    assert not priced_out([_decision("detector", 2.0, 1.0, run=True)])
    assert not priced_out([_decision("detector", 0.0, 1.0, run=False)])  # nothing to buy at any price
    assert not priced_out([_decision("detector", 20.0, 1.0, run=False)])  # worth it, not started: busy
    assert not priced_out([])
    per = {1: {"gain": 5.0, "reward": -5.0, "run": True}, 2: {"gain": 3.0, "reward": 1.0, "run": False}}
    # person 2 beat its price and was left out (one run holds so many): not the price's doing
    assert not priced_out([_decision("pose", 8.0, 1.0, run=True, per=per)])
    per[2] = {"gain": 3.0, "reward": -7.0, "run": False}
    assert priced_out([_decision("pose", 8.0, 1.0, run=True, per=per)])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"target_ms_per_s": 0.0, "lam": 1.0}, "budget target"),
        ({"target_ms_per_s": -5.0, "lam": 1.0}, "budget target"),
        ({"target_ms_per_s": float("nan"), "lam": 1.0}, "budget target"),
        ({"target_ms_per_s": 10.0, "lam": 0.0}, "BudgetController.lam"),
        ({"target_ms_per_s": 10.0, "lam": -1.0}, "BudgetController.lam"),
    ],
)
def test_budget_controller_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        BudgetController(**kwargs)


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_budget_controller_survives_an_hour_long_step_and_a_sub_resolution_one() -> None:
    """Found by tests/test_fuzz_scheduler.py: exp overflowed on an hour-long step, and a step below
    float resolution made the compute rate infinite."""
    ctrl = BudgetController(target_ms_per_s=1.0, lam=1.0)
    assert ctrl.update(3600.0, 1e9) == pytest.approx(ctrl.lam_max)
    assert ctrl.update(3600.0, 0.0) == pytest.approx(ctrl.lam_min)
    ctrl = BudgetController(target_ms_per_s=1.0, lam=1.0)
    ctrl.update(5e-324, 1e9)
    assert math.isfinite(ctrl.rate) and ctrl.lam_min <= ctrl.lam <= ctrl.lam_max
