"""``pipeline bench campaign [--trials N]``: wall time of a dodge campaign, start-up included.

Default (20 trials; 4 with ``--quick``): runs ``pipeline simulate -o TMP --trials 20 --no-record``
(dynamic mode, embedded defaults, all local cores) as a fresh subprocess, as a user would, and
times it from process start to exit (interpreter, imports, numba cache load, scene build, pool
start, the closed-loop trials, files). In the same run, the reference: the same number of bare
``mj_step`` calls of the same model in this process (the physics the campaign cannot avoid), and
the ratio. Goal: <= 6 s on 2 cores.

Throughput variant (``--trials N`` with N >= 100, e.g. 200): the same campaign with the default
settings (recordings of the notable trials) and with ``--no-record``, and a 20-trial
``--no-record`` one; prints

- ``default / --no-record`` wall time (goal <= 1.2: recordings must not dominate a campaign);
- the steady-state time per trial and worker, ``(wall_N - wall_20) * workers / (N - 20)`` (start-up
  cancels out), against the bare ``mj_step`` physics of one trial (goal <= 2.5).

Every figure comes with the load average at the time (a shared machine swings the wall times).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco

from pipeline.artifacts import load_json, make_header, save_json
from pipeline.errors import ConfigError, DataError
from pipeline.runs import RunFolder
from pipeline.sim.commands import load_inputs
from pipeline.sim.config import DodgeConfig
from pipeline.sim.trial import prepare

GOAL_S = 6.0
#: Goals of the throughput variant: default settings over ``--no-record``; steady-state time
#: per trial and worker over bare ``mj_step`` physics.
GOAL_RECORD_RATIO = 1.2
GOAL_BARE_RATIO = 2.5  # issue 19: the interface cheap enough to be the only path
#: Trials of the short campaign whose wall time the throughput variant subtracts.
SHORT = 20


def _campaign(n: int, tmp: Path, workers: int | None, *, record: bool = False) -> tuple[float, Path]:
    out = tmp / "run"
    cmd = [sys.executable, "-m", "pipeline.cli", "simulate", "-o", str(out), "--trials", str(n)]
    if not record:
        cmd.append("--no-record")
    if workers:
        cmd += ["--workers", str(workers)]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise DataError(f"bench campaign: simulate failed: {res.stderr.strip().splitlines()[-1:]}")
    return wall, out


def _bare_physics(durations: list[float]) -> tuple[int, float]:
    """``(steps, seconds)``: the physics steps of trials of these ``durations`` [s] as bare
    ``mj_step`` calls of the campaign's model, on one core of this process."""
    cfg = DodgeConfig()
    steps = int(sum(round(d / cfg.physics.timestep) + 1 for d in durations))
    prep = prepare(load_inputs())
    m = prep.scene.model
    d = mujoco.MjData(m)
    d.qpos[prep.scene.qadr] = prep.q_home
    mujoco.mj_forward(m, d)
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d)
    return steps, time.perf_counter() - t0


def _load() -> str:
    return "load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def _trial_stats(run_dir: Path) -> tuple[list[float], int]:
    folder = RunFolder(run_dir)
    durations = [t.duration or 0.0 for t in folder.trials()]
    metrics = load_json(folder.metrics_json, "metrics")
    return durations, int(metrics["successes"])


def run(
    out: Path | None,
    quick: bool,
    shapes: str | None,
    progress: Callable[[int, int, str], None] | None,
    trials: int | None = None,
) -> list[str]:
    if trials is not None and trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {trials}")
    if trials is not None and trials >= 100:
        return _throughput(out, trials, progress)
    n = trials or (4 if quick else 20)
    workers = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        # warm the numba cache once (a fresh checkout compiles on its first run; that is not campaign cost)
        _campaign(1, tmp / "warm", 1)
        if progress:
            progress(0, 2, "campaign")
        load = _load()
        wall, run_dir = _campaign(n, tmp, None)
        durations, successes = _trial_stats(run_dir)
    steps, bare = _bare_physics(durations)
    if progress:
        progress(2, 2, "campaign")
    figs: dict[str, Any] = {
        "trials": n,
        "workers": workers,
        "wall_s": wall,
        "physics_steps": steps,
        "bare_mj_step_s": bare,
        "ratio_to_bare_mj_step": wall / bare,
        "successes": successes,
        "goal_s": GOAL_S,
    }
    lines = [
        f"{_heading(n, workers)} {wall:.2f} s; goal <= {GOAL_S:.0f} s ({load})",
        f"  the same {steps} physics steps as bare mj_step calls (one core): {bare:.2f} s -> campaign = {wall / bare:.1f} x bare physics",
    ]
    return _finish(out, {"quick": quick}, figs, lines)


def _throughput(out: Path | None, n: int, progress: Callable[[int, int, str], None] | None) -> list[str]:
    workers = os.cpu_count() or 1
    walls: dict[str, float] = {}
    loads: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        _campaign(1, tmp / "warm", 1)  # numba cache warm, as above
        plan = [("no_record", n, False), ("default", n, True), ("short", SHORT, False)]
        for i, (name, trials, record) in enumerate(plan):
            if progress:
                progress(i, len(plan), "campaign")
            loads[name] = _load()
            walls[name], run_dir = _campaign(trials, tmp / name, None, record=record)
            if name == "no_record":
                durations, successes = _trial_stats(run_dir)
        if progress:
            progress(len(plan), len(plan), "campaign")
    steps, bare = _bare_physics(durations)
    ratio_record = walls["default"] / walls["no_record"]
    per_trial = (walls["no_record"] - walls["short"]) * workers / (n - SHORT)
    bare_trial = bare / n
    figs: dict[str, Any] = {
        "trials": n,
        "workers": workers,
        "wall_default_s": walls["default"],
        "wall_no_record_s": walls["no_record"],
        f"wall_no_record_{SHORT}_s": walls["short"],
        "ratio_default_to_no_record": ratio_record,
        "steady_trial_s": per_trial,
        "bare_mj_step_trial_s": bare_trial,
        "ratio_trial_to_bare_mj_step": per_trial / bare_trial,
        "physics_steps": steps,
        "successes": successes,
        "goal_ratio_record": GOAL_RECORD_RATIO,
        "goal_ratio_bare": GOAL_BARE_RATIO,
    }
    lines = [
        _heading(n, workers),
        f"  default settings (recordings of the notable trials): {walls['default']:.2f} s ({loads['default']})",
        f"  --no-record:                                         {walls['no_record']:.2f} s ({loads['no_record']})",
        f"  -> default / --no-record = {ratio_record:.2f}; goal <= {GOAL_RECORD_RATIO}",
        f"  steady state: ({walls['no_record']:.2f} s - {walls['short']:.2f} s for {SHORT} trials) x {workers} workers "
        f"/ {n - SHORT} trials = {1000 * per_trial:.1f} ms per trial and worker",
        f"  bare mj_step physics of one trial (one core): {1000 * bare_trial:.1f} ms "
        f"-> {per_trial / bare_trial:.1f} x bare physics; goal <= {GOAL_BARE_RATIO:g}",
    ]
    return _finish(out, {"trials": n}, figs, lines)


def _heading(n: int, workers: int) -> str:
    return f"{n}-trial campaign (dynamic, {workers} workers), wall time incl. start-up:"


def _finish(out: Path | None, params: dict[str, Any], figs: dict[str, Any], lines: list[str]) -> list[str]:
    """Both variants' ending: the successes line and the load average added, the figures written
    as JSON to ``out`` (when given, with ``params``); returns the lines to print."""
    lines.append(f"  successes {figs['successes']}/{figs['trials']}")
    figs["loadavg_1min"] = os.getloadavg()[0]
    if out is not None:
        save_json(out, make_header("bench", params={"bench": "campaign", **params}, **figs))
        lines.append(f"wrote {out}")
    return lines
