"""The physical limit's rate: the signed distance of a link changes at ``n · J q̇``.

Checked against geometry, not against the code's own output: the bound on ``n · J s`` over the
box of joint rates is attained and never exceeded; a column turning about its own axis (the
LWR's base link about joint 1) cannot change its distance to anything, so no dodge of it is
feasible, while the point-speed bound called it feasible; a link the other joints can move
keeps a finite bound no faster than the point's largest speed.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pipeline.sim.commands import load_inputs
from pipeline.sim.context import prepare
from pipeline.sim.threat import NEED_CAP, _normal_rate, _zonotope_radius, limit_bound


def test_normal_rate_is_the_largest_normal_speed_over_the_box() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        M = rng.standard_normal((3, 7))
        n = rng.standard_normal(3)
        n /= np.linalg.norm(n)
        v = _normal_rate(M, n)
        s = rng.uniform(-1.0, 1.0, (4000, 7))
        assert np.max(np.abs(s @ (n @ M))) <= v + 1e-12
        assert np.isclose(np.abs(np.sign(n @ M) @ (n @ M)), v)  # attained at a vertex
        assert v <= _zonotope_radius(M) + 1e-12  # never above the point's largest speed


@pytest.fixture(scope="module")
def lwr():  # type: ignore[no-untyped-def]
    ctx = load_inputs()
    return ctx, prepare(ctx)


def _surface_point(prep, body_name: str, q: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """A point on the side of ``body_name``'s capsule at posture ``q``, and its outward normal
    (perpendicular to the capsule's axis)."""
    sc = prep.scene
    m = sc.model
    d = mujoco.MjData(m)
    d.qpos[sc.qadr] = q
    mujoco.mj_kinematics(m, d)
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body_name)
    g = next(int(g) for g in sc.moving_geoms if m.geom_bodyid[g] == body)
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    side = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    return body, d.geom_xpos[g] + m.geom_size[g][0] * side, side


def test_a_column_turning_about_its_own_axis_cannot_leave(lwr) -> None:  # type: ignore[no-untyped-def]
    ctx, prep = lwr
    qdmax = np.radians(np.asarray(ctx.config.robot.speed_limits_deg, float))
    q = np.asarray(prep.q_home, float)
    body, p, n = _surface_point(prep, "link1", q)
    args = (prep.scene, q, np.zeros(7), p, body, 0.03, qdmax, np.radians(1500.0))
    assert limit_bound(*args, normal=n) == NEED_CAP  # no joint rate moves its surface
    assert limit_bound(*args) < 1.0  # the point-speed bound called a 3 cm dodge possible within a second


def test_a_link_the_joints_move_keeps_a_finite_bound_no_faster_than_the_point(lwr) -> None:  # type: ignore[no-untyped-def]
    ctx, prep = lwr
    qdmax = np.radians(np.asarray(ctx.config.robot.speed_limits_deg, float))
    q = np.asarray(prep.q_home, float)
    for link in ("link3", "link5", "link7"):
        body, p, n = _surface_point(prep, link, q)
        args = (prep.scene, q, np.zeros(7), p, body, 0.03, qdmax, np.radians(1500.0))
        t_normal, t_point = limit_bound(*args, normal=n), limit_bound(*args)
        assert t_point <= t_normal < 1.0, (link, t_point, t_normal)
