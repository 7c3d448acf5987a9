"""Stand-in trial runner for the backend and sweep tests.

A deterministic pure function of ``(spec, context)`` with the shapes of the real one (a
frozen spec with index/seed/avoidance and scenario parameters, a frozen context holding a
config dataclass, arrays in the result, a trials/NNN.npz + NNN.json writer) but costing
microseconds, plus switches to make a trial raise or kill its own worker process.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.artifacts import make_header, save_npz
from pipeline.sim.sweep import Campaign


@dataclass(frozen=True)
class ToyScenario:
    box_speed: tuple[float, float] = (0.6, 1.5)
    box_spin_deg: tuple[float, float] = (40.0, 120.0)
    duration: float = 1.0


@dataclass(frozen=True)
class ToyAvoidance:
    safety_factor: float = 1.0
    reactivity: float = 2.0


@dataclass(frozen=True)
class ToyConfig:
    scenario: ToyScenario = field(default_factory=ToyScenario)
    avoidance: ToyAvoidance = field(default_factory=ToyAvoidance)


@dataclass(frozen=True)
class ToySpec:
    index: int
    seed: int
    avoidance: str
    box_speed: float
    box_spin_deg: float
    duration: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ToyContext:
    config: ToyConfig
    #: while this file exists, trials whose index is in ``kill`` SIGKILL their own worker
    marker: str | None = None
    kill: tuple[int, ...] = ()
    #: the killing trial deletes the marker first (its retry then succeeds)
    kill_once: bool = False
    #: only trials of this avoidance mode kill (None: every mode)
    kill_mode: str | None = None
    #: trials whose index is in ``fail`` raise ValueError
    fail: tuple[int, ...] = ()
    #: a file to append "avoidance index" lines to, one per trial run (counts the work done)
    log: str | None = None
    sleep: float = 0.0


@dataclass(frozen=True)
class ToyResult:
    index: int
    avoidance: str
    params: dict[str, Any]
    success: bool
    min_clearance: float
    ee: np.ndarray
    pid: int

    def same_as(self, other: ToyResult) -> bool:
        return (
            (self.index, self.avoidance, self.params, self.success, self.min_clearance)
            == (other.index, other.avoidance, other.params, other.success, other.min_clearance)
        ) and np.array_equal(self.ee, other.ee)


def sample_trials(config: ToyConfig, n: int, seed: int, avoidance: str) -> list[ToySpec]:
    rng = np.random.default_rng(seed)
    s = config.scenario
    speed = rng.uniform(s.box_speed[0], s.box_speed[1], n)
    spin = rng.uniform(s.box_spin_deg[0], s.box_spin_deg[1], n)
    seeds = rng.integers(0, 2**31 - 1, n)
    return [
        ToySpec(i, int(seeds[i]), avoidance, float(speed[i]), float(spin[i]), s.duration) for i in range(n)
    ]


def toy_trial(spec: ToySpec, context: ToyContext) -> ToyResult:
    """Success when the box is slow enough for the safety factor; a little seeded noise."""
    if context.log:
        with open(context.log, "a") as fh:
            fh.write(f"{spec.avoidance} {spec.index}\n")
    killer = spec.index in context.kill and context.kill_mode in (None, spec.avoidance)
    if killer and context.marker and os.path.exists(context.marker):
        if context.kill_once:
            os.unlink(context.marker)
        os.kill(os.getpid(), signal.SIGKILL)
    if spec.index in context.fail:
        raise ValueError(f"stand-in failure in trial {spec.index}")
    if context.sleep:
        time.sleep(context.sleep)
    rng = np.random.default_rng(spec.seed)
    ee = rng.normal(size=(50, 3)).cumsum(axis=0) * 1e-3
    gain = {"dynamic": 1.0, "quasi-static": 0.6, "cbf": 0.9, "none": 0.0}[spec.avoidance]
    eta = context.config.avoidance.safety_factor
    margin = gain * eta * 2.2 - spec.box_speed - spec.box_spin_deg / 240.0 + rng.normal(0.0, 0.15)
    return ToyResult(
        index=spec.index,
        avoidance=spec.avoidance,
        params=spec.to_dict(),
        success=bool(margin > 0),
        min_clearance=float(margin / 10.0),
        ee=ee,
        pid=os.getpid(),
    )


def write_trial(run_dir: Path, result: ToyResult) -> None:
    header = make_header(
        "trial",
        index=result.index,
        avoidance=result.avoidance,
        success=result.success,
        min_clearance=result.min_clearance,
    )
    header["params"] = result.params
    save_npz(Path(run_dir) / "trials" / f"{result.index:03d}.npz", {"ee": result.ee}, header)


def make_context(config: ToyConfig, **kw: Any) -> ToyContext:
    return ToyContext(config=config, **kw)


def read_trials(run_dir: Path) -> dict[int, dict[str, Any]]:
    out = {}
    for p in sorted((Path(run_dir) / "trials").glob("*.json")):
        d = json.loads(p.read_text())
        out[d["index"]] = d
    return out


def log_lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


# --------------------------------------------------------------------------- sweeps of stand-in trials

TOY_ALIASES = {
    "box_speed": "scenario.box_speed",
    "box_spin_deg": "scenario.box_spin_deg",
    "safety_factor": "avoidance.safety_factor",
}


def toy_campaign(only: tuple[float, float] | None = None, **context_kw: Any) -> Campaign:
    """The stand-in runner; ``context_kw`` (kill, fail, ...) only in the cell at ``only``
    (box speed, safety factor)."""

    def context(cfg: ToyConfig) -> ToyContext:
        at = (cfg.scenario.box_speed[0], cfg.avoidance.safety_factor)
        hit = only is None or (cfg.scenario.box_speed[1] == at[0] and at == only)
        kw = context_kw if hit else {k: v for k, v in context_kw.items() if k not in ("kill", "fail")}
        return make_context(cfg, **kw)

    return Campaign(
        load_config=lambda path: ToyConfig(),
        sample_trials=sample_trials,
        make_context=context,
        run_trial=toy_trial,
        write_trial=write_trial,
    )


def toy_sweep(
    out: Path, grid: tuple[str, ...] = ("box_speed=0.6:2.0:3", "safety_factor=1,1.5"), **kw: Any
) -> list[str]:
    from pipeline.avoidance.modes import AvoidanceMode
    from pipeline.compose import sweep  # the command: the sweep, then its page
    from pipeline.sim.sweep import SweepOptions

    campaign = kw.pop("campaign", None) or toy_campaign()
    args: dict[str, Any] = {"trials_per_cell": 6, "modes": ("dynamic", "none"), "seed": 4, "workers": 1, **kw}
    args["modes"] = tuple(AvoidanceMode.parse(m) for m in args["modes"])
    return sweep(out, SweepOptions(grid=tuple(grid), **args), campaign=campaign, aliases=TOY_ALIASES)


def trial_files(out: Path) -> dict[str, tuple[dict[str, Any], np.ndarray]]:
    """Every trial of a sweep folder: its JSON essentials and its ``ee`` array, by path."""
    got = {}
    for p in sorted(out.glob("cells/*/*/trials/*.json")):
        d = json.loads(p.read_text())
        with np.load(p.with_suffix(".npz"), allow_pickle=False) as z:
            ee = z["ee"]
        got[str(p.relative_to(out))] = ({k: d[k] for k in ("index", "avoidance", "success", "params")}, ee)
    return got
