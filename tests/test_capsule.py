"""The capsule shape kind (pipeline.geometry.shapes / capsule): Γ, gradient, inflation, packed row,
kernels vs the numpy twins and the per-point reference, containment of fitted clouds,
impenetrability of a moving and spinning capsule, the envelope command, the body-frame mapping
and the scene's capsule geom."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.avoidance import Obstacle, Scene, modulate
from pipeline.avoidance.cbf import cbf_constraints, cbf_filter
from pipeline.avoidance.layout import obstacle_row
from pipeline.avoidance.reference import modulate_reference, tangent_basis
from pipeline.avoidance.scenes import linear_attractor, rollout
from pipeline.errors import DataError
from pipeline.geometry import Capsule, fit_envelope, load_envelope, shape_from_json
from pipeline.geometry.body_frame import CAPSULE_QUAT, envelope_in_body_frame
from pipeline.geometry.capsule_fit import fit_capsule
from pipeline.geometry.clouds import read_cloud
from pipeline.geometry.sampling import sample_capsule_surface
from pipeline.geometry.shapes import CAPSULE, inflated_scale
from pipeline.so3 import quat_to_matrix

DATA = Path(__file__).resolve().parent.parent / "data"


def random_quaternion(rng: np.random.Generator) -> tuple[float, ...]:
    q = rng.normal(size=4)
    return tuple((q / np.linalg.norm(q)).tolist())


def segment_distance(x: np.ndarray, c: np.ndarray, axis: np.ndarray, h: float) -> np.ndarray:
    """Distance (N,) from points (N, 3) to the segment c ± h·axis, computed independently."""
    t = np.clip((x - c) @ axis, -h, h)
    return np.linalg.norm(x - (c + t[:, None] * axis), axis=1)


def random_capsule_obstacle(rng: np.random.Generator, **kw: object) -> Obstacle:
    cap = Capsule(float(rng.uniform(0.05, 0.3)), float(rng.uniform(0.0, 0.6)))
    args = dict(
        position=tuple(rng.normal(0, 1, 3).tolist()),
        orientation=random_quaternion(rng),
        linear_velocity=tuple(rng.normal(0, 1, 3).tolist()),
        angular_velocity=tuple(rng.normal(0, 2, 3).tolist()),
        safety_factor=float(rng.uniform(1.0, 1.6)),
        reactivity=float(rng.uniform(0.5, 4.0)),
        sigma=float(rng.uniform(0.5, 30.0)),
    )
    args.update(kw)
    return Obstacle(cap, **args)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- Γ and its gradient


def test_gamma_is_the_squared_scaled_distance_to_the_segment():
    rng = np.random.default_rng(1)
    q = random_quaternion(rng)
    cap = Capsule(0.2, 0.5, position=(0.3, -0.1, 0.4), orientation=q)
    axis = quat_to_matrix(np.asarray(q))[:, 2]
    X = rng.normal(0, 0.8, (2000, 3)) + cap.center
    dist = segment_distance(X, cap.center, axis, 0.5)
    for eta in (1.0, 1.7):
        np.testing.assert_allclose(cap.gamma(X, eta), (dist / (eta * 0.2)) ** 2, rtol=1e-12, atol=1e-14)
    # inside / boundary / outside, and 0 on the segment
    assert np.all((cap.gamma(X) < 1) == (dist < 0.2))
    on_seg = cap.center + np.linspace(-0.5, 0.5, 7)[:, None] * axis
    assert np.all(cap.gamma(on_seg) < 1e-28)  # 0 up to the rounding of the points themselves


def test_gradient_matches_finite_differences_and_boundary_points_are_on_the_boundary():
    rng = np.random.default_rng(2)
    cap = Capsule(0.15, 0.4, position=(0.0, 0.2, 0.1), orientation=random_quaternion(rng))
    X = rng.normal(0, 0.6, (300, 3))
    g, grad = cap.gamma_and_gradient(X, 1.3)
    eps = 1e-6
    fd = np.stack(
        [(cap.gamma(X + eps * e, 1.3) - cap.gamma(X - eps * e, 1.3)) / (2 * eps) for e in np.eye(3)], axis=1
    )
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6)
    S = cap.surface_points(200, rng)
    np.testing.assert_allclose(cap.gamma(S), 1.0, atol=1e-9)
    assert cap.volume() == pytest.approx(math.pi * 0.15**2 * 0.8 + 4 / 3 * math.pi * 0.15**3)


def test_capsule_refuses_bad_parameters_and_reads_its_json():
    for r, h in ((0.0, 1.0), (-1.0, 1.0), (1.0, -0.1), (math.nan, 1.0), (True, 1.0)):
        with pytest.raises(DataError):
            Capsule(r, h)  # type: ignore[arg-type]
    cap = Capsule(0.1, 0.3, position=(1.0, 2.0, 3.0), orientation=(0.0, 1.0, 0.0, 0.0), frame="cloud")
    back = shape_from_json(json.loads(json.dumps(cap.to_json())))
    assert isinstance(back, Capsule) and back.to_json() == cap.to_json()
    with pytest.raises(DataError, match="needs the field 'radius'"):
        shape_from_json({"kind": "capsule", "half_length": 0.1}, where="f.json")
    with pytest.raises(DataError, match="unknown shape kind"):
        shape_from_json({"kind": "torus"})


# --------------------------------------------------------------------------- packed row and inflation


def test_packed_row_of_a_capsule():
    ob = Obstacle(Capsule(0.1, 0.25), safety_factor=(1.5, 1.2, 1.1))
    lay = obstacle_row(3)
    row = ob.row()
    assert row[lay.slice("kind")][0] == CAPSULE
    assert row[lay.slice("half_length")][0] == 0.25
    np.testing.assert_array_equal(row[lay.slice("p")], [2.0, 2.0, 2.0])
    np.testing.assert_allclose(row[lay.slice("scale")], [0.15, 0.12, 0.11])
    # the exit at the segment is radial (along the capsule's own axis there is no way out)
    assert ob.exit_axis in (0, 1)


def test_inflation_by_a_sphere_is_exact_for_a_round_capsule():
    """Γ of the row inflated by ρ (the whole-arm rows' rule) is (dist / (r + ρ))²: ≥ 1 exactly
    when the sphere of radius ρ does not meet the capsule (its Minkowski sum)."""
    from pipeline.controller.wholearm import _gamma_inflated, _row_factor

    rng = np.random.default_rng(3)
    q = random_quaternion(rng)
    ob = Obstacle(Capsule(0.12, 0.3), position=(0.2, 0.0, 0.5), orientation=q)
    rows = np.ascontiguousarray(ob.row()[None, :])
    axis = quat_to_matrix(np.asarray(q))[:, 2]
    X = rng.normal(0, 0.6, (400, 3)) + ob.center
    rad = 0.065
    c = _row_factor(rows[0], True)
    assert c == 1.0  # a round capsule: r → r + ρ exactly
    np.testing.assert_allclose(inflated_scale(ob.scale, [2, 2, 2], rad), 0.12 + rad)
    dist = segment_distance(X, ob.center, axis, 0.3)
    grad = np.empty(3)
    got = np.array([_gamma_inflated(rows, 0, X, s, c * rad, grad) for s in range(len(X))])
    np.testing.assert_allclose(got, (dist / (0.12 + rad)) ** 2, rtol=1e-12)
    assert np.all((got >= 1.0) == (dist >= 0.12 + rad))


# --------------------------------------------------------------------------- kernels vs numpy vs reference


def test_kernels_equal_numpy_and_the_reference_with_capsules():
    from pipeline.avoidance.obstacle import Obstacle as Ob
    from pipeline.geometry import Superquadric

    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(6):
        obs = [random_capsule_obstacle(rng) for _ in range(2)]
        obs.append(Ob(Superquadric(half_axes=(0.3, 0.2, 0.4), powers=(2, 4, 2)), position=(0.5, 0.5, 0.0)))
        X = np.concatenate([rng.normal(0, 1.2, (150, 3)), [ob.center for ob in obs]])
        F = rng.normal(0, 1, X.shape)
        for dynamic in (True, False):
            a = modulate(X, F, obs, dynamic=dynamic, backend="numba")
            b = modulate(X, F, obs, dynamic=dynamic, backend="numpy")
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
            # the reference's explicit basis, where it is well conditioned for every obstacle
            ok = np.ones(len(X), bool)
            for ob in obs:
                for i, x in enumerate(X):
                    _, g = ob.gamma_and_gradient(x)
                    ng = np.linalg.norm(g)
                    ok[i] &= ng > 0 and np.linalg.cond(tangent_basis(g / max(ng, 1e-300))) < 1e4
            ref = modulate_reference(X[ok], F[ok], obs, dynamic=dynamic)
            np.testing.assert_allclose(a[ok], ref, rtol=1e-7, atol=1e-9)
            checked += int(ok.sum())
    assert checked > 600


def test_cbf_rows_of_a_capsule_are_its_normal_and_distance():
    rng = np.random.default_rng(5)
    ob = random_capsule_obstacle(rng)
    X = rng.normal(0, 1.0, (50, 3)) + ob.center
    for x in X:
        A, b, gam = cbf_constraints(x, [ob], alpha=10.0)
        g, grad = ob.gamma_and_gradient(x)
        if np.linalg.norm(grad) == 0:
            continue
        n = grad / np.linalg.norm(grad)
        assert gam[0] == pytest.approx(float(g), rel=1e-12)
        np.testing.assert_allclose(A[0], n, atol=1e-12)
        want = n @ ob.point_velocity(x) - 10.0 * (g - 1.0) / np.linalg.norm(grad)
        assert b[0] == pytest.approx(float(want), rel=1e-9, abs=1e-12)
        u = cbf_filter(x, rng.normal(0, 2, 3), [ob], 10.0)
        assert A[0] @ u >= b[0] - 1e-9


# --------------------------------------------------------------------------- impenetrability


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_boundary_velocities_never_enter_a_moving_spinning_capsule(seed):
    rng = np.random.default_rng(40 + seed)
    ob = random_capsule_obstacle(rng)
    env = Capsule(ob.shape.radius * float(ob.eta[0]), ob.shape.half_length, ob.position, ob.orientation)
    X = env.surface_points(60, rng)
    _, g = ob.gamma_and_gradient(X)
    n = g / np.linalg.norm(g, axis=1, keepdims=True)
    F = rng.normal(0, 2, X.shape) - 3.0 * n
    v = ob.point_velocity(X)
    for backend in ("numba", "numpy"):
        out = modulate(X, F, [ob], backend=backend)
        rel = np.einsum("nd,nd->n", n, out - v)
        assert np.all(rel >= -1e-7 * (1 + np.linalg.norm(F, axis=1) + np.linalg.norm(v, axis=1)))


def test_integrated_points_never_enter_a_moving_spinning_capsule():
    """Points integrated along the modulated DS towards an attractor behind a capsule that slides
    and spins through their way stay outside its envelope (Γ >= 1 up to the Euler step)."""
    ob = Obstacle(
        Capsule(0.06, 0.2),
        position=(0.0, -0.6, 0.0),
        orientation=(math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0),  # axis along y
        linear_velocity=(0.0, 1.0, 0.0),
        angular_velocity=(0.0, 0.0, 2.0),
        safety_factor=1.5,
    )
    rng = np.random.default_rng(6)
    x0 = np.column_stack(
        [rng.uniform(-0.15, 0.15, 12), rng.uniform(0.3, 0.5, 12), rng.uniform(-0.1, 0.1, 12)]
    )
    x0 = x0[ob.gamma(x0) > 1.0]
    r = rollout(linear_attractor((0.0, 0.0, 0.0)), x0, [ob], dt=0.0005, steps=1600)
    assert np.all(r.gamma_env >= 1.0 - 2e-3), r.gamma_env.min()
    assert np.all(r.gamma_true > 1.0)  # and never touched the capsule itself
    naive = rollout(linear_attractor((0.0, 0.0, 0.0)), x0, [ob], dt=0.0005, steps=1600, avoid=False)
    assert naive.gamma_env.min() < 1.0  # the obstacle was in the way


# --------------------------------------------------------------------------- fits and the command


@pytest.mark.parametrize("seed", [0, 1])
def test_fitted_capsule_contains_every_point_and_finds_the_pole(seed):
    rng = np.random.default_rng(70 + seed)
    r, h = 0.04, 0.2
    q = random_quaternion(rng)
    R = quat_to_matrix(np.asarray(q))
    P = sample_capsule_surface(r, h, 3000, 0.0005, rng) @ R.T + np.array([0.3, -0.2, 0.5])
    fit = fit_envelope(P, "capsule")
    cap = fit.shape
    assert isinstance(cap, Capsule)
    assert np.max(cap.gamma(P)) <= 1.0
    assert fit.stats["gamma_max"] <= 1.0 and fit.stats["points_used"] == 3000
    assert cap.radius == pytest.approx(r, abs=3e-3) and cap.half_length == pytest.approx(h, abs=5e-3)
    assert abs(float(cap.rotation[:, 2] @ R[:, 2])) == pytest.approx(1.0, abs=1e-3)
    assert np.linalg.norm(cap.center - [0.3, -0.2, 0.5]) < 2e-3
    assert 1.0 < fit.stats["tightness"] < 1.3


def test_bundled_capsule_cloud_fits_and_round_trips(tmp_path: Path):
    from pipeline.geometry.commands import run_envelope

    c = read_cloud(str(DATA / "capsule_cloud.ply"))
    out = tmp_path / "caps.json"
    lines = run_envelope(str(DATA / "capsule_cloud.ply"), out, shape="capsule")
    assert any(line.startswith("capsule: radius") for line in lines)
    shape, doc = load_envelope(out)
    assert doc["kind"] == "capsule" and doc["reference"] == "centre"
    assert isinstance(shape, Capsule) and np.max(shape.gamma(c.points)) <= 1.0
    assert (
        0.03 < shape.radius < 0.036 and 0.14 < shape.half_length < 0.16
    )  # the pole of make_capsule_cloud.py
    with pytest.raises(DataError, match="reference"):
        run_envelope(str(DATA / "capsule_cloud.ply"), tmp_path / "x.json", shape="capsule", reference="base")
    assert not (tmp_path / "x.json").exists()


def test_a_cloud_on_a_line_has_no_capsule():
    P = np.column_stack([np.linspace(0, 1, 20), np.zeros(20), np.zeros(20)])
    with pytest.raises(DataError):
        fit_capsule(P)


# --------------------------------------------------------------------------- body frame and scene


def test_body_frame_puts_the_capsule_along_y_lying_on_its_centre():
    doc = Capsule(0.03, 0.15, position=(0.5, -0.3, 0.03), orientation=(0.9, 0.1, 0.3, 0.2)).to_json()
    env = envelope_in_body_frame(doc)
    assert env.kind == "capsule" and env.half_length == 0.15
    assert env.half_axes == (0.03, 0.03, 0.03) and env.offset == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(env.size, (0.06, 0.36, 0.06))
    R = quat_to_matrix(np.asarray(env.quat))
    np.testing.assert_allclose(R[:, 2], [0.0, 1.0, 0.0], atol=1e-15)  # capsule axis = body y
    # an Obstacle posed with that orientation has Γ = 1 at the pole's ends and its top
    ob = Obstacle(Capsule(0.03, 0.15), orientation=env.quat)
    np.testing.assert_allclose(ob.gamma(np.array([[0, 0.18, 0], [0, -0.18, 0], [0, 0.1, 0.03]])), 1.0)


def test_scene_builds_a_capsule_lying_on_the_table():
    import mujoco

    from pipeline.sim.scene import build_scene, launch_box

    env = envelope_in_body_frame(Capsule(0.03, 0.15).to_json())
    sc = build_scene(box_size=env.size, box_kind="capsule")
    m = sc.model
    g = sc.box_geom
    assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    np.testing.assert_allclose(m.geom_size[g][:2], [0.03, 0.15])
    d = mujoco.MjData(m)
    launch_box(sc, d, np.array([0.5, -0.3]), 0.0, np.zeros(2), 0.0)
    mujoco.mj_forward(m, d)
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(np.abs(axis), [0.0, 1.0, 0.0], atol=1e-12)  # lying, along y
    assert d.geom_xpos[g][2] == pytest.approx(0.03, abs=1e-3)  # resting on the table (z = 0)
    for _ in range(200):
        mujoco.mj_step(m, d)
    assert d.geom_xpos[g][2] == pytest.approx(0.03, abs=2e-3)  # and stays there
    with pytest.raises(DataError, match="slid object kind"):
        build_scene(box_kind="torus")
    _ = Scene  # the packed scene type of the modulation accepts capsule rows (covered above)
    assert CAPSULE_QUAT == env.quat


def test_wholearm_screening_of_a_capsule_row_is_the_inflated_distance():
    """The whole-arm tick's per-link smallest Γ_r of a capsule row is min over the link's spheres
    of (dist(centre, segment) / (η r + ρ))² (computed here from MuJoCo's poses, independently)."""
    import mujoco

    from pipeline.controller.wholearm import (
        WI_LEN,
        WI_ROWS,
        WholeArmParams,
        arm_spheres,
        pack_wholearm,
        point_jacobian,
        wholearm_qdot,
        wholearm_workspace,
    )
    from pipeline.sim.robot import lwr4_mjcf

    m = mujoco.MjModel.from_xml_string(lwr4_mjcf())
    joints = tuple(f"joint{i}" for i in range(1, 8))
    A = arm_spheres(m, joints)
    d = mujoco.MjData(m)
    d.qpos[:] = [0.3, 0.6, -0.2, -1.2, 0.4, 0.8, 0.0]
    mujoco.mj_kinematics(m, d)
    X = d.xpos[A.spheres[:, 0].astype(int)] + np.einsum(
        "sij,sj->si", d.xmat[A.spheres[:, 0].astype(int)].reshape(-1, 3, 3), A.spheres[:, 2:5]
    )
    q = (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)  # axis along world x
    ob = Obstacle(Capsule(0.05, 0.25), position=tuple((X[len(X) // 2] + [0.0, 0.12, 0.0]).tolist()),
                  orientation=q, safety_factor=1.2)  # fmt: skip
    rows = np.ascontiguousarray(ob.row()[None, :])
    qd_max = np.radians([110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0])
    P = pack_wholearm(WholeArmParams(tuple(qd_max), tuple(m.jnt_range[:, 0]), tuple(m.jnt_range[:, 1])))
    ws, iws = wholearm_workspace(A, 1)
    info, lg, qd, J = np.zeros(WI_LEN), np.zeros((1, 7)), np.zeros(7), np.zeros((3, 7))
    point_jacobian(d.xanchor, d.xaxis, A.joints, 7, d.site_xpos[0].copy(), J)
    wholearm_qdot(d.qpos, np.zeros(7), np.zeros(3), J, d.xanchor, d.xaxis, A.joints, d.xpos, d.xmat,
                  A.spheres, A.links, rows, P, qd, info, lg, ws, iws)  # fmt: skip
    axis = quat_to_matrix(np.asarray(q))[:, 2]
    dist = segment_distance(X, ob.center, axis, 0.25)
    G = (dist / (1.2 * 0.05 + A.spheres[:, 5])) ** 2
    for li, (a, b) in enumerate(A.links):
        if b > a:
            assert lg[0, li] == pytest.approx(float(G[a:b].min()), rel=1e-9)
    assert info[WI_ROWS] >= 1  # the capsule is close enough to constrain some link
