"""Whole-arm protection through the real trial loop: the barrier property, per-link clearance,
the built-in arms by name, and the two-boxes preset."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.controller.wholearm import W_ARR, WI_SLACK
from pipeline.sim.campaign import TrialSpec, sample_trials
from pipeline.sim.commands import load_inputs
from pipeline.sim.trial import Plant, prepare, simulate_trial, trial_controller


@pytest.fixture(scope="module")
def ctx():  # type: ignore[no-untyped-def]
    return load_inputs()


def _spec(**kw):  # type: ignore[no-untyped-def]
    base = dict(
        index=0,
        seed=0,
        avoidance="dynamic",
        box_speed=0.7,
        box_spin_deg=40.0,
        heading_deg=-90.0,
        launch_distance=0.5,
        aim_dx=0.0,
        aim_dy=0.0,
        yaw_deg=0.0,
        duration=1.2,
        max_duration=1.6,
    )
    base.update(kw)
    return TrialSpec(**base)


def test_no_link_sphere_enters_the_box_barrier_in_a_feasible_scene(ctx):  # type: ignore[no-untyped-def]
    """Oracle sensing, a slow box aimed at the flange: the QP is feasible at every tick (no slack),
    and then every link's inflated Γ of the box stays >= 1 at every tick of the real loop."""
    oracle = dataclasses.replace(
        ctx,
        config=dataclasses.replace(ctx.config, sensing=dataclasses.replace(ctx.config.sensing, oracle=True)),
    )
    for heading in (-90.0, 90.0, -70.0):
        spec, prep = _spec(heading_deg=heading), prepare(oracle)
        plant = Plant(spec, oracle.config, prep)
        ctrl = trial_controller(spec, oracle.config, prep, plant)
        gmin, slack = [], []
        for step in range(plant.max_steps + 1):
            for fr in plant.begin_step(step):
                ctrl.tracker_frame(fr)
            if plant.control_due():
                plant.apply(ctrl.command(plant.joint_state()))
                gmin.append(float(ctrl.link_gamma[0].min()))  # row 0: the box, every link
                slack.append(float(ctrl.arm_info[WI_SLACK]))
            if plant.record_due():
                plant.record(ctrl)
            if plant.finished():
                break
            plant.end_step()
        assert max(slack) <= 1e-9
        assert min(gmin) >= 1.0, (heading, min(gmin))
        assert min(gmin) < 25.0  # the box came close enough for the barrier rows to be on
        assert not plant.any_contact


def test_link_clearance_fields_are_consistent(ctx):  # type: ignore[no-untyped-def]
    spec = sample_trials(ctx.config, 1, 3, "dynamic")[0]
    res = simulate_trial(spec, ctx)
    s, a = res.summary, res.arrays
    lc = s["link_clearance"]
    assert set(lc) and s["closest_link"] in lc
    assert min(lc.values()) == pytest.approx(s["min_clearance"], abs=1e-12)
    assert lc[s["closest_link"]] == min(lc.values())
    assert a["link_clearance"].shape == (len(a["t"]), len(lc))
    np.testing.assert_allclose(a["link_clearance"].min(axis=1), a["clearance"], atol=1e-12)


def test_ee_only_switch_gives_the_papers_controller(ctx):  # type: ignore[no-untyped-def]
    cfg = ctx.config
    ee = dataclasses.replace(
        ctx, config=dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, whole_arm=False))
    )
    spec = sample_trials(cfg, 1, 0, "dynamic")[0]
    a = simulate_trial(spec, ee)
    b = simulate_trial(spec, ctx)
    assert a.summary["whole_arm"] is False and b.summary["whole_arm"] is True
    assert not np.array_equal(a.arrays["qdot"], b.arrays["qdot"])


@pytest.mark.parametrize("name", ["iiwa14", "panda"])
def test_builtin_robot_by_name(name):  # type: ignore[no-untyped-def]
    from pipeline.robots import builtin_robot

    c = load_inputs(robot=name)
    spec = builtin_robot(name)
    assert c.config.robot.joints == spec.joints
    assert c.config.robot.speed_limits_deg == spec.speed_limits_deg
    p = prepare(c)
    # the controller's joint speed bounds are the arm's limits
    np.testing.assert_allclose(p.arm_params[W_ARR : W_ARR + 7], np.radians(spec.speed_limits_deg))


def test_two_boxes_preset_runs_every_mode(ctx):  # type: ignore[no-untyped-def]
    specs = sample_trials(ctx.config, 4, 0, "dynamic", "two-boxes")
    assert all(len(s.extra_boxes) == 1 for s in specs)
    sides = {np.sign(np.sin(np.radians(b.heading_deg))) for s in specs for b in s.extra_boxes}
    assert sides <= {-1.0, 1.0}
    s = specs[1]
    delay = s.extra_boxes[0].launch_time
    assert 0.0 <= delay <= 0.3
    for mode in ("dynamic", "quasi-static", "none", "cbf"):
        res = simulate_trial(s.with_mode(mode), ctx)
        bp = res.arrays["boxes_position"]
        t = res.arrays["t"]
        assert bp.shape == (len(t), 2, 3)
        moved = np.linalg.norm(bp[:, 1, :2] - bp[0, 1, :2], axis=1)
        assert np.all(moved[t < delay - 0.01] < 2e-3)  # box 2 rests until its launch time
        assert moved[-1] > 0.2  # then slides
        if mode == "dynamic":
            assert res.summary["success"]
