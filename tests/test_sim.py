"""Tests of the dodge simulation: robot model, scene, controller, sensing, campaigns, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import assert_clean_error, run_cli

from pipeline.artifacts import load_json, load_npz
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.config import from_dict
from pipeline.controller.layout import O_AT, O_LEN
from pipeline.controller.params import ControlParams, ObstacleParams, pack_params, pack_rows
from pipeline.controller.reference import reference_tick
from pipeline.controller.tick import control_tick
from pipeline.errors import ConfigError, DataError
from pipeline.seds.model import SedsModel
from pipeline.sim.campaign import sample_trials
from pipeline.sim.commands import (
    SimulateOptions,
    default_model_path,
    default_shape_path,
    load_inputs,
    run_simulate,
)
from pipeline.sim.config import DodgeConfig
from pipeline.sim.context import TrialContext
from pipeline.sim.robot import LWR4, lwr4_mjcf
from pipeline.sim.scene import build_scene, launch_box
from pipeline.sim.sensing import BoxSensing, PoseSensor
from pipeline.stats import wilson_interval


@pytest.fixture(scope="module")
def scene():
    return build_scene()


# ----------------------------------------------------------------------------- robot + scene


def test_robot_kinematics_follow_the_published_offsets(scene):
    m = scene.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    # stretched upright: flange 0.31 + 0.40 + 0.39 + 0.078 m above the mounting plane
    assert np.allclose(d.site_xpos[scene.site], [0, 0, 0.31 + 0.40 + 0.39 + 0.078], atol=1e-9)
    # elbow (joint 4) and wrist (joint 6) positions: bend joint 2 by 90 deg -> the arm points along +x
    d.qpos[scene.qadr[1]] = math.pi / 2
    mujoco.mj_forward(m, d)
    assert np.allclose(d.site_xpos[scene.site], [0.40 + 0.39 + 0.078, 0, 0.31], atol=1e-9)
    assert len(scene.joint_names) == 7
    rng_deg = np.degrees(scene.q_range[:, 1])
    assert np.allclose(rng_deg, [170, 120, 170, 120, 170, 120, 170])
    kinds = {int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_SPHERE)}
    assert all(int(m.geom_type[g]) in kinds for g in scene.moving_geoms)
    assert 10 < sum(lk.mass for lk in LWR4.links) < 20  # the LWR 4+ weighs about 16 kg
    assert np.all(m.body_gravcomp[m.geom_bodyid[scene.moving_geoms]] == 1)


def test_collision_bits_box_hits_arm_not_itself(scene):
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[scene.qadr] = [0, 0.9, 0, 1.5, 0, 0.9, 0]
    mujoco.mj_forward(m, d)
    pairs = {tuple(sorted(g)) for g in d.contact.geom[: d.ncon]}
    assert all(not (scene.moving_mask[a] and scene.moving_mask[b]) for a, b in pairs)  # no self contact
    # put the box on the wrist
    wrist = d.xpos[m.geom_bodyid[scene.moving_geoms[-2]]].copy()
    launch_box(scene, d, wrist[:2], 0.0, np.zeros(2), 0.0)
    d.qpos[scene.box_qadr + 2] = wrist[2]
    mujoco.mj_forward(m, d)
    geoms = d.contact.geom[: d.ncon]
    assert any(
        (scene.moving_mask[a] and b == scene.box_geom) or (scene.moving_mask[b] and a == scene.box_geom)
        for a, b in geoms
    )


def test_robot_without_named_joint_or_site_is_refused(tmp_path):
    xml = lwr4_mjcf().replace('name="joint3"', 'name="elbow_roll"')
    with pytest.raises(DataError, match="no joint named 'joint3'"):
        build_scene(robot_xml=xml)
    xml = lwr4_mjcf().replace('site name="ee"', 'site name="tool"')
    with pytest.raises(DataError, match="no end-effector site named 'ee'"):
        build_scene(robot_xml=xml)


# ----------------------------------------------------------------------------- controller


def _params(mode: str, q_rest: np.ndarray, speed_gain: float = 0.0) -> ControlParams:
    return ControlParams(
        mode=mode,
        box=ObstacleParams((0.055 * 3.5, 0.165 * 2.0, 0.23 * 1.5), (2, 2, 4), (0, 0, -0.115), 2.0, 30.0),
        table=ObstacleParams((3.9, 3.9, 0.013), (6, 6, 4), (0, 0, 0), 2.0, 30.0),
        tail_effect=False,
        ik_damping=0.05,
        null_gain=2.0,
        qdot_max=tuple(np.radians([110, 110, 128, 128, 204, 184, 184])),
        speed_margin=1.0,
        q_rest=tuple(q_rest),
        cbf_alpha=20.0,
        box_quat=(math.cos(0.2), 0, 0, math.sin(0.2)),
        speed_gain=speed_gain,
        max_ds_speed=0.2 if speed_gain else 0.0,  # the DS speed cap exercised with the speed margin
    )


@pytest.mark.parametrize(
    ("mode", "gain"),
    [("dynamic", 0.0), ("quasi-static", 0.0), ("none", 0.0), ("cbf", 0.0), ("dynamic", 0.3), ("cbf", 0.3)],
)
def test_fused_tick_equals_numpy_reference(mode, gain):
    rng = np.random.default_rng(3)
    A = np.array([-2 * np.eye(3), [[-3, 1, 0], [-1, -3, 0], [0, 0, -2]]])
    attractor = np.array([0.55, 0.0, 0.18])
    seds = SedsModel(
        priors=np.array([0.3, 0.7]),
        means=np.array([[0.4, 0.1, 0.3], [0.55, 0.0, 0.18]]),
        covariances=np.array([np.eye(3) * 0.02, np.diag([0.01, 0.03, 0.02])]),
        A=A,
        b=-np.einsum("kij,j->ki", A, attractor),
        attractor=attractor,
        P=np.eye(3),
    )
    S = seds.packed()
    for _ in range(30):
        q_rest = rng.uniform(-1, 1, 7)
        c = _params(mode, q_rest, gain)
        P, rows = pack_params(c), pack_rows(c)
        x = np.array([0.55, 0.0, 0.18]) + rng.uniform(-0.2, 0.2, 3)
        J = rng.normal(size=(3, 7)) * 0.4
        q = rng.uniform(-1, 1, 7)
        yaw = rng.uniform(0, 2 * np.pi)
        box = np.concatenate(
            [
                [x[0] + rng.uniform(-0.4, 0.4), x[1] + rng.uniform(-0.4, 0.4), 0.115],
                [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)],
                rng.uniform(-1.5, 1.5, 2),
                [0.0, 0.0, 0.0],
                [rng.uniform(-2, 2)],
            ]
        )
        out = np.zeros(O_LEN)
        Xc = x + rng.uniform(-0.3, 0.3, (2, 3))
        Jc = rng.normal(size=(2, 3, 7)) * 0.3
        if gain:  # the extra control points (wrist, forearm) exercised too
            c = ControlParams(**{**c.__dict__, "points_gamma": 50.0})
            P = pack_params(c)
            control_tick(x, J, q, box, S, P, rows, out, Xc, Jc)
            ref = reference_tick(x, J, q, box, seds, c, Xc, Jc)
        else:
            control_tick(x, J, q, box, S, P, rows, out, np.zeros((0, 3)), np.zeros((0, 3, 7)))
            ref = reference_tick(x, J, q, box, seds, c)
        assert np.allclose(out[O_AT.xdot : O_AT.xdot + 3], ref["xdot"], rtol=1e-7, atol=1e-9)
        assert np.allclose(out[O_AT.qdot : O_AT.qdot + 7], ref["qdot"], rtol=1e-7, atol=1e-9)


def test_joint_speed_limit_scales_the_whole_vector():
    c = _params("none", np.zeros(7))
    S = SedsModel(
        priors=np.ones(1),
        means=np.zeros((1, 3)),
        covariances=np.eye(3)[None],
        A=-50 * np.eye(3)[None],
        b=np.zeros((1, 3)),
        attractor=np.zeros(3),
        P=np.eye(3),
    ).packed()
    c = ControlParams(**{**c.__dict__, "null_gain": 0.0})
    P, rows = pack_params(c), pack_rows(c)
    rng = np.random.default_rng(0)
    qmax = np.asarray(c.qdot_max)
    for _ in range(20):
        J = rng.normal(size=(3, 7)) * 0.4
        x = rng.uniform(-0.5, 0.5, 3)
        out = np.zeros(O_LEN)
        control_tick(
            x,
            J,
            np.zeros(7),
            np.r_[10, 10, 0, 1, 0, 0, 0, np.zeros(6)],
            S,
            P,
            rows,
            out,
            np.zeros((0, 3)),
            np.zeros((0, 3, 7)),
        )
        qd = out[O_AT.qdot : O_AT.qdot + 7]
        unscaled = J.T @ np.linalg.solve(J @ J.T + 0.05**2 * np.eye(3), -50 * x)
        assert np.max(np.abs(qd) / qmax) <= 1 + 1e-12
        ratio = np.max(np.abs(unscaled) / qmax)
        assert np.isclose(out[O_AT.ratio], ratio)
        assert np.allclose(qd, unscaled / max(ratio, 1.0))  # same direction, uniformly scaled


def _planar_model() -> dict:
    """A valid, certified 2D seds/1 model (the dodge trials need 3D)."""
    return SedsModel(
        priors=np.ones(1),
        means=np.zeros((1, 2)),
        covariances=np.eye(2)[None],
        A=-np.eye(2)[None],
        b=np.zeros((1, 2)),
        attractor=np.zeros(2),
        P=np.eye(2),
    ).to_json()


def test_trial_inputs_refuse_a_2d_a_malformed_or_an_uncertified_model():
    cfg = DodgeConfig()
    shape = load_json(default_shape_path())
    m2 = _planar_model()
    with pytest.raises(DataError, match="m.json: model has dimension 2"):
        TrialContext.from_json(cfg, m2, shape, model_name="m.json")
    m = load_json(default_model_path())
    with pytest.raises(DataError, match=r"m.json: A must have shape"):
        TrialContext.from_json(cfg, {**m, "A": [[[1, 0], [0, 1]]]}, shape, model_name="m.json")
    unstable = {**m, "A": (-np.asarray(m["A"])).tolist()}  # every A_k flipped: the certificate fails
    unstable["b"] = (-np.einsum("kij,j->ki", np.asarray(unstable["A"]), np.asarray(m["attractor"]))).tolist()
    with pytest.raises(DataError, match="not stable"):
        TrialContext.from_json(cfg, unstable, shape, model_name="m.json")
    with pytest.raises(DataError, match="SedsModel"):
        TrialContext(cfg, m, TrialContext.from_json(cfg, m, shape).envelope)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- sensing


def test_pose_sensor_rate_latency_and_order():
    rng = np.random.default_rng(1)
    s = PoseSensor(240.0, 0.008, 0.0, 0.0, rng, jitter=0.002)
    frames = []
    for i in range(1000):
        t = i * 0.001
        for fr in s.observe(t, np.array([t, 0.0, 0.0]), np.array([1.0, 0, 0, 0])):
            frames.append((t, fr))
    tc = np.array([f.t_capture for _, f in frames])
    arr = np.array([t for t, _ in frames])
    assert 230 <= len(frames) <= 241
    assert np.all(np.diff(tc) > 0)
    assert np.all(arr - tc >= 0.008 - 1e-9) and np.all(arr - tc <= 0.010 + 0.001 + 1e-9)
    assert np.allclose([f.position[0] for _, f in frames], tc)  # the pose at capture, not at arrival


def test_filter_tracks_a_sliding_spinning_box():
    cfg = DodgeConfig().sensing
    bs = BoxSensing(cfg, np.random.default_rng(2))
    v = np.array([0.0, -1.2, 0.0])
    w = math.radians(100)
    est = []
    for i in range(600):
        t = i * 0.001
        yaw = w * t
        bs.observe(
            t, np.array([0.5, 0.4, 0.115]) + v * t, np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
        )
        if t > 0.3:
            est.append(bs.state.copy())
    E = np.array(est)
    assert np.linalg.norm(E[:, 7:10].mean(axis=0) - v) < 0.05  # unbiased velocity
    assert np.all(np.linalg.norm(E[:, 7:10] - v, axis=1) < 0.5)
    assert abs(E[:, 12].mean() - w) < math.radians(10)  # spin about the vertical
    assert 0.59 - 0.015 < bs.time < 0.59  # last capture is at least the latency old


# ----------------------------------------------------------------------------- sampling + stats


def test_trials_are_reproducible_and_shared_by_modes():
    cfg = DodgeConfig()
    a = sample_trials(cfg, 10, 5, "dynamic")
    b = sample_trials(cfg, 4, 5, "none")
    assert [s.with_mode("none") for s in a[:4]] == b
    assert sample_trials(cfg, 10, 6)[0] != a[0]
    for s in a:
        assert 0.6 <= s.box_speed <= 1.5 and 40 <= abs(s.box_spin_deg) <= 120
        assert 0.8 <= s.duration <= 1.3 and 0.45 <= s.launch_distance <= 0.55
        # the box's line of travel misses the robot base by a wide margin
        u = np.array([math.cos(math.radians(s.heading_deg)), math.sin(math.radians(s.heading_deg))])
        aim = np.array([0.55 + s.aim_dx, s.aim_dy])
        assert abs(aim[0] * u[1] - aim[1] * u[0]) > 0.35
    hard = sample_trials(cfg, 50, 0, preset="hard")
    assert max(s.box_speed for s in hard) > 2.0 and max(abs(s.box_spin_deg) for s in hard) > 200


def test_wilson_interval_properties():
    for n in (1, 20, 200):
        for k in range(0, n + 1, max(1, n // 7)):
            lo, hi = wilson_interval(k, n)
            assert 0 <= lo <= k / n <= hi <= 1
            lo2, hi2 = wilson_interval(n - k, n)
            assert np.isclose(lo, 1 - hi2) and np.isclose(hi, 1 - lo2)
    assert wilson_interval(20, 20)[0] > 0.8 and wilson_interval(200, 200)[0] > 0.98


# ----------------------------------------------------------------------------- config


def test_config_validation():
    with pytest.raises(ConfigError, match="unknown key 'speeed'"):
        from_dict(DodgeConfig, {"scenario": {"speeed": [1, 2]}})
    with pytest.raises(ConfigError, match="speed must be >= 0"):
        from_dict(DodgeConfig, {"scenario": {"speed": [-1.0, 1.0]}})
    with pytest.raises(ConfigError, match="eta must be >= 1"):
        from_dict(DodgeConfig, {"avoidance": {"eta": [0.5, 2.0, 1.5]}})
    with pytest.raises(ConfigError, match="unknown preset"):
        DodgeConfig().preset("insane")


# ----------------------------------------------------------------------------- end to end


def test_short_campaign_writes_the_run_folder_and_resumes(tmp_path):
    out = tmp_path / "run"
    lines = run_simulate(
        out, SimulateOptions(trials=3, seed=1, modes=(AvoidanceMode.DYNAMIC, AvoidanceMode.NONE), workers=1)
    )
    assert any("dynamic" in ln for ln in lines)
    top = load_json(out / "metrics.json", "metrics")
    assert set(top["modes"]) == {"dynamic", "none"}
    for mode in ("dynamic", "none"):
        rd = out / mode
        m = load_json(rd / "metrics.json", "metrics")
        assert m["trials"] == 3 and m["avoidance"] == mode
        assert m["success_ci95"][0] <= m["success_rate"] <= m["success_ci95"][1]
        load_json(rd / "run.json", "run")
        for i in range(3):
            arrays, header = load_npz(
                rd / "trials" / f"{i:03d}.npz",
                "trial",
                {
                    "t": 1,
                    "q": 2,
                    "qdot": 2,
                    "ee": 2,
                    "box_position": 2,
                    "box_orientation": 2,
                    "box_position_est": 2,
                    "contact": 1,
                },
            )
            T = arrays["t"].shape[0]
            assert arrays["q"].shape == (T, 7) and arrays["box_orientation"].shape == (T, 4)
            assert arrays["contact"].dtype == bool
            assert header["success"] == (not arrays["contact"].any())
            assert header["success"] == (not header["contact_bodies"])
            # the estimate follows the truth within a few cm (noise + lag), but is not the truth
            err = np.linalg.norm(arrays["box_position_est"] - arrays["box_position"], axis=1)[10:]
            assert err.max() < 0.05 and err.max() > 0
            assert header["avoidance"] == mode
    dyn = load_json(out / "dynamic" / "metrics.json")
    non = load_json(out / "none" / "metrics.json")
    assert non["successes"] == 0  # the box really reaches the arm ...
    assert dyn["successes"] == 3  # ... and the method dodges it
    # resume: a lost trial is redone identically, the others are not touched
    f1 = out / "dynamic" / "trials" / "001.npz"
    before = dict(np.load(f1))
    mtime0 = (out / "dynamic" / "trials" / "000.npz").stat().st_mtime_ns
    f1.unlink()
    run_simulate(
        out, SimulateOptions(trials=3, seed=1, modes=(AvoidanceMode.DYNAMIC, AvoidanceMode.NONE), workers=1)
    )
    assert (out / "dynamic" / "trials" / "000.npz").stat().st_mtime_ns == mtime0
    after = dict(np.load(f1))
    assert all(np.array_equal(before[k], after[k]) for k in before)
    with pytest.raises(DataError, match="another"):
        run_simulate(
            out,
            SimulateOptions(trials=3, seed=2, modes=(AvoidanceMode.DYNAMIC, AvoidanceMode.NONE), workers=1),
        )


# ----------------------------------------------------------------------------- bad input (CLI)


def _write(p: Path, obj: object) -> Path:
    p.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return p


def test_cli_bad_inputs_fail_cleanly_before_any_trial(tmp_path):
    model = load_json(default_model_path())
    bad_model = _write(tmp_path / "m2.json", {**model, "dim": 2, "attractor": [0, 0]})
    res = run_cli("simulate", "-o", tmp_path / "r1", "--trials", "1", "--model", bad_model)
    assert_clean_error(res, "m2.json", "'means' must have shape [K][2]")
    planar = _planar_model()
    res = run_cli(
        "simulate", "-o", tmp_path / "r1", "--trials", "1", "--model", _write(tmp_path / "p.json", planar)
    )
    assert_clean_error(res, "p.json", "dimension 2")
    bad_shape = _write(tmp_path / "s.json", "{not json")
    res = run_cli("simulate", "-o", tmp_path / "r2", "--trials", "1", "--shape", bad_shape)
    assert_clean_error(res, "s.json", "not valid JSON")
    bad_configs = [
        ("r3", "c.toml", "[scenario]\nspeed = [-1.0, 1.0]\n", "speed must be >= 0"),
        ("r4", "c2.toml", "[avoidance]\neta = [0.5, 2.0, 1.5]\n", "eta must be >= 1"),
        ("r6", "c3.toml", "[avoidance]\nfoo = 1\n", "unknown key 'foo'"),
    ]
    for run_name, name, text, message in bad_configs:
        res = run_cli(
            "simulate", "-o", tmp_path / run_name, "--trials", "1", "--config", _write(tmp_path / name, text)
        )
        assert_clean_error(res, name, message)
    robot = _write(tmp_path / "arm.xml", lwr4_mjcf().replace('site name="ee"', 'site name="flange"'))
    joints = ", ".join(f'"joint{i}"' for i in range(1, 8))
    named = f'[robot]\njoints = [{joints}]\nsite = "ee"\n'
    cfg = _write(tmp_path / "c5.toml", named + "speed_limits_deg = [100, 100, 100, 100, 100, 100, 100]\n")
    res = run_cli("simulate", "-o", tmp_path / "r5", "--trials", "1", "--robot", robot, "--config", cfg)
    assert_clean_error(res, "arm.xml", "no end-effector site named 'ee'")
    # an arm file: the config must name joints, site and 7 speed limits (one line each)
    res = run_cli("simulate", "-o", tmp_path / "r7", "--trials", "1", "--robot", robot)
    assert_clean_error(res, "arm.xml", "[robot] joints")
    cfg = _write(tmp_path / "c8.toml", named.replace('"ee"', '"flange"'))
    res = run_cli("simulate", "-o", tmp_path / "r8", "--trials", "1", "--robot", robot, "--config", cfg)
    assert_clean_error(res, "arm.xml", "no joint speed limits")
    cfg = _write(tmp_path / "c9.toml", named.replace('"ee"', '"flange"') + "speed_limits_deg = [100, 100]\n")
    res = run_cli("simulate", "-o", tmp_path / "r9", "--trials", "1", "--robot", robot, "--config", cfg)
    assert_clean_error(res, "c9.toml", "speed_limits_deg needs 7 values")
    res = run_cli("simulate", "-o", tmp_path / "r10", "--trials", "1", "--robot", "ur5")
    assert_clean_error(res, "ur5", "no such robot MJCF file")
    for i in range(1, 11):
        assert not (tmp_path / f"r{i}" / "trials").exists()


def test_embedded_defaults_load():
    ctx = load_inputs()
    assert ctx.model_name == str(default_model_path()) and ctx.shape_name == str(default_shape_path())


def test_envelope_axes_matched_to_the_box_and_anchored_on_the_table():
    import dataclasses

    from pipeline.sim.trial import box_envelope

    cfg = DodgeConfig()
    cfg = dataclasses.replace(cfg, avoidance=dataclasses.replace(cfg.avoidance, max_power=0))
    yaw = 0.7  # a fitted envelope: the cloud's box yawed, axes listed long-short-vertical
    fitted = {
        "schema": "envelope/1",
        "kind": "superquadric",
        "half_axes": [0.17, 0.06, 0.12],
        "powers": [8, 16, 4],
        "position": [0.5, -0.3, 0.117],
        "orientation": [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)],
        "reference": "centre",
    }
    env = box_envelope(fitted, cfg)
    assert np.allclose(env.half_axes, [0.06, 0.17, 0.115 + 0.12])  # x short, y long, z to the top
    assert np.allclose(env.powers, [16, 8, 4])
    assert np.allclose(env.offset, [0, 0, -0.115])  # on the table under the centre
    assert env.reference == "base"

    as_fitted = dataclasses.replace(
        cfg, avoidance=dataclasses.replace(cfg.avoidance, anchor="as-fitted", max_power=4)
    )
    env = box_envelope(fitted, as_fitted)
    assert np.allclose(env.half_axes, [0.06, 0.17, 0.12]) and np.allclose(env.offset, 0)
    assert np.allclose(env.powers, [4, 4, 4]) and env.reference == "centre"
    paper = box_envelope(load_json(default_shape_path()), cfg)
    # the paper's envelope (reference on the table, z half axis = box height) with its safety
    # factors contains the box
    from pipeline.geometry.superquadric import Superquadric

    a = np.asarray(paper.half_axes) * np.asarray(cfg.avoidance.eta)
    sq = Superquadric(half_axes=tuple(a), powers=tuple(int(p) for p in paper.powers))
    corners = np.array(
        [[sx * 0.055, sy * 0.165, sz * 0.115] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    )
    assert np.all(sq.gamma(corners - np.asarray(paper.offset)) <= 1.0 + 1e-9)


def test_another_robot_mjcf_with_its_own_names(tmp_path):
    xml = lwr4_mjcf()
    for i in range(1, 8):
        xml = xml.replace(f'name="joint{i}"', f'name="a{i}"')
    xml = xml.replace('site name="ee"', 'site name="tool"')
    robot = _write(tmp_path / "arm.xml", xml)
    names = ", ".join(f'"a{i}"' for i in range(1, 8))
    cfg = _write(
        tmp_path / "c.toml",
        f'[robot]\njoints = [{names}]\nsite = "tool"\nspeed_limits_deg = [110, 110, 128, 128, 204, 184, 184]\n',
    )
    ctx = load_inputs(config=cfg, robot=robot)
    spec = sample_trials(ctx.config, 1, 0, "dynamic")[0]
    from pipeline.sim.campaign import run_trial

    res = run_trial(spec, ctx)
    assert res.summary["success"] and res.arrays["q"].shape[1] == 7
    with pytest.raises(DataError, match="no moving body named 'wrist'"):
        bad = _write(tmp_path / "c2.toml", '[control]\npoints = ["wrist"]\n')
        load_inputs(config=bad)


def test_simulate_says_when_it_compiles_the_kernels(tmp_path, monkeypatch):
    """A cold numba cache is announced in one line before the compile (cached kernels: silence)."""
    import pipeline.sim.commands as C

    assert C.kernels_cached() in (True, False)  # numba's cache index is readable here
    notes: list[str] = []
    monkeypatch.setattr(C, "kernels_cached", lambda: False)
    C.simulate(tmp_path / "a", C.SimulateOptions(trials=1, workers=1), notify=notes.append)
    assert notes == [C.COMPILING] and "numba" in notes[0]
    monkeypatch.setattr(C, "kernels_cached", lambda: True)
    notes.clear()
    C.simulate(tmp_path / "b", C.SimulateOptions(trials=1, workers=1), notify=notes.append)
    assert notes == []
