"""Optical tracking: the sensor model (pipeline.sim.sensing) and the error-state Kalman filter
(pipeline.controller.tracking)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.config import from_dict
from pipeline.controller import tracking as trk
from pipeline.controller.tracking import BoxTracker, TrackerConfig
from pipeline.errors import ConfigError, DataError
from pipeline.sim.sensing import PoseSensor, simulate_measurements
from pipeline.so3 import quat_exp, quat_log, quat_multiply

CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def rot_err(q_true: np.ndarray, q_est: np.ndarray) -> np.ndarray:
    """World-frame rotation vector δθ with q_true = Exp(δθ) ⊗ q_est."""
    return quat_log(quat_multiply(q_true, q_est * CONJ))


# --------------------------------------------------------------------------- a sliding, spinning box
def box_truth(t, v0=(1.5, 0.3, 0.0), dec=2.0, spin_deg=240.0, ang_dec=3.0, p0=(0.0, 0.0, 0.115)):
    """Analytic box on a table: slides along v0 with constant friction deceleration ``dec`` [m/s²]
    until it stops, spins about z from ``spin_deg`` [deg/s] with deceleration ``ang_dec`` [rad/s²].
    Returns position, velocity, quaternion, angular velocity (world) at times ``t``."""
    t = np.asarray(t, float)
    v0 = np.asarray(v0, float)
    s0 = np.linalg.norm(v0)
    u = v0 / s0
    tau = np.minimum(t, s0 / dec)
    s = s0 * tau - 0.5 * dec * tau**2
    P = np.asarray(p0) + s[..., None] * u
    V = np.maximum(s0 - dec * t, 0.0)[..., None] * u
    w0 = np.deg2rad(spin_deg)
    tw = np.minimum(t, w0 / ang_dec)
    th = w0 * tw - 0.5 * ang_dec * tw**2
    z = np.array([0.0, 0.0, 1.0])
    q0 = quat_exp(np.array([0.3, -0.2, 0.5]))  # an arbitrary initial yaw/tilt
    Q = quat_multiply(quat_exp(th[..., None] * z), q0)
    W = np.maximum(w0 - ang_dec * t, 0.0)[..., None] * z
    return P, V, Q, W


def run_filter(config, seed, sensor_config=None, flips=0.0, duration=1.2, **box):
    """Feed a box's noisy 240 Hz frames through the filter; per update the errors of the estimate
    at its own time. Returns (times (M,), errors dict of (M, 3) arrays, quaternions (M, 4), nis)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1e-3)
    P, _, Q, _ = box_truth(t, **box)
    ms = simulate_measurements(t, P, Q, sensor_config or config, rng, sign_flip_probability=flips)
    tr = BoxTracker(config)
    rows = []
    for k in range(ms.t_capture.size):
        nis = tr.update(ms.t_capture[k], ms.position[k], ms.orientation[k])
        e = tr.estimate()
        p, v, q, w = box_truth(e.time, **box)
        rows.append(
            (
                e.time,
                e.position - p,
                e.linear_velocity - v,
                rot_err(q, e.orientation),
                e.angular_velocity - w,
                e.orientation,
                nis,
            )
        )
    times = np.array([r[0] for r in rows])
    errs = {name: np.array([r[i] for r in rows]) for i, name in enumerate(["p", "v", "th", "w"], start=1)}
    quats = np.array([r[5] for r in rows])
    return times, errs, quats, np.array([r[6] for r in rows]), ms


# --------------------------------------------------------------------------- configuration
def test_config_defaults_and_validation():
    cfg = TrackerConfig()
    assert cfg.rate_hz == 240.0 and 0.005 <= cfg.latency_s <= 0.010
    assert 0.0005 <= cfg.position_noise_std <= 0.001
    assert np.deg2rad(0.5) <= cfg.orientation_noise_std <= np.deg2rad(1.0)
    assert cfg.period_s == pytest.approx(1 / 240)
    with pytest.raises(ConfigError, match="rate_hz"):
        TrackerConfig(rate_hz=0.0)
    with pytest.raises(ConfigError, match="position_noise_std"):
        TrackerConfig(position_noise_std=-1e-3)
    with pytest.raises(ConfigError, match="latency_s"):
        TrackerConfig(latency_s=float("nan"))
    with pytest.raises(ConfigError, match="dropout_probability"):
        TrackerConfig(dropout_probability=1.0)
    with pytest.raises(ConfigError, match="unknown key 'noise'"):
        from_dict(TrackerConfig, {"noise": 1.0})
    assert from_dict(TrackerConfig, {"latency_s": 0.005}).latency_s == 0.005


# --------------------------------------------------------------------------- kernels vs references
def _inject(x, dx):
    y = x.copy()
    y[:6] += dx[:6]
    y[6:10] = quat_multiply(quat_exp(dx[6:9]), x[6:10])
    y[10:] += dx[9:]
    return y


def _difference(a, b):
    """Error state δx with a = inject(b, δx)."""
    return np.concatenate([a[:6] - b[:6], rot_err(a[6:10], b[6:10]), a[10:] - b[10:]])


def _nominal_step(x, dt):
    """Constant-velocity model written independently with scipy rotations."""
    y = x.copy()
    y[:3] = x[:3] + x[3:6] * dt
    r = Rotation.from_rotvec(x[10:] * dt) * Rotation.from_quat(x[[7, 8, 9, 6]])
    y[6:10] = r.as_quat()[[3, 0, 1, 2]]
    return y


def _random_state(rng):
    x = np.zeros(13)
    x[:3] = rng.normal(size=3)
    x[3:6] = rng.normal(size=3)
    x[6:10] = quat_exp(rng.normal(size=3))
    x[10:] = rng.normal(scale=4.0, size=3)
    return x


def _random_spd(rng, n=12):
    A = rng.normal(size=(n, n)) * 0.1
    return A @ A.T + 0.01 * np.eye(n)


def test_covariance_propagation_matches_finite_difference_jacobian():
    """P' = F P Fᵀ + Q with F the numerical Jacobian of the error-state transition."""
    rng = np.random.default_rng(2)
    qa, qw = 0.7, 9.0
    for dt in (1 / 240, 0.013, 0.05):
        x = _random_state(rng)
        P = _random_spd(rng)
        x_next = _nominal_step(x, dt)
        F = np.zeros((12, 12))
        eps = 1e-6
        for j in range(12):
            d = np.zeros(12)
            d[j] = eps
            F[:, j] = (
                _difference(_nominal_step(_inject(x, d), dt), x_next)
                - _difference(_nominal_step(_inject(x, -d), dt), x_next)
            ) / (2 * eps)
        Qb = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        Q = np.zeros((12, 12))
        for i in range(3):
            for a, b in ((0, 3), (6, 9)):
                q = qa if a == 0 else qw
                Q[np.ix_([a + i, b + i], [a + i, b + i])] = q * Qb
        xo, Po, W = np.empty(13), np.empty((12, 12)), np.empty((12, 12))
        trk._propagate(x, P, dt, qa, qw, xo, Po, W)
        assert np.allclose(xo, x_next, atol=1e-12) or np.allclose(xo[6:10], -x_next[6:10], atol=1e-12)
        assert np.allclose(Po, F @ P @ F.T + Q, rtol=1e-6, atol=1e-9)


def test_update_matches_dense_numpy_reference():
    rng = np.random.default_rng(3)
    rp, rth = 0.002**2, 0.02**2
    for _ in range(5):
        x = _random_state(rng)
        P = _random_spd(rng)
        z = np.concatenate([x[:3] + rng.normal(scale=0.01, size=3), quat_exp(rng.normal(scale=0.05, size=3))])
        z[3:] = quat_multiply(z[3:], x[6:10]) * rng.choice([-1.0, 1.0])  # random sign
        # dense reference
        H = np.zeros((6, 12))
        H[:3, :3] = np.eye(3)
        H[3:, 6:9] = np.eye(3)
        Rm = np.diag([rp] * 3 + [rth] * 3)
        r = np.concatenate([z[:3] - x[:3], rot_err(z[3:], x[6:10])])
        S = H @ P @ H.T + Rm
        K = P @ H.T @ np.linalg.inv(S)
        A = np.eye(12) - K @ H
        P_ref = A @ P @ A.T + K @ Rm @ K.T
        dx = K @ r
        x_ref = _inject(x, dx)
        G = np.eye(12)
        h = 0.5 * dx[6:9]
        G[6:9, 6:9] += np.array([[0, -h[2], h[1]], [h[2], 0, -h[0]], [-h[1], h[0], 0]])
        P_ref = G @ P_ref @ G.T
        # kernel (dt = 0: pure update)
        xk, Pk = x.copy(), P.copy()
        nis = trk._update_kernel(xk, Pk, 0.0, z, 1.0, 1.0, rp, rth, np.empty((12, 12)), np.empty((12, 12)))
        assert nis == pytest.approx(r @ np.linalg.solve(S, r), rel=1e-9)
        assert np.allclose(xk, x_ref, atol=1e-12)
        assert np.allclose(Pk, P_ref, rtol=1e-9, atol=1e-15)
        assert np.allclose(Pk, Pk.T, rtol=0, atol=1e-14)


# --------------------------------------------------------------------------- behaviour on a box
@pytest.mark.parametrize(
    "box",
    [
        dict(v0=(1.5, 0.3, 0.0), dec=2.0, spin_deg=240.0, ang_dec=3.0),
        dict(v0=(0.6, -0.2, 0.0), dec=1.0, spin_deg=40.0, ang_dec=1.0),
        dict(v0=(2.5, 0.5, 0.0), dec=4.0, spin_deg=120.0, ang_dec=15.0),
    ],
    ids=["1.5mps-240dps", "0.6mps-40dps", "2.5mps-120dps"],
)
def test_converges_on_sliding_spinning_box(box):
    """After 0.15 s the errors are bounded by fixed multiples of the sensor noise:
    position and orientation below the raw measurement noise (the filter beats the sensor), linear
    and angular velocity well below what finite differences of raw frames give."""
    cfg = TrackerConfig()
    times, errs, quats, _, _ = run_filter(cfg, seed=4, **box)
    late = times > 0.15
    rms = {k: np.sqrt(np.mean(v[late] ** 2)) for k, v in errs.items()}  # per-axis RMS
    sp, sth = cfg.position_noise_std, cfg.orientation_noise_std
    fd_v = np.sqrt(2) * sp * cfg.rate_hz  # per-axis std of (p_k − p_{k−1}) · rate
    fd_w = np.sqrt(2) * sth * cfg.rate_hz
    assert rms["p"] < 1.0 * sp, rms
    assert rms["th"] < 1.0 * sth, rms
    assert rms["v"] < 0.5 * fd_v, (rms, fd_v)
    assert rms["w"] < 0.2 * fd_w, (rms, fd_w)
    # no outliers either: every sample within 5 per-axis RMS bounds
    assert np.max(np.abs(errs["p"][late])) < 5 * sp
    assert np.max(np.abs(errs["w"][late])) < 5 * 0.2 * fd_w
    # the quaternion stays unit to machine precision
    assert np.max(np.abs(np.linalg.norm(quats, axis=1) - 1.0)) < 1e-12


def test_sign_flips_do_not_change_the_estimate():
    """Same noise draws, half the frames negated: identical estimates (q and −q are one rotation)."""
    cfg = TrackerConfig()
    t0, e0, q0, _, ms0 = run_filter(cfg, seed=5, flips=0.0, duration=0.6)
    t1, e1, q1, _, ms1 = run_filter(cfg, seed=5, flips=0.5, duration=0.6)
    flipped = np.sum(ms0.orientation * ms1.orientation, axis=1) < 0
    assert 0.3 < flipped.mean() < 0.7  # the stream really flips
    assert np.array_equal(t0, t1)
    for k in e0:
        assert np.allclose(e0[k], e1[k], atol=1e-9), k
    # a spin through w = 0 in the true quaternion (240 deg/s for 1 s) is also harmless
    assert np.max(np.abs(e1["th"][t1 > 0.15])) < 5 * cfg.orientation_noise_std


def test_predict_to_now_compensates_latency():
    """Closed-loop style use at 1 kHz: frames arrive latency_s + jitter after capture; predicting the
    filter to the control time removes most of the lag error (position and orientation)."""
    cfg = TrackerConfig()
    rng = np.random.default_rng(6)
    sensor = PoseSensor.from_config(cfg, rng)
    tr = BoxTracker(cfg)
    box = dict(v0=(1.5, 0.3, 0.0), dec=2.0, spin_deg=240.0, ang_dec=3.0)
    lag_p, comp_p, lag_th, comp_th, dts = [], [], [], [], []
    for t in np.arange(0.0, 0.7, 1e-3):
        p, _, q, _ = box_truth(t, **box)
        for m in sensor.observe(t, p, q):
            assert m.t_arrival <= t + 1e-9 and m.t_arrival - m.t_capture >= cfg.latency_s - 1e-12
            tr.update(m.t_capture, m.position, m.orientation)
        if not tr.initialized or t < 0.2:
            continue
        now, old = tr.predict(t), tr.estimate()
        assert tr.control_estimate(t).time == t
        dts.append(t - old.time)
        lag_p.append(np.linalg.norm(old.position - p))
        comp_p.append(np.linalg.norm(now.position - p))
        lag_th.append(np.linalg.norm(rot_err(q, old.orientation)))
        comp_th.append(np.linalg.norm(rot_err(q, now.orientation)))
    assert np.min(dts) >= cfg.latency_s - 1e-9  # the estimate really is late
    assert np.mean(comp_p) < 0.2 * np.mean(lag_p), (np.mean(comp_p), np.mean(lag_p))
    assert np.mean(comp_th) < 0.5 * np.mean(lag_th), (np.mean(comp_th), np.mean(lag_th))
    # the compensated error is at the level of the filter's own error, not the lag
    assert np.mean(comp_p) < 2 * np.sqrt(3) * cfg.position_noise_std
    # the uncompensated ablation returns the estimate at the last capture time
    ablation = BoxTracker(dataclasses.replace(cfg, compensate_latency=False))
    ablation.update(0.0, np.zeros(3), np.array([1.0, 0, 0, 0]))
    assert ablation.control_estimate(0.05).time == 0.0


# --------------------------------------------------------------------------- consistency (NEES)
def _nees_campaign(filter_cfg, sensor_cfg, runs=24, steps=100, seed=7):
    """Truth from the filter's own model (white acceleration / angular acceleration at the sensor's
    PSDs, exact discretisation), frames from the sensor model; per update the NEES of the full
    12-dof error state and of its position and orientation blocks, averaged over runs and time."""
    rng = np.random.default_rng(seed)
    dt = sensor_cfg.period_s
    Qb = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    La = np.linalg.cholesky(sensor_cfg.accel_psd * Qb)
    Lw = np.linalg.cholesky(sensor_cfg.angular_accel_psd * Qb)
    nees, nees_p, nees_th, nis = [], [], [], []
    for _ in range(runs):
        p = rng.normal(size=3) * 0.1
        v = rng.normal(size=3) * sensor_cfg.initial_velocity_std
        q = quat_exp(rng.normal(size=3))
        w = rng.normal(size=3) * sensor_cfg.initial_angular_velocity_std
        tr = BoxTracker(filter_cfg)
        for k in range(steps):
            if k:
                na = La @ rng.normal(size=(2, 3))
                nw = Lw @ rng.normal(size=(2, 3))
                p, v = p + v * dt + na[0], v + na[1]
                q, w = quat_multiply(quat_exp(w * dt + nw[0]), q), w + nw[1]
            zp = p + rng.normal(size=3) * sensor_cfg.position_noise_std
            zq = quat_multiply(quat_exp(rng.normal(size=3) * sensor_cfg.orientation_noise_std), q)
            s = tr.update(k * dt, zp, zq)
            if k < 5:
                continue
            x, P = tr.state(), tr.covariance()
            e = np.concatenate([p - x[:3], v - x[3:6], rot_err(q, x[6:10]), w - x[10:]])
            nees.append(e @ np.linalg.solve(P, e))
            nees_p.append(e[:3] @ np.linalg.solve(P[:3, :3], e[:3]))
            nees_th.append(e[6:9] @ np.linalg.solve(P[6:9, 6:9], e[6:9]))
            nis.append(s)
    return np.mean(nees), np.mean(nees_p), np.mean(nees_th), np.mean(nis)


def test_nees_consistent_when_model_matches():
    """Average NEES of a consistent filter equals the state dimension (12; 3 per block, 6 for NIS);
    bounds ±15 % (the 99 % band for 2280 correlated samples is narrower)."""
    cfg = TrackerConfig()
    nees, nees_p, nees_th, nis = _nees_campaign(cfg, cfg)
    assert 12 * 0.85 < nees < 12 * 1.15, nees
    assert 3 * 0.85 < nees_p < 3 * 1.15, nees_p
    assert 3 * 0.85 < nees_th < 3 * 1.15, nees_th
    assert 6 * 0.85 < nis < 6 * 1.15, nis


@pytest.mark.parametrize(
    "wrong",
    [
        dict(position_noise_std=0.00025, orientation_noise_std=0.005),  # trusts the sensor too much
        dict(accel_psd=0.005, angular_accel_psd=0.05),  # believes the motion is smoother than it is
    ],
    ids=["noise-too-small", "process-noise-too-small"],
)
def test_nees_detects_a_wrong_covariance(wrong):
    """The same check fails for a filter whose noise model is off: the test can fail."""
    cfg = TrackerConfig()
    nees, _, _, _ = _nees_campaign(dataclasses.replace(cfg, **wrong), cfg, runs=8)
    assert nees > 12 * 1.5, nees


# --------------------------------------------------------------------------- sensor model
def test_simulated_measurements_rate_latency_noise():
    cfg = TrackerConfig(latency_s=0.007, latency_jitter_s=0.002, dropout_probability=0.1)
    rng = np.random.default_rng(8)
    t = np.arange(0.0, 5.0, 1e-3)
    P, _, Q, _ = box_truth(t, v0=(0.3, 0.1, 0.0), dec=0.05, spin_deg=90.0, ang_dec=0.1)
    ms = simulate_measurements(t, P, Q, cfg, rng, t_start=0.002)
    # each frame is the first stream sample at or after its 240 Hz instant t_start + k / rate
    k = np.floor((ms.t_capture - 0.002) * cfg.rate_hz + 1e-6)
    instant = 0.002 + k / cfg.rate_hz
    assert np.all(ms.t_capture >= instant - 1e-9) and np.all(ms.t_capture < instant + 1e-3 + 1e-9)
    assert np.all(np.diff(k) >= 1) and np.all(np.isin(ms.t_capture, t))
    n_grid = int((t[-1] - 0.002) * cfg.rate_hz) + 1
    assert 0.85 < ms.t_capture.size / n_grid < 0.95  # ~10 % dropped
    lat = ms.t_arrival - ms.t_capture
    assert np.all(lat >= 0.007 - 1e-12) and np.all(np.diff(ms.t_arrival) >= 0)
    assert np.max(lat) < 0.007 + 0.002 + 1 / cfg.rate_hz
    Pt, _, Qt, _ = box_truth(ms.t_capture, v0=(0.3, 0.1, 0.0), dec=0.05, spin_deg=90.0, ang_dec=0.1)
    dp = ms.position - Pt
    dth = rot_err(ms.orientation, Qt)
    assert np.std(dp) == pytest.approx(cfg.position_noise_std, rel=0.05)
    assert np.std(dth) == pytest.approx(cfg.orientation_noise_std, rel=0.05)
    assert abs(np.mean(dp)) < 0.1 * cfg.position_noise_std
    assert np.allclose(np.linalg.norm(ms.orientation, axis=1), 1.0)
    with pytest.raises(DataError, match="strictly increasing"):
        simulate_measurements(t[::-1], P, Q, cfg, rng)
    with pytest.raises(DataError, match=r"position \(T, 3\)"):
        simulate_measurements(t, P[:, :2], Q, cfg, rng)
    with pytest.raises(DataError, match="sign_flip_probability"):
        simulate_measurements(t, P, Q, cfg, rng, sign_flip_probability=2.0)


def test_online_sensor_captures_on_the_step_grid_and_delivers_after_the_latency():
    """The sensor the trials use, stepped at 1 kHz: a frame per 240 Hz instant (the first step at
    or after it), delivered at the first step at or after capture + latency; the batch form makes
    exactly the same frames from the same draws."""
    cfg = TrackerConfig(latency_s=0.006, latency_jitter_s=0.0)
    sensor = PoseSensor.from_config(cfg, np.random.default_rng(9), t_start=0.0005)
    box = dict(v0=(1.0, 0.0, 0.0), dec=0.5, spin_deg=60.0, ang_dec=0.5)
    steps = np.arange(0.0, 1.0, 1e-3)
    got = []
    for t in steps:
        p, _, q, _ = box_truth(t, **box)
        for m in sensor.observe(t, p, q):
            assert m.t_arrival <= t + 1e-9
            assert t - m.t_arrival < 1e-3 + 1e-12  # delivered at the first step after arrival
            got.append(m)
    tc = np.array([m.t_capture for m in got])
    instant = 0.0005 + np.arange(tc.size) / cfg.rate_hz
    assert np.all((tc >= instant - 1e-9) & (tc < instant + 1e-3))  # no frame skipped or repeated
    assert np.allclose([m.t_arrival - m.t_capture for m in got], 0.006)
    Pt, _, Qt, _ = box_truth(tc, **box)
    dp = np.array([m.position for m in got]) - Pt  # the pose at capture, not at arrival
    assert np.std(dp) == pytest.approx(cfg.position_noise_std, rel=0.1)
    P, _, Q, _ = box_truth(steps, **box)
    ms = simulate_measurements(steps, P, Q, cfg, np.random.default_rng(9), t_start=0.0005)
    n = tc.size
    assert np.array_equal(ms.t_capture[:n], tc)
    assert np.array_equal(ms.position[:n], np.array([m.position for m in got]))
    assert ms.t_capture.size >= n and np.all(ms.t_arrival[n:] > steps[-1])  # the rest arrive later


# --------------------------------------------------------------------------- bad input
def test_tracker_error_paths():
    tr = BoxTracker()
    with pytest.raises(DataError, match="no measurement yet"):
        tr.predict(0.0)
    with pytest.raises(DataError, match="non-zero quaternion"):
        tr.update(0.0, np.zeros(3), np.zeros(4))
    with pytest.raises(DataError, match=r"position \(3,\) and a quaternion \(4,\)"):
        tr.update(0.0, np.zeros(2), np.array([1.0, 0, 0, 0]))
    tr.update(0.0, np.zeros(3), np.array([1.0, 0, 0, 0]))
    before = tr.state()
    with pytest.raises(DataError, match="non-finite"):
        tr.update(0.01, np.array([np.nan, 0, 0]), np.array([1.0, 0, 0, 0]))
    with pytest.raises(DataError, match="zero quaternion"):
        tr.update(0.01, np.zeros(3), np.zeros(4))
    with pytest.raises(DataError, match="older than the filter"):
        tr.update(-0.01, np.zeros(3), np.array([1.0, 0, 0, 0]))
    with pytest.raises(DataError, match="time must be finite"):
        tr.update(float("inf"), np.zeros(3), np.array([1.0, 0, 0, 0]))
    assert np.array_equal(tr.state(), before) and tr.time == 0.0  # rejected frames change nothing
    tr.update(0.01, np.zeros(3), np.array([-1.0, 0, 0, 0]))
    assert tr.n_updates == 2
    tr.reset()
    assert not tr.initialized
