"""The controller behind its interface (pipeline.controller.api): it reads no plant state.

The in-process trial is the plant plus this controller (tests/test_golden.py holds its trials
equal to the ones made before the split); here: the controller's own kinematics agree with the
plant's at every tick, it answers each joint state with a command inside the joint range, and it
refuses frames that would corrupt its filter.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.controller.api import JointState, TrackerFrame
from pipeline.errors import DataError
from pipeline.sim.campaign import sample_trials
from pipeline.sim.commands import load_inputs
from pipeline.sim.context import TrialContext, prepare
from pipeline.sim.trial import Plant, trial_controller


@pytest.fixture(scope="module")
def ctx() -> TrialContext:
    return load_inputs()  # the default config, the embedded model and envelope


def _setup(ctx: TrialContext, mode: AvoidanceMode, i: int = 0):
    spec = sample_trials(ctx.config, i + 1, 0, mode)[i]
    prep = prepare(ctx)
    plant = Plant(spec, ctx.config, prep)
    return plant, trial_controller(spec, ctx.config, prep, plant)


def test_kinematics_are_the_controllers_own(ctx: TrialContext) -> None:
    """Driven through the interface only, the controller's flange equals the plant's (MuJoCo's
    kinematics of the same joint state), and every command stays in the joint range."""
    plant, ctrl = _setup(ctx, AvoidanceMode.DYNAMIC)
    lo, hi = plant.sc.q_range[:, 0], plant.sc.q_range[:, 1]
    n = 0
    for step in range(600):
        for fr in plant.begin_step(step):
            ctrl.tracker_frame(fr)
        if plant.control_due():
            cmd = ctrl.command(plant.joint_state())
            np.testing.assert_array_equal(ctrl.flange, plant.d.site_xpos[plant.sc.site])
            assert np.all(cmd.position >= lo) and np.all(cmd.position <= hi)
            assert np.all(np.isfinite(cmd.velocity))
            plant.apply(cmd)
            n += 1
        plant.end_step()
    assert n == ctrl.ticks == 600
    assert ctrl.has_estimate(0)  # the box was launched at t = 0 and tracked


def test_first_command_holds_the_measured_posture(ctx: TrialContext) -> None:
    plant, ctrl = _setup(ctx, AvoidanceMode.NONE)
    st = plant.joint_state()
    cmd = ctrl.command(st)
    # at the attractor f = 0: the reference stays where the arm is, to well within a microradian
    assert np.max(np.abs(cmd.position - st.position)) < 1e-6
    assert cmd.stamp == st.stamp


def test_bad_frames_are_refused_and_counted(ctx: TrialContext) -> None:
    _, ctrl = _setup(ctx, AvoidanceMode.DYNAMIC)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    ctrl.tracker_frame(TrackerFrame("box", 0.1, np.array([0.5, 0.0, 0.1]), q))
    with pytest.raises(DataError, match="older"):
        ctrl.tracker_frame(TrackerFrame("box", 0.05, np.array([0.5, 0.0, 0.1]), q))
    with pytest.raises(DataError, match="unknown obstacle"):
        ctrl.tracker_frame(TrackerFrame("ball", 0.2, np.array([0.5, 0.0, 0.1]), q))
    with pytest.raises(DataError, match="older"):
        ctrl.tracker_frame(TrackerFrame("box", math.nan, np.array([0.5, 0.0, 0.1]), q))
    with pytest.raises(DataError):
        ctrl.tracker_frame(TrackerFrame("box", 0.3, np.array([np.nan, 0.0, 0.1]), q))
    assert ctrl.rejected_frames == 4
    assert ctrl.status()["rejected_frames"] == 4
    # the filter still holds the one good frame
    assert ctrl.has_estimate(0)
    ctrl.command(JointState(0.2, ctx_q(ctrl), np.zeros(7)))


def ctx_q(ctrl) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.zeros(len(ctrl.joints))


def _resting_trial(ctx: TrialContext, distance: float, heading: float, seconds: float):  # type: ignore[no-untyped-def]
    from pipeline.sim.spec import TrialSpec
    from pipeline.sim.trial import run_in_process

    spec = TrialSpec(
        index=0, seed=3, avoidance=AvoidanceMode.DYNAMIC, box_speed=0.0, box_spin_deg=0.0,
        heading_deg=heading, launch_distance=distance, aim_dx=0.0, aim_dy=0.0, yaw_deg=30.0,
        duration=seconds, max_duration=seconds,
    )  # fmt: skip
    prep = prepare(ctx)
    plant = Plant(spec, ctx.config, prep)
    ctrl = trial_controller(spec, ctx.config, prep, plant)
    run_in_process(plant, ctrl)
    return plant, ctrl


# headings that keep the resting box on the table (x in [-0.8, 1.6] m, y in [-1.2, 1.2] m)
@pytest.mark.parametrize(("distance", "heading"), [(0.5, -90.0), (1.0, 180.0), (1.5, -42.0)])
def test_a_resting_box_neither_stalls_nor_shakes_the_arm(
    ctx: TrialContext, distance: float, heading: float
) -> None:
    """A box resting 0.5–1.5 m away, tracked all the time with the default noise: the flange
    stays within 5 mm of its target (the filter's noisy twist of a resting box is not a motion)."""
    plant, ctrl = _resting_trial(ctx, distance, heading, 10.0)
    assert plant.step * plant.dt >= 10.0 - 1e-9
    box = plant.d.qpos[plant.sc.box_qadr : plant.sc.box_qadr + 3]
    assert box[2] > 0.0  # still on the table
    assert np.linalg.norm(box[:2] - plant.prep.target[:2]) == pytest.approx(distance, abs=0.01)
    assert ctrl.has_estimate(0) and ctrl.status()["at_rest"] == 1
    assert plant.max_dev < 0.005, plant.max_dev
    assert not plant.any_contact


def test_a_new_target_moves_the_attractor(ctx: TrialContext) -> None:
    """``set_target``: the arm, at rest at the old attractor with no obstacle near, converges to
    the new one (the learned motion translated); a non-finite target is refused."""
    from pipeline.sim.spec import TrialSpec
    from pipeline.sim.trial import run_in_process

    spec = TrialSpec(
        index=0, seed=3, avoidance=AvoidanceMode.DYNAMIC, box_speed=0.0, box_spin_deg=0.0,
        heading_deg=180.0, launch_distance=1.0, aim_dx=0.0, aim_dy=0.0, yaw_deg=0.0,
        duration=4.0, max_duration=4.0,
    )  # fmt: skip
    prep = prepare(ctx)
    plant = Plant(spec, ctx.config, prep)
    ctrl = trial_controller(spec, ctx.config, prep, plant)
    with pytest.raises(DataError, match="finite"):
        ctrl.set_target(np.array([0.5, np.nan, 0.3]))
    new = prep.target + np.array([0.0, 0.08, 0.05])
    ctrl.set_target(new)
    run_in_process(plant, ctrl)
    flange = plant.d.site_xpos[plant.sc.site]
    assert np.linalg.norm(flange - new) < 0.005, np.linalg.norm(flange - new)
    assert np.linalg.norm(flange - prep.target) > 0.08


def test_a_lost_obstacle_is_held_and_its_envelope_grows_by_what_it_may_travel(ctx: TrialContext) -> None:
    """Frames of a box sliding at 1 m/s stop: past ``hold_after`` the estimate is held at rest and
    the envelope grows by ``max(|v|, lost_speed)`` x the time since the hold (the shape model's
    inflation ``s + c ρ``, checked against the numpy twin), at most ``lost_growth_max``; the next
    frame gives the envelope back its size exactly."""
    from pipeline.controller.layout import B_AT, ROW
    from pipeline.geometry.shapes import inflated_scale

    sensing = ctx.config.sensing
    _, ctrl = _setup(ctx, AvoidanceMode.DYNAMIC)
    q_home = np.asarray(prepare(ctx).q_home)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    base = ctrl.obstacle_rows[0, ROW.scale : ROW.scale + 3].copy()
    powers = ctrl.obstacle_rows[0, ROW.p : ROW.p + 3].copy()
    t = 0.0
    for k in range(48):  # 0.2 s of frames at 240 Hz, the box moving at 1 m/s along x, 1 m away
        t = k / 240.0
        ctrl.tracker_frame(TrackerFrame("box", t, np.array([-1.2 + 1.0 * t, 0.6, 0.1]), quat))
    last = t
    ctrl.command(JointState(last, q_home, np.zeros(7)))
    assert ctrl.estimates[0, B_AT.grow] == 0.0
    np.testing.assert_array_equal(ctrl.obstacle_rows[0, ROW.scale : ROW.scale + 3], base)
    speed = float(np.linalg.norm(ctrl.estimates[0, B_AT.v : B_AT.v + 3]))
    assert speed == pytest.approx(1.0, abs=0.1)
    grown = []
    for extra in (0.05, 0.15, 0.25, 2.0):
        t_now = last + sensing.hold_after + extra
        ctrl.command(JointState(t_now, q_home, np.zeros(7)))
        est = ctrl.estimates[0]
        assert np.all(est[B_AT.v : B_AT.w + 3] == 0.0)  # held at rest
        g = float(est[B_AT.grow])
        grown.append(g)
        assert g == pytest.approx(
            min(max(speed, sensing.lost_speed) * extra, sensing.lost_growth_max), rel=0.05
        )
        np.testing.assert_allclose(
            ctrl.obstacle_rows[0, ROW.scale : ROW.scale + 3], inflated_scale(base, powers, g), rtol=1e-12
        )
        assert ctrl.status()["envelope_growth"] == pytest.approx(g)
    assert grown == sorted(grown) and grown[-1] == pytest.approx(sensing.lost_growth_max)
    # the tracker sees it again: its own size
    t_back = last + sensing.hold_after + 2.0
    ctrl.tracker_frame(TrackerFrame("box", t_back - 0.001, np.array([-0.9, 0.6, 0.1]), quat))
    ctrl.command(JointState(t_back, q_home, np.zeros(7)))
    assert ctrl.estimates[0, B_AT.grow] == 0.0
    np.testing.assert_array_equal(ctrl.obstacle_rows[0, ROW.scale : ROW.scale + 3], base)
