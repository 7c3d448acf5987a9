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
