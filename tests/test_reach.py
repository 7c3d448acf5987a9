"""Tests of the reach task (``pipeline simulate --task reach``, :mod:`pipeline.sim.reach`)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from _reach_util import bundled_reach_model, demo_starts_of, lasa_reach_demos, with_starts
from conftest import assert_clean_error, run_cli

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.errors import ConfigError, DataError
from pipeline.ingest.demos import load_demos
from pipeline.robots import builtin_robot
from pipeline.runs import TrialSummary, aggregate
from pipeline.seds.model import SedsModel
from pipeline.sim.campaign import sample_trials
from pipeline.sim.commands import SimulateOptions, default_model_path, load_inputs, simulate
from pipeline.sim.config import DodgeConfig
from pipeline.sim.reach import (
    GRAVITY,
    NOMINAL_DT,
    TABLE_CENTRE,
    TABLE_HALF,
    box_travel_time,
    choose_meeting,
    demo_starts,
    nominal_paths,
    table_exit,
)
from pipeline.sim.scene import build_scene, launch_box


@pytest.fixture(scope="module")
def reach_model(tmp_path_factory) -> Path:
    return bundled_reach_model(tmp_path_factory.mktemp("reach"))


@pytest.fixture(scope="module")
def model(reach_model) -> SedsModel:
    m = SedsModel.load(reach_model)
    m.info["fit"] = json.loads(reach_model.read_text())["fit"]
    return m


# ----------------------------------------------------------------------------- pieces


def test_box_travel_time_matches_the_simulated_slide():
    """Coulomb friction μ g: the box in the scene covers d in the predicted time (spinning too)."""
    cfg = DodgeConfig()
    sc = build_scene(friction=cfg.box.friction)
    m = sc.model
    for speed, spin, dist in [(0.8, 1.0, 0.45), (1.4, -2.0, 0.55), (2.2, 4.0, 0.5)]:
        d = mujoco.MjData(m)
        d.qpos[sc.qadr] = builtin_robot("lwr4").q_seed  # the arm out of the box's way
        launch_box(sc, d, np.array([0.9, -0.9]), 0.4, np.array([0.0, speed]), spin)
        mujoco.mj_forward(m, d)
        y0 = d.qpos[sc.box_qadr + 1]
        t = 0.0
        while d.qpos[sc.box_qadr + 1] - y0 < dist and t < 3.0:
            mujoco.mj_step(m, d)
            t += m.opt.timestep
        tau = box_travel_time(dist, speed, cfg.box.friction * GRAVITY)
        assert abs(t - tau) < 0.01, (speed, t, tau)
    assert box_travel_time(1.0, 0.5, 0.3) == math.inf  # stops after 0.42 m


def test_table_constants_match_the_scene_and_exit_distance():
    sc = build_scene()
    g = mujoco.mj_name2id(sc.model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    assert np.allclose(sc.model.geom_pos[g][:2], TABLE_CENTRE)
    assert np.allclose(sc.model.geom_size[g][:2], TABLE_HALF)
    # from the table centre straight along +y: the half extent; along a diagonal: the nearer edge
    assert table_exit(TABLE_CENTRE, np.array([0.0, 1.0])) == pytest.approx(TABLE_HALF)
    u = np.array([0.6, 0.8])
    assert table_exit(TABLE_CENTRE + np.array([0.5, 0.0]), u) == pytest.approx(min(0.7 / 0.6, 1.2 / 0.8))


def test_demo_starts_missing_or_malformed():
    obj = json.loads(default_model_path().read_text())
    obj.pop("demo_starts", None)
    with pytest.raises(ConfigError, match="does not record its demo starts; refit it with pipeline fit"):
        demo_starts(obj)
    with pytest.raises(DataError, match=r"demo_starts must have shape \[D\]\[3\]"):
        demo_starts(with_starts(obj, np.zeros((2, 2))))
    assert demo_starts(with_starts(obj, np.ones((2, 3)))).shape == (2, 3)


def test_nominal_paths_obey_the_speed_cap_and_converge(model):
    starts = demo_starts(model)
    P = nominal_paths(model, starts, max_speed=0.3)
    step = np.linalg.norm(np.diff(P, axis=0), axis=2) / NOMINAL_DT
    assert step.max() <= 0.3 + 1e-9
    assert step.max() > 0.29  # the model is faster than the cap somewhere on the way: it is active
    assert np.all(np.linalg.norm(P[-1] - model.attractor, axis=1) <= 0.002)
    uncapped = nominal_paths(model, starts, max_speed=0.0)
    assert len(uncapped) < len(P)  # the cap slows the reach down


def test_choose_meeting_is_uniform_in_arc_length_on_the_allowed_part():
    # a straight descent sampled densely near its end (like a decelerating rollout)
    s = np.linspace(0, 1, 4001) ** 0.3
    path = np.stack([0.5 + 0 * s, 0.3 * s, 0.5 - 0.4 * s], axis=1)  # z from 0.5 down to 0.1
    target = path[-1]
    rng = np.random.default_rng(0)
    idx = np.array([choose_meeting(path, rng, (1 / 3, 1.0), 0.25, target, 0.02) for _ in range(3000)])
    frac = s[idx]
    assert frac.min() >= 1 / 3 - 1e-9 and np.all(path[idx, 2] <= 0.25)
    assert np.all(np.linalg.norm(path[idx] - target, axis=1) > 0.02)
    # allowed part: z <= 0.25 -> s >= 0.625, and > 2 cm from the end: s <= 1 - 0.02 / 0.5
    lo, hi = 0.625, 1 - 0.02 / 0.5
    assert frac.min() == pytest.approx(lo, abs=0.01) and frac.max() == pytest.approx(hi, abs=0.01)
    assert np.mean(frac) == pytest.approx((lo + hi) / 2, abs=0.01)  # uniform in arc length
    # nothing low enough: the lowest point of the part
    assert choose_meeting(path, rng, (0.0, 0.5), 0.05) == np.argmin(np.where(s <= 0.5, path[:, 2], 9))


def test_sample_reach_starts_timing_and_determinism(model):
    cfg = DodgeConfig()
    specs = sample_trials(cfg, 30, 3, task="reach", model=model)
    again = sample_trials(cfg, 5, 3, task="reach", model=model)
    assert [s.to_dict() for s in specs[:5]] == [s.to_dict() for s in again]
    S = demo_starts(model)
    lo_speed = cfg.scenario.speed[0]
    for s in specs:
        assert s.task == "reach" and s.aim is not None
        off = np.min(np.linalg.norm(S - np.asarray(s.start), axis=1))
        assert off <= cfg.reach.start_offset + 1e-12
        assert 0 <= s.launch_time < s.duration < s.max_duration
        assert s.max_duration >= s.duration + cfg.reach.dodge_time - 1e-9  # time to come back after the dodge
        assert lo_speed <= s.box_speed <= cfg.scenario.speed[1]
        # the box, launched at launch_time, is at the aim at the meeting time (= duration)
        tau = box_travel_time(s.launch_distance, s.box_speed, cfg.box.friction * GRAVITY)
        assert s.launch_time + tau == pytest.approx(s.duration, abs=1e-9)
        # ... and fast enough to slide off the table past it
        u = np.array([math.cos(math.radians(s.heading_deg)), math.sin(math.radians(s.heading_deg))])
        reach = s.box_speed**2 / (2 * cfg.box.friction * GRAVITY)
        assert reach >= s.launch_distance + table_exit(np.asarray(s.aim), u) or s.box_speed == pytest.approx(
            cfg.scenario.speed[1]
        )
        # the box's line misses the robot's base
        a = np.asarray(s.aim)
        assert abs(a[0] * u[1] - a[1] * u[0]) >= cfg.reach.base_clearance - 1e-9
    with pytest.raises(ConfigError, match="unknown task"):
        sample_trials(cfg, 2, 0, task="fly")
    with pytest.raises(ConfigError, match="needs the model"):
        sample_trials(cfg, 2, 0, task="reach")


def test_sample_reach_meeting_point_on_the_nominal_path(model):
    cfg = DodgeConfig()
    specs = sample_trials(cfg, 12, 0, task="reach", model=model)
    for s in specs:
        path = nominal_paths(model, np.asarray(s.start)[None], max_speed=cfg.control.max_ds_speed)[:, 0]
        k = round(s.duration / NOMINAL_DT)
        assert np.allclose(path[k, :2], s.aim)
        assert path[k, 2] <= cfg.box.size[2] + cfg.reach.meet_height
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        end = np.flatnonzero(np.linalg.norm(path - model.attractor, axis=1) <= 0.002)[0]
        assert seg[:k].sum() >= seg[:end].sum() / 3 - 1e-9  # on the last two-thirds


# ----------------------------------------------------------------------------- trials


@pytest.fixture(scope="module")
def reach_run(reach_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    modes = (AvoidanceMode.NONE, AvoidanceMode.DYNAMIC)
    res = simulate(
        out, SimulateOptions(model=reach_model, trials=6, seed=1, modes=modes, task="reach", workers=2)
    )
    return out, res


def test_reach_campaign_none_collides_dynamic_dodges_and_reaches(reach_run, model):
    out, res = reach_run
    none, dyn = res.metrics["none"], res.metrics["dynamic"]
    assert none["trials"] == dyn["trials"] == 6
    assert none["successes"] <= 1  # the plain DS meets the box ...
    assert dyn["successes"] >= 5  # ... the modulated one dodges it and still reaches the target
    assert dyn["reached"] >= dyn["successes"] and dyn["time_to_reach_mean"] > 0
    top = json.loads((out / "metrics.json").read_text())
    assert top["modes"]["dynamic"]["successes"] == dyn["successes"] and top["params"]["task"] == "reach"
    for mode in ("none", "dynamic"):
        for j in sorted((out / mode / "trials").glob("*.json")):
            t = TrialSummary.load(j)
            a = t.arrays()
            assert t.start is not None and np.allclose(a["ee"][0], t.start, atol=1e-4)  # starts at rest there
            assert np.abs(a["qdot"][0]).max() < 1e-9
            assert (
                np.allclose(a["nominal"][0], t.start)
                and np.linalg.norm(a["nominal"][-1] - a["target"]) < 0.003
            )
            dist = float(np.linalg.norm(a["ee"][-1] - a["target"]))
            assert t.reached == (dist <= DodgeConfig().reach.tolerance)
            assert t.success == (t.reached and not t.contact_bodies and not a["contact"].any())
            if mode == "none" and not t.success:
                # the contact happens around the planned meeting time
                tc = a["t"][np.flatnonzero(a["contact"])[0]]
                assert abs(tc - t.params["duration"]) < 0.35, (tc, t.params["duration"])
            if t.reached:
                assert t.time_to_reach is not None and np.all(
                    np.linalg.norm(a["ee"][a["t"] >= t.time_to_reach] - a["target"], axis=1) <= 0.02 + 1e-9
                )


def test_trial_summary_reach_fields_checked():
    base = {"index": 0, "avoidance": "dynamic", "success": True, "min_clearance": 0.1}
    t = TrialSummary.from_json({**base, "start": [0.5, 0.1, 0.4], "reached": True, "time_to_reach": 3.2})
    assert t.start == (0.5, 0.1, 0.4) and t.reached is True and t.time_to_reach == 3.2
    hold = TrialSummary.from_json(base)
    assert hold.reached is None and hold.start is None
    assert aggregate([hold]).reached is None and aggregate([t, t]).reached == 2
    with pytest.raises(DataError, match="'reached'"):
        TrialSummary.from_json({**base, "reached": "yes"})
    with pytest.raises(DataError, match="'start'"):
        TrialSummary.from_json({**base, "start": [0.5, 0.1]})


def _model_without_starts(tmp_path: Path) -> Path:
    """The embedded model as a file fitted before models recorded their demo starts."""
    obj = json.loads(default_model_path().read_text())
    obj.pop("demo_starts", None)
    path = tmp_path / "old_model.json"
    path.write_text(json.dumps(obj))
    return path


def test_cli_reach_needs_recorded_starts(tmp_path):
    old = _model_without_starts(tmp_path)
    res = run_cli(
        "simulate", "-o", tmp_path / "r", "--trials", "1", "--task", "reach", "--model", old, "--no-record"
    )
    assert_clean_error(res, "does not record its demo starts; refit it with pipeline fit")
    res = run_cli("simulate", "-o", tmp_path / "r", "--trials", "1", "--task", "fly", "--no-record")
    assert_clean_error(res, "--task must be one of hold, reach")


def test_load_inputs_reach_refuses_model_without_starts(tmp_path):
    with pytest.raises(ConfigError, match="refit it with pipeline fit"):
        load_inputs(model=_model_without_starts(tmp_path), task="reach")


def test_lasa_reach_demos_in_the_workspace():
    d = lasa_reach_demos("Sshape")
    assert d.dim == 3 and d.n_demos == 7
    ends = np.array([x[-1] for _, x, _ in d.split()])
    assert np.allclose(ends, [0.55, 0.0, 0.18])
    assert d.x[:, 2].min() >= 0.1 - 1e-9 and np.linalg.norm(d.xdot, axis=1).max() <= 0.5 + 1e-9
    assert demo_starts_of(d).shape == (7, 3)


def test_report_reach_section(reach_run, reach_model):
    from pipeline.report import sections as S
    from pipeline.report.commands import ReportOptions, build_report
    from pipeline.report.config import ReportConfig
    from pipeline.report.inputs import read_inputs

    out, res = reach_run
    demos = reach_model.parent / "demos_ros1.npz"  # written by bundled_reach_model
    inputs = read_inputs([out / "none", out / "dynamic"], ReportOptions(demos=demos), cfg=ReportConfig())
    page, metrics, _ = build_report(inputs, do_gate=False)
    assert 'id="reach"' in page and 'data-fig="reach"' in page
    for mode in ("none", "dynamic"):
        assert metrics["modes"][mode]["reached"] == res.metrics[mode]["reached"]
    figs: dict = {}
    S.reach_section(inputs, figs)
    names = [tr["name"] for tr in figs["reach"]["data"]]
    assert names.count("nominal (obstacle-free rollout)") == 6  # one per trial index
    assert names.count("none") == names.count("dynamic") == 6  # one executed path per mode and trial
    assert names.count("demonstrations") == load_demos(demos).n_demos  # one line per demo
