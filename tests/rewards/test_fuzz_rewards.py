"""Property-based fuzzing of the rewards: random and hostile inputs never give a non-finite reward.

The inputs come the way the loop makes them (covariances from the Kalman filter after extreme
steps, measurement noise from boxes of any size, confidences of any value in [0, 1], run times
repeated or out of order, a person never posed: held variance infinite), and every gain, entropy
and reward must come out finite (the mutual-information gain also non-negative, confidences in
[eps, 1 - eps]).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heedful.layouts import COCO17, COCO_WHOLEBODY133
from heedful.rewards import detection as det
from heedful.rewards import pose
from heedful.rewards.common import reward
from heedful.tracking import kalman

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # overflow, log(0): bugs too

FUZZ = settings(max_examples=100, deadline=None)
P = kalman.KalmanParams()
size = st.one_of(st.floats(0.0, 1e6), st.sampled_from([0.0, 1e-9, 1.0]))


@st.composite
def covariances(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """(mean, prior cov) of 0-20 tracks: initiated, then predicted and updated at random."""
    n = draw(st.integers(0, 20))
    z = np.array(
        [[draw(st.floats(-1e6, 1e6)), draw(st.floats(-1e6, 1e6)), draw(size), draw(size)] for _ in range(n)]
    )
    mean, cov = kalman.initiate(z.reshape(-1, 4), P)
    for _ in range(draw(st.integers(0, 4))):
        dt = draw(st.floats(1e-6, 3600.0))
        mean, cov = kalman.predict(mean, cov, dt, P, np.full(n, draw(st.floats(1e-3, 1e3))))
        if draw(st.booleans()):
            mean, cov = kalman.update(mean, cov, z.reshape(-1, 4), P)
    return mean, cov


@FUZZ
@given(state=covariances(), relevance=st.floats(0.0, 1.0))
def test_detection_gains_are_finite(state: tuple[np.ndarray, np.ndarray], relevance: float) -> None:
    mean, cov = state
    _, hph, r = kalman.project(mean, cov, P)
    rel = np.full(len(mean), relevance)
    mi = det.gain_mutual_information(hph, r, rel)
    paper = det.gain_paper(hph, r, rel)
    assert mi.shape == paper.shape == (len(mean),)
    assert np.isfinite(mi).all() and (mi >= 0).all()
    assert np.isfinite(paper).all()
    assert np.isfinite(kalman.entropy(cov)).all()
    assert np.isfinite(reward(float(mi.sum()), 0.2, 20.0))


@FUZZ
@given(
    w=size, h=size, box=st.floats(1e-3, 1.0), bg_cr=st.floats(-1.0, 2.0),
    base=st.floats(0.0, 1e3), change=st.floats(0.0, 1e3), ref=st.floats(0.0, 1.0),
    arrivals=st.floats(-10.0, 1e12), prior=st.floats(0.0, 1.0),
)  # fmt: skip
def test_discovery_terms_are_finite(
    w: float,
    h: float,
    box: float,
    bg_cr: float,
    base: float,
    change: float,
    ref: float,
    arrivals: float,
    prior: float,
) -> None:
    r = kalman.measurement_noise(np.array([[0, 0, box * w, box * h, 0, 0, 0, 0]], float), P)[0]
    info = det.new_object_information(w, h, r)
    rate = det.arrival_rate(bg_cr, base, change, ref)
    gain = det.discovery_gain(arrivals, info, prior)
    assert np.isfinite(info) and info >= 0
    assert np.isfinite(rate) and rate >= 0
    assert np.isfinite(gain) and gain >= 0


conf = st.floats(0.0, 1.0)
times = st.one_of(st.floats(-10.0, 1e4), st.sampled_from([0.0, 1.0]))


@FUZZ
@given(
    n=st.integers(0, 6), layout=st.sampled_from([COCO17, COCO_WHOLEBODY133]), seed=st.integers(0, 2**16),
    t_last=times, t_prev=st.one_of(st.none(), times), t_now=times, horizon=st.one_of(st.none(), st.floats(1e-3, 10.0)),
    w=size, h=size, sw=st.floats(0.0, 1e6), sh=st.floats(0.0, 1e6), relevance=st.floats(0.0, 1.0),
    eps=st.floats(1e-9, 0.49), floor_px=st.floats(0.0, 100.0), floor_fraction=st.floats(0.0, 2.0),
)  # fmt: skip
def test_pose_gains_are_finite(
    n: int, layout, seed: int, t_last: float, t_prev: float | None, t_now: float, horizon: float | None,  # type: ignore[no-untyped-def]
    w: float, h: float, sw: float, sh: float, relevance: float, eps: float, floor_px: float, floor_fraction: float,
) -> None:  # fmt: skip
    k = layout.num_keypoints
    rng = np.random.default_rng(seed)
    s_last = rng.choice([0.0, 1.0, 0.5, 1e-300, rng.uniform()], size=(n, k))
    s_prev = None if t_prev is None else rng.choice([0.0, 1.0, rng.uniform()], size=(n, k))
    s_hat = pose.extrapolate_confidence(s_last, s_prev, t_last, t_prev, t_now, eps, horizon)
    assert s_hat.shape == (n, k) and np.all((s_hat >= eps) & (s_hat <= 1 - eps))
    ws, hs = np.full(n, w), np.full(n, h)
    base = pose.sigma_base(layout.sigma_array, ws, hs)
    sigma = pose.keypoint_sigma(s_hat, base, floor_px, floor_fraction)
    assert np.isfinite(sigma).all() and (sigma > 0).all()
    box_ent = pose.box_entropy(ws, hs, np.full(n, sw), np.full(n, sh))
    produced = rng.uniform(size=(n, k)) < 0.7
    rel = np.full(n, relevance)
    assert np.isfinite(box_ent).all()
    assert np.isfinite(pose.gain_paper(box_ent, sigma, produced, rel)).all()
    never = np.full((n, k), np.inf)  # a person never posed
    held = pose.held_variance(sigma**2, rng.uniform(-1e6, 1e12, n), rng.uniform(0, 1e12, n))
    for held_var in (never, held):
        gain = pose.gain_heedful(held_var, sigma, box_ent, produced, rel)
        assert np.isfinite(gain).all() and (gain >= 0).all()


def test_a_subnormal_step_between_runs_gives_no_slope() -> None:
    """Found by the fuzz test above: two runs 2e-309 s apart made the slope overflow."""
    s_last, s_prev = np.array([[0.5, 1.0]]), np.array([[0.8, 0.0]])
    np.testing.assert_array_equal(pose.confidence_slope(s_last, s_prev, 0.0, -2.2e-309), 0.0)
    np.testing.assert_array_equal(
        pose.confidence_slope(s_last, s_prev, np.zeros(1), np.full(1, -2.2e-309)), 0.0
    )
