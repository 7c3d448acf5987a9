"""``pipeline simulate``: load and check every input, then run one campaign per avoidance mode.

Inputs are checked before any trial starts (a wrong model dimension, an envelope that does not
parse, an unknown config key or an out-of-range value, a robot MJCF without the named joints or
site: one :class:`~pipeline.errors.PipelineError`, so the CLI prints one line and exits 1).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

from pipeline.artifacts import check_schema, load_json, make_header, remove_stale_temps, save_json
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.config import load_config, to_dict
from pipeline.errors import ConfigError, DataError
from pipeline.runs import threat_text
from pipeline.sim import precompile
from pipeline.sim.campaign import TASKS, iter_specs, run_campaign
from pipeline.sim.config import DodgeConfig
from pipeline.sim.context import resolve_robot
from pipeline.sim.envelope import BoxEnvelope
from pipeline.sim.reach import demo_starts, reachable_starts
from pipeline.sim.spec import TrialSpec
from pipeline.sim.trial import TrialContext, TrialResult, prepare

__all__ = [
    "COMPILING",
    "SimulateOptions",
    "SimulateResult",
    "default_model_path",
    "default_shape_path",
    "kernels_cached",
    "load_inputs",
    "run_scene",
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


#: Who resolved a run's scene (``run.json``'s ``scene.resolved_by``; the report shows it).
SCENE_BY = "pipeline.sim"


def run_scene(
    config: DodgeConfig,
    envelope: BoxEnvelope,
    *,
    modes: tuple[AvoidanceMode, ...],
    robot_name: str | None,
    robot_path: str | None,
) -> dict[str, Any]:
    """The run's resolved scene, as ``run.json`` records it (``scene``, docs/architecture.md): what
    the controller evaluates, so that the report draws it without reading the config.

    ``box``: ``size`` [m] full dimensions; ``envelope``: the box's Γ in the box's body frame
    (:func:`pipeline.sim.envelope.box_envelope`: ``half_axes`` [m], ``powers``, ``offset`` [m] its
    reference point, ``quat`` its orientation w x y z, ``reference`` ``base`` | ``centre``, ``eta``
    the safety factor per axis); ``table``: its Γ (``enabled``, ``half_axes`` [m], ``powers``,
    ``eta``, ``position`` [m] its reference point in the world, on the table top raised by the
    clearance); ``modes``: the campaign's avoidance modes (labels); ``robot``: ``builtin`` (the
    built-in arm's name, or None) and ``mjcf`` (the MJCF file, or None); ``resolved_by``.
    """
    av = config.avoidance
    return {
        "box": {"size": [float(v) for v in config.box.size]},
        "envelope": {
            "half_axes": list(envelope.half_axes),
            "powers": [int(p) for p in envelope.powers],
            "offset": list(envelope.offset),
            "quat": list(envelope.quat),
            "reference": envelope.reference,
            "eta": [float(v) for v in av.eta],
        },
        "table": {
            "enabled": bool(av.table),
            "half_axes": [float(v) for v in av.table_half_axes],
            "powers": [int(p) for p in av.table_powers],
            "eta": float(av.table_eta),
            "position": [0.0, 0.0, float(av.table_clearance)],
        },
        "modes": [m.label for m in modes],
        "robot": {"builtin": robot_name if robot_path is None else None, "mjcf": robot_path},
        "resolved_by": SCENE_BY,
    }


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


#: Called with the trial's ``.npz`` path and its result as each trial of a campaign is written.
OnTrial = Callable[[Path, TrialResult], None]


@dataclass(frozen=True)
class SimulateOptions:
    """What ``pipeline simulate`` is asked to do: built once by the command line
    (:mod:`pipeline.cli`), passed through :func:`pipeline.compose.simulate` to :func:`simulate`.

    ``config``, ``model``, ``shape``: the dodge config TOML, the ``seds/1`` model and the
    ``envelope/1`` box envelope (None: the config's defaults, the embedded model and envelope);
    ``trials`` per mode, sampled from ``seed`` (trial i is the same in every mode); ``modes``: one
    campaign each, in order (duplicates dropped); ``preset``: a scenario preset of the config
    (None: the paper's scenario); ``oracle``: the controller gets the true box state; ``robot``:
    None (the LWR 4+), a built-in name or an MJCF file (:func:`load_inputs`); ``workers``: local
    worker processes (None: every CPU); ``backend``: ``local`` or ``ray`` (at ``address``);
    ``task``: ``hold`` (the paper's experiment) or ``reach`` (:mod:`pipeline.sim.reach`).
    """

    config: Path | None = None
    model: Path | None = None
    shape: Path | None = None
    trials: int = 20
    seed: int = 0
    modes: tuple[AvoidanceMode, ...] = (AvoidanceMode.DYNAMIC,)
    preset: str | None = None
    oracle: bool = False
    robot: str | None = None
    workers: int | None = None
    backend: str = "local"
    address: str | None = None
    task: str = "hold"

    def check(self) -> None:
        """:class:`~pipeline.errors.ConfigError` for a value no campaign can run with."""
        if not self.modes:
            raise ConfigError("give at least one --avoidance mode")
        if self.trials < 1:
            raise ConfigError(f"--trials must be >= 1, got {self.trials}")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.task not in TASKS:
            raise ConfigError(f"--task must be one of {', '.join(TASKS)}, got {self.task!r}")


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
                + (f"; {t}" if (t := threat_text(m)) else "")
            )
        return [*out, *self.warnings, f"run folder: {self.out}"]


class RunnerFactory(Protocol):
    """Builds the trial runner of one mode (:func:`pipeline.sim.campaign.run_campaign`'s ``runner``)."""

    def __call__(
        self, ctx: TrialContext, mode: AvoidanceMode
    ) -> Callable[[Sequence[TrialSpec]], Iterable[TrialResult]]: ...

    def describe(self) -> str: ...


def simulate(
    out: str | os.PathLike[str],
    options: SimulateOptions,
    *,
    on_trial: OnTrial | None = None,
    progress: Callable[[int, int, str], None] | None = None,
    notify: Callable[[str], None] | None = None,
    runner_for: RunnerFactory | None = None,
) -> SimulateResult:
    """Run ``options.trials`` sampled dodge trials for each of ``options.modes`` into ``out``.

    One mode: ``out`` is its run folder. Several: ``out/<mode>/`` each (the mode's label), and
    ``out/metrics.json`` gathers them (``{"modes": {mode: metrics}}``). ``on_trial`` is called as
    each trial is written (``pipeline simulate`` records it there); ``progress`` as trials finish;
    ``notify`` with a line before the kernels compile. ``runner_for``: how a mode's trials run when
    not in this process's pool (software in the loop, :mod:`pipeline.sil`: the CLI passes it; run.json
    records its ``describe()`` as ``transport``).
    """
    o = options
    o.check()
    modes = tuple(dict.fromkeys(o.modes))
    cold = kernels_cached() is False
    if notify is not None and cold:
        notify(COMPILING)
    helpers = precompile.start() if cold else None  # the late kernels compile beside this process's
    try:
        ctx = load_inputs(
            config=o.config,
            model=o.model,
            shape=o.shape,
            robot=o.robot,
            oracle=o.oracle,
            preset=o.preset,
            task=o.task,
        )
    finally:
        if helpers is not None:
            helpers.close()
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError(f"{out_dir}: exists and is not a folder")
    result = SimulateResult(out_dir, {}, {})
    if (
        len(modes) > 1
    ):  # the folder of run folders: a killed writer of its metrics.json (each mode's own: RunFolder.open)
        remove_stale_temps(out_dir)
    starts = _reach_starts(ctx, result.warnings) if o.task == "reach" else None
    scene = run_scene(
        ctx.config, ctx.envelope, modes=modes, robot_name=ctx.robot_name, robot_path=ctx.robot_path
    )
    notes: list[str] = []
    specs = iter_specs(
        ctx.config,
        o.trials,
        o.seed,
        modes,
        o.preset,
        task=o.task,
        model=ctx.model,
        starts=starts,
        arm_points=_arm_points(ctx, o.preset, o.task),
        notes=notes,
    )
    result.warnings.extend(notes)
    run_info: dict[str, Any] = {
        "preset": o.preset or "paper",
        "oracle": ctx.config.sensing.oracle,
        "task": o.task,
        **({"sampling_warnings": notes} if notes else {}),
    }
    if runner_for is not None:
        run_info["transport"] = runner_for.describe()
    for mode in modes:
        label = mode.label  # run folders and metrics are keyed by the label
        rd = out_dir / label if len(modes) > 1 else out_dir
        result.run_dirs[label] = rd
        result.metrics[label] = run_campaign(
            rd,
            specs[mode],
            ctx,
            workers=o.workers,
            backend=o.backend,
            progress=progress,
            address=o.address,
            on_trial=on_trial,
            run_info={**run_info, "scene": scene},  # the scene: run.json's (RunHeader)
            runner=runner_for(ctx, mode) if runner_for is not None else None,
        )
    if len(modes) > 1:
        first = result.metrics[modes[0].label]
        save_json(
            out_dir / "metrics.json",
            make_header(
                "metrics",
                params={"seed": o.seed, "preset": o.preset or "paper", "task": o.task},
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
    "about a minute on 2 CPUs; cached for later runs; `make` does it on install, or run `pipeline warmup`)"
)


def kernels_cached() -> bool | None:
    """Whether numba's on-disk cache holds the trial loop's kernels for this source (checked on
    the two control ticks a trial runs, :func:`~pipeline.controller.tick.arm_tick` and
    :func:`~pipeline.controller.tick.boxes_tick`, which compile with all the others); None when
    it cannot tell.

    Reads numba's cache index (an internal of numba 0.5x-0.6x: any failure answers None)."""
    try:
        from pipeline.controller.tick import arm_tick, boxes_tick

        caches: list[Any] = [getattr(k, "_cache") for k in (arm_tick, boxes_tick)]  # noqa: B009 (numba's, untyped)
        return all(bool(c._cache_file._load_index()) for c in caches)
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
    helpers = precompile.start() if cold is False else None
    try:
        ctx = load_inputs()
    finally:
        if helpers is not None:
            helpers.close()
    spec = sample_trials(ctx.config, 1, 0)[0]
    for mode in AvoidanceMode:
        run_trial(spec.with_mode(mode), ctx)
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


def run_simulate(out: str | os.PathLike[str], options: SimulateOptions) -> list[str]:
    """:func:`simulate` without callbacks; return the lines to print."""
    return simulate(out, options).lines()
