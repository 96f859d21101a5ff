"""Property-based fuzzing of the tracker and its Kalman filter with random and hostile detections.

Hostile: boxes huge (1e6 px) and tiny (1e-6 px), zero-area, far outside the image, duplicated,
empty sets, many at once; timestamps repeated and going backwards (repaired by the time base, as
the pipeline does); extreme steps (a microsecond to an hour) and noise scales. Whatever the input:
no exception escapes, every state stays finite, every covariance (prior and posterior) stays
symmetric positive definite, ids stay unique and the arrays stay parallel.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from heedful.timebase import TimeBase
from heedful.tracking import kalman
from heedful.tracking.tracker import Tracker
from heedful.types import Detections

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # overflow, log(0): bugs too

FUZZ = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coord = st.one_of(
    st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, -1e-6, 1e-6, 640.0, 479.999]),
)
size = st.one_of(
    st.floats(0.0, 1e6, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, 1e-9, 1e-6, 0.5, 1.0, 2.0]),
)


@st.composite
def detection_sets(draw: st.DrawFn) -> Detections:
    """0-40 boxes, some duplicated, of a few classes."""
    n = draw(st.integers(0, 40))
    rows = [[draw(coord), draw(coord), draw(size), draw(size)] for _ in range(n)]
    if rows and draw(st.booleans()):
        rows += rows[: draw(st.integers(1, len(rows)))]  # duplicates
    xywh = np.array(rows, float).reshape(-1, 4)
    xyxy = np.concatenate([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], axis=1)
    m = len(xyxy)
    score = np.array([draw(st.floats(0.0, 1.0)) for _ in range(m)])
    cls = np.array([draw(st.integers(0, 2)) for _ in range(m)], dtype=np.int64)
    return Detections(xyxy, score, cls)


timestamps = st.one_of(st.floats(-5.0, 3600.0, allow_nan=False), st.sampled_from([0.0, 1e-6]))


@st.composite
def steps(draw: st.DrawFn) -> list[tuple[float, bool, Detections | None, float, float]]:
    """(raw timestamp, detector ran?, detections, noise scale, damping) per frame."""
    out = []
    for _ in range(draw(st.integers(1, 12))):
        ran = draw(st.booleans())
        out.append(
            (
                draw(timestamps),
                ran,
                draw(detection_sets()) if ran else None,
                draw(st.floats(0.0, 1e3)),
                draw(st.floats(0.0, 1.0)),
            )
        )
    return out


def assert_healthy(tr: Tracker) -> None:
    n = len(tr)
    for name in Tracker._FIELDS:
        assert len(getattr(tr, name)) == n, name
    assert len(set(tr.ids.tolist())) == n, "ids are unique"
    assert np.isfinite(tr.mean).all()
    for cov in (tr.cov, tr.prior_cov):
        assert np.isfinite(cov).all()
        assert np.array_equal(cov, np.transpose(cov, (0, 2, 1))), "symmetric"
        if n:
            np.linalg.cholesky(cov)  # raises unless positive definite
    assert np.isfinite(kalman.entropy(tr.cov)).all()
    assert np.isfinite(tr.xyxy).all()


@FUZZ
@given(frames=steps(), size=st.sampled_from([(48, 64), (480, 640), (1, 1)]))
def test_tracker_survives_hostile_streams(frames: list, size: tuple[int, int]) -> None:
    tr = Tracker()
    tb = TimeBase()
    for raw_t, ran, dets, noise, damping in frames:
        t, dt = tb.advance(raw_t)
        if dt is not None and len(tr):
            tr.predict(dt, np.full(len(tr), noise), np.full(len(tr), damping))
        tr.drop_outside(size)
        if ran:
            snap = tr.snapshot()
            result = tr.update(dets, t, size)
            assert not set(result.born) & set(result.died)
            assert all(0 <= c < len(dets) for _, c in result.matched)
            if raw_t < 0:  # a late result fused at its own time: back to the snapshot, again
                tr.restore(snap)
                tr.update(dets, t, size)
        assert_healthy(tr)


@FUZZ
@given(
    dets=detection_sets(),
    dts=st.lists(st.floats(1e-6, 3600.0), min_size=1, max_size=8),
    noise=st.floats(0.0, 1e4),
)
def test_kalman_stays_positive_definite_over_extreme_steps(
    dets: Detections, dts: list[float], noise: float
) -> None:
    p = kalman.KalmanParams()
    z = np.concatenate(
        [(dets.xyxy[:, :2] + dets.xyxy[:, 2:]) / 2, dets.xyxy[:, 2:] - dets.xyxy[:, :2]], axis=1
    )
    mean, cov = kalman.initiate(z, p)
    for dt in dts:
        mean, cov = kalman.predict(mean, cov, dt, p, np.full(len(mean), noise))
        _, hph, r = kalman.project(mean, cov, p)
        mean, cov = kalman.update(mean, cov, z, p)
        for m in (cov, hph + r):
            assert np.isfinite(m).all() and np.array_equal(m, np.transpose(m, (0, 2, 1)))
            if len(m):
                np.linalg.cholesky(m)
        assert np.isfinite(mean).all()


@FUZZ
@given(n=st.integers(50, 200), seed=st.integers(0, 2**16))
def test_many_tracks_at_once(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 600, (n, 2))
    wh = rng.uniform(0, 40, (n, 2))
    dets = Detections(np.concatenate([xy, xy + wh], axis=1), rng.uniform(0.5, 1, n), rng.integers(0, 3, n))
    tr = Tracker()
    tr.update(dets, 0.0, (480, 640))
    for k in range(1, 4):
        tr.predict(1 / 30)
        tr.update(dets[rng.permutation(n)[: n // 2]], k / 30, (480, 640))
        assert_healthy(tr)
    assert len(tr) <= 2 * n
