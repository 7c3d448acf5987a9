"""``pipeline bench control``: cost of one 1 kHz control tick beside the raw cost of ``mj_step``.

The tick is what the trial loop runs per control period: extrapolate the box estimate to the
control time (:func:`pipeline.controller.tracking.predict_state`), read the end-effector position and
Jacobian (``mj_jacSite``), and the fused :func:`pipeline.controller.control_tick` (SEDS ``f`` →
modulation with box and table → DLS IK → joint speed scaling). Timed one tick at a time with
``perf_counter_ns`` on states along a real dynamic trial (the box near the arm, Γ of a few), the
median reported; in the same run the plain-numpy version of the same tick
(:func:`pipeline.controller.reference_tick`: ``pipeline.avoidance.modulate`` on
``Obstacle`` objects, numpy DLS) and bare ``mj_step`` calls of the same model. Goal: <= 50 µs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.bench.common import BenchRun, Measured, Progress
from pipeline.controller.reference import reference_tick
from pipeline.controller.tick import arm_tick, control_tick
from pipeline.controller.tracking import predict_state
from pipeline.controller.wholearm import WI_ROWS
from pipeline.sim.campaign import sample_trials
from pipeline.sim.commands import load_inputs
from pipeline.sim.trial import TrialContext, prepare, simulate_trial

GOAL_US = 50.0


def _states(ctx: TrialContext, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(qpos, box state 13) samples of a real dynamic trial while the box is near the arm."""
    spec = sample_trials(ctx.config, 1, 0, AvoidanceMode.DYNAMIC)[0]
    res = simulate_trial(spec, ctx)
    a = res.arrays
    g = a["gamma_box"]
    near = np.flatnonzero((g > 0) & (g < 10))
    idx = near if near.size else np.arange(len(g))
    out = []
    for i in np.resize(idx, n):
        box = np.concatenate(
            [a["box_position_est"][i], a["box_orientation_est"][i], a["box_linvel"][i], a["box_angvel"][i]]
        )
        out.append((a["q"][i].copy(), box))
    return out


def _time_ticks(
    sc: Any,
    d: Any,
    states: list[tuple[np.ndarray, np.ndarray]],
    est: np.ndarray,
    J: np.ndarray,
    n: int,
    tick: Callable[..., None],
    args: tuple[Any, ...],
    say: Progress,
    label: str,
    info: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-tick times [ns] (n,) of ``tick(x, J_ds, q_qs, *args)`` after 50 warm-up calls (compilation
    / cache load is start-up cost, not tick cost), timed with the box estimate's extrapolation and
    ``mj_jacSite`` as the trial loop runs them; and the whole-arm QP's rows ``info[WI_ROWS]`` after
    each tick (zeros without ``info``)."""
    m = sc.model
    qs = slice(int(sc.qadr[0]), int(sc.qadr[0]) + 7)
    ds = slice(int(sc.dadr[0]), int(sc.dadr[0]) + 7)
    d.qpos[sc.qadr] = states[0][0]
    mujoco.mj_forward(m, d)
    for _ in range(50):
        predict_state(states[0][1], 0.004, est)
        mujoco.mj_jacSite(m, d, J, None, sc.site)
        tick(d.site_xpos[sc.site], J[:, ds], d.qpos[qs], *args)
    times, rows_used = np.empty(n), np.empty(n)
    for i in range(n):
        q, box = states[i % len(states)]
        if i % 16 == 0:  # a new state now and then (kinematics outside the timed block)
            d.qpos[sc.qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
        t0 = time.perf_counter_ns()
        predict_state(box, 0.004, est)
        mujoco.mj_jacSite(m, d, J, None, sc.site)
        tick(d.site_xpos[sc.site], J[:, ds], d.qpos[qs], *args)
        times[i] = time.perf_counter_ns() - t0
        rows_used[i] = info[WI_ROWS] if info is not None else 0.0
        if i % 2000 == 0:
            say(i, n, label)
    return times, rows_used


def _measure(quick: bool, shapes: str | None, say: Progress) -> Measured:
    """Time the tick on states of a real dynamic trial, the numpy reference tick and bare ``mj_step``."""
    ctx = load_inputs()  # the embedded model and envelope, default config
    prep = prepare(ctx)
    sc = prep.scene
    m = sc.model
    d = mujoco.MjData(m)
    n = 2000 if quick else 20000
    states = _states(ctx, 64)
    mode = AvoidanceMode.DYNAMIC
    J = np.zeros((3, m.nv))
    est = np.zeros(13)
    qs = slice(int(sc.qadr[0]), int(sc.qadr[0]) + 7)
    ds = slice(int(sc.dadr[0]), int(sc.dadr[0]) + 7)
    # the paper's controller (the end-effector only) by control_tick with the box estimate ``est``
    ee = prep.tick_buffers(mode, est.reshape(1, -1), 0)
    ee_args = (est, ee.S, ee.P, ee.rows, ee.out, ee.Xc, ee.Jc)
    tick, _ = _time_ticks(sc, d, states, est, J, n, control_tick, ee_args, say, "control tick")
    # the whole-arm tick (the default): the same states, f + modulation + the link-barrier QP
    wa = prep.arm_arrays(d)
    arm_args = (tuple(prep.tick_buffers(mode, est.reshape(1, -1), 0)), tuple(wa))
    arm, rows_used = _time_ticks(sc, d, states, est, J, n, arm_tick, arm_args, say, "whole-arm tick", wa.info)
    # numpy reference of the same tick
    cp = prep.controls[AvoidanceMode.DYNAMIC]
    n_ref = 200 if quick else 2000
    ref = np.empty(n_ref)
    for i in range(n_ref):
        q, box = states[i % len(states)]
        t0 = time.perf_counter_ns()
        predict_state(box, 0.004, est)
        mujoco.mj_jacSite(m, d, J, None, sc.site)
        reference_tick(d.site_xpos[sc.site].copy(), J[:, ds].copy(), d.qpos[qs].copy(), est, ctx.model, cp)
        ref[i] = time.perf_counter_ns() - t0
    # bare physics
    d2 = mujoco.MjData(m)
    d2.qpos[sc.qadr] = prep.q_home
    mujoco.mj_forward(m, d2)
    n_step = 2000 if quick else 20000
    s0 = time.perf_counter()
    for _ in range(n_step):
        mujoco.mj_step(m, d2)
    step_us = (time.perf_counter() - s0) / n_step * 1e6
    say(n, n, "control tick")
    med = float(np.median(tick)) / 1000
    p90 = float(np.percentile(tick, 90)) / 1000
    ref_med = float(np.median(ref)) / 1000
    arm_med = float(np.median(arm)) / 1000
    arm_p90 = float(np.percentile(arm, 90)) / 1000
    figs: dict[str, Any] = {
        "wholearm_tick_median_us": arm_med,
        "wholearm_tick_p90_us": arm_p90,
        "wholearm_rows_mean": float(rows_used.mean()),
        "ee_tick_median_us": med,
        "tick_median_us": arm_med,
        "tick_p90_us": p90,
        "reference_tick_median_us": ref_med,
        "speedup_vs_reference": ref_med / med,
        "mj_step_us": step_us,
        "tick_over_mj_step": med / step_us,
        "goal_us": GOAL_US,
        "ticks": n,
    }
    lines = [
        f"whole-arm tick (estimate + f + modulate + link-barrier QP), median of {n}: {arm_med:.1f} µs "
        f"(p90 {arm_p90:.1f} µs, {rows_used.mean():.1f} barrier rows on average); goal <= {GOAL_US:.0f} µs",
        f"  EE-only tick (estimate + f + modulate + DLS IK, the paper's), same states: {med:.1f} µs (p90 {p90:.1f} µs)",
        f"  numpy reference tick (avoidance.modulate on Obstacles + numpy DLS): {ref_med:.1f} µs -> {ref_med / med:.1f}x faster",
        f"  raw mj_step of the same model: {step_us:.1f} µs/step -> tick = {med / step_us:.2f} x mj_step",
        f"  1 kHz budget used by the tick: {med / 10:.1f} %",
    ]
    return Measured(lines, params={"bench": "control", "quick": quick}, fields=figs)


run = BenchRun(_measure)
