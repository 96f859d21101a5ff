"""BoT-SORT's constant-velocity Kalman filter on (x, y, w, h), batched over tracks.

State per track: ``[cx, cy, w, h, vcx, vcy, vw, vh]`` (pixels and pixels per second); the
measurement is ``[cx, cy, w, h]``. As in BoT-SORT (Aharon et al., 2022) every noise standard
deviation is proportional to the box's width or height; the weights ``std_weight_position``
(1/20) and ``std_weight_velocity`` (1/160) are BoT-SORT's, defined per frame of a 30 FPS
stream. heedful carries time in seconds, so the transition uses the real ``dt`` and the process
noise is scaled by ``dt / ref_dt`` (white-noise accumulation): at ``dt == ref_dt`` this is
exactly BoT-SORT's filter.

Motion enters through the process noise (``noise_scale`` per track, see docs/motion-noise.md):
the covariance of a linear-Gaussian filter never depends on the measured velocity, so without
this a fast box and a still box would grow uncertain at the same rate.

Arrays: ``mean`` (n, 8), ``cov`` (n, 8, 8); 1-D state vectors per track, never column vectors.

Every noise of the filter is diagonal and ``H`` selects positions, so a covariance that starts
diagonal (:func:`initiate`) stays *block-structured*: each coordinate's position and velocity
correlate with each other and with nothing else, four independent 2x2 blocks. The *block form*
keeps only their distinct entries, an (n, 3, 4) array: position variances, position-velocity
covariances and velocity variances of (cx, cy, w, h). The tracker holds its covariances in that
form (:func:`predict_blocks`, :func:`update_blocks`, :func:`entropy_blocks`: elementwise
products, no batched matrix algebra); :func:`predict` and :func:`update` take full (n, 8, 8)
covariances, use the block form when the structure holds and the general matrix path otherwise.
Both give the same numbers (tests/tracking/test_kalman.py checks them against each other).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

H = np.hstack([np.eye(4), np.zeros((4, 4))])  # measurement matrix: state -> (cx, cy, w, h)

# flat (8 x 8 -> 64) indices of the 2x2 blocks' entries: position-position, position-velocity,
# velocity-position and velocity-velocity of each coordinate, and of every entry outside them
_C = np.arange(4)
_PP, _PV, _VP, _VV = 9 * _C, 8 * _C + _C + 4, 8 * (_C + 4) + _C, 9 * (_C + 4)
_BLOCKS = np.concatenate([_PP, _PV, _VP, _VV])
_GATHER = np.concatenate([np.setdiff1d(np.arange(64), _BLOCKS), _PV, _VP, _PP, _VV])
_WHWH = np.array([0, 1, 0, 1])  # (w, h) -> (w, h, w, h)


@dataclass(frozen=True)
class KalmanParams:
    std_weight_position: float = 1.0 / 20
    std_weight_velocity: float = 1.0 / 160
    ref_dt: float = 1.0 / 30
    min_size: float = 1.0  # px: floor on w, h used to scale noise (keeps covariances PD)

    def __post_init__(self) -> None:
        for name in ("std_weight_position", "std_weight_velocity", "ref_dt", "min_size"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"KalmanParams.{name} must be a positive finite number, got {value}")


def _sizes(mean: np.ndarray, p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    w = np.maximum(np.abs(mean[:, 2]), p.min_size)
    h = np.maximum(np.abs(mean[:, 3]), p.min_size)
    return w, h


def initiate(measurement: np.ndarray, p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """New tracks from (m, 4) measurements ``(cx, cy, w, h)``: zero velocity, BoT-SORT's spread."""
    z = np.asarray(measurement, dtype=np.float64).reshape(-1, 4)
    mean = np.concatenate([z, np.zeros_like(z)], axis=1)
    w, h = _sizes(mean, p)
    wp, wv = p.std_weight_position, p.std_weight_velocity
    per_s = 1.0 / p.ref_dt  # BoT-SORT's velocity stds are per frame; ours are per second
    std = np.stack(
        [2 * wp * w, 2 * wp * h, 2 * wp * w, 2 * wp * h]
        + [10 * wv * w * per_s, 10 * wv * h * per_s, 10 * wv * w * per_s, 10 * wv * h * per_s],
        axis=1,
    )
    return mean, _diagonal(std**2)


def _diagonal(diag: np.ndarray) -> np.ndarray:
    """(n, d, d) matrices with the rows of ``diag`` (n, d) on their diagonals."""
    n, d = diag.shape
    out = np.zeros((n, d, d))
    out.reshape(n, d * d)[:, :: d + 1] = diag
    return out


def transition(dt: float) -> np.ndarray:
    """Constant-velocity transition matrix for a step of ``dt`` seconds."""
    f = np.eye(8)
    f[:4, 4:] = dt * np.eye(4)
    return f


def process_noise(
    mean: np.ndarray, dt: float, p: KalmanParams, noise_scale: np.ndarray | None = None
) -> np.ndarray:
    """(n, 8, 8) process noise for a step of ``dt`` s, scaled per track by ``noise_scale``."""
    qp, qv = _process_variances(mean, dt, p, noise_scale)
    return _diagonal(np.concatenate([qp, qv], axis=1))


def _process_variances(
    mean: np.ndarray, dt: float, p: KalmanParams, noise_scale: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The diagonal of :func:`process_noise`: (n, 4) position and (n, 4) velocity variances."""
    wh2 = _squared_sizes(mean, p)
    scale: float | np.ndarray = dt / p.ref_dt
    if noise_scale is not None:
        scale = scale * np.asarray(noise_scale, float)[:, None]
    wp, wv = p.std_weight_position, p.std_weight_velocity * (1.0 / p.ref_dt)
    wh2 = wh2 * scale
    return wh2 * (wp * wp), wh2 * (wv * wv)


def _squared_sizes(mean: np.ndarray, p: KalmanParams) -> np.ndarray:
    """(n, 4) squared (w, h, w, h) of each track, floored as :func:`_sizes` floors them."""
    wh = np.maximum(np.abs(mean[:, 2:4]), p.min_size)
    return (wh * wh)[:, _WHWH]


def measurement_noise(mean: np.ndarray, p: KalmanParams) -> np.ndarray:
    """(n, 4, 4) measurement noise R of the detector for boxes of the tracks' current size."""
    return _diagonal(measurement_variances(mean, p))


def measurement_variances(mean: np.ndarray, p: KalmanParams) -> np.ndarray:
    """R's diagonal, (n, 4): the detector's variance of (cx, cy, w, h)."""
    return _squared_sizes(mean, p) * p.std_weight_position**2


def _check_dt(dt: float) -> None:
    if not dt > 0:
        raise ValueError(f"Kalman predict needs dt > 0 seconds, got {dt}")


def predict(
    mean: np.ndarray,
    cov: np.ndarray,
    dt: float,
    p: KalmanParams,
    noise_scale: np.ndarray | None = None,
    velocity_damping: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Prior (mean, cov) after ``dt`` seconds; ``dt`` must be positive.

    ``velocity_damping`` (n,) in [0, 1] multiplies each track's *mean* velocity over the step
    (1: the constant-velocity model); heedful damps the velocity of tracks whose patch is
    stationary, so a person who stopped is not extrapolated out of their box (docs/motion-noise.md).
    The covariance is propagated with the undamped transition: the stillness evidence already
    lowers the process noise, and damping the covariance too would claim a certainty about the
    velocity that no detection gave, shrinking uncertainty while nothing is observed."""
    _check_dt(dt)
    blocks = cov_to_blocks(cov)
    if blocks is not None:
        new_mean, new_blocks = predict_blocks(mean, blocks, dt, p, noise_scale, velocity_damping)
        return new_mean, blocks_to_cov(new_blocks)
    f = transition(dt)
    new_cov = _symmetrize(f @ cov @ f.T + process_noise(mean, dt, p, noise_scale))
    return _advance_mean(mean, dt, velocity_damping), new_cov


def predict_blocks(
    mean: np.ndarray,
    blocks: np.ndarray,
    dt: float,
    p: KalmanParams,
    noise_scale: np.ndarray | None = None,
    velocity_damping: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`predict` on covariances in block form (module docstring)."""
    _check_dt(dt)
    pp, pv, vv = blocks[:, 0], blocks[:, 1], blocks[:, 2]
    qp, qv = _process_variances(mean, dt, p, noise_scale)
    out = np.empty_like(blocks)
    # F P F^T + Q per 2x2 block, F = [[1, dt], [0, 1]], in the order the matrix product sums
    out[:, 0] = ((pp + dt * pv) + dt * (pv + dt * vv) + qp) * (1.0 + RIDGE)
    out[:, 1] = pv + dt * vv
    out[:, 2] = (vv + qv) * (1.0 + RIDGE)
    return _advance_mean(mean, dt, velocity_damping), out


def _advance_mean(mean: np.ndarray, dt: float, velocity_damping: np.ndarray | None) -> np.ndarray:
    if velocity_damping is None:
        return np.concatenate([mean[:, :4] + dt * mean[:, 4:], mean[:, 4:]], axis=1)
    damp = np.minimum(np.maximum(np.asarray(velocity_damping, dtype=np.float64), 0.0), 1.0)
    # positions move by the average velocity over the step, then the velocity is damped
    v = mean[:, 4:]
    v_end = v * damp[:, None]
    return np.concatenate([mean[:, :4] + 0.5 * (v + v_end) * dt, v_end], axis=1)


def project(mean: np.ndarray, cov: np.ndarray, p: KalmanParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measurement-space mean, ``H P H^T`` and ``R`` for every track (``H`` selects the first
    four state components, so the products are slices)."""
    return mean[:, :4], cov[:, :4, :4], measurement_noise(mean, p)


def update(
    mean: np.ndarray, cov: np.ndarray, measurement: np.ndarray, p: KalmanParams
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior (mean, cov) of each track given its (n, 4) measurement; Joseph form for stability."""
    z = np.asarray(measurement, dtype=np.float64).reshape(-1, 4)
    blocks = cov_to_blocks(cov)
    if blocks is not None:
        new_mean, new_blocks = update_blocks(mean, blocks, z, p)
        return new_mean, blocks_to_cov(new_blocks)
    z_pred, hph, r = project(mean, cov, p)
    s = hph + r
    pht = cov[:, :, :4]  # P H^T, (n, 8, 4)
    gain = _spd_solve(s, np.transpose(pht, (0, 2, 1))).transpose(0, 2, 1)  # P H^T S^-1
    innovation = z - z_pred
    new_mean = mean + (gain @ innovation[:, :, None])[:, :, 0]
    i_kh = np.broadcast_to(np.eye(8), cov.shape).copy()
    i_kh[:, :, :4] -= gain  # I - K H
    new_cov = i_kh @ cov @ np.transpose(i_kh, (0, 2, 1)) + gain @ r @ np.transpose(gain, (0, 2, 1))
    return new_mean, _symmetrize(new_cov)


def update_blocks(
    mean: np.ndarray, blocks: np.ndarray, measurement: np.ndarray, p: KalmanParams
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`update` on covariances in block form (module docstring)."""
    z = np.asarray(measurement, dtype=np.float64).reshape(-1, 4)
    pp, pv, vv = blocks[:, 0], blocks[:, 1], blocks[:, 2]
    r = measurement_variances(mean, p)
    s_inv = 1.0 / (pp + r)  # S^-1: S = H P H^T + R is diagonal
    kp, kv = pp * s_inv, pv * s_inv  # the gain's two rows per block: P H^T S^-1
    innovation = z - mean[:, :4]
    new_mean = np.concatenate([mean[:, :4] + kp * innovation, mean[:, 4:] + kv * innovation], axis=1)
    # Joseph form per block, (I - K H) P (I - K H)^T + K R K^T, written out
    a = 1.0 - kp
    out = np.empty_like(blocks)
    out[:, 0] = (a * a * pp + kp * kp * r) * (1.0 + RIDGE)
    out[:, 1] = a * (pv - kv * pp) + kp * kv * r
    out[:, 2] = (kv * kv * pp - 2.0 * kv * pv + vv + kv * kv * r) * (1.0 + RIDGE)
    return new_mean, out


def update_displacement_blocks(
    mean: np.ndarray,
    blocks: np.ndarray,
    before: np.ndarray,
    dt: float,
    measured: np.ndarray,
    var: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The prior (``mean``, ``blocks``) of a step of ``dt`` s fused with a measurement of how far
    each box moved over that step: the flow's (tracking/flow.py), given as where it puts the box,
    ``measured`` (n, 4) ``(cx, cy, w, h)`` px, of variances ``var`` (n, 4) px^2. ``before``: the
    blocks at the start of the step (of the state the displacement is counted from).

    A displacement is not a position: the box's error at the step's start is in both the
    prediction and the measured box, so it cancels from the innovation and the position's
    variance does not fall below what it was. Per coordinate, with (pp0, pv0) the start's blocks
    and (pp, pv, vv) the prior's, the displacement ``d = p - p0`` has variance ``pp - pp0 - 2 dt
    pv0`` (plus ``var``) and covariances ``pp - pp0 - dt pv0`` with the position and ``pv - pv0``
    with the velocity; the update is the Gaussian conditioning on it."""
    z = np.asarray(measured, np.float64).reshape(-1, 4)
    r = np.asarray(var, np.float64).reshape(-1, 4)
    pp, pv, vv = blocks[:, 0], blocks[:, 1], blocks[:, 2]
    pp0, pv0 = before[:, 0], before[:, 1]
    cov_pd = pp - pp0 - dt * pv0
    cov_vd = pv - pv0
    s = np.maximum(cov_pd - dt * pv0, 0.0) + r
    kp, kv = cov_pd / s, cov_vd / s
    innovation = z - mean[:, :4]
    new_mean = np.concatenate([mean[:, :4] + kp * innovation, mean[:, 4:] + kv * innovation], axis=1)
    out = np.empty_like(blocks)
    out[:, 0] = (pp - kp * kp * s) * (1.0 + RIDGE)
    out[:, 1] = pv - kp * kv * s
    out[:, 2] = (vv - kv * kv * s) * (1.0 + RIDGE)
    return new_mean, out


def project_blocks(
    mean: np.ndarray, blocks: np.ndarray, p: KalmanParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`project` for covariances in block form, with ``H P H^T`` (the position variances)
    and ``R`` given as their (n, 4) diagonals: both are diagonal."""
    return mean[:, :4], blocks[:, 0], measurement_variances(mean, p)


def entropy_blocks(blocks: np.ndarray) -> np.ndarray:
    """:func:`entropy` of covariances in block form: det P is the product of the 2x2 blocks'
    determinants pp vv - pv^2."""
    det = blocks[:, 0] * blocks[:, 2] - blocks[:, 1] ** 2
    return 0.5 * (8 * np.log(2 * np.pi * np.e) + np.log(det).sum(axis=1))


def entropy(cov: np.ndarray) -> np.ndarray:
    """Differential entropy in nats of each Gaussian: 1/2 log((2 pi e)^d det P)."""
    d = cov.shape[-1]
    _, logdet = np.linalg.slogdet(cov)
    return 0.5 * (d * np.log(2 * np.pi * np.e) + logdet)


def cov_to_blocks(cov: np.ndarray) -> np.ndarray | None:
    """The (n, 3, 4) block form of block-structured symmetric (n, 8, 8) covariances (module
    docstring); None for any other covariance (the general path handles it)."""
    g = cov.reshape(len(cov), 64).take(_GATHER, axis=1)  # one gather: outside, pv, vp, pp, vv
    if g[:, :48].any() or (g[:, 48:52] != g[:, 52:56]).any():
        return None
    return g[:, [*range(56, 60), *range(48, 52), *range(60, 64)]].reshape(-1, 3, 4)


def blocks_to_cov(blocks: np.ndarray) -> np.ndarray:
    """The (n, 8, 8) covariances of (n, 3, 4) blocks (the inverse of :func:`cov_to_blocks`)."""
    out = np.zeros((len(blocks), 64))
    pp, pv, vv = blocks[:, 0], blocks[:, 1], blocks[:, 2]
    out[:, _BLOCKS] = np.concatenate([pp, pv, pv, vv], axis=1)
    return out.reshape(-1, 8, 8)


def initiate_blocks(measurement: np.ndarray, p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """:func:`initiate` with the (diagonal) covariances in block form."""
    mean, cov = initiate(measurement, p)
    diag = np.diagonal(cov, axis1=1, axis2=2)
    return mean, np.stack([diag[:, :4], np.zeros_like(diag[:, :4]), diag[:, 4:]], axis=1)


def _spd_solve(s: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``S^-1 b`` for symmetric positive definite ``S`` (n, d, d), through its eigendecomposition.

    Not ``np.linalg.solve``: OpenBLAS runs LAPACK's ``gesv`` on its thread pool even for a 4x4
    system, and when the cores are busy (module workers, other processes) each call waits for a
    pool thread to be scheduled: measured 9-15 ms per call on two loaded cores against 60 us for
    ``eigh`` (and 10-20 us for either on idle cores); one slow call per detector run is a frame
    lost at 30 FPS. ``eigh`` (``syevd``) is not threaded at this size and, for a symmetric
    positive definite ``S`` (a projected covariance plus a positive measurement noise), as exact.
    """
    diag = np.diagonal(s, axis1=1, axis2=2)
    if not np.any(s - diag[..., None] * np.eye(s.shape[-1])):
        # the usual case, exactly: with BoT-SORT's diagonal noises the coordinates never mix, so
        # H P H^T + R is diagonal and the solve is a division (no LAPACK call at all)
        return b / diag[..., None]
    w, v = np.linalg.eigh(s)
    return v @ ((np.transpose(v, (0, 2, 1)) @ b) / w[..., None])


RIDGE = 1e-13  # relative: every variance is raised by this fraction of itself after each step


def _symmetrize(cov: np.ndarray) -> np.ndarray:
    """The symmetric part of ``cov``, each variance raised by ``RIDGE`` of itself.

    The ridge keeps every covariance numerically positive definite. After a long unobserved gap
    (minutes between timestamps, or a module down that long) a track's position and velocity
    become almost perfectly correlated: position variance ~ dt^2 times the velocity's, and the
    correlation matrix's smallest eigenvalue falls below float64's resolution (found by the fuzz
    tests, tests/tracking/test_fuzz_tracker.py: a 1 px box predicted over 41 minutes with little
    process noise). Raising the diagonal by 1e-13 of itself lifts that eigenvalue above the
    rounding error (~1e-15 in correlation units) and changes no variance by more than 1e-13 of
    itself: far below anything the rewards or the association can see. It is relative per state
    component (not a multiple of the identity), so tracks of any size and units are treated alike.
    """
    sym = 0.5 * (cov + np.transpose(cov, (0, 2, 1)))
    d = np.arange(sym.shape[-1])
    sym[:, d, d] *= 1.0 + RIDGE
    return sym
