"""Detector gains (paper IV-A G2 and heedful's mutual information), discovery term."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heedful.rewards import detection as d
from heedful.rewards.common import reward
from heedful.tracking import kalman
from heedful.tracking.kalman import KalmanParams

P = KalmanParams()
REF = 1.0 / 30

HPH = np.stack([np.diag([4.0, 16.0, 4.0, 16.0]), np.eye(4)])
R = np.stack([np.diag([1.0, 4.0, 1.0, 4.0]), 4.0 * np.eye(4)])


def test_gain_paper_by_hand() -> None:
    # track 0: det(HPH)/det(R) = 4^4 -> 1/2 * 4 ln 4 = 2 ln 4
    # track 1: det ratio (1/4)^4 -> 1/2 * 4 ln(1/4) = -2 ln 4
    g = d.gain_paper(HPH, R, np.array([1.0, 1.0]))
    np.testing.assert_allclose(g, [2 * math.log(4), -2 * math.log(4)])
    g = d.gain_paper(HPH, R, np.array([0.5, 0.25]))
    np.testing.assert_allclose(g, [math.log(4), -0.5 * math.log(4)])


def test_gain_mutual_information_by_hand() -> None:
    # track 0: det(HPH + R)/det(R) = 5^4 -> 2 ln 5; track 1: (5/4)^4 -> 2 ln 1.25
    g = d.gain_mutual_information(HPH, R, np.array([1.0, 1.0]))
    np.testing.assert_allclose(g, [2 * math.log(5), 2 * math.log(1.25)])
    g = d.gain_mutual_information(HPH, R, np.array([0.0, 0.5]))
    np.testing.assert_allclose(g, [0.0, math.log(1.25)])


def test_gain_mi_non_diagonal_by_hand() -> None:
    hph = np.eye(4)[None].copy()
    hph[0, 0, 1] = hph[0, 1, 0] = 0.5
    r = np.eye(4)[None]
    # det(I + HPH) = det([[2, .5], [.5, 2]]) * 2 * 2 = 3.75 * 4
    assert d.gain_mutual_information(hph, r, np.ones(1))[0] == pytest.approx(0.5 * math.log(15.0))


def test_empty_gains() -> None:
    z = np.zeros((0, 4, 4))
    assert d.gain_paper(z, z, np.zeros(0)).shape == (0,)
    assert d.gain_mutual_information(z, z, np.zeros(0)).shape == (0,)


def test_reward_is_gain_minus_priced_cost() -> None:
    assert reward(3.0, 0.5, 4.0) == pytest.approx(1.0)
    assert reward(1.0, 0.5, 4.0) == pytest.approx(-1.0)


def _track(w: float = 20.0, h: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """A track just updated by a detection (posterior after init + one predict + update)."""
    z = np.array([[100.0, 80.0, w, h]])
    mean, cov = kalman.initiate(z, P)
    mean, cov = kalman.predict(mean, cov, REF, P)
    return kalman.update(mean, cov, z, P)


def _gains(mean: np.ndarray, cov: np.ndarray, relevance: float = 1.0) -> tuple[float, float]:
    _, hph, r = kalman.project(mean, cov, P)
    rel = np.array([relevance])
    return float(d.gain_paper(hph, r, rel)[0]), float(d.gain_mutual_information(hph, r, rel)[0])


def _converged_track() -> tuple[np.ndarray, np.ndarray]:
    z = np.array([[100.0, 80.0, 20.0, 40.0]])
    mean, cov = kalman.initiate(z, P)
    for _ in range(30):
        mean, cov = kalman.predict(mean, cov, REF, P)
        mean, cov = kalman.update(mean, cov, z, P)
    return mean, cov


def test_paper_gain_negative_right_after_update() -> None:
    """Right after an update the state is tighter than one measurement: det(HPH) < det(R)."""
    mean, cov = _track()
    paper, mi = _gains(mean, cov)
    assert paper < 0 < mi
    mean, cov = _converged_track()
    assert _gains(mean, cov)[0] < 0
    # a short step (a 120 FPS camera) of a still track: the prior is still tighter than R
    m1, c1 = kalman.predict(mean, cov, 1 / 120, P, np.array([0.1]))
    assert _gains(m1, c1)[0] < 0
    # one 30 FPS frame adds Q = R on the position block (BoT-SORT's weights), so G2 > 0 there
    m2, c2 = kalman.predict(mean, cov, REF, P)
    assert _gains(m2, c2)[0] > 0


@pytest.mark.parametrize("which", [0, 1])
def test_gains_grow_with_time_since_update(which: int) -> None:
    mean, cov = _track()
    values = []
    for tau in (REF, 2 * REF, 0.5, 1.0, 5.0):
        m, c = kalman.predict(mean, cov, tau, P)
        values.append(_gains(m, c)[which])
    assert all(b > a for a, b in zip(values, values[1:]))


sizes = st.floats(1.0, 2000.0)


@settings(max_examples=80, deadline=None)
@given(
    w=sizes,
    h=sizes,
    tau=st.floats(1e-3, 5.0),
    more=st.floats(1e-3, 5.0),
    scale=st.floats(0.01, 10.0),
    more_scale=st.floats(0.01, 10.0),
    rel=st.floats(0.01, 1.0),
)
def test_mi_gain_properties(
    w: float, h: float, tau: float, more: float, scale: float, more_scale: float, rel: float
) -> None:
    mean, cov = _track(w, h)
    s = np.array([scale])
    m1, c1 = kalman.predict(mean, cov, tau, P, s)
    _, g = _gains(m1, c1, rel)
    assert g >= 0.0
    # longer prediction -> larger gain
    m2, c2 = kalman.predict(mean, cov, tau + more, P, s)
    assert _gains(m2, c2, rel)[1] > g
    # more motion noise -> larger gain
    m3, c3 = kalman.predict(mean, cov, tau, P, s + more_scale)
    assert _gains(m3, c3, rel)[1] > g
    # more relevance -> larger gain (linear)
    assert _gains(m1, c1, min(1.0, rel * 2))[1] >= g
    assert _gains(m1, c1, 1.0)[1] == pytest.approx(g / rel)


@settings(max_examples=80, deadline=None)
@given(
    diag_p=st.lists(st.floats(1e-6, 1e6), min_size=4, max_size=4),
    diag_r=st.lists(st.floats(1e-6, 1e6), min_size=4, max_size=4),
)
def test_mi_gain_never_negative_and_above_paper(diag_p: list, diag_r: list) -> None:
    hph, r = np.diag(diag_p)[None], np.diag(diag_r)[None]
    mi = d.gain_mutual_information(hph, r, np.ones(1))[0]
    assert mi >= 0.0
    # log det(P + R) >= log det(P): the MI bounds the paper's gain from above
    assert mi >= d.gain_paper(hph, r, np.ones(1))[0] - 1e-9


# --- discovery (arrival rate integrated since the last run) ---------------------------------------------------------------------------------------


def test_arrival_rate_by_hand() -> None:
    # base 0.2 Hz, change 10 Hz, reference CR 0.02
    assert d.arrival_rate(0.0, 0.2, 10.0, 0.02) == pytest.approx(0.2)
    assert d.arrival_rate(0.01, 0.2, 10.0, 0.02) == pytest.approx(0.2 + 10.0 * 0.25)  # (1/2)^2
    assert d.arrival_rate(0.02, 0.2, 10.0, 0.02) == pytest.approx(10.2)
    assert d.arrival_rate(0.9, 0.2, 10.0, 0.02) == pytest.approx(10.2)  # clipped at the reference
    assert d.arrival_rate(-0.5, 0.2, 10.0, 0.02) == pytest.approx(0.2)  # negative CR treated as 0
    assert d.arrival_rate(0.9, 0.2, 10.0, 0.0) == pytest.approx(0.2)  # no reference: no boost
    assert d.arrival_rate(0.9, 0.0, 0.0, 0.02) == 0.0


@settings(max_examples=80, deadline=None)
@given(
    cr=st.floats(0, 1),
    dcr=st.floats(0, 1),
    base=st.floats(0, 5),
    change=st.floats(0, 50),
    ref=st.floats(1e-4, 1),
)
def test_arrival_rate_monotone_and_bounded(
    cr: float, dcr: float, base: float, change: float, ref: float
) -> None:
    rate = d.arrival_rate(cr, base, change, ref)
    assert base - 1e-12 <= rate <= base + change + 1e-12
    assert d.arrival_rate(min(cr + dcr, 1.0), base, change, ref) >= rate


def test_arrival_rate_ignores_compression_noise() -> None:
    """The square keeps CR ~ 0.001 (codec noise) at well under 1% of the change rate."""
    noise = d.arrival_rate(0.001, 0.0, 10.0, 0.02)
    assert noise == pytest.approx(10.0 * 0.05**2) and noise < 0.01 * 10.0


def test_discovery_gain_grows_with_time_since_run() -> None:
    """Integrating the rate over skipped frames: the expected arrivals (and the gain) grow linearly."""
    rate = d.arrival_rate(0.0, 0.2, 10.0, 0.02)
    info = 12.0
    gains = [d.discovery_gain(rate * k / 30, info, 1.0) for k in range(0, 90, 10)]
    assert gains[0] == 0.0
    np.testing.assert_allclose(np.diff(gains), rate * 10 / 30 * info)


def test_new_object_information_by_hand() -> None:
    # 640 x 480 image, typical box 160 x 120: R = diag(8^2, 6^2, 8^2, 6^2)
    r = np.diag([64.0, 36.0, 64.0, 36.0])
    uniform = 2 * math.log(640 * 480)
    measured = 0.5 * (4 * math.log(2 * math.pi * math.e) + math.log(64 * 36 * 64 * 36))
    assert d.new_object_information(640, 480, r) == pytest.approx(uniform - measured)
    # consistent with the Kalman measurement noise of such a box
    r_k = kalman.measurement_noise(np.array([[0, 0, 160.0, 120.0, 0, 0, 0, 0]]), P)[0]
    np.testing.assert_allclose(r_k, r)


def test_new_object_information_clamped_at_zero() -> None:
    assert d.new_object_information(10, 10, 1e6 * np.eye(4)) == 0.0


def test_discovery_gain_is_a_product() -> None:
    assert d.discovery_gain(0.5, 20.0, 0.8) == pytest.approx(8.0)
    assert d.discovery_gain(3.0, 20.0, 1.0) == pytest.approx(60.0)  # expected arrivals may exceed 1
    assert d.discovery_gain(0.0, 20.0, 1.0) == 0.0
    assert d.discovery_gain(-1.0, 20.0, 1.0) == 0.0  # never negative


def test_logdet_of_diagonal_batches_equals_slogdet() -> None:
    from heedful.rewards.detection import _logdet

    rng = np.random.default_rng(4)
    diagonal = np.eye(4) * rng.uniform(1e-3, 1e4, (7, 1, 4))
    np.testing.assert_allclose(_logdet(diagonal), np.linalg.slogdet(diagonal)[1], rtol=1e-12)
    a = rng.normal(size=(7, 4, 4))
    full = a @ np.transpose(a, (0, 2, 1)) + np.eye(4)  # not diagonal: the general path
    np.testing.assert_allclose(_logdet(full), np.linalg.slogdet(full)[1], rtol=1e-12)
    np.testing.assert_allclose(_logdet(full[0]), np.linalg.slogdet(full[0])[1], rtol=1e-12)


def test_gains_of_diagonals_equal_the_gains_of_the_matrices() -> None:
    rng = np.random.default_rng(6)
    hph_d, r_d, rel = rng.uniform(0.1, 50, (5, 4)), rng.uniform(0.5, 9, (5, 4)), rng.uniform(0, 1, 5)
    hph, r = hph_d[:, :, None] * np.eye(4), r_d[:, :, None] * np.eye(4)
    np.testing.assert_allclose(
        d.gain_mutual_information(hph_d, r_d, rel), d.gain_mutual_information(hph, r, rel)
    )
    np.testing.assert_allclose(d.gain_paper(hph_d, r_d, rel), d.gain_paper(hph, r, rel))
