"""The stages put together where one needs the other: the only module that sees both the
simulation (:mod:`pipeline.sim`) and the report (:mod:`pipeline.report`).

The two stages never import each other (docs/architecture.md, module map): the simulation
returns results and calls hooks, the report takes the simulation's scene builder and envelope
mapping as :class:`~pipeline.report.hooks.SimHooks`. Here:

- :func:`simulate`: ``pipeline simulate``, then the rerun recordings of the notable trials
  (``RUN_DIR/recordings/NNN.rrd``), or of each trial as it is written;
- :func:`record`: ``pipeline record``, recordings of finished trials on demand;
- :func:`sweep`: ``pipeline sweep``, then the page of heatmaps (``SWEEP_DIR/report.html``);
- :func:`report`: ``pipeline report`` with the simulation's hooks;
- :func:`keyframes`: ``pipeline keyframes`` (the report's child process for OSMesa);
- :func:`sim_hooks`: the :class:`~pipeline.report.hooks.SimHooks` of this package's simulation.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pipeline.artifacts import load_json
from pipeline.config import from_dict
from pipeline.errors import ConfigError, PipelineError
from pipeline.report.commands import ReportOptions, run_report
from pipeline.report.hooks import MappedEnvelope, SimHooks
from pipeline.report.keyframes import write_keyframes
from pipeline.report.metrics import discover_runs
from pipeline.report.recording import record_run, record_trial
from pipeline.report.scene import RunScene
from pipeline.report.sweep_html import write_sweep_html
from pipeline.runs import RunFolder
from pipeline.sim.commands import (
    RunnerFactory,
    SimulateOptions,
    default_model_path,
    default_shape_path,
    run_scene,
)
from pipeline.sim.commands import simulate as run_simulation
from pipeline.sim.config import DodgeConfig
from pipeline.sim.envelope import box_envelope
from pipeline.sim.scene import build_scene
from pipeline.sim.sweep import Campaign, SweepOptions, run_sweep
from pipeline.sim.trial import TrialResult

__all__ = ["NOTABLE_RECORDINGS", "keyframes", "record", "report", "sim_hooks", "simulate", "sweep"]

#: ``pipeline keyframes`` in a fresh interpreter (the report's OSMesa retry runs it).
KEYFRAMES_COMMAND = (sys.executable, "-m", "pipeline.cli", "keyframes")


def _old_scene(
    config: Mapping[str, Any], shape: Mapping[str, Any], where: str, source: str
) -> dict[str, Any] | None:
    """:func:`pipeline.sim.commands.run_scene` of a run's plain-data ``config`` and ``envelope/1``
    ``shape``; None when the config is not a :class:`~pipeline.sim.config.DodgeConfig` this
    package reads. The robot and the modes are not in a config: the scene leaves them out."""
    try:
        dc = from_dict(DodgeConfig, dict(config), where=where) if config else DodgeConfig()
    except ConfigError:
        return None
    return run_scene(
        dc, box_envelope(dict(shape), dc, where=source), modes=(), robot_name=None, robot_path=None
    )


def map_envelope(
    config: Mapping[str, Any], shape: Mapping[str, Any], where: str, source: str
) -> MappedEnvelope | None:
    """The box envelope in the box's body frame as the controller evaluates it
    (:func:`pipeline.sim.envelope.box_envelope`) under the run's ``config`` (plain data): the
    envelope of its scene (:func:`pipeline.sim.commands.run_scene`); None when the config is not a
    :class:`~pipeline.sim.config.DodgeConfig` this package reads."""
    scene = _old_scene(config, shape, where, source)
    return None if scene is None else RunScene.from_json(scene, where).envelope


def resolve_scene(run_info: Mapping[str, Any], where: str) -> dict[str, Any] | None:
    """The ``scene`` section of a ``run.json`` written before it existed: its config and its
    shape file resolved as :func:`pipeline.compose.simulate` resolves them now (the robot from its
    ``robot`` input); None when the config or the shape cannot be read here."""
    config, shape = run_info.get("config"), run_info.get("shape")
    shape = shape if isinstance(shape, str) else str(default_shape_path())
    if not isinstance(config, Mapping) or not Path(shape).is_file():
        return None
    try:
        scene = _old_scene(config, load_json(shape), where, shape)
    except PipelineError:
        return None
    if scene is not None:
        robot = run_info.get("robot")
        name = (
            robot.removeprefix("builtin:")
            if isinstance(robot, str) and robot.startswith("builtin:")
            else None
        )
        path = robot if isinstance(robot, str) and name is None else None
        scene["robot"] = {"builtin": "lwr4" if name == "kuka_lwr4" else name, "mjcf": path}
        avoidance = run_info.get("avoidance")
        scene["modes"] = [avoidance] if isinstance(avoidance, str) else []
    return scene


def sim_hooks() -> SimHooks:
    """The simulation's scene builder, envelope mapping and default inputs, for the report."""
    return SimHooks(
        build_scene=build_scene,
        map_envelope=map_envelope,
        resolve_scene=resolve_scene,
        keyframes_command=KEYFRAMES_COMMAND,
        default_inputs={"model": str(default_model_path()), "shape": str(default_shape_path())},
    )


#: Trials per mode that ``pipeline simulate`` records by default (:func:`pipeline.runs.notable_trials`:
#: what the report's trial viewer and keyframes show).
NOTABLE_RECORDINGS = 4


def simulate(
    out: str | os.PathLike[str],
    options: SimulateOptions,
    *,
    record: bool = True,
    record_all: bool = False,
    progress: Callable[[int, int, str], None] | None = None,
    notify: Callable[[str], None] | None = None,
    runner_for: RunnerFactory | None = None,
) -> list[str]:
    """``pipeline simulate``: :func:`pipeline.sim.commands.simulate` of ``options`` (``progress``,
    ``notify`` and ``runner_for`` passed on), then the rerun recordings; return the lines to print.

    ``record``: once each mode's campaign is done, record its :data:`NOTABLE_RECORDINGS` notable
    trials (failures, closest dodges: what the report shows); ``record_all``: every trial, as it
    is written. A recording that fails never loses the campaign: it is counted in a warning line.
    Any other trial can be recorded later with ``pipeline record RUN --trial N``.
    """
    hooks = sim_hooks()
    errors: list[str] = []

    def on_trial(npz: Path, res: TrialResult) -> None:
        rrd = RunFolder.of_trial(npz).recording(res.index)
        try:
            record_trial(npz, npz.with_suffix(".json"), rrd, hooks=hooks)
        except Exception as e:  # a recording is optional; never lose a campaign to it
            errors.append(f"{npz.stem}: {' '.join(str(e).split())}")

    result = run_simulation(
        out,
        options,
        on_trial=on_trial if record_all else None,
        progress=progress,
        notify=notify,
        runner_for=runner_for,
    )
    recorded = 0
    if record and not record_all:
        for rd in result.run_dirs.values():
            try:
                recorded += len(record_run(rd, hooks=hooks, notable=NOTABLE_RECORDINGS, skip_current=True))
            except Exception as e:  # as above
                errors.append(f"{rd}: {' '.join(str(e).split())}")
    if errors:
        result.warnings.append(f"warning: {len(errors)} recordings failed (first: {errors[0]})")
    elif recorded:
        result.warnings.append(
            f"recorded {recorded} notable trials (RUN/recordings/NNN.rrd; others: pipeline record RUN --trial N)"
        )
    return result.lines()


def record(
    runs: list[Path],
    *,
    trials: list[int] | None = None,
    all_trials: bool = False,
    notable: int = NOTABLE_RECORDINGS,
) -> list[str]:
    """``pipeline record``: rerun recordings of finished trials into each run folder's
    ``recordings/`` (``trials``: these indices; ``all_trials``: every trial; else the ``notable``
    ones). ``runs``: run folders or folders of them (one per mode)."""
    hooks = sim_hooks()
    lines = []
    for run in discover_runs([Path(r) for r in runs]):
        paths = record_run(
            run.path,
            hooks=hooks,
            indices=trials,
            notable=None if (trials or all_trials) else notable,
        )
        lines.append(f"{run.label}: wrote {len(paths)} recordings to {run.path / 'recordings'}")
    lines.append("open one with: rerun RUN/recordings/NNN.rrd")
    return lines


def sweep(
    out: Path,
    options: SweepOptions,
    *,
    html: bool = True,
    progress: Callable[[int, int, str], None] | None = None,
    campaign: Campaign | None = None,
    aliases: Mapping[str, str] | None = None,
) -> list[str]:
    """``pipeline sweep``: :func:`pipeline.sim.sweep.run_sweep` of ``options`` (``progress``,
    ``campaign`` and ``aliases`` passed on), then the page of success-rate heatmaps beside
    ``sweep.json`` when ``html``; return the lines to print."""
    result = run_sweep(out, options, progress=progress, campaign=campaign, aliases=aliases)
    lines = list(result.lines)
    if html:
        lines.append(f"wrote {write_sweep_html(result.doc, result.folder.page)}")
    return lines


def report(
    runs: list[Path],
    out: Path,
    options: ReportOptions,
    *,
    progress: Callable[[int, int, str], None] | None = None,
) -> list[str]:
    """``pipeline report``: :func:`pipeline.report.commands.run_report` of ``options`` with the
    simulation's hooks."""
    return run_report(runs, out, options, progress=progress, hooks=sim_hooks())


def keyframes(npz: Path, out_dir: Path, *, count: int = 4, width: int = 320, height: int = 240) -> list[str]:
    """``pipeline keyframes``: PNG keyframes of one trial and ``frames.json`` into ``out_dir``."""
    paths = write_keyframes(npz, out_dir, hooks=sim_hooks(), n=count, width=width, height=height)
    return [f"wrote {len(paths)} keyframes and {Path(out_dir) / 'frames.json'}"]
