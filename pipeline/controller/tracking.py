"""The box filter: an error-state Kalman filter of the box's pose and twist from optical frames.

The paper tracks the box at 240 Hz with a motion-capture system and a Kalman filter (Khansari-Zadeh
& Billard 2012, Sec. IV); its failures came partly from the filter's lag on the angular velocity.
The sensor half of that loop (noisy, delayed 240 Hz frames) is :mod:`pipeline.sim.sensing`; the
quaternion maths is :mod:`pipeline.so3`. This module is the filter:

* :class:`BoxTracker`: an error-state (multiplicative) extended Kalman filter with a
  constant-velocity model. Nominal state ``x = (p, v, q, ω)`` — position [m], linear velocity
  [m/s], unit quaternion ``(w, x, y, z)`` (world-from-box), angular velocity [rad/s] in the world
  frame; error state (12,) ``δx = (δp, δv, δθ, δω)`` with the orientation error a world-frame
  rotation vector, ``q_true = Exp(δθ) ⊗ q``. Measurements are stamped at their capture time; the
  filter stays at the last capture time and :meth:`BoxTracker.predict` extrapolates to the current
  control time (lag compensation) without touching the filter.

Models (``dt`` = time step, ``J_l`` the SO(3) left Jacobian, ``R(φ)`` the rotation of ``Exp(φ)``)::

    p' = p + v dt,  v' = v,  q' = Exp(ω dt) ⊗ q,  ω' = ω
    δθ' = R(ω dt) δθ + J_l(ω dt) dt δω                       (error-state transition)
    Q per axis (white acceleration, PSD q):  q [[dt³/3, dt²/2], [dt²/2, dt]]
    z = (p_m, q_m),  residual r = (p_m − p, Log(q_m ⊗ q⁻¹)),  H = [[I 0 0 0], [0 0 I 0]]

A measured quaternion and its negative are the same rotation: the residual always takes the
shortest rotation (``Log`` on the hemisphere ``w >= 0``), so sign flips in the stream are harmless.
The update uses the Joseph form and the error reset ``G = I + ½[δθ]×`` (Solà 2017, "Quaternion
kinematics for the error-state Kalman filter", Secs. 6–7, global-error variant).

The hot paths (``predict`` at the 1 kHz control rate, ``update`` at 240 Hz) are fused numba
kernels on preallocated buffers (a few µs per call; see docs/tracking_cbf.md for figures).
:func:`predict_state` is the filter's ``predict`` model without the covariance on the trial's
(13,) state ``[p, q, v, ω]``, compiled so that the 1 kHz controller pays nothing for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
import numpy.typing as npt

from pipeline import so3
from pipeline.config import bounded, check_bounds
from pipeline.errors import DataError

__all__ = ["GRAVITY", "BoxEstimate", "BoxTracker", "TrackerConfig", "predict_motion", "predict_state"]


# --------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class TrackerConfig:
    """Optical tracking of the box: sensor model and Kalman filter tuning (all SI units).

    Defaults are realistic for a marker-based optical motion-capture system of the paper's kind
    (OptiTrack/Vicon class) tracking a rigid body with markers ~0.1–0.3 m apart; sources and
    reasoning in docs/tracking_cbf.md.

    Parameters
    ----------
    rate_hz : capture rate [Hz] (paper: 240).
    latency_s : mean delay [s] from capture (mid exposure) to the measurement's arrival at the
        controller: camera exposure/readout + reconstruction + streaming.
    latency_jitter_s : extra delay drawn uniformly in ``[0, latency_jitter_s]`` per frame [s];
        arrivals stay in capture order (a FIFO link).
    position_noise_std : white noise std of each position coordinate [m].
    orientation_noise_std : white noise std of each component of the orientation error rotation
        vector [rad].
    dropout_probability : probability that a frame is lost (occlusion), in [0, 1).
    accel_psd : process noise, power spectral density of the white linear acceleration
        [m²/s³] (continuous white-noise-acceleration model).
    angular_accel_psd : process noise, PSD of the white angular acceleration [rad²/s³].
    initial_velocity_std : prior std of the linear velocity at the first measurement [m/s].
    initial_angular_velocity_std : prior std of the angular velocity at the first measurement [rad/s].
    compensate_latency : True: :meth:`BoxTracker.control_estimate` predicts to the control time;
        False: it returns the estimate at the last capture time (the uncompensated ablation).
    ground_height : [m] height of the object's centre when it rests on the table (z = 0); None
        (default): the constant-velocity model throughout. Set (a thrown ball: its radius), the
        motion model knows gravity while the estimate is in flight (its centre more than
        ``flight_margin`` above ``ground_height``: ``p' = p + v dt + g dt²/2``, ``v' = v + g dt``,
        ``g = (0, 0, −9.81)`` m/s²) and decelerates a sliding estimate by ``slide_decel``.
    flight_margin : [m] see ``ground_height``.
    slide_decel : [m/s²] Coulomb deceleration ``μ g`` of the horizontal velocity while the estimate
        rests on the table (not in flight; the velocity stops at zero); 0: none.
    """

    rate_hz: float = bounded(240.0, gt=0, finite=True, unit="Hz")
    latency_s: float = bounded(0.008, ge=0.0, le=1.0, unit="s")
    latency_jitter_s: float = bounded(0.001, ge=0.0, le=1.0, unit="s")
    position_noise_std: float = bounded(0.0005, gt=0, finite=True, unit="m")
    orientation_noise_std: float = bounded(0.01, gt=0, finite=True, unit="rad")
    dropout_probability: float = bounded(0.0, ge=0.0, lt=1.0)
    accel_psd: float = bounded(0.5, gt=0, finite=True, unit="m²/s³")
    angular_accel_psd: float = bounded(5.0, gt=0, finite=True, unit="rad²/s³")
    initial_velocity_std: float = bounded(3.0, gt=0, finite=True, unit="m/s")
    initial_angular_velocity_std: float = bounded(6.0, gt=0, finite=True, unit="rad/s")
    compensate_latency: bool = True
    ground_height: float | None = None
    flight_margin: float = bounded(0.02, ge=0, finite=True, unit="m")
    slide_decel: float = bounded(0.0, ge=0, finite=True, unit="m/s²")

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.ground_height is not None and not math.isfinite(self.ground_height):
            raise DataError(f"tracker ground_height must be finite or None, got {self.ground_height}")

    @property
    def ground(self) -> float:
        """``ground_height`` for the kernels (NaN: no gravity model)."""
        return math.nan if self.ground_height is None else float(self.ground_height)

    @property
    def period_s(self) -> float:
        """Capture period ``1 / rate_hz`` [s]."""
        return 1.0 / self.rate_hz


# --------------------------------------------------------------------------- the filter's kernels
#: [m/s²] gravity along −z (the scene's, :mod:`pipeline.sim.scene`)
GRAVITY = 9.81


@numba.njit(cache=True, inline="always")
def _ballistic(
    px: float, py: float, pz: float, vx: float, vy: float, vz: float,
    dt: float, ground: float, margin: float, decel: float, out: np.ndarray, ip: int, iv: int,
) -> None:  # pragma: no cover - compiled  # fmt: skip
    """Add the gravity / table-friction terms to a constant-velocity prediction already in
    ``out[ip:ip+3]`` (position) and ``out[iv:iv+3]`` (velocity) of the state ``(p, v)`` over ``dt``:
    in flight (``pz − ground > margin``) ``p += g dt²/2``, ``v += g dt``; else with ``decel > 0``
    the horizontal velocity decelerates at ``decel`` until it stops. ``ground`` NaN: nothing."""
    if not (dt > 0.0) or not (ground == ground):
        return
    h = pz - ground
    if h > margin:
        out[ip + 2] -= 0.5 * GRAVITY * dt * dt
        out[iv + 2] -= GRAVITY * dt
        return
    if decel <= 0.0:
        return
    sh = math.sqrt(vx * vx + vy * vy)
    if sh <= 0.0:
        return
    ux, uy = vx / sh, vy / sh
    if sh <= decel * dt:  # stops within dt
        d = sh * sh / (2.0 * decel)
        s1 = 0.0
    else:
        d = sh * dt - 0.5 * decel * dt * dt
        s1 = sh - decel * dt
    out[ip] = px + ux * d
    out[ip + 1] = py + uy * d
    out[iv] = ux * s1
    out[iv + 1] = uy * s1


@numba.njit(cache=True)
def _propagate(
    x: np.ndarray,
    P: np.ndarray,
    dt: float,
    qa: float,
    qw: float,
    xo: np.ndarray,
    Po: np.ndarray,
    W: np.ndarray,
    ground: float = math.nan,
    margin: float = 0.02,
    decel: float = 0.0,
) -> None:
    """Constant-velocity prediction of nominal state ``x`` (13,) and error covariance ``P`` (12,12)
    over ``dt`` into ``xo``/``Po`` (with ``ground`` finite: gravity in flight, table friction
    while sliding, :func:`_ballistic`; the covariance keeps the constant-velocity transition).
    ``W`` is a (12, 12) work buffer. ``xo`` may alias ``x``; ``Po`` must not alias ``P``."""
    p0x, p0y, p0z, v0x, v0y, v0z = x[0], x[1], x[2], x[3], x[4], x[5]
    px, py, pz = x[10] * dt, x[11] * dt, x[12] * dt
    R = np.empty((3, 3))
    J = np.empty((3, 3))
    so3.exp_and_left_jacobian(px, py, pz, R, J)
    ew, ex, ey, ez = so3.qexp(px, py, pz)
    qw_, qx, qy, qz = so3.qmul(ew, ex, ey, ez, x[6], x[7], x[8], x[9])
    n = 1.0 / math.sqrt(qw_ * qw_ + qx * qx + qy * qy + qz * qz)
    for i in range(3):
        xo[i] = x[i] + x[3 + i] * dt
        xo[3 + i] = x[3 + i]
        xo[10 + i] = x[10 + i]
    xo[6], xo[7], xo[8], xo[9] = qw_ * n, qx * n, qy * n, qz * n
    _ballistic(p0x, p0y, p0z, v0x, v0y, v0z, dt, ground, margin, decel, xo, 0, 3)
    # W = F P  (F = I except F[0:3,3:6] = dt I, F[6:9,6:9] = R, F[6:9,9:12] = J dt)
    for c in range(12):
        for i in range(3):
            W[i, c] = P[i, c] + dt * P[3 + i, c]
            W[3 + i, c] = P[3 + i, c]
            W[9 + i, c] = P[9 + i, c]
            s = 0.0
            for k in range(3):
                s += R[i, k] * P[6 + k, c] + dt * J[i, k] * P[9 + k, c]
            W[6 + i, c] = s
    # Po = W Fᵀ
    for r in range(12):
        for i in range(3):
            Po[r, i] = W[r, i] + dt * W[r, 3 + i]
            Po[r, 3 + i] = W[r, 3 + i]
            Po[r, 9 + i] = W[r, 9 + i]
            s = 0.0
            for k in range(3):
                s += W[r, 6 + k] * R[i, k] + dt * W[r, 9 + k] * J[i, k]
            Po[r, 6 + i] = s
    # + Q (continuous white acceleration, exact discretisation per axis)
    adt = abs(dt)
    q11, q12, q22 = adt * adt * adt / 3.0, dt * adt / 2.0, adt
    for i in range(3):
        Po[i, i] += qa * q11
        Po[i, 3 + i] += qa * q12
        Po[3 + i, i] += qa * q12
        Po[3 + i, 3 + i] += qa * q22
        Po[6 + i, 6 + i] += qw * q11
        Po[6 + i, 9 + i] += qw * q12
        Po[9 + i, 6 + i] += qw * q12
        Po[9 + i, 9 + i] += qw * q22


@numba.njit(cache=True)
def _predict_kernel(
    x: np.ndarray,
    P: np.ndarray,
    dt: float,
    qa: float,
    qw: float,
    Po: np.ndarray,
    W: np.ndarray,
    ground: float = math.nan,
    margin: float = 0.02,
    decel: float = 0.0,
) -> np.ndarray:
    """Extrapolated state and covariance diagonal, packed (25,): x (13) then diag P (12).
    ``Po``, ``W``: (12, 12) work buffers."""
    out = np.empty(25)
    _propagate(x, P, dt, qa, qw, out[:13], Po, W, ground, margin, decel)
    for i in range(12):
        out[13 + i] = Po[i, i]
    return out


@numba.njit(cache=True)
def predict_state(s: np.ndarray, dt: float, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Extrapolate a box state ``s`` (13,) ``[p, q (w x y z), v, ω]`` by ``dt`` [s] at constant twist
    into ``out`` (13,): ``p + v dt``, ``q' = Exp(ω dt) ⊗ q`` with ω in the world frame, twist unchanged."""
    for i in range(3):
        out[i] = s[i] + s[7 + i] * dt
    w, x, y, z = so3.qexp(s[10] * dt, s[11] * dt, s[12] * dt)
    w, x, y, z = so3.qnormalize(w, x, y, z)
    out[3], out[4], out[5], out[6] = so3.qmul(w, x, y, z, s[3], s[4], s[5], s[6])
    for i in range(6):
        out[7 + i] = s[7 + i]


@numba.njit(cache=True)
def predict_motion(
    s: np.ndarray, dt: float, ground: float, margin: float, decel: float, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """:func:`predict_state` with the motion model of a tracked object that may fly or slide
    (:class:`TrackerConfig` ``ground_height``): gravity while the state is in flight (centre more
    than ``margin`` [m] above ``ground`` [m]), the table's friction deceleration ``decel`` [m/s²]
    while it slides; ``ground`` NaN: exactly :func:`predict_state`."""
    predict_state(s, dt, out)
    _ballistic(s[0], s[1], s[2], s[7], s[8], s[9], dt, ground, margin, decel, out, 0, 7)


#: rows of the measured error-state components (δp, δθ) in the 12-dof error state
_IDX = np.array([0, 1, 2, 6, 7, 8], dtype=np.int64)


@numba.njit(cache=True, inline="always")
def _innovation_cholesky(P: np.ndarray, rp: float, rth: float, L: np.ndarray) -> None:  # pragma: no cover
    """Cholesky factor ``L`` (6, 6) of the innovation covariance ``S = H P Hᵀ + R``."""
    idx = _IDX
    for i in range(6):
        for j in range(i + 1):
            s = P[idx[i], idx[j]]
            if i == j:
                s += rp if i < 3 else rth
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(max(s, 1e-300))
            else:
                L[i, j] = s / L[j, j]


@numba.njit(cache=True, inline="always")
def _gain_and_nis(
    P: np.ndarray, L: np.ndarray, r: np.ndarray, K: np.ndarray
) -> float:  # pragma: no cover - compiled
    """Kalman gain ``K = P Hᵀ S⁻¹`` (12, 6) by solving ``S Kᵀ = H P`` column by column; returns the
    normalised innovation squared ``rᵀ S⁻¹ r``."""
    idx = _IDX
    y = np.empty(6)
    for c in range(12):
        for i in range(6):
            s = P[idx[i], c]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s / L[i, i]
        for i in range(5, -1, -1):
            s = y[i]
            for k in range(i + 1, 6):
                s -= L[k, i] * K[c, k]
            K[c, i] = s / L[i, i]
    for i in range(6):
        s = r[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    nis = 0.0
    for i in range(6):
        nis += y[i] * y[i]
    return nis


@numba.njit(cache=True, inline="always")
def _joseph(
    P: np.ndarray, K: np.ndarray, rp: float, rth: float, W: np.ndarray, Pw: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Joseph-form covariance update into ``Pw``: ``A P Aᵀ + K R Kᵀ`` with ``A = I − K H``."""
    idx = _IDX
    A = np.zeros((12, 12))
    for i in range(12):
        A[i, i] = 1.0
        for k in range(6):
            A[i, idx[k]] -= K[i, k]
    for i in range(12):
        for j in range(12):
            s = 0.0
            for k in range(12):
                s += A[i, k] * P[k, j]
            W[i, j] = s
    for i in range(12):
        for j in range(i + 1):
            s = 0.0
            for k in range(12):
                s += W[i, k] * A[j, k]
            for k in range(6):
                s += K[i, k] * K[j, k] * (rp if k < 3 else rth)
            Pw[i, j] = s
            Pw[j, i] = s


@numba.njit(cache=True, inline="always")
def _rotate_rows(
    G: tuple[tuple[float, float, float], ...], src: np.ndarray, dst: np.ndarray
) -> None:  # pragma: no cover - compiled
    """``dst = src`` (12, 12) with the rows 6..8 (the orientation error) replaced by ``G`` (3×3)
    times them."""
    for c in range(12):
        for i in range(12):
            dst[i, c] = src[i, c]
        for i in range(3):
            s = 0.0
            for k in range(3):
                s += G[i][k] * src[6 + k, c]
            dst[6 + i, c] = s


@numba.njit(cache=True, inline="always")
def _inject_and_reset(
    x: np.ndarray, P: np.ndarray, dx: np.ndarray, Pw: np.ndarray, W: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Add the error ``dx`` (12,) to the nominal state ``x`` (the orientation by ``Exp(δθ) ⊗ q``) and
    reset the covariance: ``P = G Pw Gᵀ``, ``G = I`` except ``G[6:9, 6:9] = I + ½[δθ]×``."""
    for i in range(6):
        x[i] += dx[i]
    for i in range(3):
        x[10 + i] += dx[9 + i]
    ew, ex, ey, ez = so3.qexp(dx[6], dx[7], dx[8])
    qw_, qx, qy, qz = so3.qmul(ew, ex, ey, ez, x[6], x[7], x[8], x[9])
    n = 1.0 / math.sqrt(qw_ * qw_ + qx * qx + qy * qy + qz * qz)
    x[6], x[7], x[8], x[9] = qw_ * n, qx * n, qy * n, qz * n
    hx, hy, hz = 0.5 * dx[6], 0.5 * dx[7], 0.5 * dx[8]
    G = ((1.0, -hz, hy), (hz, 1.0, -hx), (-hy, hx, 1.0))
    _rotate_rows(G, Pw, W)  # W = G Pw
    _rotate_rows(G, W.T, P.T)  # P = W Gᵀ, i.e. Pᵀ = G Wᵀ


@numba.njit(cache=True)
def _update_kernel(
    x: np.ndarray,
    P: np.ndarray,
    dt: float,
    z: np.ndarray,
    qa: float,
    qw: float,
    rp: float,
    rth: float,
    Pw: np.ndarray,
    W: np.ndarray,
    ground: float = math.nan,
    margin: float = 0.02,
    decel: float = 0.0,
) -> float:
    """Predict ``x``/``P`` by ``dt`` then fuse measurement ``z = (p (3), q (4))``, in place.

    Returns the normalised innovation squared (NIS, 6 dof), or −1 if ``z`` is not finite, −2 if
    the quaternion has (near) zero norm (the state is then left untouched)."""
    for i in range(7):
        if not math.isfinite(z[i]):
            return -1.0
    nq = math.sqrt(z[3] * z[3] + z[4] * z[4] + z[5] * z[5] + z[6] * z[6])
    if nq < 1e-9:
        return -2.0
    if dt != 0.0:
        _propagate(x, P, dt, qa, qw, x, Pw, W, ground, margin, decel)
        P[:, :] = Pw
    # residual (shortest rotation: qlog picks the w >= 0 hemisphere, so -q_m gives the same)
    r = np.empty(6)
    for i in range(3):
        r[i] = z[i] - x[i]
    mw, mx, my, mz = z[3] / nq, z[4] / nq, z[5] / nq, z[6] / nq
    ew, ex, ey, ez = so3.qmul(mw, mx, my, mz, x[6], -x[7], -x[8], -x[9])
    r[3], r[4], r[5] = so3.qlog(ew, ex, ey, ez)
    L = np.zeros((6, 6))
    _innovation_cholesky(P, rp, rth, L)
    K = np.empty((12, 6))
    nis = _gain_and_nis(P, L, r, K)
    dx = np.empty(12)  # error estimate δx = K r
    for i in range(12):
        s = 0.0
        for k in range(6):
            s += K[i, k] * r[k]
        dx[i] = s
    _joseph(P, K, rp, rth, W, Pw)
    _inject_and_reset(x, P, dx, Pw, W)
    return nis


# --------------------------------------------------------------------------- the filter
class BoxEstimate(NamedTuple):
    """The tracker's estimate of the box at ``time``.

    ``position`` (3,) [m], ``orientation`` (4,) unit quaternion ``(w, x, y, z)``, world-from-box,
    ``linear_velocity`` (3,) [m/s], ``angular_velocity`` (3,) [rad/s] in the world frame,
    ``covariance_diag`` (12,) error-state variances in the order ``(δp [m²], δv [m²/s²],
    δθ [rad²], δω [rad²/s²])``.
    """

    time: float
    position: np.ndarray
    orientation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    covariance_diag: np.ndarray


class BoxTracker:
    """Error-state EKF of the box pose and twist from delayed optical measurements.

    Usage at a 1 kHz control loop::

        tracker = BoxTracker(config)
        for m in sensor.observe(t, p_true, q_true):     # measurements that have arrived by t
            tracker.update(m.t_capture, m.position, m.orientation)
        if tracker.initialized:
            est = tracker.predict(t)                     # extrapolated to the control time

    The filter is kept at the capture time of the last fused measurement (:attr:`time`);
    measurements must come in capture order (``t_meas >= time``).
    """

    __slots__ = ("_P", "_Pw", "_W", "_t", "_x", "_z", "config", "n_updates")

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config if config is not None else TrackerConfig()
        self._x = np.zeros(13)
        self._P = np.zeros((12, 12))
        self._Pw = np.zeros((12, 12))
        self._W = np.zeros((12, 12))
        self._z = np.zeros(7)
        self._t = math.nan
        self.n_updates = 0

    # ------------------------------------------------------------------ state
    @property
    def initialized(self) -> bool:
        """True once a first measurement has been fused."""
        return self.n_updates > 0

    @property
    def time(self) -> float:
        """Capture time [s] of the last fused measurement (NaN before the first)."""
        return self._t

    def reset(self) -> None:
        """Forget everything; the next measurement re-initialises the filter."""
        self._x[:] = 0.0
        self._P[:] = 0.0
        self._t = math.nan
        self.n_updates = 0

    def covariance(self) -> np.ndarray:
        """Copy of the error-state covariance (12, 12) at :attr:`time`, order (δp, δv, δθ, δω)."""
        return self._P.copy()

    def state(self) -> np.ndarray:
        """Copy of the nominal state (13,) ``(p, v, q_wxyz, ω)`` at :attr:`time`."""
        return self._x.copy()

    # ------------------------------------------------------------------ measurement update
    def update(self, t_meas: float, position: npt.ArrayLike, quaternion: npt.ArrayLike) -> float:
        """Fuse one measurement captured at ``t_meas`` [s]: ``position`` (3,) [m], ``quaternion``
        (4,) ``(w, x, y, z)`` (any sign, normalised here).

        The first measurement initialises the filter (velocities 0 with the configured prior
        stds). Returns the normalised innovation squared (6 dof; NaN for the initialising one).
        Raises :class:`DataError` for non-finite or wrongly shaped input, a zero quaternion, or a
        measurement older than the filter (out of order).
        """
        z = self._z
        try:
            z[:3] = position
            z[3:] = quaternion
        except (ValueError, TypeError):
            raise DataError(
                f"tracker measurement must be a position (3,) and a quaternion (4,), got {position!r}, {quaternion!r}"
            ) from None
        t = float(t_meas)
        if not math.isfinite(t):
            raise DataError(f"tracker measurement time must be finite, got {t_meas!r}")
        cfg = self.config
        if self.n_updates == 0:
            nq = float(np.linalg.norm(z[3:]))
            if not np.all(np.isfinite(z)) or nq < 1e-9:
                raise DataError(
                    f"tracker measurement must be finite with a non-zero quaternion, got {z.tolist()}"
                )
            self._x[:3] = z[:3]
            self._x[3:6] = 0.0
            q = z[3:] / nq
            self._x[6:10] = -q if q[0] < 0 else q
            self._x[10:] = 0.0
            self._P[:] = 0.0
            sp2, sth2 = cfg.position_noise_std**2, cfg.orientation_noise_std**2
            sv2, sw2 = cfg.initial_velocity_std**2, cfg.initial_angular_velocity_std**2
            for i in range(3):
                self._P[i, i] = sp2
                self._P[3 + i, 3 + i] = sv2
                self._P[6 + i, 6 + i] = sth2
                self._P[9 + i, 9 + i] = sw2
            self._t = t
            self.n_updates = 1
            return math.nan
        dt = t - self._t
        if dt < 0.0:
            raise DataError(
                f"tracker measurement at t={t:.6f} s is older than the filter (t={self._t:.6f} s); "
                "measurements must arrive in capture order"
            )
        nis = _update_kernel(
            self._x,
            self._P,
            dt,
            z,
            cfg.accel_psd,
            cfg.angular_accel_psd,
            cfg.position_noise_std**2,
            cfg.orientation_noise_std**2,
            self._Pw,
            self._W,
            cfg.ground,
            cfg.flight_margin,
            cfg.slide_decel,
        )
        if nis < 0.0:
            # the kernel checks before touching the state
            what = "non-finite values" if nis == -1.0 else "a zero quaternion"
            raise DataError(f"tracker measurement at t={t:.6f} s has {what}: {z.tolist()}")
        self._t = t
        self.n_updates += 1
        return float(nis)

    # ------------------------------------------------------------------ outputs
    def predict(self, t: float) -> BoxEstimate:
        """The estimate extrapolated to time ``t`` [s] with the constant-velocity model (the lag
        compensation); the filter itself is not changed. ``covariance_diag`` includes the process
        noise over the extrapolation. Raises :class:`DataError` before the first measurement."""
        if self.n_updates == 0:
            raise DataError("tracker has no measurement yet: cannot predict")
        cfg = self.config
        out = _predict_kernel(
            self._x,
            self._P,
            t - self._t,
            cfg.accel_psd,
            cfg.angular_accel_psd,
            self._Pw,
            self._W,
            cfg.ground,
            cfg.flight_margin,
            cfg.slide_decel,
        )
        return BoxEstimate(float(t), out[0:3], out[6:10], out[3:6], out[10:13], out[13:25])

    def estimate(self) -> BoxEstimate:
        """The estimate at the last capture time :attr:`time` (no lag compensation)."""
        if self.n_updates == 0:
            raise DataError("tracker has no measurement yet: no estimate")
        x = self._x.copy()
        return BoxEstimate(self._t, x[0:3], x[6:10], x[3:6], x[10:13], np.diag(self._P).copy())

    def control_estimate(self, t: float) -> BoxEstimate:
        """What the controller should see at time ``t``: :meth:`predict` (``t``) when
        ``config.compensate_latency`` is True, else :meth:`estimate`."""
        return self.predict(t) if self.config.compensate_latency else self.estimate()
