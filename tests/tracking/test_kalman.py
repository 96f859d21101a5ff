"""Kalman filter against hand computations, BoT-SORT's per-frame filter and PD invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heedful.tracking import kalman
from heedful.tracking.kalman import KalmanParams
from heedful.tracking.tracker import Tracker
from heedful.types import Detections

P = KalmanParams()
REF = 1.0 / 30

# One track: cx=100, cy=50, w=20, h=40, defaults wp = 1/20, wv = 1/160, ref_dt = 1/30.
Z = np.array([[100.0, 50.0, 20.0, 40.0]])
# initiate: position stds 2 wp (w, h, w, h) = (2, 4, 2, 4);
# velocity stds 10 wv (w, h, w, h) * 30 = (37.5, 75, 37.5, 75) px/s
P0_DIAG = np.array([4.0, 16.0, 4.0, 16.0, 37.5**2, 75.0**2, 37.5**2, 75.0**2])
# Q at dt = ref_dt: position stds wp (w, h, w, h) = (1, 2, 1, 2); velocity wv * 30 (w, h, ...) = (3.75, 7.5)
Q1_DIAG = np.array([1.0, 4.0, 1.0, 4.0, 3.75**2, 7.5**2, 3.75**2, 7.5**2])
# R: position stds wp (w, h, w, h) = (1, 2, 1, 2)
R_DIAG = np.array([1.0, 4.0, 1.0, 4.0])


def _f(dt: float) -> np.ndarray:
    f = np.eye(8)
    for i in range(4):
        f[i, i + 4] = dt
    return f


def test_initiate_by_hand() -> None:
    mean, cov = kalman.initiate(Z, P)
    np.testing.assert_array_equal(mean, [[100, 50, 20, 40, 0, 0, 0, 0]])
    np.testing.assert_allclose(cov[0], np.diag(P0_DIAG))


def test_transition_by_hand() -> None:
    np.testing.assert_array_equal(kalman.transition(0.5), _f(0.5))


@pytest.mark.parametrize(("dt", "factor"), [(REF, 1.0), (2 * REF, 2.0), (REF / 2, 0.5)])
def test_process_noise_by_hand(dt: float, factor: float) -> None:
    mean, _ = kalman.initiate(Z, P)
    q = kalman.process_noise(mean, dt, P)
    np.testing.assert_allclose(q[0], np.diag(Q1_DIAG * factor))


def test_measurement_noise_by_hand() -> None:
    mean, _ = kalman.initiate(Z, P)
    np.testing.assert_allclose(kalman.measurement_noise(mean, P)[0], np.diag(R_DIAG))


def test_noise_scale_scales_q_per_track() -> None:
    mean, _ = kalman.initiate(np.vstack([Z, Z]), P)
    q = kalman.process_noise(mean, REF, P, np.array([3.0, 0.1]))
    np.testing.assert_allclose(q[0], np.diag(Q1_DIAG * 3.0))
    np.testing.assert_allclose(q[1], np.diag(Q1_DIAG * 0.1))


def test_min_size_floors_noise() -> None:
    mean, _ = kalman.initiate(np.array([[0.0, 0.0, 0.0, 0.1]]), P)  # w = 0, h = 0.1 -> floored at 1 px
    np.testing.assert_allclose(np.diag(kalman.measurement_noise(mean, P)[0]), [0.05**2] * 4)


@pytest.mark.parametrize("dt", [REF, 2 * REF])
def test_predict_by_hand(dt: float) -> None:
    mean, cov = kalman.initiate(Z, P)
    mean[0, 4:] = [30.0, -15.0, 3.0, 0.0]  # px/s
    new_mean, new_cov = kalman.predict(mean, cov, dt, P)
    np.testing.assert_allclose(
        new_mean[0], [100 + 30 * dt, 50 - 15 * dt, 20 + 3 * dt, 40, 30, -15, 3, 0], rtol=1e-12
    )
    # F P F^T with P diagonal: position var p + dt^2 v, cross term dt v, velocity var v; plus Q.
    factor = dt / REF
    expected = np.zeros((8, 8))
    for i in range(4):
        p, v = P0_DIAG[i], P0_DIAG[i + 4]
        expected[i, i] = p + dt * dt * v + Q1_DIAG[i] * factor
        expected[i, i + 4] = expected[i + 4, i] = dt * v
        expected[i + 4, i + 4] = v + Q1_DIAG[i + 4] * factor
    np.testing.assert_allclose(new_cov[0], expected, rtol=1e-12)


def test_predict_uses_size_before_motion() -> None:
    """Q is computed from the box before the step (as in BoT-SORT)."""
    mean, cov = kalman.initiate(Z, P)
    mean[0, 6] = 300.0  # w grows fast
    _, new_cov = kalman.predict(mean, np.zeros_like(cov), REF, P)
    # zero prior covariance: result is exactly Q of the w=20, h=40 box
    np.testing.assert_allclose(np.diag(new_cov[0]), Q1_DIAG)


def test_project_by_hand() -> None:
    mean, cov = kalman.initiate(Z, P)
    z, hph, r = kalman.project(mean, cov, P)
    np.testing.assert_array_equal(z, Z)
    np.testing.assert_allclose(hph[0], np.diag(P0_DIAG[:4]))
    np.testing.assert_allclose(r[0], np.diag(R_DIAG))


def test_update_by_hand_diagonal() -> None:
    """Diagonal prior, no position-velocity correlation: scalar Kalman update per coordinate."""
    mean, cov = kalman.initiate(Z, P)
    z = np.array([[103.0, 46.0, 22.0, 40.0]])
    new_mean, new_cov = kalman.update(mean, cov, z, P)
    p, r = P0_DIAG[:4], R_DIAG
    k = p / (p + r)  # (0.8, 0.8, 0.8, 0.8)
    np.testing.assert_allclose(k, 0.8)
    np.testing.assert_allclose(new_mean[0, :4], [100 + 0.8 * 3, 50 - 0.8 * 4, 20 + 0.8 * 2, 40])
    np.testing.assert_allclose(new_mean[0, 4:], 0.0, atol=1e-12)  # no correlation: velocity unchanged
    np.testing.assert_allclose(np.diag(new_cov[0])[:4], (1 - k) * p)  # (0.8, 3.2, 0.8, 3.2)
    np.testing.assert_allclose(np.diag(new_cov[0])[4:], P0_DIAG[4:])


def test_update_by_hand_after_predict() -> None:
    """A correlated prior: K = P H^T S^-1 written out for one coordinate (cx, vcx) by hand."""
    mean, cov = kalman.initiate(Z, P)
    dt = REF
    mean, cov = kalman.predict(mean, cov, dt, P)
    z = np.array([[101.0, 50.0, 20.0, 40.0]])
    new_mean, new_cov = kalman.update(mean, cov, z, P)
    # cx block: prior [[ppos, c], [c, pvel]]; S = ppos + r; K = [ppos, c] / S
    ppos = 4.0 + dt * dt * 37.5**2 + 1.0
    c = dt * 37.5**2
    pvel = 37.5**2 + 3.75**2
    s = ppos + 1.0
    k_pos, k_vel = ppos / s, c / s
    assert new_mean[0, 0] == pytest.approx(100 + k_pos * 1.0)
    assert new_mean[0, 4] == pytest.approx(k_vel * 1.0)
    assert new_cov[0, 0, 0] == pytest.approx(ppos - ppos * ppos / s)
    assert new_cov[0, 0, 4] == pytest.approx(c - ppos * c / s)
    assert new_cov[0, 4, 4] == pytest.approx(pvel - c * c / s)


# --- BoT-SORT equivalence ----------------------------------------------------------------------------


class BotSortKF:
    """BoT-SORT's per-frame xywh filter, written from its reference code (velocities in px/frame)."""

    wp, wv = 1.0 / 20, 1.0 / 160

    def initiate(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean = np.r_[z, np.zeros(4)]
        w, h = z[2], z[3]
        std = [2 * self.wp * w, 2 * self.wp * h, 2 * self.wp * w, 2 * self.wp * h]
        std += [10 * self.wv * w, 10 * self.wv * h, 10 * self.wv * w, 10 * self.wv * h]
        return mean, np.diag(np.square(std))

    def predict(self, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w, h = mean[2], mean[3]
        std = [self.wp * w, self.wp * h, self.wp * w, self.wp * h]
        std += [self.wv * w, self.wv * h, self.wv * w, self.wv * h]
        f = _f(1.0)
        return f @ mean, f @ cov @ f.T + np.diag(np.square(std))

    def update(self, mean: np.ndarray, cov: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h_ = np.hstack([np.eye(4), np.zeros((4, 4))])
        w, h = mean[2], mean[3]
        r = np.diag(np.square([self.wp * w, self.wp * h, self.wp * w, self.wp * h]))
        s = h_ @ cov @ h_.T + r
        k = cov @ h_.T @ np.linalg.inv(s)
        return mean + k @ (z - h_ @ mean), cov - k @ s @ k.T


def test_equivalent_to_botsort_at_ref_dt() -> None:
    """At dt == ref_dt heedful's filter is BoT-SORT's with velocities rescaled from px/frame to px/s."""
    to_frame = np.diag([1, 1, 1, 1, REF, REF, REF, REF])  # px/s -> px/frame on the velocity block
    ref = BotSortKF()
    rng = np.random.default_rng(3)
    z0 = np.array([100.0, 50.0, 20.0, 40.0])
    m_ref, c_ref = ref.initiate(z0)
    mean, cov = kalman.initiate(z0, P)
    np.testing.assert_allclose(to_frame @ mean[0], m_ref)
    np.testing.assert_allclose(to_frame @ cov[0] @ to_frame, c_ref, rtol=1e-12)
    for step in range(12):
        m_ref, c_ref = ref.predict(m_ref, c_ref)
        mean, cov = kalman.predict(mean, cov, REF, P)
        if step % 3 != 2:  # detector skipped on some frames
            z = z0 + [5.0 * step, -2.0 * step, 0.3 * step, 0.0] + rng.normal(0, 0.5, 4)
            m_ref, c_ref = ref.update(m_ref, c_ref, z)
            mean, cov = kalman.update(mean, cov, z[None], P)
        np.testing.assert_allclose(to_frame @ mean[0], m_ref, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(to_frame @ cov[0] @ to_frame, c_ref, rtol=1e-9, atol=1e-9)


def test_process_noise_linear_in_dt() -> None:
    """White-noise accumulation: from a zero prior a step of 2 ref_dt adds twice the noise of one."""
    mean, _ = kalman.initiate(Z, P)
    zero = np.zeros((1, 8, 8))
    _, one = kalman.predict(mean, zero, 2 * REF, P)
    _, half = kalman.predict(mean, zero, REF, P)
    np.testing.assert_allclose(np.diag(one[0]), 2 * np.diag(half[0]))


# --- entropy and validation --------------------------------------------------------------------------


def test_entropy_formula() -> None:
    cov = np.diag([1.0, 4.0, 9.0])[None]
    expected = 0.5 * (3 * np.log(2 * np.pi * np.e) + np.log(36.0))
    assert kalman.entropy(cov)[0] == pytest.approx(expected)
    _, p0 = kalman.initiate(Z, P)
    expected8 = 0.5 * (8 * np.log(2 * np.pi * np.e) + np.sum(np.log(P0_DIAG)))
    assert kalman.entropy(p0)[0] == pytest.approx(expected8)


def test_entropy_batched_and_grows_under_predict() -> None:
    mean, cov = kalman.initiate(np.vstack([Z, Z * 2]), P)
    h0 = kalman.entropy(cov)
    assert h0.shape == (2,)
    _, cov1 = kalman.predict(mean, cov, REF, P)
    assert np.all(kalman.entropy(cov1) > h0)


@pytest.mark.parametrize("dt", [0.0, -REF, float("nan")])
def test_predict_rejects_non_positive_dt(dt: float) -> None:
    mean, cov = kalman.initiate(Z, P)
    with pytest.raises(ValueError, match="dt > 0"):
        kalman.predict(mean, cov, dt, P)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("std_weight_position", 0.0),
        ("std_weight_velocity", -1.0),
        ("ref_dt", 0.0),
        ("ref_dt", float("inf")),
        ("min_size", float("nan")),
    ],
)
def test_params_validation_names_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"KalmanParams.{field}"):
        KalmanParams(**{field: value})


# --- properties --------------------------------------------------------------------------------------


def _assert_spd(cov: np.ndarray) -> None:
    np.testing.assert_array_equal(cov, np.transpose(cov, (0, 2, 1)))
    for c in cov:
        np.linalg.cholesky(c)  # raises unless positive definite


sizes = st.one_of(st.floats(1e-3, 1.0), st.floats(1.0, 500.0), st.floats(500.0, 1e5))
boxes = st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), sizes, sizes)
ops = st.lists(
    st.one_of(
        st.tuples(st.just("predict"), st.floats(1e-3, 1.0), st.floats(0.01, 10.0)),
        st.tuples(st.just("update"), boxes, st.just(None)),
    ),
    min_size=1,
    max_size=25,
)


@settings(max_examples=80, deadline=None)
@given(start=boxes, steps=ops)
def test_covariance_stays_spd_and_update_shrinks(start: tuple, steps: list) -> None:
    mean, cov = kalman.initiate(np.array([start]), P)
    _assert_spd(cov)
    for kind, arg, scale in steps:
        if kind == "predict":
            mean, cov = kalman.predict(mean, cov, arg, P, np.array([scale]))
        else:
            prior = cov
            mean, cov = kalman.update(mean, cov, np.array([arg]), P)
            diff = prior - cov
            tol = 1e-9 * np.abs(prior).max()
            assert np.linalg.eigvalsh(diff[0]).min() >= -tol  # posterior <= prior (Loewner)
        _assert_spd(cov)
        assert np.all(np.isfinite(mean))


@settings(max_examples=50, deadline=None)
@given(
    start=st.tuples(st.floats(50, 500), st.floats(50, 500), st.floats(5, 200), st.floats(5, 200)),
    dts=st.lists(st.floats(1e-3, 1.0), min_size=1, max_size=10),
)
def test_tracker_keeps_prior_and_posterior(start: tuple, dts: list) -> None:
    cx, cy, w, h = start
    box = np.array([[cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]])
    tr = Tracker()
    tr.update(Detections(box, [0.9], [0]), 0.0)
    t = 0.0
    for dt in dts:
        tr.predict(dt)
        t += dt
        np.testing.assert_array_equal(tr.prior_cov, tr.cov)  # after predict, prior == current
        prior = tr.prior_cov.copy()
        result = tr.update(Detections(tr.xyxy + 0.5, [0.9], [0]), t)  # a detection near the prediction
        assert result.matched == [(1, 0)]
        np.testing.assert_array_equal(tr.prior_cov, prior)  # update leaves the prior alone
        diff = prior[0] - tr.cov[0]
        assert np.linalg.eigvalsh(diff).min() >= -1e-9 * np.abs(prior).max()


def test_velocity_damping_moves_the_mean_not_the_covariance() -> None:
    p = kalman.KalmanParams()
    mean = np.array([[100.0, 100.0, 20.0, 40.0, 300.0, 0.0, 0.0, 0.0]])
    _, cov = kalman.initiate(mean[:, :4], p)
    free_mean, free_cov = kalman.predict(mean, cov, 0.1, p)
    damp_mean, damp_cov = kalman.predict(mean, cov, 0.1, p, velocity_damping=np.array([0.5]))
    np.testing.assert_allclose(damp_cov, free_cov)
    assert damp_mean[0, 4] == pytest.approx(150.0)  # velocity halved
    assert damp_mean[0, 0] == pytest.approx(100.0 + 0.1 * (300.0 + 150.0) / 2)  # moved by the mean velocity
    assert free_mean[0, 0] == pytest.approx(130.0)


def test_gain_solve_matches_a_direct_solve() -> None:
    """The Kalman gain's SPD solve (eigh, not the OpenBLAS-threaded gesv) gives np.linalg.solve's answer."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 4, 4))
    s = a @ np.transpose(a, (0, 2, 1)) + np.eye(4) * rng.uniform(1e-3, 1e3, (5, 1, 1))
    b = rng.normal(size=(5, 4, 8))
    np.testing.assert_allclose(kalman._spd_solve(s, b), np.linalg.solve(s, b), rtol=1e-9, atol=1e-12)


def test_a_long_unobserved_gap_keeps_the_covariance_positive_definite() -> None:
    """Found by tests/tracking/test_fuzz_tracker.py: a 1 px box updated 41 minutes after its birth,
    then predicted on (the time base repairs repeated timestamps with its median step, 21 minutes)
    with no process noise, lost positive definiteness on the third step: position and velocity
    correlated beyond float64's resolution. The ridge of ``kalman._symmetrize`` keeps it."""
    from heedful.timebase import TimeBase
    from heedful.tracking.tracker import Tracker

    tb, tr = TimeBase(), Tracker()
    box = np.array([[0.0, 0.0, 1.0, 1.0]])
    tb.advance(0.0)
    tr.update(Detections(box, [1.0], [0]), tb.advance(0.0)[0], (48, 64))
    t, dt = tb.advance(2485.75)
    tr.predict(dt, np.array([74.0]), np.array([0.0]))
    tr.update(Detections(box, [0.0], [0]), t, (48, 64))
    for _ in range(3):
        _, dt = tb.advance(0.0)
        tr.predict(dt, np.array([0.0]), np.array([0.0]))
        np.linalg.cholesky(tr.cov)
        assert np.isfinite(kalman.entropy(tr.cov)).all()


def test_gain_solve_of_a_diagonal_system_is_a_division() -> None:
    rng = np.random.default_rng(1)
    s = np.eye(4) * rng.uniform(1e-3, 1e3, (6, 1, 4))
    b = rng.normal(size=(6, 4, 8))
    np.testing.assert_allclose(kalman._spd_solve(s, b), np.linalg.solve(s, b), rtol=1e-12)


def _run_filter(steps: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    z = np.column_stack([rng.uniform(0, 600, 6), rng.uniform(0, 400, 6), rng.uniform(5, 200, (6, 2))])
    mean, cov = kalman.initiate(z, P)
    out = [kalman.entropy(cov)]
    for i in range(steps):
        dt = float(rng.uniform(0.005, 0.5))
        mean, cov = kalman.predict(mean, cov, dt, P, rng.uniform(0.1, 4.0, 6), rng.uniform(0.0, 1.0, 6))
        out += [mean, cov, kalman.entropy(cov)]
        if i % 2:
            mean, cov = kalman.update(mean, cov, z + rng.normal(0, 3, z.shape), P)
            out += [mean, cov, kalman.entropy(cov)]
    return out


def test_block_path_matches_the_general_matrix_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """The filter's 2x2-block fast path (module docstring) gives the general path's numbers."""
    fast = _run_filter(12, seed=3)
    monkeypatch.setattr(kalman, "cov_to_blocks", lambda cov: None)  # every step on the matrix path
    general = _run_filter(12, seed=3)
    for a, b in zip(fast, general, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-9)


def test_block_structure_is_detected_and_kept() -> None:
    mean, cov = kalman.initiate(Z, P)
    assert kalman.cov_to_blocks(cov) is not None
    mean, cov = kalman.update(*kalman.predict(mean, cov, 0.2, P), Z + 1.0, P)
    assert kalman.cov_to_blocks(cov) is not None
    assert cov[0, 0, 4] > 0 and cov[0, 0, 1] == 0.0  # position-velocity correlated, coordinates not
    mixed = cov.copy()
    mixed[0, 0, 1] = mixed[0, 1, 0] = 0.1  # a correlation between coordinates: the general path
    assert kalman.cov_to_blocks(mixed) is None
    _, general = kalman.predict(mean, mixed, 0.1, P)
    assert general[0, 0, 1] == pytest.approx(0.1)  # kept: x and y stay correlated through F P F^T


def test_block_form_round_trips_and_gives_the_entropy() -> None:
    rng = np.random.default_rng(5)
    z = np.column_stack([rng.uniform(0, 600, 4), rng.uniform(0, 400, 4), rng.uniform(5, 200, (4, 2))])
    mean, blocks = kalman.initiate_blocks(z, P)
    _, cov = kalman.initiate(z, P)
    np.testing.assert_array_equal(kalman.blocks_to_cov(blocks), cov)
    mean, blocks = kalman.update_blocks(*kalman.predict_blocks(mean, blocks, 0.3, P), z + 2.0, P)
    cov = kalman.blocks_to_cov(blocks)
    np.testing.assert_array_equal(kalman.cov_to_blocks(cov), blocks)
    np.testing.assert_allclose(kalman.entropy_blocks(blocks), kalman.entropy(cov), rtol=1e-12)
    _, hph, r = kalman.project_blocks(mean, blocks, P)  # diagonals
    _, hph_full, r_full = kalman.project(mean, cov, P)
    np.testing.assert_array_equal(hph[:, :, None] * np.eye(4), hph_full)
    np.testing.assert_allclose(r[:, :, None] * np.eye(4), r_full, rtol=1e-15)
