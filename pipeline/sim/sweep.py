"""Parameter sweeps: dodge trials over a grid of scenario and controller settings.

``pipeline sweep -o SWEEP_DIR --grid box_speed=0.6:2.5:8 --grid box_spin_deg=40:240:6
--trials-per-cell 20 --avoidance dynamic --avoidance quasi-static`` runs, for every cell of the
grid (every combination of the axes' values, :mod:`pipeline.sim.grid`) and every avoidance mode,
a campaign of ``trials-per-cell`` trials with the config changed at the cell's values, on the
``local`` or the ``ray`` backend (:mod:`pipeline.sim.backends`). All the missing trials of all
the cells go to the backend as one stream, so a cluster stays busy however small the cells are.

Every cell samples its trials with the same seed (common random numbers): two cells differ
only in the swept parameters, which makes neighbouring cells comparable with few trials.

The sweep folder and ``sweep.json`` are described in :mod:`pipeline.sim.sweep_folder`; each
cell and mode is a run folder (:mod:`pipeline.runs`). This module returns the ``sweep/1``
document; ``pipeline sweep`` also writes the page of heatmaps from it.

Resume: each run folder's ``run.json`` records the cell's full config, the mode, the seed and
the inputs; a rerun skips every finished trial and only runs what is missing (after a lost
worker, an interrupt or a grid extended with new values). A folder made with another config or
seed is an error naming it, never silently mixed.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline import __version__
from pipeline.artifacts import make_header, remove_stale_temps, save_json
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.config import to_dict
from pipeline.errors import ConfigError
from pipeline.runs import Aggregate, RunFolder, RunHeader, aggregate, config_defaults
from pipeline.sim.backends import Backend, Job, Outcome, TrialError, failure_summary, make_backend
from pipeline.sim.grid import Axis, Cell, make_cells, parse_grid
from pipeline.sim.sweep_folder import (
    ENVELOPE_THRESHOLD,
    SweepFolder,
    cell_row,
    cell_summary,
    envelope_summary,
)
from pipeline.sim.writer import TrialWriter

__all__ = ["Campaign", "SweepOptions", "SweepResult", "default_campaign", "run_sweep"]

ProgressFn = Callable[[int, int, str], None]


@dataclass(frozen=True)
class Campaign:
    """The trial runner a sweep drives (default: :func:`default_campaign`).

    ``load_config(path)`` -> config; ``sample_trials(config, n, seed, mode)`` -> specs (``mode``
    the mode's label, as run folders record it; each
    with ``index`` and ``to_dict()``, the parameters its trial records); ``make_context(config)``
    -> picklable context; ``run_trial(spec, context)`` -> result (module-level, importable);
    ``write_trial(run_dir, result)`` writes trials/NNN.npz + .json; ``finish(run_dir, aggregate,
    context)``: optional, writes the run folder's metrics.json once all its trials exist.
    ``inputs``: names of the input files, recorded in every ``run.json`` (and compared on resume).
    ``scene(context)``: optional, the resolved scene ``run.json`` records (docs/architecture.md,
    ``run/1``; the sweep adds its ``modes``).
    """

    load_config: Callable[[Path | None], Any]
    sample_trials: Callable[[Any, int, int, str], list[Any]]
    make_context: Callable[[Any], Any]
    run_trial: Callable[[Any, Any], Any]
    write_trial: Callable[[Path, Any], Any]
    finish: Callable[[Path, Aggregate, Any], Any] | None = None
    inputs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    scene: Callable[[Any], Mapping[str, Any]] | None = None


@dataclass(frozen=True)
class SweepOptions:
    """What ``pipeline sweep`` is asked to do: built once by the command line, passed through
    :func:`pipeline.compose.sweep` to :func:`run_sweep`.

    ``grid``: the axes (``NAME=START:STOP:COUNT`` or ``NAME=A,B,C``, :mod:`pipeline.sim.grid`);
    ``trials_per_cell`` per cell and mode, sampled from ``seed`` (the same in every cell);
    ``modes`` in order (duplicates dropped); ``config``, ``model``, ``shape``: the inputs (None:
    the defaults); ``backend`` ``local`` or ``ray`` (at ``address``; or a
    :class:`~pipeline.sim.backends.Backend`) with ``workers``;
    ``threshold``: the success rate of the envelope summary.
    """

    grid: tuple[str, ...]
    trials_per_cell: int = 20
    modes: tuple[AvoidanceMode, ...] = (AvoidanceMode.DYNAMIC,)
    config: Path | None = None
    seed: int = 0
    backend: str | Backend = "local"
    address: str | None = None
    workers: int | None = None
    model: Path | None = None
    shape: Path | None = None
    threshold: float = ENVELOPE_THRESHOLD


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep: its ``sweep/1`` document (written to ``sweep.json``) and the lines to print."""

    folder: SweepFolder
    doc: dict[str, Any]
    lines: list[str]


@dataclass
class _Plan:
    """Every cell x mode of the sweep: its run folder and specs, and the jobs still to run."""

    runs: list[tuple[Cell, str, RunFolder, list[Any]]]
    jobs: list[Job]
    contexts: dict[str, Any]


def _check(trials_per_cell: int, threshold: float, modes: Sequence[str], out: Path) -> None:
    if trials_per_cell < 1:
        raise ConfigError(f"--trials-per-cell must be at least 1, got {trials_per_cell}")
    if not 0 < threshold <= 1:
        raise ConfigError(f"envelope threshold must be in (0, 1], got {threshold}")
    if not modes:
        raise ConfigError("give at least one --avoidance mode")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder")


def _plan(
    folder: SweepFolder, cells: Sequence[Cell], modes: Sequence[str], n: int, seed: int, campaign: Campaign
) -> _Plan:
    """Open (or resume) every cell's run folders; the jobs are the trials not finished yet."""
    plan = _Plan([], [], {})
    inputs = {k: str(v) for k, v in campaign.inputs.items()}
    for cell in cells:
        scene = None
        if campaign.scene is not None:
            plan.contexts[cell.id] = plan.contexts.get(cell.id) or campaign.make_context(cell.config)
            scene = {**campaign.scene(plan.contexts[cell.id]), "modes": list(modes)}
        for mode in modes:
            rf = RunFolder(folder.run_dir(cell.id, mode))
            specs = list(campaign.sample_trials(cell.config, n, seed, mode))
            plan.runs.append((cell, mode, rf, specs))
            rf.open(
                RunHeader(
                    avoidance=mode,
                    seed=seed,
                    trials=n,
                    config=to_dict(cell.config),
                    config_defaults=config_defaults(cell.config),
                    inputs=inputs,
                    params={"sweep_cell": cell.id, "cell": cell.values},
                    scene=scene,
                )
            )
            missing = [s for s in specs if rf.resume(s.index, s.to_dict()) is None]
            if missing:
                ctx = plan.contexts.get(cell.id) or campaign.make_context(cell.config)
                plan.contexts[cell.id] = ctx
                plan.jobs += [Job((cell.id, mode, s.index), s, ctx) for s in missing]
    return plan


def _run_jobs(
    plan: _Plan,
    campaign: Campaign,
    backend: str | Backend,
    workers: int | None,
    address: str | None,
    report: Callable[[int], None],
) -> list[Outcome]:
    """Run the plan's jobs, writing each finished trial as it arrives; return the failed ones."""
    dirs = {(c.id, m): rf.path for c, m, rf, _ in plan.runs}
    be = make_backend(backend, workers=workers, address=address)
    writer = TrialWriter(campaign.write_trial)
    failed: list[Outcome] = []
    try:
        report(writer.written)
        for outcome in be.run(campaign.run_trial, plan.jobs):
            key: tuple[str, str, int] = outcome.key  # type: ignore[assignment]
            if outcome.ok:
                writer.submit(dirs[key[:2]], outcome.result)
                report(writer.written)
            else:
                failed.append(outcome)
    finally:
        try:
            writer.close()  # finished results are written even when interrupted
        finally:
            if be is not backend:
                be.close()
    report(writer.written)
    return failed


def _rows(
    plan: _Plan, folder: SweepFolder, axes: Sequence[Axis], campaign: Campaign, threshold: float
) -> list[dict[str, Any]]:
    """Every run folder is complete: its metrics, then one ``sweep.json`` row per cell."""
    rows: dict[str, dict[str, Any]] = {}
    for cell, mode, rf, specs in plan.runs:
        agg = aggregate(rf.summaries(s.index for s in specs), mode)
        if campaign.finish is not None:
            ctx = plan.contexts.get(cell.id) or campaign.make_context(cell.config)
            plan.contexts[cell.id] = ctx
            campaign.finish(rf.path, agg, ctx)
        row = rows.setdefault(cell.id, cell_row(cell, axes))
        row["modes"][mode] = cell_summary(agg, threshold, str(rf.path.relative_to(folder.path)))
    return list(rows.values())


def _lines(doc: Mapping[str, Any], folder: SweepFolder, ran: int, total: int, seconds: float) -> list[str]:
    modes, rows, threshold = doc["modes"], doc["cells"], doc["envelope_threshold"]
    lines = [
        f"sweep: {len(rows)} cells x {len(modes)} mode(s) x {doc['params']['trials_per_cell']} trials = "
        f"{total} trials ({ran} run now on {doc['backend']}, {total - ran} already done) in {seconds:.1f} s",
    ]
    for m in modes:
        k = sum(r["modes"][m]["successes"] for r in rows)
        n = sum(r["modes"][m]["trials"] for r in rows)
        env = doc["envelope"][m]["cells"]
        lines.append(
            f"  {m}: {k}/{n} successes overall; cells inside/uncertain/outside the "
            f"{threshold:.0%} envelope: {env['inside']}/{env['uncertain']}/{env['outside']}"
        )
    lines.append(f"wrote {folder.sweep_json}")
    return lines


def run_sweep(
    out: Path,
    options: SweepOptions,
    *,
    progress: ProgressFn | None = None,
    campaign: Campaign | None = None,
    aliases: Mapping[str, str] | None = None,
) -> SweepResult:
    """Run (or resume) the sweep of ``options`` into ``out``; write and return its ``sweep/1``
    document. ``campaign``: the trial runner (default: :func:`default_campaign` of the options'
    model and shape); ``aliases``: short axis names (:func:`pipeline.sim.grid.parse_grid`).

    Every trial is written as it arrives. When some fail, the rest are still written and
    :class:`~pipeline.sim.backends.TrialError` names the failures (a rerun completes them);
    ``sweep.json`` is written once every cell is complete.
    """
    t0 = time.monotonic()
    o = options
    grid, trials_per_cell, seed, config, threshold = o.grid, o.trials_per_cell, o.seed, o.config, o.threshold
    folder = SweepFolder(Path(out))
    modes = [m.label for m in dict.fromkeys(o.modes)]  # as run folders and sweep.json record them
    _check(trials_per_cell, threshold, modes, folder.path)
    axes = parse_grid(grid, aliases)
    campaign = campaign or default_campaign(model=o.model, shape=o.shape)
    base = campaign.load_config(config)
    cells = make_cells(base, axes)
    remove_stale_temps(
        folder.path
    )  # sweep.json / report.html of a killed run (each cell's own: RunFolder.open)
    plan = _plan(folder, cells, modes, trials_per_cell, seed, campaign)
    total = len(cells) * len(modes) * trials_per_cell
    skipped = total - len(plan.jobs)
    if plan.jobs:

        def report(written: int) -> None:
            if progress:
                progress(skipped + written, total, "sweep trials")

        failed = _run_jobs(plan, campaign, o.backend, o.workers, o.address, report)
        if failed:
            label = "cell {} {} trial {}".format
            raise TrialError(failure_summary(failed, len(plan.jobs), lambda o: label(*o.key)))  # type: ignore[misc]
    rows = _rows(plan, folder, axes, campaign, threshold)
    doc = make_header(
        "sweep",
        params={
            "grid": list(grid),
            "trials_per_cell": trials_per_cell,
            "seed": seed,
            "modes": modes,
            "config": str(config) if config else None,
            **{k: str(v) for k, v in campaign.inputs.items() if k in ("model", "shape")},
        },
        inputs=[str(config)] if config else [],
        axes=[{"name": a.name, "path": a.path, "values": list(a.values)} for a in axes],
        modes=modes,
        envelope_threshold=threshold,
        cells=rows,
        envelope={m: envelope_summary(axes, rows, m) for m in modes},
        base_config=to_dict(base),
        backend=o.backend if isinstance(o.backend, str) else o.backend.name,
        package_version=__version__,
    )
    save_json(folder.sweep_json, doc)
    return SweepResult(folder, doc, _lines(doc, folder, len(plan.jobs), total, time.monotonic() - t0))


# --------------------------------------------------------------------------- the real campaign


def _finish_run(run_dir: Path, agg: Aggregate, context: Any) -> None:
    """metrics.json of one complete run folder."""
    RunFolder(run_dir).write_metrics(agg, to_dict(context.config))


def default_campaign(model: Path | None = None, shape: Path | None = None) -> Campaign:
    """The MuJoCo dodge trials of :mod:`pipeline.sim.campaign`, with the inputs read and
    checked as ``pipeline simulate`` does (bundled model and box envelope unless ``model`` /
    ``shape`` name other files). Imported here, not at the top, so that sweeps of other trial
    runners (and their workers) do not load MuJoCo and the compiled kernels."""
    from pipeline.sim import campaign as sim
    from pipeline.sim.commands import load_inputs, run_scene

    base: dict[str, Any] = {}

    def load(path: Path | None) -> Any:
        base["ctx"] = load_inputs(config=path, model=model, shape=shape)
        return base["ctx"].config

    def make_context(config: Any) -> Any:
        return dataclasses.replace(base["ctx"], config=config)

    return Campaign(
        load_config=load,
        sample_trials=lambda cfg, n, seed, mode: sim.sample_trials(cfg, n, seed, mode),
        make_context=make_context,
        run_trial=sim.run_trial,
        write_trial=sim.write_trial,
        finish=_finish_run,
        inputs={"model": str(model) if model else "builtin", "shape": str(shape) if shape else "builtin"},
        scene=lambda ctx: run_scene(
            ctx.config, ctx.envelope, modes=(), robot_name=ctx.robot_name, robot_path=ctx.robot_path
        ),
    )
