"""Dodge campaigns: sample trials, run them in parallel, write the run folder, aggregate metrics.

The run folder (:mod:`pipeline.runs`; fields in docs/architecture.md): ``run.json`` (``run/1``)
at the start, ``trials/NNN.npz`` + ``trials/NNN.json`` (``trial/1``) per trial, written
atomically as each trial finishes, ``metrics.json`` (``metrics/1``) at the end. A campaign run
again on the same folder skips the trials whose files exist (resume); a folder holding trials of
another campaign is refused.

Execution goes through :func:`execute`, on a backend of :mod:`pipeline.sim.backends`: ``local``
is its process pool with the ``fork`` start method where there is one (workers inherit the
compiled scene and kernels prepared here, which keeps a 20-trial campaign within its 6 s
budget); ``ray`` runs on a Ray cluster.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.config import to_dict
from pipeline.errors import ConfigError
from pipeline.runs import RunFolder, RunHeader, aggregate, config_defaults
from pipeline.sim.backends import Backend, LocalBackend, make_backend, run_trials
from pipeline.sim.config import DodgeConfig
from pipeline.sim.reach import sample_reach
from pipeline.sim.spec import BoxLaunch, TrialSpec
from pipeline.sim.thrown import sample_thrown_hold
from pipeline.sim.trial import TrialContext, TrialResult, prepare, simulate_trial

__all__ = [
    "AVOIDANCE_MODES",
    "TASKS",
    "BoxLaunch",
    "TrialSpec",
    "execute",
    "iter_specs",
    "run_campaign",
    "run_trial",
    "sample_trials",
    "write_trial",
]

#: Every avoidance mode's label, in the CLI's order (:class:`~pipeline.avoidance.modes.AvoidanceMode`).
AVOIDANCE_MODES = AvoidanceMode.labels()
#: The tasks a trial can run: hold the attractor (the paper's experiment) or reach it from a demo start.
TASKS = ("hold", "reach")


def sample_trials(
    config: DodgeConfig,
    n: int,
    seed: int,
    avoidance: AvoidanceMode | str = AvoidanceMode.DYNAMIC,
    preset: str | None = None,
    *,
    task: str = "hold",
    model: Any = None,
    starts: Any = None,
    arm_points: Any = None,
    notes: list[str] | None = None,
) -> list[TrialSpec]:
    """``n`` scenarios from the config's scenario (or ``preset``); trial ``i`` depends only on
    ``(config, seed, i)`` (and the model for ``task="reach"``), so every mode and every campaign
    length sees the same trial ``i``.

    ``task="reach"``: the arm starts at one of ``model``'s demo starts and reaches while the box
    crosses its nominal path (:func:`pipeline.sim.reach.sample_reach`; ``model`` a
    :class:`~pipeline.seds.model.SedsModel` recording ``demo_starts``; ``starts`` (M, 3) a subset of
    them to draw from, e.g. the ones the arm can reach).

    ``scenario.meet = "arm"``: ``arm_points`` the candidate meeting points on the arm — for a
    thrown ball of the hold task :func:`pipeline.sim.thrown.arm_meeting_points`, for the reach task
    a function of the start giving the links' spheres along the nominal motion
    (:func:`pipeline.sim.threat.nominal_link_spheres`); None: the flange. ``notes``: lines about the sampling (e.g. reach trials whose meeting point could not
    be placed where the object can reach) are appended to it."""
    avoidance = AvoidanceMode.parse(avoidance)  # refuses an unknown mode, listing the valid ones
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
    if task == "reach":
        if model is None:
            raise ConfigError("the reach task needs the model (its demo starts and nominal paths)")
        plans = sample_reach(config, model, n, seed, preset, starts, notes=notes, links=arm_points)
        return [
            TrialSpec(index=i, seed=seed, avoidance=avoidance, preset=preset or "paper", task="reach", **p)
            for i, p in enumerate(plans)
        ]
    sc = config.preset(preset)
    if sc.object == "ball":
        target = np.asarray(model.attractor if model is not None else (0.55, 0.0, 0.18), float)
        return [
            TrialSpec(
                index=i,
                seed=seed,
                avoidance=avoidance,
                preset=preset or "paper",
                **sample_thrown_hold(config, sc, seed, i, arm_points, target, config.physics.timestep),
            )
            for i in range(n)
        ]
    out = []
    for i in range(n):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
        speed = rng.uniform(*sc.speed)
        spin = rng.uniform(*sc.spin_deg) * rng.choice([-1.0, 1.0])
        side = sc.side if sc.side != "both" else ("left" if rng.random() < 0.5 else "right")
        base = -90.0 if side == "left" else 90.0  # from +y travelling to −y, or the reverse
        heading = base + rng.uniform(-sc.heading_spread_deg, sc.heading_spread_deg)
        dist = float(rng.uniform(*sc.distance))  # drawn in the spec's field order (the stream is fixed)
        out.append(
            TrialSpec(
                index=i,
                seed=seed,
                avoidance=avoidance,
                box_speed=float(speed),
                box_spin_deg=float(spin),
                heading_deg=float(heading),
                launch_distance=dist,
                aim_dx=float(rng.uniform(-sc.aim_offset[0], sc.aim_offset[0])),
                aim_dy=float(rng.uniform(-sc.aim_offset[1], sc.aim_offset[1])),
                yaw_deg=float(rng.uniform(0.0, 180.0)),
                duration=float(rng.uniform(*sc.duration)),
                max_duration=float(sc.max_duration),
                preset=preset or "paper",
                extra_boxes=tuple(
                    _extra_box(sc, seed, i, k, float(heading), dist) for k in range(1, sc.boxes)
                ),
            )
        )
    return out


#: [m] a box launched from the first box's side starts at least this much farther than the first
_BOX_GAP = 0.4


def _extra_box(sc: Any, seed: int, i: int, k: int, heading0: float, distance0: float) -> BoxLaunch:
    """Box ``k`` ≥ 1 of trial ``i`` (of :attr:`TrialSpec.extra_boxes`): sampled like
    the first from its own stream (the first box's draws stay those of a one-box trial), from
    either side, launched ``box_delay`` after the first. It rests at its launch pose until then;
    from the first box's side it starts at least 0.4 m farther than the first (launch distance
    ``max(d, d₀ + 0.4)``) so that the two do not rest on top of each other."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, i, k]))
    base = -90.0 if rng.random() < 0.5 else 90.0
    heading = float(base + rng.uniform(-sc.heading_spread_deg, sc.heading_spread_deg))
    speed = float(rng.uniform(*sc.speed))
    spin = float(rng.uniform(*sc.spin_deg) * rng.choice([-1.0, 1.0]))
    distance = float(rng.uniform(*sc.distance))
    aim_dx = float(rng.uniform(-sc.aim_offset[0], sc.aim_offset[0]))
    aim_dy = float(rng.uniform(-sc.aim_offset[1], sc.aim_offset[1]))
    yaw = float(rng.uniform(0.0, 180.0))
    delay = float(rng.uniform(*sc.box_delay))
    if np.sign(np.sin(np.radians(heading))) == np.sign(np.sin(np.radians(heading0))):
        distance = max(distance, distance0 + _BOX_GAP)
    return BoxLaunch(speed, spin, heading, distance, None, aim_dx, aim_dy, yaw, delay)


def run_trial(spec: TrialSpec, context: TrialContext) -> TrialResult:
    """Run one trial (deterministic in ``(spec, context)``); see :mod:`pipeline.sim.trial`."""
    return simulate_trial(spec, context)


def write_trial(run_dir: str | os.PathLike[str], result: TrialResult) -> Path:
    """Write ``trials/NNN.npz`` and ``trials/NNN.json`` (``trial/1``) atomically; return the npz path."""
    return RunFolder(run_dir).write_trial(result.summary, result.arrays)


# ----------------------------------------------------------------------------- execution


def _local_backend(workers: int) -> Backend:
    """The local pool, forking from this process so that workers inherit the prepared scene."""
    fork = "fork" if "fork" in mp.get_all_start_methods() else None
    return LocalBackend(workers, start_method=fork)


def execute(
    specs: Sequence[TrialSpec],
    ctx: TrialContext,
    *,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
) -> Iterator[TrialResult]:
    """Run ``specs`` and yield results as they finish (any order).

    A trial that fails does not stop the others; :class:`~pipeline.sim.backends.TrialError`
    names the failures once the rest are delivered.
    """
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    if backend == "local":
        prepare(ctx)  # compiled here, before the pool forks
        be = _local_backend(workers or os.cpu_count() or 1)
    else:
        # workers=None: the Ray backend uses every CPU of the cluster, not this machine's count
        be = make_backend(backend, workers=workers, address=address)
    try:
        for _, result in run_trials(run_trial, specs, ctx, backend=be):
            yield result
    finally:
        be.close()


def _robot_label(name: str | None) -> str:
    """run.json's ``robot`` of a built-in arm: ``builtin:NAME`` (``builtin:kuka_lwr4`` for the LWR 4+,
    the label run folders have always carried, so that they still resume); ``builtin:mjcf`` for an
    MJCF string that is no built-in arm's."""
    if name == "lwr4":
        return "builtin:kuka_lwr4"
    return f"builtin:{name or 'mjcf'}"


def run_campaign(
    run_dir: str | os.PathLike[str],
    specs: Sequence[TrialSpec],
    context: TrialContext,
    workers: int | None = None,
    backend: str = "local",
    progress: Callable[[int, int, str], None] | None = None,
    *,
    address: str | None = None,
    on_trial: Callable[[Path, TrialResult], None] | None = None,
    run_info: dict[str, Any] | None = None,
    runner: Callable[[Sequence[TrialSpec]], Iterable[TrialResult]] | None = None,
) -> dict[str, Any]:
    """Run the trials of one mode into ``run_dir`` (resume: finished trials are kept).

    Writes ``run.json`` first, each trial as it finishes (then calls ``on_trial(npz, result)``),
    ``metrics.json`` last; returns the metrics. ``runner``: how the trials still to do are run
    (default: :func:`execute` on ``backend``; software in the loop passes its own,
    :func:`pipeline.sil.campaign.SilRunner`).
    """
    modes = {s.avoidance for s in specs}
    if len(modes) > 1:
        raise ConfigError(f"a run folder holds one avoidance mode, got {sorted(m.label for m in modes)}")
    mode = (next(iter(modes)) if modes else AvoidanceMode.DYNAMIC).label
    prepare(context)  # validate model, shape, robot before any trial starts
    folder = RunFolder(run_dir)
    robot = context.robot_path or _robot_label(context.robot_name)
    folder.open(
        RunHeader(
            avoidance=mode,
            seed=specs[0].seed if specs else None,
            trials=len(specs),
            config=to_dict(context.config),
            config_defaults=config_defaults(context.config),
            inputs={"model": context.model_name, "shape": context.shape_name, "robot": robot},
            params=dict(run_info or {}),
        )
    )
    todo = [s for s in specs if folder.resume(s.index, s.to_dict()) is None]
    total, done = len(specs), len(specs) - len(todo)
    if progress:
        progress(done, total, mode)
    results = (
        runner(todo)
        if runner is not None
        else execute(todo, context, workers=workers, backend=backend, address=address)
    )
    for res in results:
        path = write_trial(folder.path, res)
        if on_trial:
            on_trial(path, res)
        done += 1
        if progress:
            progress(done, total, mode)
    return folder.write_metrics(
        aggregate(folder.summaries(s.index for s in specs), mode), to_dict(context.config)
    )


def iter_specs(
    config: DodgeConfig,
    n: int,
    seed: int,
    modes: Iterable[AvoidanceMode | str],
    preset: str | None,
    *,
    task: str = "hold",
    model: Any = None,
    starts: Any = None,
    arm_points: Any = None,
    notes: list[str] | None = None,
) -> dict[AvoidanceMode, list[TrialSpec]]:
    """The same sampled scenarios for each mode (arguments of :func:`sample_trials`), keyed by the
    parsed mode."""
    base = sample_trials(
        config,
        n,
        seed,
        AvoidanceMode.DYNAMIC,
        preset,
        task=task,
        model=model,
        starts=starts,
        arm_points=arm_points,
        notes=notes,
    )
    parsed = [AvoidanceMode.parse(m) for m in modes]
    return {m: [s.with_mode(m) for s in base] for m in parsed}
