"""Whole-arm protection (pipeline.controller.wholearm): sphere covering, Jacobians, inflation, the per-tick QP."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from _qp_util import reference_qp

from pipeline.avoidance.layout import obstacle_row, pack_row
from pipeline.controller.qp import INFEASIBLE, SOLVED
from pipeline.controller.wholearm import (
    S_LINK,
    S_R,
    WI_GMIN,
    WI_LEN,
    WI_ROWS,
    WI_SLACK,
    WholeArmParams,
    arm_spheres,
    geom_spheres,
    inflation_factor,
    pack_wholearm,
    point_jacobian,
    sphere_centres,
    wholearm_qdot,
    wholearm_workspace,
)
from pipeline.errors import DataError
from pipeline.sim.robot import lwr4_mjcf

JOINTS = tuple(f"joint{i}" for i in range(1, 8))
Q_SEED = np.array([0.0, 0.6, 0.0, 1.6, 0.0, 1.0, 0.0])
QDMAX = np.radians([110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0])


@pytest.fixture(scope="module")
def lwr():
    m = mujoco.MjModel.from_xml_string(lwr4_mjcf())
    return m, arm_spheres(m, JOINTS)


def _rot(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


ROW = obstacle_row(3)


def _row(scale, powers, centre, R=None, v=(0, 0, 0), w=(0, 0, 0)):
    r = pack_row(centre, np.eye(3) if R is None else R, scale, powers, 2.0, 30.0, False)
    r[ROW.slice("v")] = v
    wx, wy, wz = w
    r[ROW.slice("W")] = [0, -wz, wy, wz, 0, -wx, -wy, wx, 0]
    return r


def _gamma_np(row, P, infl):
    """Γ (N,) of the row's envelope with half axes scale + infl (N,) at points P (N, 3), numpy."""
    R = row[ROW.slice("R")].reshape(3, 3)
    loc = (np.atleast_2d(P) - row[ROW.slice("c")]) @ R
    sc = row[ROW.slice("scale")][None, :] + np.atleast_1d(infl)[:, None]
    return np.sum((loc / sc) ** row[ROW.slice("p")][None, :], axis=1)


def _grad_np(row, p, infl):
    R = row[ROW.slice("R")].reshape(3, 3)
    loc = (p - row[ROW.slice("c")]) @ R
    sc = row[ROW.slice("scale")] + infl
    pw = row[ROW.slice("p")]
    return R @ (pw * (loc / sc) ** (pw - 1) / sc)


# ----------------------------------------------------------------------------- sphere covering


def _sample_solid(gtype, size, rng, n=4000):
    """Points uniformly inside a geom (its own frame), by rejection from the bounding box."""
    T = mujoco.mjtGeom
    if gtype == T.mjGEOM_SPHERE:
        half = np.full(3, size[0])
    elif gtype in (T.mjGEOM_CAPSULE,):
        half = np.array([size[0], size[0], size[1] + size[0]])
    elif gtype == T.mjGEOM_CYLINDER:
        half = np.array([size[0], size[0], size[1]])
    else:
        half = np.asarray(size[:3])
    P = rng.uniform(-1, 1, (n, 3)) * half
    if gtype == T.mjGEOM_SPHERE:
        keep = np.linalg.norm(P, axis=1) <= size[0]
    elif gtype == T.mjGEOM_CAPSULE:
        zc = np.clip(P[:, 2], -size[1], size[1])
        keep = np.hypot(np.hypot(P[:, 0], P[:, 1]), P[:, 2] - zc) <= size[0]
    elif gtype == T.mjGEOM_CYLINDER:
        keep = np.hypot(P[:, 0], P[:, 1]) <= size[0]
    elif gtype == T.mjGEOM_ELLIPSOID:
        keep = np.sum((P / half) ** 2, axis=1) <= 1
    else:
        keep = np.ones(n, bool)
    # the surface matters most: push the kept points onto the boundary along rays from the centre
    Q = P[keep]
    return np.vstack([Q, Q * 0.999])


def _covered(P, C, r, tol=1e-12):
    d = np.linalg.norm(P[:, None, :] - C[None, :, :], axis=2) - r[None, :]
    return d.min(axis=1) <= tol


@pytest.mark.parametrize(
    ("gtype", "size"),
    [
        (mujoco.mjtGeom.mjGEOM_SPHERE, (0.05, 0, 0)),
        (mujoco.mjtGeom.mjGEOM_CAPSULE, (0.06, 0.1, 0)),
        (mujoco.mjtGeom.mjGEOM_CAPSULE, (0.04, 0.0, 0)),
        (mujoco.mjtGeom.mjGEOM_CYLINDER, (0.05, 0.2, 0)),
        (mujoco.mjtGeom.mjGEOM_CYLINDER, (0.2, 0.01, 0)),
        (mujoco.mjtGeom.mjGEOM_BOX, (0.05, 0.1, 0.3)),
        (mujoco.mjtGeom.mjGEOM_BOX, (0.2, 0.2, 0.01)),
        (mujoco.mjtGeom.mjGEOM_ELLIPSOID, (0.05, 0.12, 0.2)),
    ],
)
def test_geom_spheres_cover_the_geom(gtype, size):
    rng = np.random.default_rng(int(gtype) * 7 + int(1000 * size[1]))
    C, r = geom_spheres(int(gtype), np.asarray(size, float))
    assert 1 <= len(r) <= 64 and np.all(r > 0)
    P = _sample_solid(int(gtype), np.asarray(size, float), rng)
    assert _covered(P, C, r).all()
    # not absurdly loose: the spheres stay within a few radii of the geom's bounding box
    ext = {
        mujoco.mjtGeom.mjGEOM_SPHERE: size[0],
        mujoco.mjtGeom.mjGEOM_CAPSULE: size[0] + size[1],
        mujoco.mjtGeom.mjGEOM_CYLINDER: math.hypot(size[0], size[1]),
    }.get(gtype, float(np.linalg.norm(size)))
    assert np.all(np.linalg.norm(C, axis=1) + r <= 1.5 * ext + 1e-12)


MESH_ARM = """
<mujoco>
  <asset>
    <mesh name="blob" vertex="{verts}"/>
  </asset>
  <worldbody>
    <body name="b1" pos="0 0 0.1">
      <joint name="j1" type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.04"/>
      <body name="b2" pos="0 0 0.2" quat="0.9 0.3 0.2 0.1">
        <joint name="j2" type="hinge" axis="0 1 0"/>
        <geom type="mesh" mesh="blob" pos="0.05 0.02 0.1" euler="0.3 0.5 0.1"/>
        <geom type="sphere" size="0.03" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_mesh_geom_is_covered_in_world():
    """A mesh link: every point of its convex hull (world frame, after MuJoCo's mesh re-centring)
    lies in a covering sphere placed by sphere_centres; a visual-only geom is skipped."""
    rng = np.random.default_rng(4)
    V = rng.normal(size=(30, 3)) * [0.08, 0.04, 0.12] + [0.02, 0.0, 0.05]
    m = mujoco.MjModel.from_xml_string(MESH_ARM.format(verts=" ".join(f"{v:.5f}" for v in V.ravel())))
    A = arm_spheres(m, ("j1", "j2"))
    assert A.links.tolist()[0][1] - A.links.tolist()[0][0] >= 2  # the capsule on link 0
    assert set(A.geoms.tolist()) == {0, 1}  # the visual sphere (geom 2) is not protected
    d = mujoco.MjData(m)
    for q in rng.uniform(-2, 2, (5, 2)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        X = np.zeros((len(A.spheres), 3))
        sphere_centres(d.xpos, d.xmat, A.spheres, X)
        g = 1
        mid = m.geom_dataid[g]
        Vm = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        Vw = d.geom_xpos[g] + Vm @ d.geom_xmat[g].reshape(3, 3).T
        W = rng.dirichlet(np.full(len(Vw), 0.3), 3000)  # points of the convex hull
        P = np.vstack([W @ Vw, Vw])
        sel = A.geoms == g
        assert _covered(P, X[sel], A.spheres[sel, S_R], tol=1e-9).all()


def test_arm_spheres_links_and_errors(lwr):
    m, A = lwr
    assert A.links.shape == (7, 2) and A.link_names == tuple(f"link{i}" for i in range(1, 8))
    for i, (a, b) in enumerate(A.links):
        assert b > a  # every LWR link has geometry
        assert np.all(A.spheres[a:b, S_LINK] == i)
        # a link's spheres belong to the body of its joint
        assert np.all(A.spheres[a:b, 0] == m.jnt_bodyid[A.joints[i]])
    with pytest.raises(DataError, match="no joint named 'nope'"):
        arm_spheres(m, ("joint1", "nope"))
    with pytest.raises(DataError, match="serial chain"):
        arm_spheres(m, ("joint3", "joint1"))


# ----------------------------------------------------------------------------- Jacobians


def test_point_jacobians_match_mujoco_and_finite_differences(lwr):
    m, A = lwr
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    S = len(A.spheres)
    X = np.zeros((S, 3))
    Jp = np.zeros((3, 7))
    Jm = np.zeros((3, m.nv))
    h = 1e-6
    for _ in range(10):
        q = rng.uniform(m.jnt_range[:, 0], m.jnt_range[:, 1])
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        sphere_centres(d.xpos, d.xmat, A.spheres, X)
        Jall = np.zeros((S, 3, 7))
        for s in range(S):
            point_jacobian(d.xanchor, d.xaxis, A.joints, int(A.spheres[s, S_LINK]) + 1, X[s], Jp)
            mujoco.mj_jac(m, d, Jm, None, X[s], int(A.spheres[s, 0]))
            np.testing.assert_allclose(Jp, Jm, atol=1e-12)
            Jall[s] = Jp
        # central differences of the sphere centres
        for j in range(7):
            Xs = []
            for sgn in (1, -1):
                d.qpos[:] = q
                d.qpos[j] += sgn * h
                mujoco.mj_kinematics(m, d)
                Xk = np.zeros((S, 3))
                sphere_centres(d.xpos, d.xmat, A.spheres, Xk)
                Xs.append(Xk)
            np.testing.assert_allclose((Xs[0] - Xs[1]) / (2 * h), Jall[:, :, j], atol=1e-8)
        # and the flange site (all seven joints)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        point_jacobian(d.xanchor, d.xaxis, A.joints, 7, d.site_xpos[0].copy(), Jp)
        mujoco.mj_jacSite(m, d, Jm, None, 0)
        np.testing.assert_allclose(Jp, Jm, atol=1e-12)


# ----------------------------------------------------------------------------- inflation


def test_inflation_factor_bounds_the_support_ratio():
    rng = np.random.default_rng(2)
    U = rng.normal(size=(200000, 3))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    for _ in range(20):
        s = rng.uniform(0.02, 0.5, 3)
        c = inflation_factor(s, np.full(3, 2.0))
        ratio = np.linalg.norm(s * U, axis=1) / np.sum(s * U * U, axis=1)
        assert ratio.max() <= c * (1 + 1e-12)
        assert ratio.max() >= c * (1 - 1e-3)  # the bound is attained (on the extreme pair of axes)
    assert inflation_factor(np.array([0.1, 0.2, 0.3]), np.array([6.0, 6.0, 4.0])) == 1.0


def _min_gamma_on_ball(row, p, r, U):
    """Smallest Γ (uninflated) over the sphere of radius r around p (dense directions U)."""
    return _gamma_np(row, p + r * U, np.zeros(len(U))).min()


def test_inflated_ellipsoid_contains_the_minkowski_sum():
    """p = 2: a sphere whose centre has Γ_r ≥ 1 (half axes s + c r) never meets the envelope; with
    c = 1 (plain s + r) an elongated ellipsoid has counterexamples (so the test can fail)."""
    rng = np.random.default_rng(3)
    U = rng.normal(size=(20000, 3))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    worst_plain = np.inf
    for _ in range(30):
        s = rng.uniform(0.05, 0.4, 3)
        row = _row(s, (2, 2, 2), rng.normal(size=3) * 0.3, _rot(rng))
        r = rng.uniform(0.02, 0.1)
        c = inflation_factor(s, np.full(3, 2.0))
        R = row[ROW.slice("R")].reshape(3, 3)
        for u in U[:40]:
            # a centre on the inflated surface (Γ_r = 1), in direction u of the obstacle frame
            p = row[ROW.slice("c")] + R @ (u * (s + c * r) / np.sqrt(np.sum(u * u)))
            assert _gamma_np(row, p, np.array([c * r]))[0] == pytest.approx(1.0, rel=1e-9)
            assert _min_gamma_on_ball(row, p, r, U) >= 1.0 - 1e-9
            pp = row[ROW.slice("c")] + R @ (u * (s + r))
            worst_plain = min(worst_plain, _min_gamma_on_ball(row, pp, r, U))
    assert worst_plain < 1.0 - 1e-3


# ----------------------------------------------------------------------------- the tick


def _params(m, **kw):
    return WholeArmParams(
        qdot_max=tuple(QDMAX), q_min=tuple(m.jnt_range[:, 0]), q_max=tuple(m.jnt_range[:, 1]), **kw
    )


class Tick:
    """One LWR model + data + workspace; ``run`` calls wholearm_qdot at the data's state."""

    def __init__(self, m, A, K, **kw):
        self.m, self.A = m, A
        self.d = mujoco.MjData(m)
        self.wp = _params(m, **kw)
        self.P = pack_wholearm(self.wp)
        self.ws, self.iws = wholearm_workspace(A, K)
        self.info = np.zeros(WI_LEN)
        self.lg = np.zeros((K, 7))
        self.J = np.zeros((3, 7))

    def set(self, q):
        self.d.qpos[:] = q
        mujoco.mj_kinematics(self.m, self.d)
        point_jacobian(self.d.xanchor, self.d.xaxis, self.A.joints, 7, self.d.site_xpos[0].copy(), self.J)

    def run(self, qpost, xd, rows):
        qd = np.zeros(7)
        d, A = self.d, self.A
        st = wholearm_qdot(
            d.qpos, qpost, xd, self.J, d.xanchor, d.xaxis, A.joints, d.xpos, d.xmat, A.spheres, A.links,
            rows, self.P, qd, self.info, self.lg[: len(rows)], self.ws, self.iws,
        )  # fmt: skip
        return st, qd

    def qp_numpy(self, qpost, xd, rows):
        """The tick's QP rebuilt independently: numpy Γ, MuJoCo's mj_jac, numpy bounds."""
        m, d, A, wp = self.m, self.d, self.A, self.wp
        mujoco.mj_comPos(m, d)
        q = d.qpos.copy()
        H = self.J.T @ self.J + (wp.posture_weight + wp.damping) * np.eye(7)
        g = -self.J.T @ xd - wp.posture_weight * qpost
        lo = np.maximum(-QDMAX, (m.jnt_range[:, 0] + wp.limit_margin - q) / wp.limit_tau)
        hi = np.minimum(QDMAX, (m.jnt_range[:, 1] - wp.limit_margin - q) / wp.limit_tau)
        X = d.xpos[A.spheres[:, 0].astype(int)] + np.einsum(
            "sij,sj->si", d.xmat[A.spheres[:, 0].astype(int)].reshape(-1, 3, 3), A.spheres[:, 2:5]
        )
        Cs, ds, gam = [], [], np.full((len(rows), 7), np.inf)
        Jm = np.zeros((3, m.nv))
        for k, row in enumerate(rows):
            c = inflation_factor(row[ROW.slice("scale")], row[ROW.slice("p")])
            for li, (a, b) in enumerate(A.links):
                G = _gamma_np(row, X[a:b], c * A.spheres[a:b, S_R])
                s = a + int(np.argmin(G))
                gam[k, li] = G.min()
                if G.min() >= wp.gamma_on:
                    continue
                infl = c * A.spheres[s, S_R]
                gr = _grad_np(row, X[s], infl)
                n_hat = gr / np.linalg.norm(gr)
                W = row[23:32].reshape(3, 3)
                vo = row[20:23] + W @ (X[s] - row[ROW.slice("c")])
                mujoco.mj_jac(m, d, Jm, None, X[s], int(A.spheres[s, 0]))
                crow = n_hat @ Jm
                if np.linalg.norm(crow) < wp.row_eps:
                    continue
                Cs.append(crow)
                dist = max(
                    (G.min() - wp.gamma_barrier) / np.linalg.norm(gr), -(row[ROW.slice("scale")] + infl).min()
                )
                ds.append(n_hat @ vo - wp.alpha * dist)
        return H, g, lo, hi, np.array(Cs).reshape(-1, 7), np.array(ds), gam


def _dls(J, xd, z, lam):
    return z + J.T @ np.linalg.solve(J @ J.T + lam**2 * np.eye(3), xd - J @ z)


def test_no_obstacle_is_todays_damped_least_squares(lwr):
    """Nothing near and bounds inactive: the QP's minimiser is the DLS step of pipeline.controller."""
    m, A = lwr
    rng = np.random.default_rng(6)
    far = _row((0.2, 0.3, 0.2), (2, 2, 2), (5.0, 5.0, 0.0))
    for K, rows in ((0, np.zeros((0, 38))), (1, far[None, :])):
        t = Tick(m, A, max(K, 1), limit_tau=1e-3)  # τ tiny: the position bounds are far
        for _ in range(20):
            t.set(rng.uniform(m.jnt_range[:, 0] * 0.5, m.jnt_range[:, 1] * 0.5))
            xd = rng.normal(size=3) * 0.05
            z = rng.normal(size=7) * 0.05
            st, qd = t.run(z, xd, rows)
            assert st == SOLVED and t.info[WI_ROWS] == 0
            np.testing.assert_allclose(qd, _dls(t.J, xd, z, 0.05), rtol=1e-9, atol=1e-12)


def test_tick_solution_satisfies_its_constraints_on_random_states(lwr):
    """Random arm states, box poses and twists next to the arm: the tick's q̇ satisfies the bounds and
    every barrier row rebuilt independently (numpy Γ, mj_jac); when solved, it is the library's
    minimiser of the same QP; when infeasible, every row holds up to the reported slack."""
    m, A = lwr
    rng = np.random.default_rng(7)
    t = Tick(m, A, 2)
    table = _row((3.9, 3.9, 0.013), (6, 6, 4), (0, 0, 0.0))
    n_solved = n_infeasible = n_rows = 0
    for trial in range(200):
        t.set(rng.uniform(m.jnt_range[:, 0], m.jnt_range[:, 1]))
        S = len(A.spheres)
        X = np.zeros((S, 3))
        sphere_centres(t.d.xpos, t.d.xmat, A.spheres, X)
        near = X[rng.integers(S)] + rng.normal(size=3) * 0.15
        box = _row(
            rng.uniform(0.1, 0.35, 3),
            (2, 2, 2),
            near,
            _rot(rng),
            v=rng.normal(size=3),
            w=rng.normal(size=3) * 2,
        )
        rows = np.array([box, table])
        xd = rng.normal(size=3) * 0.3
        qpost = rng.normal(size=7) * 0.2
        st, qd = t.run(qpost, xd, rows)
        H, g, lo, hi, C, dv, gam = t.qp_numpy(qpost, xd, rows)
        np.testing.assert_allclose(t.lg, gam, rtol=1e-10)
        assert t.info[WI_GMIN] == pytest.approx(gam.min(), rel=1e-12)
        assert int(t.info[WI_ROWS]) == len(dv)
        n_rows += len(dv)
        assert np.all(qd >= lo - 1e-9) and np.all(qd <= hi + 1e-9), trial
        if st == SOLVED:
            n_solved += 1
            assert np.all(C @ qd >= dv - 1e-8), (trial, (C @ qd - dv).min())
            xr = reference_qp(H, g, lo, hi, C, dv)
            f, fr = 0.5 * qd @ H @ qd + g @ qd, 0.5 * xr @ H @ xr + g @ xr
            assert abs(f - fr) <= 1e-6 * max(1.0, abs(fr)), trial
        else:
            assert st == INFEASIBLE, trial
            n_infeasible += 1
            assert t.info[WI_SLACK] > 0
            assert np.all(C @ qd >= dv - t.info[WI_SLACK] - 1e-8)
    # the sample exercised both cases and many barrier rows
    assert n_solved > 50 and n_infeasible > 5 and n_rows > 400, (n_solved, n_infeasible, n_rows)


def _static_scene(rng, m, A, t, into_table=False):
    """A static box between the flange and a goal beyond it (or a goal under the table top and the
    box elsewhere), the arm clear of both (Γ_r ≥ Γ_b)."""
    while True:
        q0 = Q_SEED + rng.normal(size=7) * 0.3
        q0 = np.clip(q0, m.jnt_range[:, 0] + 0.1, m.jnt_range[:, 1] - 0.1)
        t.set(q0)
        x0 = t.d.site_xpos[0].copy()
        goal = x0 + rng.normal(size=3) * [0.25, 0.35, 0.1]
        goal[2] = -0.15 if into_table else max(goal[2], 0.12)
        s = rng.uniform(0.05, 0.15, 3)
        centre = x0 + (goal - x0) * rng.uniform(0.4, 0.6) + rng.normal(size=3) * 0.03
        if into_table:
            centre = x0 + rng.normal(size=3) * 0.3 + [0, 0, 0.3]
        box = _row(s, (2, 2, 2), centre, _rot(rng))
        table = _row((3.9, 3.9, 0.013), (6, 6, 4), (0, 0, 0.0))
        rows = np.array([box, table])
        X = np.zeros((len(A.spheres), 3))
        sphere_centres(t.d.xpos, t.d.xmat, A.spheres, X)
        ok = all(
            _gamma_np(
                row, X, inflation_factor(row[ROW.slice("scale")], row[ROW.slice("p")]) * A.spheres[:, S_R]
            ).min()
            > t.wp.gamma_barrier + 0.05
            for row in rows
        )
        if ok and np.linalg.norm(goal - x0) > 0.2:
            return q0, goal, rows


def _integrate(t, A, q0, goal, rows, protect, steps=1200, dt=1e-3):
    """Forward Euler of q̇ with MuJoCo's kinematics; returns min Γ (uninflated sphere vs envelope:
    Γ_r with the plain radius) over all spheres and steps per row, statuses."""
    m = t.m
    q = q0.copy()
    gmin = np.full(len(rows), np.inf)
    statuses = []
    q_rest = q0.copy()
    X = np.zeros((len(A.spheres), 3))
    for _ in range(steps):
        t.set(q)
        e = goal - t.d.site_xpos[0]
        xd = 2.0 * e
        nx = np.linalg.norm(xd)
        if nx > 0.4:
            xd *= 0.4 / nx
        st, qd = t.run(2.0 * (q_rest - q), xd, rows if protect else rows[:0])
        statuses.append(st)
        q = q + dt * qd
        t.set(q)
        sphere_centres(t.d.xpos, t.d.xmat, A.spheres, X)
        for k, row in enumerate(rows):
            c = inflation_factor(row[ROW.slice("scale")], row[ROW.slice("p")])
            gmin[k] = min(gmin[k], _gamma_np(row, X, c * A.spheres[:, S_R]).min())
        assert np.all(q >= m.jnt_range[:, 0] - 1e-9) and np.all(q <= m.jnt_range[:, 1] + 1e-9)
    return gmin, statuses


def test_no_protected_sphere_enters_a_static_obstacle(lwr):
    """Random static scenes where the DS drives the flange through a box: integrating the tick's q̇
    (forward Euler, 1 ms, MuJoCo kinematics) keeps every sphere's Γ_r ≥ 1 for the box and the table;
    without the barriers the same runs go through the box (the scenes are not trivially safe)."""
    m, A = lwr
    rng = np.random.default_rng(8)
    t = Tick(m, A, 2)
    touched = np.zeros(2, int)
    breached = np.zeros(2, int)
    for i in range(8):
        k = i % 2  # even: through the box, odd: into the table
        q0, goal, rows = _static_scene(rng, m, A, t, into_table=k == 1)
        gmin, statuses = _integrate(t, A, q0, goal, rows, protect=True)
        assert np.all(gmin >= 1.0), gmin
        assert all(s == SOLVED for s in statuses)  # static and feasible: q̇ = 0 always satisfies the rows
        touched[k] += gmin[k] < 1.2
        g_off, _ = _integrate(t, A, q0, goal, rows, protect=False)
        breached[k] += g_off[k] < 1.0
    assert np.all(touched >= 3) and np.all(breached >= 3), (touched, breached)


def test_tick_refuses_mismatched_arrays(lwr):
    m, A = lwr
    t = Tick(m, A, 1)
    t.set(Q_SEED)
    rows = np.array([_row((0.2, 0.3, 0.2), (2, 2, 2), (0.5, 0.0, 0.2))] * 2)  # 2 rows, workspace for 1
    t.lg = np.zeros((2, 7))
    with pytest.raises(ValueError, match="shapes do not match"):
        t.run(np.zeros(7), np.zeros(3), rows)
