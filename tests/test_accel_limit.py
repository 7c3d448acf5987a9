"""``[control] accel_limit``: the whole-arm QP keeps each joint rate within ``a T`` of the last.

A closed-loop dodge with the limit at 40 rad/s² (a plausible arm's): every commanded joint rate
changes by at most ``a T`` per tick (the unlimited controller steps by thousands of rad/s²), and
the box is still kept off; the limit needs the whole-arm QP.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.errors import ConfigError
from pipeline.sim.campaign import sample_trials
from pipeline.sim.commands import load_inputs
from pipeline.sim.config import ControlConfig
from pipeline.sim.trial import Plant, prepare, trial_controller


def _peak_accel(ctx, accel: float, n: int):  # type: ignore[no-untyped-def]
    cfg = dataclasses.replace(ctx.config, control=dataclasses.replace(ctx.config.control, accel_limit=accel))
    c2 = dataclasses.replace(ctx, config=cfg)
    prep = prepare(c2)
    peak, hits = 0.0, 0
    for spec in sample_trials(cfg, n, 0, AvoidanceMode.DYNAMIC):
        plant = Plant(spec, cfg, prep)
        ctrl = trial_controller(spec, cfg, prep, plant)
        prev = np.zeros(7)
        period = ctrl.period
        for step in range(plant.max_steps + 1):
            for fr in plant.begin_step(step):
                ctrl.tracker_frame(fr)
            if plant.control_due():
                cmd = ctrl.command(plant.joint_state())
                plant.apply(cmd)
                peak = max(peak, float(np.max(np.abs(cmd.velocity - prev))) / period)
                prev = cmd.velocity.copy()
            if plant.finished():
                break
            plant.end_step()
        hits += plant.any_contact
    return peak, hits


def test_the_qp_keeps_the_acceleration_limit_and_still_dodges() -> None:
    ctx = load_inputs()
    peak, hits = _peak_accel(ctx, 40.0, 3)
    assert peak <= 40.0 * (1 + 1e-6)
    assert hits == 0
    free, _ = _peak_accel(ctx, 0.0, 1)
    assert free > 400.0  # without it the rates step


def test_the_limit_needs_the_whole_arm_qp() -> None:
    with pytest.raises(ConfigError, match="accel_limit is a bound of the whole-arm QP"):
        ControlConfig(accel_limit=40.0, whole_arm=False)
