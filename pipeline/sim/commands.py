"""``pipeline simulate``: load and check every input, then run one campaign per avoidance mode.

Inputs are checked before any trial starts (a wrong model dimension, an envelope that does not
parse, an unknown config key or an out-of-range value, a robot MJCF without the named joints or
site: one :class:`~pipeline.errors.PipelineError`, so the CLI prints one line and exits 1).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from pipeline.artifacts import check_schema, load_json, make_header, remove_stale_temps, save_json
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.config import load_config, to_dict
from pipeline.errors import ConfigError, DataError
from pipeline.sim.campaign import TASKS, iter_specs, run_campaign
from pipeline.sim.config import DodgeConfig
from pipeline.sim.context import resolve_robot
from pipeline.sim.reach import demo_starts, reachable_starts
from pipeline.sim.trial import TrialContext, TrialResult, prepare

__all__ = [
    "COMPILING",
    "SimulateResult",
    "default_model_path",
    "default_shape_path",
    "kernels_cached",
    "load_inputs",
    "run_simulate",
    "simulate",
    "warmup",
]


def default_model_path() -> Path:
    """The embedded SEDS model (``seds/1``) shipped with the package."""
    return Path(str(resources.files("pipeline.sim") / "assets" / "default_model.json"))


def default_shape_path() -> Path:
    """The embedded box envelope (``envelope/1``) shipped with the package."""
    return Path(str(resources.files("pipeline.sim") / "assets" / "box_shape.json"))


def load_inputs(
    *,
    config: str | os.PathLike[str] | None = None,
    model: str | os.PathLike[str] | None = None,
    shape: str | os.PathLike[str] | None = None,
    robot: str | os.PathLike[str] | None = None,
    oracle: bool = False,
    preset: str | None = None,
    task: str = "hold",
) -> TrialContext:
    """Read and check config, model, envelope and robot; return the trial context.

    ``robot``: None (the built-in LWR 4+), a built-in name (``lwr4``, ``iiwa14``, ``panda``) or an
    MJCF file path, whose ``[robot] joints``, ``site`` and ``speed_limits_deg`` the config must
    give (:func:`pipeline.sim.context.resolve_robot`).

    Everything the trials need is validated here (the ``seds/1`` model with its certificate, the
    envelope, the robot; the scene is compiled and the home posture solved; for ``task="reach"``
    the model's recorded demo starts), so that bad input fails before the first trial.
    """
    cfg = load_config(DodgeConfig, config)
    cfg.preset(preset)  # unknown preset -> ConfigError
    if oracle:
        cfg = dataclasses.replace(cfg, sensing=dataclasses.replace(cfg.sensing, oracle=True))
    model_path = Path(model) if model is not None else default_model_path()
    shape_path = Path(shape) if shape is not None else default_shape_path()
    model_obj = load_json(model_path, "seds")
    shape_obj = load_json(shape_path)
    if "schema" in shape_obj:
        check_schema(shape_obj, "envelope", shape_path)
    cfg, robot_xml, robot_path = resolve_robot(cfg, None if robot is None else str(robot))
    ctx = TrialContext.from_json(
        cfg,
        model_obj,
        shape_obj,
        robot_path=robot_path,
        robot_xml=robot_xml,
        model_name=str(model_path),
        shape_name=str(shape_path),
    )
    fit = model_obj.get("fit")
    if isinstance(fit, dict) and getattr(ctx.model, "fit", None) is None:
        ctx.model.info.setdefault("fit", fit)  # the demo starts of the reach task
    if task == "reach":
        demo_starts(ctx.model)  # ConfigError when the model does not record them
    prepare(ctx)
    return ctx


def _fmt_ci(m: dict[str, Any]) -> str:
    lo, hi = m["success_ci95"]
    return f"{m['successes']}/{m['trials']} ({100 * m['success_rate']:.1f} %, 95 % CI {100 * lo:.1f}-{100 * hi:.1f} %)"


def _reach_line(m: dict[str, Any]) -> str:
    """``; reached k/n (mean time t s)`` for a reach campaign's metrics, else empty."""
    if m.get("reached") is None:
        return ""
    ttr = m.get("time_to_reach_mean")
    return f"; reached {m['reached']}/{m['trials']}" + (
        f" (mean time {ttr:.2f} s)" if ttr is not None else ""
    )


def _threat_line(m: dict[str, Any]) -> str:
    """``; threatened k/n (r %), dodged j/k`` of a campaign's metrics (empty without the flag)."""
    th = m.get("threatened")
    if not isinstance(th, dict):
        return ""
    return (
        f"; threatened {th['count']}/{th['trials']} ({100 * (th['fraction'] or 0.0):.0f} %), "
        f"dodged {th['successes']}/{th['count']} (feasible {th['feasible_successes']}/{th['feasible']})"
    )


#: Called with the trial's ``.npz`` path and its result as each trial of a campaign is written.
OnTrial = Callable[[Path, TrialResult], None]


@dataclass
class SimulateResult:
    """What :func:`simulate` did: the run folder per mode and its ``metrics/1``.

    ``warnings``: lines a caller adds (e.g. recordings that failed), printed before the last line.
    """

    out: Path
    run_dirs: dict[str, Path]
    metrics: dict[str, dict[str, Any]]
    warnings: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        """The lines ``pipeline simulate`` prints."""
        out = []
        for mode, m in self.metrics.items():
            mc = m["min_clearance"]
            out.append(
                f"{mode:>12}: success {_fmt_ci(m)}; min clearance {1000 * mc['min']:.0f} mm "
                f"(median {1000 * mc['median']:.0f} mm); saturated {1000 * m['time_saturated_mean']:.0f} ms/trial"
                + _reach_line(m)
                + _threat_line(m)
            )
        return [*out, *self.warnings, f"run folder: {self.out}"]


def _check_args(modes: list[str], trials: int, workers: int | None) -> None:
    for m in modes:
        AvoidanceMode.parse(m)  # refuses an unknown mode, listing the valid ones
    if trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {trials}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")


def simulate(
    out: str | os.PathLike[str],
    *,
    config: str | os.PathLike[str] | None = None,
    model: str | os.PathLike[str] | None = None,
    shape: str | os.PathLike[str] | None = None,
    trials: int = 20,
    seed: int = 0,
    modes: list[str] | None = None,
    preset: str | None = None,
    oracle: bool = False,
    robot: str | os.PathLike[str] | None = None,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
    on_trial: OnTrial | None = None,
    progress: Callable[[int, int, str], None] | None = None,
    notify: Callable[[str], None] | None = None,
    task: str = "hold",
) -> SimulateResult:
    """Run ``trials`` sampled dodge trials for each mode in ``modes`` into ``out``.

    One mode: ``out`` is its run folder. Several: ``out/<mode>/`` each, and ``out/metrics.json``
    gathers them (``{"modes": {mode: metrics}}``). ``on_trial`` is called as each trial is
    written (``pipeline simulate`` records it there). ``task``: ``"hold"`` (the paper's
    experiment) or ``"reach"`` (:mod:`pipeline.sim.reach`).
    """
    modes = list(dict.fromkeys(modes or ["dynamic"]))
    _check_args(modes, trials, workers)
    if notify is not None and kernels_cached() is False:
        notify(COMPILING)
    if task not in TASKS:
        raise ConfigError(f"--task must be one of {', '.join(TASKS)}, got {task!r}")
    ctx = load_inputs(
        config=config, model=model, shape=shape, robot=robot, oracle=oracle, preset=preset, task=task
    )
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError(f"{out_dir}: exists and is not a folder")
    result = SimulateResult(out_dir, {}, {})
    if (
        len(modes) > 1
    ):  # the folder of run folders: a killed writer of its metrics.json (each mode's own: RunFolder.open)
        remove_stale_temps(out_dir)
    starts = _reach_starts(ctx, result.warnings) if task == "reach" else None
    notes: list[str] = []
    specs = iter_specs(
        ctx.config,
        trials,
        seed,
        modes,
        preset,
        task=task,
        model=ctx.model,
        starts=starts,
        arm_points=_arm_points(ctx, preset, task),
        notes=notes,
    )
    result.warnings.extend(notes)
    for mode in modes:
        rd = out_dir / mode if len(modes) > 1 else out_dir
        result.run_dirs[mode] = rd
        result.metrics[mode] = run_campaign(
            rd,
            specs[mode],
            ctx,
            workers=workers,
            backend=backend,
            progress=progress,
            address=address,
            on_trial=on_trial,
            run_info={
                "preset": preset or "paper",
                "oracle": ctx.config.sensing.oracle,
                "task": task,
                **({"sampling_warnings": notes} if notes else {}),
            },
        )
    if len(modes) > 1:
        first = result.metrics[modes[0]]
        save_json(
            out_dir / "metrics.json",
            make_header(
                "metrics",
                params={"seed": seed, "preset": preset or "paper", "task": task},
                modes=result.metrics,
                trials=first["trials"],
                successes=first["successes"],
                config=to_dict(ctx.config),
            ),
        )
    return result


#: What ``pipeline simulate`` says before it compiles the kernels (``notify``).
COMPILING = (
    "compiling the simulation's numba kernels (the first run after an install or a code change, "
    "about 30 s; cached for later runs; `make` does it on install, or run `pipeline warmup`)"
)


def kernels_cached() -> bool | None:
    """Whether numba's on-disk cache holds the trial loop's kernels for this source (checked on
    the control tick, which the trial loop compiles with all the others); None when it cannot tell.

    Reads numba's cache index (an internal of numba 0.5x-0.6x: any failure answers None)."""
    try:
        from pipeline.sim.control.tick import control_tick

        cache: Any = getattr(control_tick, "_cache")  # noqa: B009 (numba's, untyped)
        return bool(cache._cache_file._load_index())
    except Exception:
        return None


def warmup() -> list[str]:
    """``pipeline warmup``: compile every kernel of the trial loop into numba's on-disk cache (what
    the first ``pipeline simulate`` would otherwise do): prepare the default trial context, then
    run one short trial per avoidance mode (a trial calls some kernels with other argument types
    than the preparation does); return the line to print."""
    import time

    from pipeline.sim.campaign import run_trial, sample_trials

    cold = kernels_cached()
    t0 = time.perf_counter()
    ctx = load_inputs()
    spec = sample_trials(ctx.config, 1, 0)[0]
    for mode in AvoidanceMode:
        run_trial(spec.with_mode(mode.label), ctx)
    dt = time.perf_counter() - t0
    if cold is False:
        return [f"compiled the simulation's numba kernels in {dt:.1f} s (cached for later runs)"]
    return [f"the simulation's numba kernels are compiled (loaded from numba's cache in {dt:.1f} s)"]


def _arm_points(ctx: TrialContext, preset: str | None, task: str) -> Any:
    """Where on the arm a scenario with ``meet = "arm"`` may meet it: for a thrown ball of the hold
    task the links' points at the home posture (:func:`pipeline.sim.thrown.arm_meeting_points`), for
    the reach task the links' spheres along the nominal motion from a start
    (:func:`pipeline.sim.threat.nominal_link_spheres`); None for every other scenario."""
    sc = ctx.config.preset(preset)
    if sc.meet != "arm":
        return None
    if task == "reach":
        from functools import partial

        from pipeline.sim.threat import nominal_link_spheres

        return partial(nominal_link_spheres, prepare(ctx), ctx.config.sensing)
    if sc.object != "ball":
        return None
    from pipeline.sim.thrown import arm_meeting_points

    return arm_meeting_points(prepare(ctx))


def _reach_starts(ctx: TrialContext, warnings: list[str]) -> Any:
    """The model's demo starts the arm can start from (a warning line for each one it cannot);
    :class:`DataError` when there is none."""
    import numpy as np

    S = demo_starts(ctx.model)
    prep = prepare(ctx)
    ok = reachable_starts(prep.scene, S, prep.q_home, ctx.config.reach.start_offset)
    for i in np.flatnonzero(~ok):
        warnings.append(
            f"warning: demo start {i} {np.round(S[i], 3).tolist()} m is out of the arm's reach "
            f"(with the {ctx.config.reach.start_offset:g} m start offset); the reach trials start from the others"
        )
    if not ok.any():
        raise DataError(
            f"{ctx.model_name}: none of the model's {len(S)} demo starts is within the arm's reach"
        )
    return S[ok]


def run_simulate(out: str | os.PathLike[str], **kwargs: Any) -> list[str]:
    """:func:`simulate` (same arguments); return the lines to print."""
    return simulate(out, **kwargs).lines()
