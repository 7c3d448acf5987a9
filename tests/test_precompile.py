"""pipeline.sim.precompile: the kernels compiled beside a cold ``pipeline simulate`` are the trial loop's."""

from __future__ import annotations

import importlib

from pipeline.sim.precompile import PLAN, Precompile, compile_group, signature, start


def _planned() -> dict[tuple[str, str], list[tuple[object, ...]]]:
    out: dict[tuple[str, str], list[tuple[object, ...]]] = {}
    for group in PLAN:
        for module, name, args in group:
            out.setdefault((module, name), []).append(signature(args))
    return out


def test_the_plan_is_the_trial_loops_argument_types() -> None:
    """Each planned signature is the one the trial loop calls the kernel with: read from the calls
    this process made (kernels called from Python), or from the control tick's own arguments (the
    kernels it calls)."""
    from pipeline.avoidance.modes import AvoidanceMode
    from pipeline.controller.tick import arm_tick
    from pipeline.sim.campaign import run_trial, sample_trials
    from pipeline.sim.commands import load_inputs

    ctx = load_inputs()  # prepares a trial context: every kernel of the trial loop runs once ...
    run_trial(sample_trials(ctx.config, 1, 0, AvoidanceMode.DYNAMIC)[0], ctx)  # ... and in a trial
    planned = _planned()
    (x, J, q, buffers, arm), *_ = arm_tick.signatures
    A = (
        arm.types
    )  # ArmArrays: xanchor, xaxis, jnt, xpos, xmat, spheres, links, rows, params, info, link_gamma, ws, iws
    # wholearm_qdot(q, posture, flange velocity, J, the ArmArrays up to params, q̇ out, info, link_gamma, ws, iws)
    want = (q, q, x, J, *A[:9], q, A[9], A[10], A[11], A[12])
    assert planned.pop(("pipeline.controller.wholearm", "wholearm_qdot")) == [want]
    B = buffers.types  # TickBuffers: boxes, S, P, rows, out, Xc, Jc
    f64, i64 = signature(("float64", "int64"))
    # _extra_points(J, ẋ_d, q, P, rows, mode, Xc, Jc, out)
    assert planned.pop(("pipeline.controller.tick", "_extra_points")) == [
        (J, x, q, B[2], B[3], i64, B[5], B[6], x)
    ]
    assert planned.pop(("pipeline.avoidance.kernels", "modulate_point3_kernel")) == [(B[3], x, x, f64, x, x)]
    for (module, name), sigs in planned.items():  # called from Python: the calls' own signatures
        called = getattr(importlib.import_module(module), name).signatures
        assert all(s in called for s in sigs), (name, sigs, called)


def test_helpers_compile_their_group_and_a_single_cpu_starts_none() -> None:
    assert start(cpus=1).processes == [] and start(cpus=2).processes == []
    helpers = start(cpus=3)
    assert len(helpers.processes) == 1
    helpers.close()
    assert all(p.exitcode == 0 for p in helpers.processes)
    compile_group(PLAN[0][-1:])  # in this process too (a cached signature loads)
    Precompile([]).close()
