"""The physical limit ignores a joint that turns a link's geom onto itself.

Checked against geometry, not against the code's own output: a capsule turned about its own
axis by the joint that carries it occupies the same space in every posture (MuJoCo's own
distance to a probe does not change); such a joint is found for the LWR's roll links and never
for a pitch joint; the base column, moved only by joint 1 about its own axis, cannot dodge
(``need`` capped), while the point-speed bound alone called a 3 cm dodge easy.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pipeline.sim.commands import load_inputs
from pipeline.sim.context import prepare
from pipeline.sim.threat import NEED_CAP, core_point, free_flight, limit_bound, own_roll_joint


@pytest.fixture(scope="module", params=[None, "iiwa14"])
def arm(request):  # type: ignore[no-untyped-def]
    ctx = load_inputs(robot=request.param)
    return ctx, prepare(ctx)


def _kin(prep, q):  # type: ignore[no-untyped-def]
    sc = prep.scene
    d = mujoco.MjData(sc.model)
    d.qpos[sc.qadr] = q
    mujoco.mj_kinematics(sc.model, d)
    return d


def _link_geom(prep, name: str) -> int:  # type: ignore[no-untyped-def]
    m = prep.scene.model
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
    return next(int(g) for g in prep.scene.moving_geoms if m.geom_bodyid[g] == body)


def test_a_roll_joint_leaves_its_geom_where_it_is_and_a_pitch_joint_does_not(arm) -> None:  # type: ignore[no-untyped-def]
    ctx, prep = arm
    sc = prep.scene
    m = sc.model
    q0 = np.asarray(prep.q_home, float)
    rng = np.random.default_rng(0)
    probes = rng.uniform(-0.6, 0.6, (12, 3)) + np.array([0.3, 0.0, 0.6])
    found = {}
    for name in ("link1", "link2", "link3", "link4", "link5", "link7"):
        g = _link_geom(prep, name)
        k = own_roll_joint(sc, _kin(prep, q0), g)
        found[name] = k
        # turning joint k (if any) by 1 rad: MuJoCo's distance from the geom to every probe point
        # is unchanged exactly when the joint maps the geom onto itself
        q1 = q0.copy()
        j = k if k is not None else int(name[-1]) - 1
        q1[j] += 1.0
        d0, d1 = _kin(prep, q0), _kin(prep, q1)
        moved = []
        for p in probes:
            dist = []
            for d in (d0, d1):
                xpos, xmat = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)
                local = xmat.T @ (p - xpos)
                r, h = m.geom_size[g][0], m.geom_size[g][1]
                z = np.clip(local[2], -h, h) if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_SPHERE else 0.0
                dist.append(np.linalg.norm(local - np.array([0.0, 0.0, z])) - r)
            moved.append(abs(dist[1] - dist[0]))
        if k is not None:
            assert max(moved) < 1e-9, (name, max(moved))
        else:
            assert max(moved) > 1e-3, name  # its own joint really moves it
    assert found["link1"] == 0 and found["link3"] == 2 and found["link5"] == 4
    assert found["link2"] is None and found["link4"] is None


def test_the_base_column_cannot_dodge(arm) -> None:  # type: ignore[no-untyped-def]
    ctx, prep = arm
    sc = prep.scene
    qdmax = np.radians(np.asarray(ctx.config.robot.speed_limits_deg, float))
    q = np.asarray(prep.q_home, float)
    g = _link_geom(prep, "link1")
    d = _kin(prep, q)
    p = d.geom_xpos[g] + np.array([prep.scene.model.geom_size[g][0], 0.0, 0.0])
    body = int(sc.model.geom_bodyid[g])
    args = (sc, q, np.zeros(7), p, body, 0.03, qdmax, np.radians(1500.0))
    assert limit_bound(*args, geom=g) == NEED_CAP
    assert limit_bound(*args) < 1.0  # the point's speed alone called it possible within a second


def test_dropping_a_joint_never_shortens_the_bound(arm) -> None:  # type: ignore[no-untyped-def]
    ctx, prep = arm
    sc = prep.scene
    qdmax = np.radians(np.asarray(ctx.config.robot.speed_limits_deg, float))
    q = np.asarray(prep.q_home, float)
    d = _kin(prep, q)
    for g in sc.moving_geoms:
        g = int(g)
        p = d.geom_xpos[g] + np.array([0.0, 0.0, 0.02])
        core = core_point(sc.model, d, g, p)
        body = int(sc.model.geom_bodyid[g])
        rest = (body, 0.03, qdmax, np.radians(1500.0))
        # the geom's bound is its core point's with the invariant joints dropped: never shorter
        assert limit_bound(sc, q, np.zeros(7), p, *rest, geom=g) >= (
            limit_bound(sc, q, np.zeros(7), core, *rest) - 1e-12
        )


def test_core_point_is_nearest_on_the_core_and_moves_the_distance() -> None:
    """The core point of a capsule is the nearest point of its axis segment (a sphere: its
    centre), and the distance to a probe sphere grows by no more than that point moves under a
    random joint step (MuJoCo's own signed distance, the point displacement from two postures)."""
    ctx = load_inputs()
    prep = prepare(ctx, ball=True)
    sc = prep.scene
    m = sc.model
    rng = np.random.default_rng(3)
    q0 = np.asarray(prep.q_home, float)
    for _ in range(20):
        g = int(rng.choice(sc.moving_geoms))
        d0 = _kin(prep, q0)
        c, axis = d0.geom_xpos[g], d0.geom_xmat[g].reshape(3, 3)[:, 2]
        h = m.geom_size[g][1]
        probe = c + rng.normal(size=3) * 0.1
        core = core_point(m, d0, g, probe)
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            s = np.linspace(-h, h, 2001)
            seg = c[None, :] + s[:, None] * axis[None, :]
            assert np.linalg.norm(core - probe) <= np.min(np.linalg.norm(seg - probe, axis=1)) + 1e-6
        # the same material point after a small random joint step
        q1 = q0 + rng.normal(size=7) * 0.05
        d1 = _kin(prep, q1)
        local = d0.geom_xmat[g].reshape(3, 3).T @ (core - c)
        moved = np.linalg.norm(d1.geom_xpos[g] + d1.geom_xmat[g].reshape(3, 3) @ local - core)
        r = m.geom_size[g][0]

        capsule = m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        dist = []
        for d in (d0, d1):
            cc, ax = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)[:, 2]
            t = np.clip((probe - cc) @ ax, -h, h) if capsule else 0.0
            dist.append(np.linalg.norm(probe - (cc + t * ax)) - r)
        assert dist[1] - dist[0] <= moved + 1e-9


def test_a_capsule_turned_about_its_end_cap_cannot_move_off_it() -> None:
    """The LWR's upper arm (link 2) starts at the shoulder, where joint 1's and joint 2's axes
    meet: an object touching its bottom cap cannot be dodged (no joint moves the cap's centre),
    while the speed of the touched surface point alone called 3 cm easy."""
    ctx = load_inputs()
    prep = prepare(ctx)
    sc = prep.scene
    q = np.asarray(prep.q_home, float)
    d = _kin(prep, q)
    g = _link_geom(prep, "link2")
    m = sc.model
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    j2 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "joint2")
    ends = [d.geom_xpos[g] + k * m.geom_size[g][1] * axis for k in (-1.0, 1.0)]
    bottom = min(ends, key=lambda e: float(np.linalg.norm(e - d.xanchor[j2])))
    assert np.linalg.norm(bottom - d.xanchor[j2]) < 1e-9  # the cap's centre is the shoulder
    axis = (d.geom_xpos[g] - bottom) / m.geom_size[g][1]  # up the link
    side = np.cross(axis, [0.0, 0.0, 1.0])
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else np.array([1.0, 0.0, 0.0])
    p = bottom - m.geom_size[g][0] * 0.7 * axis + m.geom_size[g][0] * 0.7 * side  # on the cap
    body = int(m.geom_bodyid[g])
    qdmax = np.radians(np.asarray(ctx.config.robot.speed_limits_deg, float))
    args = (sc, q, np.zeros(7), p, body, 0.03, qdmax, np.radians(1500.0))
    assert limit_bound(*args, geom=g) == NEED_CAP
    assert limit_bound(*args) < 1.0


def test_free_flight_replaces_the_path_after_the_arm_touched_it() -> None:
    """After the first touch a flying object's path is the ballistic arc from the step before
    (checked against the closed form), it stays where it comes down to the floor; an untouched
    object and a sliding one keep their recorded paths."""
    dt, g, floor = 1e-3, -9.81, 0.04
    S = 800
    t = np.arange(S) * dt
    p0, v0 = np.array([1.0, 0.5, 0.6]), np.array([-3.0, -1.0, 1.0])
    arc = p0[None, :] + v0[None, :] * t[:, None]
    arc[:, 2] += 0.5 * g * t**2
    poses = np.zeros((S, 3, 7))
    poses[:, :, 3] = 1.0
    for b in range(3):
        poses[:, b, :3] = arc
    c = 200
    poses[c + 1 :, 0, :3] = arc[c]  # the arm stopped it there
    poses[c + 1 :, 2, :3] = arc[c]
    out = free_flight(poses, np.array([c, -1, c]), np.array([True, True, False]), dt, g, floor)
    assert np.array_equal(out[:, 1], poses[:, 1]) and np.array_equal(out[:, 2], poses[:, 2])
    assert np.array_equal(out[: c + 1, 0], poses[: c + 1, 0])
    # from the pose at c with the velocity of the last step: the closed form up to O(dt) in v
    airborne = np.flatnonzero(arc[:, 2] >= floor + 0.01)
    k = airborne[airborne > c]
    assert np.max(np.abs(out[k, 0, :3] - arc[k])) < 5e-3
    landed = np.flatnonzero(out[:, 0, 2] <= floor + 1e-12)
    assert landed.size and landed[0] > c
    assert np.allclose(out[landed[0] :, 0, :3], out[landed[0], 0, :3])
    assert np.min(out[:, 0, 2]) >= floor - 1e-12


@pytest.mark.parametrize("robot", [None, "panda"])
def test_a_throw_through_the_base_column_is_ruled_out(robot: str | None) -> None:
    """A ball flying through the base column: the counterfactual calls it a threat and the
    physical limit rules the dodge out, the column being movable by no joint (on the panda also
    when the link's other geom, an offset housing joint 1 can swing, is hit as well: every
    penetrating geom must get out); the same ball through the upper arm stays feasible."""
    from pipeline.sim.campaign import sample_trials
    from pipeline.sim.threat import assess_threat

    ctx = load_inputs(preset="thrown", robot=robot)
    prep = prepare(ctx, ball=True)
    spec = sample_trials(ctx.config, 1, 0, preset="thrown")[0]
    dt = prep.scene.model.opt.timestep
    d = _kin(prep, np.asarray(prep.q_home, float))
    margins = {}
    for name in ("link1", "link4"):
        g = _link_geom(prep, name)
        c = d.geom_xpos[g].copy()
        t = np.arange(0.0, 0.6, dt)
        poses = np.zeros((len(t), 1, 7))
        poses[:, 0, 0] = c[0]
        poses[:, 0, 1] = c[1] - 1.5 + 5.0 * t  # through the link's centre at t = 0.3 s
        poses[:, 0, 2] = c[2]
        poses[:, 0, 3] = 1.0
        res = assess_threat(prep, ctx, spec, poses, np.zeros(1), dt, 4 * dt, ("box",))
        assert res.threatened and res.link is not None
        margins[name] = (res.link, res.margin, res.need)
    link, margin, need = margins["link1"]
    assert link == "link1" and need == NEED_CAP and margin < 0
    assert margins["link4"][0] != "link1" and margins["link4"][1] > 0, margins


def test_the_bound_uses_the_controllers_acceleration_limit_when_it_has_one() -> None:
    """A controller limited to 2 rad/s² needs longer than the default assumption (1500 deg/s²) to
    move the upper arm out of the same throw."""
    import dataclasses

    from pipeline.sim.campaign import sample_trials
    from pipeline.sim.threat import assess_threat

    base = load_inputs(preset="thrown")
    needs = []
    for accel in (0.0, 2.0):
        cfg = dataclasses.replace(
            base.config, control=dataclasses.replace(base.config.control, accel_limit=accel)
        )
        ctx = dataclasses.replace(base, config=cfg)
        prep = prepare(ctx, ball=True)
        spec = sample_trials(cfg, 1, 0, preset="thrown")[0]
        dt = prep.scene.model.opt.timestep
        d = _kin(prep, np.asarray(prep.q_home, float))
        c = d.geom_xpos[_link_geom(prep, "link4")].copy()
        t = np.arange(0.0, 0.6, dt)
        poses = np.zeros((len(t), 1, 7))
        poses[:, 0, 0], poses[:, 0, 1], poses[:, 0, 2], poses[:, 0, 3] = c[0], c[1] - 1.5 + 5.0 * t, c[2], 1.0
        res = assess_threat(prep, ctx, spec, poses, np.zeros(1), dt, 4 * dt, ("box",))
        assert res.threatened and res.need is not None
        needs.append(res.need)
    assert needs[1] > needs[0] * 1.5, needs
