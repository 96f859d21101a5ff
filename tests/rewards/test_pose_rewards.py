"""Pose gains (paper IV-B: s_hat, sigma, H_pre, H_pose, G2) and heedful's held-estimate gain."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heedful.rewards import pose as pr

EPS = 1e-3
L = math.log(2 * math.pi * math.e)


# --- confidence extrapolation ------------------------------------------------------------------------


def test_log_2pi_e() -> None:
    assert pr.LOG_2PI_E == pytest.approx(L)


@pytest.mark.parametrize(
    ("t_now", "expected"),
    [
        (2.0, [0.6, 0.9]),  # at the last run: the last confidences
        (3.0, [0.8, 0.85]),  # slopes +0.2 /s and -0.05 /s, one second ahead
        (2.5, [0.7, 0.875]),
        (5.0, [1 - EPS, 0.75]),  # 1.2 clamped to 1 - eps
        (30.0, [1 - EPS, EPS]),  # -0.5 clamped to eps
    ],
)
def test_extrapolate_confidence_by_hand(t_now: float, expected: list[float]) -> None:
    out = pr.extrapolate_confidence(np.array([0.6, 0.9]), np.array([0.4, 0.95]), 2.0, 1.0, t_now, EPS)
    np.testing.assert_allclose(out, expected)


def test_extrapolate_uses_seconds_not_frames() -> None:
    """Runs 0.5 s apart: the per-second slope is twice the per-run difference."""
    out = pr.extrapolate_confidence(np.array([0.5]), np.array([0.4]), 1.5, 1.0, 2.0, EPS)
    np.testing.assert_allclose(out, [0.6])


@pytest.mark.parametrize(("s_prev", "t_prev"), [(None, None), (np.array([0.1, 0.1]), None), (None, 1.0)])
def test_no_previous_run_slope_zero(s_prev: np.ndarray | None, t_prev: float | None) -> None:
    out = pr.extrapolate_confidence(np.array([0.6, 1.0]), s_prev, 2.0, t_prev, 50.0, EPS)
    np.testing.assert_allclose(out, [0.6, 1 - EPS])  # clamped even without extrapolation


@pytest.mark.parametrize("t_prev", [2.0, 3.0, float("nan")])
def test_equal_or_later_previous_timestamp_slope_zero(t_prev: float) -> None:
    out = pr.extrapolate_confidence(np.array([0.6, 0.0]), np.array([0.1, 0.9]), 2.0, t_prev, 10.0, EPS)
    np.testing.assert_allclose(out, [0.6, EPS])


def test_extrapolate_batched_per_person_times() -> None:
    s_last = np.array([[0.5, 0.5], [0.5, 0.5]])
    s_prev = np.array([[0.4, 0.6], [0.5, 0.5]])
    out = pr.extrapolate_confidence(s_last, s_prev, np.array([1.0, 1.0]), np.array([0.0, 0.0]), 2.0, EPS)
    np.testing.assert_allclose(out, [[0.6, 0.4], [0.5, 0.5]])
    # person 1's previous run at the same time as its last: slope 0 for that row only
    out = pr.extrapolate_confidence(s_last, s_prev, np.array([1.0, 1.0]), np.array([0.0, 1.0]), 2.0, EPS)
    np.testing.assert_allclose(out, [[0.6, 0.4], [0.5, 0.5]])


@settings(max_examples=80, deadline=None)
@given(
    s=st.lists(st.floats(0, 1), min_size=2, max_size=2),
    p=st.lists(st.floats(0, 1), min_size=2, max_size=2),
    span=st.floats(1e-3, 10),
    ahead=st.floats(0, 100),
    eps=st.floats(1e-6, 0.4),
)
def test_extrapolate_always_in_open_interval(s: list, p: list, span: float, ahead: float, eps: float) -> None:
    out = pr.extrapolate_confidence(np.array(s), np.array(p), 10.0, 10.0 - span, 10.0 + ahead, eps)
    assert np.all(out >= eps) and np.all(out <= 1 - eps)


# --- sigma and entropies -----------------------------------------------------------------------------


def test_sigma_base_by_hand() -> None:
    # w 40, h 90 -> sqrt(w h) = 60; 2 k sqrt(wh)
    base = pr.sigma_base(np.array([0.026, 0.1]), np.array([40.0, 1.0]), np.array([90.0, 0.5]))
    np.testing.assert_allclose(
        base, [[2 * 0.026 * 60, 2 * 0.1 * 60], [2 * 0.026, 2 * 0.1]]
    )  # area floored at 1


def test_keypoint_sigma_by_hand() -> None:
    base = np.array([[3.0, 10.0]])
    s = np.array([[math.exp(-1), math.exp(-0.1)]])
    np.testing.assert_allclose(pr.keypoint_sigma(s, base), [[3.0, 1.0]])
    np.testing.assert_allclose(pr.keypoint_sigma(s, base, floor_px=2.0), [[3.0, 2.0]])


def test_box_entropy_by_hand() -> None:
    got = pr.box_entropy(np.array([40.0]), np.array([90.0]), np.array([2.0]), np.array([3.0]))
    np.testing.assert_allclose(got, [math.log(42 * 93)])
    assert np.isfinite(pr.box_entropy(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))).all()


BOX_ENT = np.array([math.log(42 * 93)])
SIGMA = np.array([[3.0, 5.0]])


def test_h_pre_by_hand() -> None:
    # D sum_s r_s ln[(w + sigma_w)(h + sigma_h)]: D = 2, r = 0.5
    np.testing.assert_allclose(pr.h_pre(np.array([2]), BOX_ENT, np.array([0.5])), [math.log(42 * 93)])


@pytest.mark.parametrize(
    ("produced", "expected"),
    [
        ([True, True], 0.5 * (2 * L + 2 * math.log(3) + 2 * math.log(5))),
        ([True, False], 0.5 * (L + 2 * math.log(3))),  # only produced keypoints count in D
        ([False, False], 0.0),
    ],
)
def test_h_pose_by_hand(produced: list[bool], expected: float) -> None:
    got = pr.h_pose(SIGMA, np.array([produced]), np.array([0.5]))
    np.testing.assert_allclose(got, [expected])


def test_h_pose_ignores_sigma_of_unproduced_keypoints() -> None:
    sigma = np.array([[3.0, 0.0]])  # sigma 0 of an unproduced keypoint must not give -inf
    got = pr.h_pose(sigma, np.array([[True, False]]), np.ones(1))
    np.testing.assert_allclose(got, [L + 2 * math.log(3)])


@pytest.mark.parametrize("produced", [[True, True], [True, False]])
def test_gain_paper_is_h_pre_minus_h_pose(produced: list[bool]) -> None:
    prod = np.array([produced])
    rel = np.array([0.7])
    count = prod.sum(axis=1)
    want = pr.h_pre(count, BOX_ENT, rel) - pr.h_pose(SIGMA, prod, rel)
    np.testing.assert_allclose(pr.gain_paper(BOX_ENT, SIGMA, prod, rel), want)
    # and by hand for one produced keypoint
    if produced == [True, False]:
        np.testing.assert_allclose(want, [0.7 * (math.log(42 * 93) - L - 2 * math.log(3))])


def test_gain_paper_two_people_relevance() -> None:
    box_ent = np.array([math.log(100.0), math.log(400.0)])
    sigma = np.array([[1.0, 1.0], [2.0, 2.0]])
    prod = np.ones((2, 2), bool)
    got = pr.gain_paper(box_ent, sigma, prod, np.array([1.0, 0.5]))
    np.testing.assert_allclose(
        got, [2 * math.log(100) - 2 * L, 0.5 * (2 * math.log(400) - 2 * L - 4 * math.log(2))]
    )


# --- heedful's held-estimate gain ----------------------------------------------------------------------


def test_held_variance_by_hand() -> None:
    got = pr.held_variance(np.array([[1.0, 2.0]]), np.array([3.0]), np.array([4.0]))
    np.testing.assert_allclose(got, [[8.0, 11.0]])
    got = pr.held_variance(np.array([[1.0, 2.0]]), np.array([-3.0]), np.array([-1.0]))  # no shrinking
    np.testing.assert_allclose(got, [[1.0, 4.0]])


def test_gain_heedful_by_hand() -> None:
    held = np.array([[16.0, 25.0]])
    after = np.array([[2.0, 5.0]])
    prod = np.ones((1, 2), bool)
    # kp 0: ln 16 - 2 ln 2 = ln 4; kp 1: held var == sigma_after^2 -> 0
    np.testing.assert_allclose(
        pr.gain_heedful(held, after, BOX_ENT, prod, np.array([0.5])), [0.5 * math.log(4)]
    )


def test_gain_heedful_zero_right_after_a_run() -> None:
    sigma = np.array([[1.5, 4.0, 9.0]])
    got = pr.gain_heedful(sigma**2, sigma, np.array([50.0]), np.ones((1, 3), bool), np.ones(1))
    np.testing.assert_allclose(got, [0.0], atol=1e-12)
    # a held estimate better than the run could give (shrunk variance) is never negative
    got = pr.gain_heedful(0.5 * sigma**2, sigma, np.array([50.0]), np.ones((1, 3), bool), np.ones(1))
    np.testing.assert_array_equal(got, [0.0])


def test_gain_heedful_capped_by_box_entropy() -> None:
    after = np.array([[2.0, 2.0]])
    prod = np.array([[True, False]])
    cap = BOX_ENT[0] - (L + 2 * math.log(2))
    for held in (1e6, 1e12, np.inf):  # never posed: infinite held variance
        got = pr.gain_heedful(np.full((1, 2), held), after, BOX_ENT, prod, np.ones(1))
        np.testing.assert_allclose(got, [cap])


@settings(max_examples=80, deadline=None)
@given(
    s1=st.floats(EPS, 1 - EPS),
    s2=st.floats(EPS, 1 - EPS),
    w=st.floats(5, 1000),
    h=st.floats(5, 1000),
    k=st.floats(0.02, 0.2),
    held=st.floats(1.0, 1e8),
)
def test_pose_gains_rise_with_confidence_and_stay_finite(
    s1: float, s2: float, w: float, h: float, k: float, held: float
) -> None:
    lo, hi = sorted((s1, s2))
    base = pr.sigma_base(np.array([k]), np.array([w]), np.array([h]))
    box_ent = pr.box_entropy(np.array([w]), np.array([h]), np.array([1.0]), np.array([1.0]))
    prod = np.ones((1, 1), bool)
    rel = np.ones(1)

    def gains(s: float) -> tuple[float, float]:
        sig_paper = pr.keypoint_sigma(np.array([[s]]), base)
        sig_heed = pr.keypoint_sigma(np.array([[s]]), base, floor_px=1.0)
        paper = float(pr.gain_paper(box_ent, sig_paper, prod, rel)[0])
        heed = float(pr.gain_heedful(np.array([[held]]), sig_heed, box_ent, prod, rel)[0])
        return paper, heed

    p_lo, h_lo = gains(lo)
    p_hi, h_hi = gains(hi)
    assert all(np.isfinite([p_lo, h_lo, p_hi, h_hi]))
    assert p_hi >= p_lo and h_hi >= h_lo
    if hi > lo * (1 + 1e-6):
        assert p_hi > p_lo  # no floor in the paper's sigma: strictly increasing
    assert h_lo >= 0.0


@settings(max_examples=80, deadline=None)
@given(
    tau1=st.floats(0, 10),
    dtau=st.floats(0, 10),
    drift=st.floats(0.01, 0.5),
    scale=st.floats(10, 500),
    sigma_run=st.floats(0.5, 50),
)
def test_gain_heedful_grows_with_time_since_run(
    tau1: float, dtau: float, drift: float, scale: float, sigma_run: float
) -> None:
    sigma = np.array([[sigma_run, 2 * sigma_run]])
    box_ent = np.array([2 * math.log(scale * 3)])
    prod = np.ones((1, 2), bool)

    def gain(tau: float) -> float:
        var = pr.held_variance(sigma, np.zeros(1), np.array([(drift * scale) ** 2 * tau]))
        return float(pr.gain_heedful(var, sigma, box_ent, prod, np.ones(1))[0])

    g1, g2 = gain(tau1), gain(tau1 + dtau)
    assert gain(0.0) == pytest.approx(0.0, abs=1e-12)
    assert 0.0 <= g1 <= g2


def test_gain_heedful_strictly_grows_until_the_cap() -> None:
    sigma = np.array([[2.0]])
    box_ent = np.array([math.log(100.0 * 200.0)])
    prod = np.ones((1, 1), bool)
    drift_var_per_s = (0.25 * math.sqrt(100.0 * 200.0)) ** 2

    def gain(tau: float) -> float:
        var = pr.held_variance(sigma, np.zeros(1), np.array([drift_var_per_s * tau]))
        return float(pr.gain_heedful(var, sigma, box_ent, prod, np.ones(1))[0])

    values = [gain(tau) for tau in (0.0, 0.01, 0.1, 0.5)]
    assert values[0] == 0.0 and all(b > a for a, b in zip(values, values[1:]))
    assert gain(1e6) == pytest.approx(box_ent[0] - (L + 2 * math.log(2.0)))  # capped


def test_reshape_variance_by_hand() -> None:
    # box grew by 6 px in width and 12 px in height: 1/3 * (36 + 144) / 2 = 30 px^2
    got = pr.reshape_variance(np.array([[106.0, 212.0]]), np.array([[100.0, 200.0]]))
    np.testing.assert_allclose(got, [30.0])
    np.testing.assert_allclose(
        pr.reshape_variance(np.array([[94.0, 188.0]]), np.array([[100.0, 200.0]])), [30.0]
    )
    np.testing.assert_allclose(
        pr.reshape_variance(np.array([[94.0, 188.0]]), np.array([[100.0, 200.0]]), 0.0), [0.0]
    )
    got = pr.held_variance(np.array([[1.0, 2.0]]), np.array([3.0]), np.array([4.0]), np.array([30.0]))
    np.testing.assert_allclose(got, [[38.0, 41.0]])
