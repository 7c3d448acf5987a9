"""Run folders: the ``run/1`` and ``trial/1`` contract, read and written in one place.

A run folder holds the trials of one avoidance mode (layout and fields: docs/architecture.md)::

    RUN_DIR/run.json              run/1: what made the folder (config, mode, seed, inputs); first
    RUN_DIR/trials/NNN.npz        one trial's arrays (TRIAL_ARRAYS, and extras) ...
    RUN_DIR/trials/NNN.json       ... and its trial/1 header, renamed into place after the .npz
    RUN_DIR/metrics.json          metrics/1: :func:`aggregate` of the trials, written last
    RUN_DIR/recordings/NNN.rrd    optional rerun recordings

A trial is *finished* once both of its files exist (:func:`pipeline.artifacts.save_npz` renames
the header last). Opening a folder again with :meth:`RunFolder.open` resumes it: finished trials
whose recorded parameters equal the new spec's are kept, the temporary files that a killed writer
left are removed, and a folder made by another campaign (config, mode, seed, inputs) is refused
with :class:`RunMismatchError`.

Everything that counts trials (the campaign's ``metrics.json``, the sweep's cells, the report's
figures) goes through :func:`aggregate` over :class:`TrialSummary` objects, so the numbers agree
by construction.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.artifacts import (
    dumps_json,
    load_json,
    load_npz,
    make_header,
    remove_stale_temps,
    save_json,
    save_npz,
)
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.config import to_dict
from pipeline.errors import DataError
from pipeline.stats import wilson_interval

__all__ = [
    "TRIAL_ARRAYS",
    "Aggregate",
    "ClearanceStats",
    "LinkStats",
    "RunFolder",
    "RunHeader",
    "RunMismatchError",
    "ThreatStats",
    "TrialSummary",
    "aggregate",
    "link_stats",
    "load_trial_arrays",
    "notable_trials",
    "run_metrics",
    "threat_stats",
    "threat_text",
    "trial_stem",
]

#: Arrays every trial ``.npz`` holds: name -> (ndim, width or None). ``t`` [s] (T,); ``q``,
#: ``qdot`` joint angles [rad] and speeds [rad/s] (T, 7); ``ee`` end-effector position [m];
#: ``box_position`` [m], ``box_orientation`` (w, x, y, z), ``box_position_est`` [m] the filtered
#: estimate; ``contact`` (T,) bool.
TRIAL_ARRAYS: dict[str, tuple[int, int | None]] = {
    "t": (1, None),
    "q": (2, 7),
    "qdot": (2, 7),
    "ee": (2, 3),
    "box_position": (2, 3),
    "box_orientation": (2, 4),
    "box_position_est": (2, 3),
    "contact": (1, None),
}

_TRIAL_NAME = re.compile(r"^\d{3,}$")


class RunMismatchError(DataError):
    """The folder holds a run of another campaign (config, mode, seed, inputs or trial spec)."""


def trial_stem(index: int) -> str:
    """``NNN``: the zero-padded trial index (more digits from 1000 on)."""
    return f"{index:03d}"


def _plain(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (tuples as lists, numpy scalars as numbers)."""
    return json.loads(dumps_json(obj))


# --------------------------------------------------------------------------- trial/1


def load_trial_arrays(npz_path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Arrays of ``trials/NNN.npz`` with names, ranks, widths, lengths and finiteness checked."""
    arrays, _ = load_npz(npz_path, "trial", {k: v[0] for k, v in TRIAL_ARRAYS.items()})
    T = arrays["t"].shape[0]
    if T < 2:
        raise DataError(f"{npz_path}: a trial needs at least 2 samples, got {T}")
    for name, (_ndim, width) in TRIAL_ARRAYS.items():
        a = arrays[name]
        if a.shape[0] != T or (width is not None and a.shape[1] != width):
            want = f"({T}, {width})" if width else f"({T},)"
            raise DataError(f"{npz_path}: array {name!r} has shape {a.shape}, expected {want}")
    if np.any(np.diff(arrays["t"]) <= 0):
        raise DataError(f"{npz_path}: times 't' are not strictly increasing")
    for name, a in arrays.items():
        if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
            raise DataError(f"{npz_path}: array {name!r} contains NaN or inf")
    if np.any(np.linalg.norm(arrays["box_orientation"], axis=1) < 1e-9):
        raise DataError(f"{npz_path}: box_orientation holds a zero quaternion")
    return arrays


def _number(info: Mapping[str, Any], key: str, where: str, *, required: bool) -> float | None:
    v = info.get(key)
    if v is None:
        if required:
            raise DataError(f"{where}: missing field {key!r}")
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise DataError(f"{where}: field {key!r} must be a finite number, got {v!r}")
    return float(v)


def _control_time_us(info: Mapping[str, Any]) -> float | None:
    """The trial's mean control tick time [µs], under any of the names a trial may record it."""
    for key in ("control_time_mean_us", "control_time_us", "control_tick_us", "tick_us"):
        v = info.get(key)
        if isinstance(v, dict):
            v = v.get("mean")
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            return float(v)
    timing = info.get("timing")
    if isinstance(timing, dict):
        return _control_time_us(timing)
    return None


def _links(info: Mapping[str, Any], where: str) -> tuple[dict[str, float] | None, str | None]:
    """``link_clearance`` (name -> finite m) and ``closest_link`` of a trial, checked; a trial that
    records the clearances but no closest link gets the link of least clearance."""
    raw = info.get("link_clearance")
    if raw is None:
        links = None
    else:
        ok = isinstance(raw, dict) and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in raw.values()
        )
        if not ok:
            raise DataError(
                f"{where}: field 'link_clearance' must map link names to finite clearances in m, got {raw!r}"
            )
        links = {str(k): float(v) for k, v in raw.items()}
    closest = info.get("closest_link")
    if closest is not None and not isinstance(closest, str):
        raise DataError(f"{where}: field 'closest_link' must be a link name or null, got {closest!r}")
    if closest is None and links:
        closest = min(links, key=links.__getitem__)
    if closest is not None and links is not None and closest not in links:
        raise DataError(f"{where}: field 'closest_link' names {closest!r}, which 'link_clearance' lacks")
    return links, closest


@dataclass(frozen=True)
class TrialSummary:
    """The typed view of one ``trial/1`` JSON (the header beside ``trials/NNN.npz``).

    ``min_clearance`` [m] smallest distance between the robot and the box (negative: penetration);
    ``max_ee_deviation`` [m] largest distance of the end effector from its target;
    ``time_saturated`` [s] time the joint-speed limits were active; ``duration`` [s];
    ``contact_bodies`` robot bodies that touched the box or the table; ``params`` the trial's spec;
    ``info`` the whole JSON object (extra fields kept); ``json_path`` where it was read from.
    Reach-task trials (:mod:`pipeline.sim.reach`) also record ``start`` (3,) [m] the flange's start,
    ``reached`` (the flange within the tolerance of the target at the end) and ``time_to_reach``
    [s] (when it last entered that ball; None when it did not); hold trials leave them None.
    Whole-arm trials also record ``link_clearance`` (link name -> the link's signed minimum
    clearance to the obstacles over the trial [m], negative: penetration) and ``closest_link``
    (the link of least clearance); trials written before them leave them None.
    """

    index: int
    avoidance: str
    success: bool
    min_clearance: float
    max_ee_deviation: float | None = None
    time_saturated: float | None = None
    duration: float | None = None
    contact_bodies: tuple[str, ...] = ()
    params: Mapping[str, Any] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict, repr=False)
    json_path: Path | None = None
    start: tuple[float, ...] | None = None
    reached: bool | None = None
    time_to_reach: float | None = None
    link_clearance: Mapping[str, float] | None = None
    closest_link: str | None = None

    @classmethod
    def from_json(
        cls, info: Mapping[str, Any], where: str = "trial", json_path: Path | None = None
    ) -> TrialSummary:
        """Check the ``trial/1`` fields of ``info``; :class:`DataError` naming ``where`` and the field."""
        idx = info.get("index")
        if isinstance(idx, bool) or not isinstance(idx, int) or idx < 0:
            raise DataError(f"{where}: field 'index' must be a non-negative integer, got {idx!r}")
        if not isinstance(info.get("success"), bool):
            raise DataError(f"{where}: field 'success' must be true or false, got {info.get('success')!r}")
        if not isinstance(info.get("avoidance"), str):
            raise DataError(f"{where}: field 'avoidance' must be a string, got {info.get('avoidance')!r}")
        clearance = _number(info, "min_clearance", where, required=True)
        assert clearance is not None
        optional = {
            k: _number(info, k, where, required=False)
            for k in ("time_saturated", "max_ee_deviation", "duration")
        }
        params = info.get("params", {})
        if not isinstance(params, dict):
            raise DataError(f"{where}: field 'params' must be an object")
        bodies = info.get("contact_bodies", [])
        if not isinstance(bodies, list) or not all(isinstance(b, str) for b in bodies):
            raise DataError(f"{where}: field 'contact_bodies' must be a list of names")
        reached = info.get("reached")
        if reached is not None and not isinstance(reached, bool):
            raise DataError(f"{where}: field 'reached' must be true, false or null, got {reached!r}")
        start = info.get("start")
        if start is not None:
            ok = isinstance(start, list) and len(start) == 3
            if not ok or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in start):
                raise DataError(f"{where}: field 'start' must be [x, y, z] in m, got {start!r}")
            start = tuple(float(v) for v in start)
        links, closest = _links(info, where)
        return cls(
            link_clearance=links,
            closest_link=closest,
            start=start,
            reached=reached,
            time_to_reach=_number(info, "time_to_reach", where, required=False),
            index=idx,
            avoidance=info["avoidance"],
            success=info["success"],
            min_clearance=clearance,
            contact_bodies=tuple(bodies),
            params=params,
            info=info,
            json_path=json_path,
            **optional,
        )

    @classmethod
    def load(cls, json_path: str | os.PathLike[str]) -> TrialSummary:
        """Read and check ``trials/NNN.json``."""
        p = Path(json_path)
        return cls.from_json(load_json(p, "trial"), str(p), p)

    @property
    def npz_path(self) -> Path:
        """``trials/NNN.npz`` beside the JSON this summary was read from."""
        if self.json_path is None:
            raise DataError(f"trial {self.index}: not read from a run folder, no arrays to load")
        return self.json_path.with_suffix(".npz")

    def arrays(self) -> dict[str, np.ndarray]:
        """Load and check the trial's arrays (:data:`TRIAL_ARRAYS`; extras kept)."""
        return load_trial_arrays(self.npz_path)

    @property
    def control_time_us(self) -> float | None:
        """Mean control tick time [µs] when the trial recorded one."""
        return _control_time_us(self.info)


# --------------------------------------------------------------------------- aggregation


@dataclass(frozen=True)
class ClearanceStats:
    """min / median / mean of the trials' ``min_clearance`` [m]; None without trials. ``std``: the
    sample standard deviation (n - 1 in the denominator), None below 2 trials."""

    min: float | None
    median: float | None
    mean: float | None
    std: float | None = None

    def to_json(self) -> dict[str, float | None]:
        return {"min": self.min, "median": self.median, "mean": self.mean, "std": self.std}


@dataclass(frozen=True)
class LinkStats:
    """Per-link figures of the trials that record ``link_clearance`` (whole-arm trials).

    ``trials``: how many trials record it; ``names``: the links in the order the trials list
    them; ``min`` / ``median``: per link, the least and the median over those trials of the link's
    minimum clearance in a trial [m] (negative: penetration); ``closest``: per link, the number of
    trials in which it was the closest link (``closest_link``; 0 for the others).
    """

    trials: int
    names: tuple[str, ...]
    min: dict[str, float]
    median: dict[str, float]
    closest: dict[str, int]

    def to_json(self) -> dict[str, dict[str, float | int]]:
        """``{link: {"min": m, "median": m, "closest": count}}``, links in order."""
        return {
            n: {"min": self.min[n], "median": self.median[n], "closest": self.closest[n]} for n in self.names
        }


def link_stats(trials: Sequence[TrialSummary]) -> LinkStats | None:
    """The :class:`LinkStats` of the ``trials`` that record per-link clearances; None when none does."""
    rec = [t for t in trials if t.link_clearance]
    if not rec:
        return None
    names = tuple(dict.fromkeys(n for t in rec for n in (t.link_clearance or {})))
    per = {
        n: np.array([t.link_clearance[n] for t in rec if t.link_clearance and n in t.link_clearance])
        for n in names
    }
    closest = {n: sum(1 for t in rec if t.closest_link == n) for n in names}
    return LinkStats(
        trials=len(rec),
        names=names,
        min={n: float(v.min()) for n, v in per.items()},
        median={n: float(np.median(v)) for n, v in per.items()},
        closest=closest,
    )


@dataclass(frozen=True)
class ThreatStats:
    """How many trials threatened the arm (``trial/1`` ``threatened``: the object's true path
    against the arm's nominal motion, :mod:`pipeline.sim.threat`) and what the mode made of them.

    ``trials``: trials that record the flag; ``threatened`` of them; ``ci95`` the Wilson interval
    of the threat rate; ``successes`` the successes among the threatened (the dodges);
    ``feasible`` the threatened trials whose physical-limit margin (``threat.margin`` [s]) is
    ≥ 0 and ``feasible_successes`` the dodges among them; ``margins`` (margin [s], success) of
    every threatened trial that records one (the report's success-vs-margin curve)."""

    trials: int
    threatened: int
    ci95: tuple[float, float]
    successes: int
    feasible: int
    feasible_successes: int
    margins: tuple[tuple[float, bool], ...] = ()

    @property
    def rate(self) -> float | None:
        return self.threatened / self.trials if self.trials else None

    def to_json(self) -> dict[str, Any]:
        return {
            "count": self.threatened,
            "trials": self.trials,
            "fraction": self.rate,
            "ci95": list(self.ci95),
            "successes": self.successes,
            "feasible": self.feasible,
            "feasible_successes": self.feasible_successes,
        }


def threat_stats(trials: Sequence[TrialSummary]) -> ThreatStats | None:
    """The :class:`ThreatStats` of ``trials`` (None when none records ``threatened``)."""
    rec = [t for t in trials if isinstance(t.info.get("threatened"), bool)]
    if not rec:
        return None
    thr = [t for t in rec if t.info["threatened"]]
    margins = []
    for t in thr:
        m = (t.info.get("threat") or {}).get("margin")
        if isinstance(m, int | float) and not isinstance(m, bool) and math.isfinite(m):
            margins.append((float(m), bool(t.success)))
    feas = [ok for m, ok in margins if m >= 0.0]
    return ThreatStats(
        trials=len(rec),
        threatened=len(thr),
        ci95=wilson_interval(len(thr), len(rec)),
        successes=sum(1 for t in thr if t.success),
        feasible=len(feas),
        feasible_successes=sum(feas),
        margins=tuple(margins),
    )


@dataclass(frozen=True)
class Aggregate:
    """The figures of a set of trials of one mode (what ``metrics/1`` and the report show).

    ``success_ci95``: Wilson 95 % interval of the success rate; ``time_saturated_*`` [s] (a trial
    that does not record it counts 0); ``max_ee_deviation_mean`` [m] over the trials that record
    it (None when none does); ``contact_bodies``: body -> number of trials it touched;
    ``contacts``: trials with any contact; ``control_time_us``: mean / max of the trials' mean
    control tick [µs], None when no trial records it; ``reached``: trials whose flange was at the
    target at the end and ``time_to_reach_mean`` [s] over them (reach task; None for hold trials);
    ``links``: per-link clearances and closest-link counts (:class:`LinkStats`; None when no trial
    records them).
    """

    avoidance: str
    trials: int
    successes: int
    success_ci95: tuple[float, float]
    min_clearance: ClearanceStats
    time_saturated_mean: float
    time_saturated_max: float
    max_ee_deviation_mean: float | None
    contact_bodies: dict[str, int]
    contacts: int
    failed_trials: tuple[int, ...]
    control_time_us: dict[str, float] | None = None
    reached: int | None = None
    time_to_reach_mean: float | None = None
    links: LinkStats | None = None
    threat: ThreatStats | None = None

    @property
    def failures(self) -> int:
        return self.trials - self.successes

    @property
    def success_rate(self) -> float | None:
        """successes / trials; None without trials."""
        return self.successes / self.trials if self.trials else None


def threat_text(metrics: Mapping[str, Any]) -> str:
    """``threatened k/n (r %), dodged j/k (feasible a/b)`` of a mode's ``metrics/1`` entry (its
    ``threatened`` block); empty when the trials do not record it. The one wording of the threat
    rate for the command line and the report."""
    th = metrics.get("threatened")
    if not isinstance(th, Mapping):
        return ""
    return (
        f"threatened {th['count']}/{th['trials']} ({100 * (th['fraction'] or 0.0):.0f} %), "
        f"dodged {th['successes']}/{th['count']} (feasible {th['feasible_successes']}/{th['feasible']})"
    )


def aggregate(trials: Sequence[TrialSummary], avoidance: str | None = None) -> Aggregate:
    """The :class:`Aggregate` of ``trials`` (in the given order; ``avoidance`` defaults to theirs)."""
    n = len(trials)
    k = sum(1 for t in trials if t.success)
    lo, hi = wilson_interval(k, n)
    clear = np.array([t.min_clearance for t in trials], float)
    sat = [float(t.time_saturated or 0.0) for t in trials]
    dev = [t.max_ee_deviation for t in trials if t.max_ee_deviation is not None]
    bodies: dict[str, int] = {}
    for t in trials:
        for b in t.contact_bodies:
            bodies[b] = bodies.get(b, 0) + 1
    ctrl = [c for c in (t.control_time_us for t in trials) if c is not None]
    mode = (
        avoidance
        if avoidance is not None
        else (trials[0].avoidance if trials else AvoidanceMode.DYNAMIC.label)
    )
    reach = [t for t in trials if t.reached is not None]
    ttr = [t.time_to_reach for t in reach if t.reached and t.time_to_reach is not None]
    return Aggregate(
        links=link_stats(trials),
        reached=sum(1 for t in reach if t.reached) if reach else None,
        time_to_reach_mean=float(np.mean(ttr)) if ttr else None,
        avoidance=mode,
        trials=n,
        successes=k,
        success_ci95=(lo, hi),
        min_clearance=ClearanceStats(
            float(clear.min()) if n else None,
            float(np.median(clear)) if n else None,
            float(clear.mean()) if n else None,
            float(clear.std(ddof=1)) if n >= 2 else None,
        ),
        time_saturated_mean=float(np.mean(sat)) if n else 0.0,
        time_saturated_max=float(np.max(sat)) if n else 0.0,
        max_ee_deviation_mean=float(np.mean(dev)) if dev else None,
        contact_bodies=bodies,
        contacts=sum(1 for t in trials if t.contact_bodies),
        failed_trials=tuple(t.index for t in trials if not t.success),
        control_time_us={"mean": float(np.mean(ctrl)), "max": float(np.max(ctrl))} if ctrl else None,
        threat=threat_stats(trials),
    )


def notable_trials(trials: Sequence[TrialSummary], n: int) -> list[TrialSummary]:
    """The ``n`` trials of one mode most worth looking at, by index: failures first (lowest
    clearance first, at least half of ``n`` when there are that many), then the dodges with the
    smallest clearance, then more failures. What the report's trial viewer shows and what
    ``pipeline simulate`` records by default."""
    if n <= 0:
        return []
    fails = sorted((t for t in trials if not t.success), key=lambda t: t.min_clearance)
    oks = sorted((t for t in trials if t.success), key=lambda t: t.min_clearance)
    half = max(1, n // 2)
    picked = fails[:half] + oks[: n - min(len(fails), half)]
    picked += [t for t in fails if t not in picked][: n - len(picked)]
    return sorted(picked[:n], key=lambda t: t.index)


def run_metrics(agg: Aggregate, config: Mapping[str, Any]) -> dict[str, Any]:
    """The run folder's ``metrics.json`` (``metrics/1``) of ``agg`` under ``config`` (plain data)."""
    lo, hi = agg.success_ci95
    extra: dict[str, Any] = {}
    if agg.reached is not None:
        extra = {"reached": agg.reached, "time_to_reach_mean": agg.time_to_reach_mean}
    if agg.links is not None:
        extra["links"] = agg.links.to_json()
    if agg.threat is not None:
        extra["threatened"] = agg.threat.to_json()
    return make_header(
        "metrics",
        params={},
        avoidance=agg.avoidance,
        trials=agg.trials,
        successes=agg.successes,
        success_rate=agg.success_rate or 0.0,
        success_ci95=[lo, hi],
        min_clearance=agg.min_clearance.to_json(),
        time_saturated_mean=agg.time_saturated_mean,
        max_ee_deviation_mean=agg.max_ee_deviation_mean if agg.max_ee_deviation_mean is not None else 0.0,
        contact_bodies=agg.contact_bodies,
        failed_trials=list(agg.failed_trials),
        config=dict(config),
        **extra,
    )


# --------------------------------------------------------------------------- run/1


@dataclass(frozen=True)
class RunHeader:
    """What made a run folder (``run.json``, schema ``run/1``).

    ``config``: the full config as plain data; ``inputs``: names of the input files (``model``,
    ``shape``, ``robot``) as the run was given them; ``params``: further creation parameters
    (preset, oracle, the sweep cell). A folder is resumed only by a header with the same config,
    avoidance mode, seed and inputs; ``trials`` may differ (a longer run extends it).

    ``scene``: the run's resolved scene (what the report draws: docs/architecture.md, ``run/1``),
    written as ``run.json``'s ``scene``; derived from the config and the inputs, so never compared
    on resume (a folder written before it gains it). A ``"scene"`` key of ``params`` is taken as
    the scene (:func:`pipeline.sim.campaign.run_campaign` passes its ``run_info`` as the params).
    """

    avoidance: str
    seed: int | None
    trials: int
    config: Mapping[str, Any]
    inputs: Mapping[str, str] = field(default_factory=dict)
    params: Mapping[str, Any] = field(default_factory=dict)
    scene: Mapping[str, Any] | None = None
    #: the config class's defaults as plain data (not written): on resume, a key that the old
    #: ``run.json``'s config lacks (a setting added since) counts as its default
    config_defaults: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if "scene" in self.params:
            params = dict(self.params)
            scene = params.pop("scene")
            object.__setattr__(self, "params", params)
            if self.scene is None:
                object.__setattr__(self, "scene", scene)

    def to_json(self) -> dict[str, Any]:
        config = _plain(dict(self.config))
        return make_header(
            "run",
            params={"config": config, **self.params},
            inputs=list(self.inputs.values()),
            avoidance=self.avoidance,
            trials=self.trials,
            seed=self.seed,
            **self.inputs,
            input_digests=self.digests(),
            config=config,
            **({"scene": _plain(dict(self.scene))} if self.scene is not None else {}),
        )

    def digests(self) -> dict[str, str]:
        """SHA-256 of every input that is a file (``model``, ``shape``, a robot MJCF): a refitted
        model under the same name is another campaign."""
        return {k: d for k, v in self.inputs.items() if (d := _digest(v)) is not None}

    def differences(self, old: Mapping[str, Any]) -> list[str]:
        """What an existing ``run.json`` ``old`` says otherwise (inputs it lacks are not compared)."""
        out = []
        old_config = old.get("config")
        if self.config_defaults is not None and isinstance(old_config, Mapping):
            old_config = _with_defaults(old_config, _plain(dict(self.config_defaults)))
        if old_config != _plain(dict(self.config)):
            out.append("config")
        if old.get("avoidance") != self.avoidance:
            out.append("avoidance mode")
        if old.get("seed") != self.seed:
            out.append("seed")
        out += [k for k, v in self.inputs.items() if k in old and not _same_input(old[k], v)]
        old_digests = old.get("input_digests") or {}  # run folders written before digests: not compared
        out += [
            f"{k} file content"
            for k, d in self.digests().items()
            if k not in out and k in old_digests and old_digests[k] != d
        ]
        return out


def config_defaults(config: Any) -> dict[str, Any] | None:
    """The defaults of ``config``'s class as plain data (:attr:`RunHeader.config_defaults`); None
    when the class has none (a required field)."""
    try:
        return dict(to_dict(type(config)()))
    except TypeError:
        return None


def _with_defaults(old: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """``old`` with every key of ``defaults`` it lacks added (tables merged recursively); keys
    only ``old`` has stay (a setting since removed is a difference)."""
    out = dict(old)
    for k, d in defaults.items():
        if k not in out:
            out[k] = d
        elif isinstance(out[k], Mapping) and isinstance(d, Mapping):
            out[k] = _with_defaults(out[k], d)
    return out


def _digest(name: str) -> str | None:
    """SHA-256 hex digest of the file ``name``, None when it is not a file (e.g. ``builtin:lwr4``)."""
    path = Path(name)
    if not path.is_file():
        return None
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _same_input(a: Any, b: str) -> bool:
    """Two input names are the same input: equal, or paths of the same existing file."""
    if a == b:
        return True
    if not isinstance(a, str) or not Path(a).is_file() or not Path(b).is_file():
        return False
    return Path(a).resolve() == Path(b).resolve()


# --------------------------------------------------------------------------- the folder


class RunFolder:
    """One run folder: its paths, its header, its finished trials, resume."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.run_json = self.path / "run.json"
        self.metrics_json = self.path / "metrics.json"
        self.trials_dir = self.path / "trials"
        self.recordings_dir = self.path / "recordings"

    @classmethod
    def of_trial(cls, trial_path: str | os.PathLike[str]) -> RunFolder:
        """The run folder that holds ``RUN_DIR/trials/NNN.npz`` (or ``.json``)."""
        return cls(Path(trial_path).parent.parent)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    # ---- paths
    def trial_npz(self, index: int) -> Path:
        return self.trials_dir / f"{trial_stem(index)}.npz"

    def trial_json(self, index: int) -> Path:
        return self.trials_dir / f"{trial_stem(index)}.json"

    def recording(self, index: int) -> Path:
        return self.recordings_dir / f"{trial_stem(index)}.rrd"

    # ---- header and resume
    def read_header(self) -> dict[str, Any]:
        """``run.json`` (schema checked), or ``{}`` when the folder has none."""
        return load_json(self.run_json, "run") if self.run_json.is_file() else {}

    def open(self, header: RunHeader) -> list[Path]:
        """Start or resume the run described by ``header``.

        Refuses (:class:`RunMismatchError`) a folder whose ``run.json`` records another config,
        mode, seed or input; removes the temporary files a killed writer left; writes
        ``run.json`` when it is new or its content changed. Returns the removed temporary files.
        """
        if self.path.exists() and not self.path.is_dir():
            raise DataError(f"{self.path}: exists and is not a folder")
        old = self.read_header()
        if old:
            diff = header.differences(old)
            if diff:
                raise RunMismatchError(
                    f"{self.run_json}: made with another config, mode, seed or inputs than this run "
                    f"(differs: {', '.join(diff)}); use a new output folder, or delete this one, to change them"
                )
        removed = self.sweep_stale_temps()
        new = header.to_json()
        if not old or {k: v for k, v in old.items() if k != "created"} != {
            k: v for k, v in _plain(new).items() if k != "created"
        }:
            save_json(self.run_json, new)
        return removed

    def sweep_stale_temps(self) -> list[Path]:
        """Delete the temporary files (``.002.npz.<random>.tmp.npz``, ``.002.json.<random>.tmp``,
        ``.002.rrd.<random>.tmp.rrd``, ...) that a writer killed mid-write left in this folder."""
        return [p for d in (self.path, self.trials_dir, self.recordings_dir) for p in remove_stale_temps(d)]

    def is_finished(self, index: int) -> bool:
        """Both files of trial ``index`` exist."""
        return self.trial_json(index).is_file() and self.trial_npz(index).is_file()

    def resume(self, index: int, params: Mapping[str, Any]) -> TrialSummary | None:
        """The finished trial ``index`` when its recorded ``params`` equal ``params``; None when it is
        not finished; :class:`RunMismatchError` when it was made for another spec."""
        if not self.is_finished(index):
            return None
        summary = TrialSummary.load(self.trial_json(index))
        if _plain(dict(summary.params)) != _plain(dict(params)):
            raise RunMismatchError(
                f"{self.trial_json(index)}: this run folder holds a trial of another campaign "
                "(different seed, config or mode); use a new output folder"
            )
        return summary

    # ---- trials
    def write_trial(self, summary: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Path:
        """Write ``trials/NNN.npz`` and ``trials/NNN.json`` (``trial/1``: ``summary``'s fields, its
        ``params`` as the header's params) atomically; return the npz path."""
        s = dict(summary)
        header = make_header("trial", params=s.pop("params"), inputs=[], **s)
        return save_npz(self.trial_npz(int(s["index"])), arrays, header)

    def summaries(self, indices: Iterable[int]) -> list[TrialSummary]:
        """The summaries of trials ``indices`` (each must be finished), in that order."""
        return [TrialSummary.load(self.trial_json(i)) for i in indices]

    def trials(self) -> list[TrialSummary]:
        """Every trial of the folder with a ``trials/NNN.json``, by index; its ``.npz`` must exist."""
        files = sorted(
            (p for p in self.trials_dir.glob("*.json") if _TRIAL_NAME.match(p.stem)),
            key=lambda p: int(p.stem),
        )
        out = []
        for p in files:
            s = TrialSummary.load(p)
            if int(p.stem) != s.index:
                raise DataError(f"{p}: file name says trial {int(p.stem)}, 'index' says {s.index}")
            if not p.with_suffix(".npz").is_file():
                raise DataError(f"{p.with_suffix('.npz')}: missing (its header {p.name} exists)")
            out.append(s)
        return out

    def write_metrics(self, agg: Aggregate, config: Mapping[str, Any]) -> dict[str, Any]:
        """Write ``metrics.json`` (:func:`run_metrics`); return it."""
        metrics = run_metrics(agg, config)
        save_json(self.metrics_json, metrics)
        return metrics
