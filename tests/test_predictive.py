"""Predictive whole-arm rows for fast objects (pipeline.controller.wholearm, "Fast objects")."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from pipeline.avoidance.layout import obstacle_row, pack_row
from pipeline.controller.wholearm import (
    MOTION_LINEAR,
    MOTION_NONE,
    WI_LEN,
    WI_ROWS,
    WholeArmParams,
    arm_spheres,
    exit_distance,
    pack_wholearm,
    point_jacobian,
    predict_path,
    sphere_centres,
    wholearm_qdot,
    wholearm_workspace,
)
from pipeline.errors import DataError
from pipeline.sim.robot import lwr4_mjcf

JOINTS = tuple(f"joint{i}" for i in range(1, 8))
Q_SEED = np.array([0.0, 0.6, 0.0, 1.6, 0.0, 1.0, 0.0])
QDMAX = np.radians([110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0])
ROW = obstacle_row(3)
G = 9.81
BALL_R = 0.04  # the ball's radius (its resting height); envelope 2.5 x
ENV = 0.1


@pytest.fixture(scope="module")
def lwr():
    m = mujoco.MjModel.from_xml_string(lwr4_mjcf())
    return m, arm_spheres(m, JOINTS)


def _row(scale, centre, v=(0.0, 0.0, 0.0), R=None):
    r = pack_row(centre, np.eye(3) if R is None else R, scale, (2, 2, 2), 2.0, 30.0, False)
    r[ROW.slice("v")] = v
    return r


def _params(m, **kw):
    return WholeArmParams(
        qdot_max=tuple(QDMAX), q_min=tuple(m.jnt_range[:, 0]), q_max=tuple(m.jnt_range[:, 1]), **kw
    )


def _gamma(row, p, infl):
    R = row[ROW.slice("R")].reshape(3, 3)
    loc = (p - row[ROW.slice("c")]) @ R
    return float(np.sum((loc / (row[ROW.slice("scale")] + infl)) ** 2))


# ----------------------------------------------------------------------------- geometry


def test_exit_distance_is_where_the_line_leaves_the_level_set():
    """δ* solves Γ(w + δ* e) = Γ_b, the points beyond it are outside, and for a sphere it is the
    chord: √(R² − x_f²) − x_e with R = s √Γ_b."""
    rng = np.random.default_rng(3)
    gb = 1.01
    for _ in range(200):
        q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
        s = rng.uniform(0.05, 0.3, 3)
        row = _row(s, rng.normal(size=3) * 0.2, R=q)
        infl = rng.uniform(0.0, 0.1)
        e = rng.normal(size=3)
        e /= np.linalg.norm(e)
        w = rng.normal(size=3) * 0.1
        d = exit_distance(row, infl, *w, *e, gb)
        c = row[ROW.slice("c")]
        if not math.isfinite(d):  # the line never meets the level set: Γ > Γ_b all along it
            ts = np.linspace(-2, 2, 401)
            assert min(_gamma(row, c + w + t * e, infl) for t in ts) > gb
            continue
        assert _gamma(row, c + w + d * e, infl) == pytest.approx(gb, rel=1e-9)
        for t in (1e-3, 0.05, 0.5):
            assert _gamma(row, c + w + (d + t) * e, infl) > gb
    # a sphere: the chord formula
    row = _row((ENV, ENV, ENV), (0.0, 0.0, 0.0))
    R = ENV * math.sqrt(gb)
    for _ in range(100):
        xe, xf = rng.uniform(-R, R, 2) * 0.7
        d = exit_distance(row, 0.0, xe, xf, 0.0, 1.0, 0.0, 0.0, gb)
        assert d == pytest.approx(math.sqrt(R * R - xf * xf) - xe, rel=1e-9)


def test_predicted_path_is_ballistic_until_it_lands():
    m = mujoco.MjModel.from_xml_string(lwr4_mjcf())
    P = pack_wholearm(_params(m, motion=(BALL_R,), predict_horizon=1.0, predict_samples=51))
    c0, v0 = np.array([0.0, -1.0, 0.6]), np.array([0.0, 4.0, 1.0])
    row = _row((ENV,) * 3, c0, v0)
    path = np.zeros((128, 3))
    nv, h, az = predict_path(row, BALL_R, P, path)
    assert h == pytest.approx(1.0 / 50) and az == -G
    t = np.arange(nv) * h
    want = c0 + v0 * t[:, None] + 0.5 * np.array([0, 0, -G]) * t[:, None] ** 2
    np.testing.assert_allclose(path[:nv], want, atol=1e-12)
    assert np.all(path[:nv, 2] >= BALL_R)
    t_land = (v0[2] + math.sqrt(v0[2] ** 2 + 2 * G * (c0[2] - BALL_R))) / G  # z(t) = BALL_R
    assert (nv - 1) * h <= t_land < nv * h
    # constant velocity: a straight line over the whole horizon
    nv, _, az = predict_path(row, MOTION_LINEAR, P, path)
    assert nv == 51 and az == 0.0
    np.testing.assert_allclose(path[50], c0 + v0 * 1.0, atol=1e-12)


def test_pack_refuses_bad_predictive_params():
    m = mujoco.MjModel.from_xml_string(lwr4_mjcf())
    for kw in (
        {"predict_samples": 1},
        {"predict_samples": 1000},
        {"predict_horizon": 0.0},
        {"predict_reach": 1.5},
        {"predict_gain": 0.0},
        {"predict_accel": -1.0},
        {"motion": (math.inf,)},
    ):
        with pytest.raises(DataError):
            pack_wholearm(_params(m, **kw))


def _simulate_travel(d: float, v0: float, v: float, a: float, dt: float = 1e-5) -> float:
    """Bang-bang by time steps: full acceleration towards the goal up to v (an independent check)."""
    x, vel, t = 0.0, v0, 0.0
    while x < d:
        vel = min(vel + a * dt, v)
        x += vel * dt
        t += dt
    return t


@pytest.mark.parametrize(
    ("d", "v0", "v", "a"),
    [(0.1, 0.0, 1.0, 20.0), (0.01, 0.0, 1.0, 20.0), (0.1, 0.5, 1.0, 20.0), (0.1, -0.8, 1.0, 20.0),
     (0.002, -0.8, 1.0, 20.0), (0.3, 1.0, 1.0, 5.0)],
)  # fmt: skip
def test_travel_time_is_the_bang_bang_time(d: float, v0: float, v: float, a: float) -> None:
    """The escape-time estimate from the speed now equals a stepped bang-bang profile (stop first
    when moving the wrong way) and never beats the constant top speed from the start."""
    from pipeline.controller.wholearm import _travel_time

    t = _travel_time(d, v0, v, a)
    assert t == pytest.approx(_simulate_travel(d, v0, v, a), abs=1e-4)
    assert t >= d / v - 1e-12
    assert _travel_time(d, v0, v, 0.0) == pytest.approx(d / v)  # no acceleration given: the old d / v
    # moving towards the goal never takes longer than from rest, moving away never shorter
    assert _travel_time(d, abs(v0), v, a) <= _travel_time(d, 0.0, v, a) + 1e-12
    assert _travel_time(d, -abs(v0), v, a) >= _travel_time(d, 0.0, v, a) - 1e-12


# ----------------------------------------------------------------------------- the tick


class Arm:
    """The LWR at a posture with an ideal servo: q += q̇ dt."""

    def __init__(self, m, A, **kw):
        self.m, self.A = m, A
        self.d = mujoco.MjData(m)
        self.P = pack_wholearm(_params(m, **kw))
        self.ws, self.iws = wholearm_workspace(A, 1)
        self.info = np.zeros(WI_LEN)
        self.lg = np.zeros((1, 7))
        self.J = np.zeros((3, 7))
        self.X = np.zeros((A.spheres.shape[0], 3))

    def set(self, q):
        self.d.qpos[:] = q
        mujoco.mj_kinematics(self.m, self.d)
        point_jacobian(self.d.xanchor, self.d.xaxis, self.A.joints, 7, self.d.site_xpos[0].copy(), self.J)
        sphere_centres(self.d.xpos, self.d.xmat, self.A.spheres, self.X)

    def tick(self, q_home, rows):
        d, A = self.d, self.A
        qd = np.zeros(7)
        wholearm_qdot(
            d.qpos.copy(), 2.0 * (q_home - d.qpos), np.zeros(3), self.J, d.xanchor, d.xaxis, A.joints, d.xpos,
            d.xmat, A.spheres, A.links, rows, self.P, qd, self.info, self.lg, self.ws, self.iws,
        )  # fmt: skip
        return qd


def _throw(m, A, link, speed, T, **kw):
    """A ball thrown (under gravity) through the centre of a covering sphere of ``link`` (a joint
    index) at ``speed`` [m/s], arriving ``T`` s later, horizontally from −y; the arm ticks at 1 kHz.
    Returns (first time rows were on [s], the least clearance of the ball to a covering sphere [m],
    the largest |q̇_i| / q̇max_i)."""
    arm = Arm(m, A, **kw)
    arm.set(Q_SEED)
    a, b = A.links[link]
    s = a + (b - a) // 2
    target = arm.X[s].copy()
    gv = np.array([0.0, 0.0, -G])
    v_m = np.array([0.0, speed, 0.0])
    v0 = v_m - gv * T
    c0 = target - v0 * T - 0.5 * gv * T * T
    q = Q_SEED.copy()
    dt = 1e-3
    t_on, clear, ratio = math.inf, math.inf, 0.0
    for i in range(int((T + 0.15) / dt)):
        t = i * dt
        c = c0 + v0 * t + 0.5 * gv * t * t
        row = _row((ENV,) * 3, c, v0 + gv * t)
        arm.set(q)
        qd = arm.tick(Q_SEED, row[None, :])
        if arm.info[WI_ROWS] > 0 and t_on == math.inf:
            t_on = t
        ratio = max(ratio, float(np.max(np.abs(qd) / QDMAX)))
        clear = min(clear, float(np.min(np.linalg.norm(arm.X - c, axis=1) - A.spheres[:, 5])) - BALL_R)
        q = q + qd * dt
    return t_on, clear, ratio


@pytest.mark.parametrize("link", [2, 3, 4, 5])
def test_a_ball_on_a_collision_course_is_dodged_early_within_the_speed_limits(lwr, link):
    """A 5 m/s ball aimed at the upper arm / elbow / forearm / wrist, seen 0.35 s before it
    arrives: the rows are on from at least 0.25 s before contact, the joint rates stay within
    their limits and the ball misses every covering sphere."""
    m, A = lwr
    T = 0.35
    t_on, clear, ratio = _throw(m, A, link, 5.0, T, motion=(BALL_R,))
    assert t_on <= T - 0.25
    assert ratio <= 1.0 + 1e-9
    assert clear > 0.0


@pytest.mark.parametrize("link", [2, 3])
def test_the_reactive_barrier_alone_is_hit_where_the_predictive_rows_dodge(lwr, link):
    """The same throws at the upper arm and the elbow with the predictive rows off
    (predict_speed = inf, the reactive Γ-barrier only): the ball hits a covering sphere."""
    m, A = lwr
    _, clear, _ = _throw(m, A, link, 5.0, 0.35, motion=(BALL_R,), predict_speed=math.inf)
    assert clear < 0.0


def test_a_slow_object_keeps_the_reactive_rows_bit_for_bit(lwr):
    """Below predict_speed a row with a motion model is the reactive barrier exactly (the slid
    boxes' trials stay as they were)."""
    m, A = lwr
    out = []
    for motion in ((), (MOTION_LINEAR,), (MOTION_NONE,)):
        arm = Arm(m, A, motion=motion)
        arm.set(Q_SEED)
        X = arm.X[A.links[4, 0]]
        row = _row((0.2, 0.3, 0.25), X + np.array([0.0, -0.4, 0.0]), (0.0, 1.5, 0.0))
        out.append((arm.tick(Q_SEED, row[None, :]), arm.info.copy()))
    for qd, info in out[1:]:
        assert np.array_equal(qd, out[0][0]) and np.array_equal(info, out[0][1])
    assert out[0][1][WI_ROWS] > 0
