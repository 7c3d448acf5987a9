"""Report metrics (``metrics/1``): reading run folders, aggregating trials, the regression gate.

A *run folder* (:mod:`pipeline.runs`; fields in docs/architecture.md) holds the trials of one
avoidance mode::

    RUN_DIR/trials/NNN.npz + NNN.json (trial/1), RUN_DIR/metrics.json (metrics/1), RUN_DIR/run.json

and a *multi-mode folder* holds one run folder per mode (``ROOT/<mode>/``) plus a
``ROOT/metrics.json`` with ``modes``. The report computes every figure from the trial files with
:func:`pipeline.runs.aggregate`, the same function that wrote the run's own ``metrics.json``, so
that what the page shows and what the gate checks are the same numbers.

The gate compares a report's metrics with ``reports/baseline.json`` (schema ``baseline/1``)::

    {"schema": "baseline/1",
     "profiles": [{"name": "e2e", "match": {"modes.dynamic.trials": 4},
                   "checks": [{"metric": "modes.dynamic.successes", "better": "higher",
                               "expected": 4, "abs_tol": 0}, ...]}]}

Each profile applies to the reports whose metrics equal all of its ``match`` entries (dotted
paths into ``metrics.json``). A check regresses when the metric is worse than ``expected`` by
more than its tolerance: ``abs_tol`` (same units), ``rel_tol`` (fraction of ``expected``) or
``factor`` (for timings: regressed above ``factor * expected``; below ``expected / factor`` for
higher-is-better figures). A metric the baseline names but the report lacks is a regression too,
unless the check says ``"optional": true``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from statistics import NormalDist
from typing import Any

from pipeline.artifacts import load_json, save_json
from pipeline.errors import ConfigError, DataError, SchemaError
from pipeline.runs import RunFolder, TrialSummary, aggregate
from pipeline.stats import fisher_critical, fisher_lower_p, welch_lower_bound, wilson_interval

BASELINE_SCHEMA = "baseline/1"


class RegressionError(DataError):
    """The gate found metrics worse than the baseline (the CLI exits 1 naming each one).

    ``details``: one line per regressed metric, which the CLI prints before its ``error:`` line.
    """

    def __init__(self, message: str, details: tuple[str, ...] | list[str] = ()) -> None:
        super().__init__(message)
        self.details = tuple(details)


# --------------------------------------------------------------------------- run folders


@dataclass(frozen=True)
class ModeRun:
    """The trials of one avoidance mode in one run folder, and its ``run.json`` (``run_info``)."""

    label: str
    mode: str
    path: Path
    trials: tuple[TrialSummary, ...]
    run_info: dict[str, Any] = field(default_factory=dict)

    @property
    def config(self) -> dict[str, Any]:
        cfg = self.run_info.get("config", {})
        return cfg if isinstance(cfg, dict) else {}


def load_mode_run(path: Path, label: str | None = None) -> ModeRun:
    """Read one run folder (``path/trials/NNN.json`` + ``.npz``)."""
    folder = RunFolder(path)
    trials = tuple(folder.trials())
    if not trials:
        raise DataError(f"{path}: no trials (expected {folder.trials_dir}/NNN.json and .npz)")
    modes = sorted({t.avoidance for t in trials})
    if len(modes) != 1:
        raise DataError(f"{path}: a run folder holds one avoidance mode, found {', '.join(modes)}")
    return ModeRun(
        label=label or modes[0], mode=modes[0], path=path, trials=trials, run_info=folder.read_header()
    )


def _mode_folders(p: Path) -> list[Path]:
    """The run folders of a multi-mode folder: those its metrics.json lists, else every subfolder
    with trials."""
    top = load_json(p / "metrics.json", "metrics") if (p / "metrics.json").is_file() else {}
    names = list(top.get("modes", {})) if isinstance(top.get("modes"), dict) else []
    subdirs = [p / n for n in names] or sorted(d for d in p.iterdir() if (d / "trials").is_dir())
    if not subdirs:
        raise DataError(f"{p}: neither a run folder (no trials/) nor a folder of run folders")
    for d in subdirs:
        if not (d / "trials").is_dir():
            raise DataError(f"{p}/metrics.json lists mode {d.name!r} but {d}/trials is missing")
    return subdirs


def _folder_tags(paths: list[Path]) -> list[str]:
    """A distinct short name per given folder: its name, else ``parent/name``, else numbered."""
    tags = [p.name or str(p) for p in paths]
    if len(set(tags)) < len(tags):
        tags = [f"{p.parent.name}/{p.name}" for p in paths]
    if len(set(tags)) < len(tags):
        tags = [f"{t} #{i + 1}" for i, t in enumerate(tags)]
    return tags


def discover_runs(paths: list[Path]) -> list[ModeRun]:
    """Every mode run in ``paths`` (run folders or multi-mode folders), labels made unique.

    When every mode occurs once, a run's label is its mode. Otherwise every mode of every given
    folder is labelled ``"MODE (FOLDER)"``, ``FOLDER`` the given folder's name (``parent/name``
    where two share a name), so that all the modes of one folder read alike.
    """
    if not paths:
        raise DataError("report: no run folders given")
    groups: list[list[ModeRun]] = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise DataError(f"{p}: no such run folder")
        if not p.is_dir():
            raise DataError(f"{p}: not a folder (expected a run folder from `pipeline simulate`)")
        folders = [p] if (p / "trials").is_dir() else _mode_folders(p)
        groups.append([load_mode_run(d) for d in folders])
    modes = [r.mode for g in groups for r in g]
    if len(set(modes)) == len(modes):
        return [r for g in groups for r in g]
    out = []
    for tag, group in zip(_folder_tags([Path(p) for p in paths]), groups, strict=True):
        twice = {m for m in (r.mode for r in group) if sum(r.mode == m for r in group) > 1}
        for r in group:
            label = f"{r.mode} ({tag}/{r.path.name})" if r.mode in twice else f"{r.mode} ({tag})"
            out.append(ModeRun(label, r.mode, r.path, r.trials, r.run_info))
    return out


# --------------------------------------------------------------------------- aggregation


def mode_metrics(run: ModeRun) -> dict[str, Any]:
    """Aggregate figures of one mode (the ``metrics/1`` per-mode fields), from its trials."""
    a = aggregate(run.trials, run.mode)
    lo, hi = a.success_ci95
    out: dict[str, Any] = {
        "avoidance": run.mode,
        "path": str(run.path),
        "trials": a.trials,
        "successes": a.successes,
        "failures": a.failures,
        "success_rate": a.success_rate,
        "success_ci95": [lo, hi],
        "min_clearance": a.min_clearance.to_json(),
        "time_saturated_mean": a.time_saturated_mean,
        "time_saturated_max": a.time_saturated_max,
        "max_ee_deviation_mean": a.max_ee_deviation_mean,
        "contacts": a.contacts,
        "failed_trials": list(a.failed_trials),
    }
    if a.control_time_us is not None:
        out["control_time_us"] = a.control_time_us
    params = run.run_info.get("params")
    params = params if isinstance(params, Mapping) else {}
    first = run.trials[0].params if run.trials else {}
    out["preset"] = params.get("preset", first.get("preset", "paper"))
    out["oracle"] = bool(params.get("oracle", False))
    if a.links is not None:  # whole-arm trials: per-link clearance and closest-link counts
        out["links"] = a.links.to_json()
    if a.reached is not None:  # the reach task
        out["reached"] = a.reached
        out["time_to_reach_mean"] = a.time_to_reach_mean
        out["task"] = "reach"
    out.update(threat_metrics(a))
    return out


#: below this threat rate the report warns that the campaign hardly tests the arm
THREAT_WARN = 0.7


def threat_metrics(a: Any) -> dict[str, Any]:
    """The threat fields of a mode's metrics (:class:`pipeline.runs.ThreatStats` of the aggregate
    ``a``): ``threatened`` (count, fraction, Wilson interval, dodges, feasible dodges) and
    ``threat_margins`` ([margin [s], success] of each threatened trial); {} when the trials do not
    record the flag."""
    if a.threat is None:
        return {}
    return {"threatened": a.threat.to_json(), "threat_margins": [[m, ok] for m, ok in a.threat.margins]}


def trial_rows(run: ModeRun) -> list[dict[str, Any]]:
    """One row per trial for the trial table: sampled parameters, outcome, clearance."""
    rows = []
    for t in run.trials:
        rows.append(
            {
                "mode": run.label,
                "index": t.index,
                "params": {k: v for k, v in t.params.items() if isinstance(v, int | float | str | bool)},
                "success": t.success,
                "min_clearance": t.min_clearance,
                "time_saturated": t.info.get("time_saturated"),
                "max_ee_deviation": t.info.get("max_ee_deviation"),
                "contact_bodies": list(t.contact_bodies),
            }
        )
    return rows


# --------------------------------------------------------------------------- lookup


def get_path(obj: Any, dotted: str) -> Any:
    """``obj["a"]["b"]`` for ``"a.b"``; list items by integer index; ``KeyError`` when absent."""
    cur = obj
    for part in dotted.split("."):
        if isinstance(cur, Mapping) and part in cur:
            cur = cur[part]
        elif isinstance(cur, list) and part.lstrip("-").isdigit() and -len(cur) <= int(part) < len(cur):
            cur = cur[int(part)]
        else:
            raise KeyError(dotted)
    return cur


# --------------------------------------------------------------------------- the gate


@dataclass(frozen=True)
class Check:
    """One baseline check: ``metric`` (dotted path) must not be worse than ``expected``."""

    metric: str
    better: str
    expected: float
    abs_tol: float = 0.0
    rel_tol: float = 0.0
    factor: float | None = None
    optional: bool = False

    def bound(self) -> float:
        """The worst value that still passes."""
        e = self.expected
        slack = self.abs_tol + self.rel_tol * abs(e)
        if self.better == "higher":
            b = e - slack
            return min(b, e / self.factor) if self.factor else b
        b = e + slack
        return max(b, e * self.factor) if self.factor else b

    def regressed(self, value: float) -> bool:
        return value < self.bound() if self.better == "higher" else value > self.bound()


#: Row statuses of the gate that fail it.
FAILING = ("regressed", "missing", "refused")


@dataclass(frozen=True)
class GateResult:
    """Outcome of the gate: the profile used, each check's value, the regressions.

    Each row: ``metric``, ``better``, ``expected``, ``bound`` (the worst passing value),
    ``value``, ``status`` (``ok``, ``regressed``, ``missing`` or ``skipped``: a mode the profile
    has no figures for) and, for statistical checks, ``test``, ``p`` / ``alpha`` and ``detail``.
    """

    baseline: Path
    profile: str
    rows: tuple[dict[str, Any], ...]
    kind: str = "exact"

    @property
    def regressions(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] in FAILING]

    @property
    def checked(self) -> list[dict[str, Any]]:
        """The rows that were compared (``skipped`` ones left out)."""
        return [r for r in self.rows if r["status"] != "skipped"]

    def lines(self) -> list[str]:
        """One line per regressed metric, naming it."""
        out = []
        for r in self.regressions:
            if r["status"] == "missing":
                out.append(f"{r['metric']} missing from the report")
            elif r.get("detail"):
                out.append(f"{r['metric']}: {r['detail']}")
            else:
                op = "<" if r["better"] == "higher" else ">"
                out.append(
                    f"{r['metric']} = {_fmt(r['value'])} {op} allowed {_fmt(r['bound'])} "
                    f"(baseline {_fmt(r['expected'])})"
                )
        return out

    def message(self) -> str:
        """One line: how many metrics regressed against which profile, and their names."""
        return (
            f"{len(self.regressions)} metric(s) regressed against {self.baseline} [{self.profile}]: "
            + ", ".join(r["metric"] for r in self.regressions)
        )

    def error(self) -> RegressionError:
        """The :class:`RegressionError` of this result (one detail line per regressed metric)."""
        return RegressionError(self.message(), [f"regressed: {ln}" for ln in self.lines()])

    def to_json(self) -> dict[str, Any]:
        return {
            "baseline": str(self.baseline),
            "profile": self.profile,
            "kind": self.kind,
            "passed": not self.regressions,
            "checks": list(self.rows),
        }


def _p(p: float) -> str:
    """A p-value for a message (``p < 1e-300`` where it underflows)."""
    return f"p = {p:.2g}" if p > 0 else "p < 1e-300"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _finite(obj: Mapping[str, Any], key: str, where: str, *, required: bool = True) -> float | None:
    v = obj.get(key)
    if v is None and not required:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{where}: {key!r} must be a finite number, got {v!r}")
    return float(v)


def _parse_check(obj: Any, where: str) -> Check:
    if not isinstance(obj, Mapping):
        raise ConfigError(f"{where}: a check must be an object")
    allowed = {"metric", "better", "expected", "abs_tol", "rel_tol", "factor", "optional", "note"}
    unknown = sorted(set(obj) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(allowed))}")
    metric = obj.get("metric")
    if not isinstance(metric, str) or not metric:
        raise ConfigError(f"{where}: 'metric' must be a dotted path string")
    better = obj.get("better")
    if better not in ("higher", "lower"):
        raise ConfigError(f"{where} ({metric}): 'better' must be 'higher' or 'lower', got {better!r}")
    nums: dict[str, float] = {}
    for key in ("expected", "abs_tol", "rel_tol", "factor"):
        v = _finite(obj, key, f"{where} ({metric})", required=False)
        if v is not None:
            nums[key] = v
    if "expected" not in nums:
        raise ConfigError(f"{where} ({metric}): missing 'expected'")
    if nums.get("abs_tol", 0) < 0 or nums.get("rel_tol", 0) < 0:
        raise ConfigError(f"{where} ({metric}): tolerances must be >= 0")
    if "factor" in nums and nums["factor"] < 1:
        raise ConfigError(f"{where} ({metric}): 'factor' must be >= 1")
    return Check(
        metric=metric,
        better=better,
        expected=nums["expected"],
        abs_tol=nums.get("abs_tol", 0.0),
        rel_tol=nums.get("rel_tol", 0.0),
        factor=nums.get("factor"),
        optional=bool(obj.get("optional", False)),
    )


# ---- statistical profiles

#: Family-wise false-alarm level of a statistical profile when it names none.
DEFAULT_ALPHA = 0.05
#: Smallest standard deviation of a mode's min clearances [m] the clearance test assumes (a mode
#: whose trials all end at the same clearance would otherwise have a zero tolerance).
DEFAULT_STD_FLOOR = 0.001


@dataclass(frozen=True)
class ModeFigures:
    """A statistical profile's figures of one avoidance mode: ``successes`` of ``trials`` and
    the mean / sample std of the trials' min clearance [m] (std None: one trial)."""

    trials: int
    successes: int
    clearance_mean: float
    clearance_std: float | None
    threatened: int | None = None
    threatened_successes: int | None = None

    @property
    def dodges(self) -> tuple[int, int]:
        """(successes, trials) counted where there was a threat (all trials without the flag)."""
        if self.threatened is None or self.threatened_successes is None:
            return self.successes, self.trials
        return self.threatened_successes, self.threatened

    @classmethod
    def parse(cls, obj: Any, where: str) -> ModeFigures:
        if not isinstance(obj, Mapping):
            raise ConfigError(f"{where}: a mode's figures must be an object")
        allowed = {
            "trials",
            "successes",
            "min_clearance_mean",
            "min_clearance_std",
            "note",
            "threatened",
            "threatened_successes",
        }
        unknown = sorted(set(obj) - allowed)
        if unknown:
            raise ConfigError(
                f"{where}: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(allowed))}"
            )
        n, k = obj.get("trials"), obj.get("successes")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"{where}: 'trials' must be a positive integer, got {n!r}")
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= n:
            raise ConfigError(f"{where}: 'successes' must be an integer in [0, trials], got {k!r}")
        mean = _finite(obj, "min_clearance_mean", where)
        std = _finite(obj, "min_clearance_std", where, required=False)
        if std is not None and std < 0:
            raise ConfigError(f"{where}: 'min_clearance_std' must be >= 0")
        assert mean is not None
        nt, kt = obj.get("threatened"), obj.get("threatened_successes")
        for key, v, hi in (("threatened", nt, n), ("threatened_successes", kt, nt)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= (hi or 0)):
                raise ConfigError(f"{where}: {key!r} must be an integer in [0, {hi}], got {v!r}")
        if (nt is None) != (kt is None):
            raise ConfigError(f"{where}: 'threatened' and 'threatened_successes' go together")
        return cls(n, k, mean, std, nt, kt)

    @classmethod
    def of_mode(cls, m: Mapping[str, Any]) -> ModeFigures:
        """The figures of a report's mode metrics (:func:`mode_metrics`)."""
        c = m["min_clearance"]
        th = m.get("threatened")
        if isinstance(th, Mapping) and th.get("trials") == m["trials"]:
            nt: int | None = int(th["count"])
            kt: int | None = int(th["successes"])
        else:
            nt = kt = None
        return cls(int(m["trials"]), int(m["successes"]), float(c["mean"]), c.get("std"), nt, kt)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "trials": self.trials,
            "successes": self.successes,
            "min_clearance_mean": self.clearance_mean,
            "min_clearance_std": self.clearance_std,
        }
        if self.threatened is not None:
            out |= {"threatened": self.threatened, "threatened_successes": self.threatened_successes}
        return out


@dataclass(frozen=True)
class StatProfile:
    """A ``"kind": "statistical"`` profile: per avoidance mode, the figures of a reference campaign.

    It applies to every mode of a report whose mode metrics equal all of ``match`` (e.g.
    ``{"preset": "paper"}``) and whose avoidance mode it has figures for, whatever its trial
    count. Two one-sided tests per mode, each at ``alpha / number of tests`` (Bonferroni, so that
    a run drawn from the baseline's distribution fails the whole gate with probability at most
    ``alpha``): the success rate by Fisher's exact test, the mean min clearance by Welch's z-test.
    """

    name: str
    alpha: float
    match: Mapping[str, Any]
    modes: Mapping[str, ModeFigures]
    std_floor: float = DEFAULT_STD_FLOOR

    @classmethod
    def parse(cls, prof: Mapping[str, Any], where: str) -> StatProfile:
        allowed = {"name", "kind", "note", "alpha", "match", "modes", "min_clearance_std_floor"}
        unknown = sorted(set(prof) - allowed)
        if unknown:
            raise ConfigError(
                f"{where}: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(allowed))}"
            )
        alpha = _finite(prof, "alpha", where, required=False)
        alpha = DEFAULT_ALPHA if alpha is None else alpha
        if not 0 < alpha < 1:
            raise ConfigError(f"{where}: 'alpha' must be in (0, 1), got {alpha}")
        floor = _finite(prof, "min_clearance_std_floor", where, required=False)
        floor = DEFAULT_STD_FLOOR if floor is None else floor
        if floor <= 0:
            raise ConfigError(f"{where}: 'min_clearance_std_floor' must be > 0")
        modes = prof.get("modes")
        if not isinstance(modes, Mapping) or not modes:
            raise ConfigError(f"{where}: a statistical profile needs 'modes' (mode -> figures)")
        return cls(
            name=str(prof["name"]),
            alpha=alpha,
            match=dict(prof.get("match", {})),
            modes={str(k): ModeFigures.parse(v, f"{where}.modes.{k}") for k, v in modes.items()},
            std_floor=floor,
        )

    def applies(self, m: Mapping[str, Any]) -> bool:
        """The profile gates the report mode with metrics ``m``."""
        return m.get("avoidance") in self.modes and _matches(m, self.match)

    def rows(self, metrics: Mapping[str, Any]) -> list[dict[str, Any]]:
        """The gate's rows for every mode of ``metrics`` (``skipped`` where it does not apply)."""
        modes: Mapping[str, Any] = metrics.get("modes", {})
        gated = [label for label, m in modes.items() if self.applies(m)]
        a = self.alpha / max(1, 2 * len(gated))
        rows: list[dict[str, Any]] = []
        for label, m in modes.items():
            if label not in gated:
                why = (
                    f"no baseline figures for mode {m.get('avoidance')!r}"
                    if m.get("avoidance") not in self.modes
                    else "outside the profile's match "
                    + ", ".join(f"{k}={v!r}" for k, v in self.match.items())
                )
                rows.append(
                    {"metric": f"modes.{label}", "better": "higher", "expected": None, "bound": None}
                    | {"value": None, "status": "skipped", "detail": why}
                )
                continue
            base, run = self.modes[m["avoidance"]], ModeFigures.of_mode(m)
            refused = self._threat_row(label, base, run)
            if refused is not None:
                rows.append(refused)
                continue
            rows += [self._success_row(label, base, run, a), self._clearance_row(label, base, run, a)]
        return rows

    @staticmethod
    def _threat_row(label: str, base: ModeFigures, run: ModeFigures) -> dict[str, Any] | None:
        """A ``refused`` row when the run's threat rate fell below the 95 % Wilson interval of the
        baseline's (its dodges would not be comparable: fewer trials tested the arm); else None."""
        if base.threatened is None or run.threatened is None:
            return None
        lo, _ = wilson_interval(base.threatened, base.trials)
        rate = run.threatened / run.trials
        if rate >= lo:
            return None
        return {
            "metric": f"modes.{label}.threatened.fraction",
            "better": "higher",
            "expected": base.threatened / base.trials,
            "bound": lo,
            "value": rate,
            "status": "refused",
            "detail": (
                f"threat rate {run.threatened}/{run.trials} = {rate:.3g} below the baseline's 95 % Wilson "
                f"interval (from {lo:.3g}; baseline {base.threatened}/{base.trials}): the campaign no longer "
                "tests the arm as the baseline did, so its dodge rate is not compared"
            ),
        }

    def _success_row(self, label: str, base: ModeFigures, run: ModeFigures, a: float) -> dict[str, Any]:
        # a dodge counts only where there was a threat (both sides, when both record it)
        both = base.threatened is not None and run.threatened is not None
        (rk, rn), (bk, bn) = (
            (run.dodges, base.dodges)
            if both
            else ((run.successes, run.trials), (base.successes, base.trials))
        )
        if rn == 0 or bn == 0:
            rk, rn, bk, bn = run.successes, run.trials, base.successes, base.trials
        p = fisher_lower_p(rk, rn, bk, bn)
        kmin = fisher_critical(rn, bk, bn, a)
        regressed = p <= a
        what = "dodges / threatened trials" if both else "successes / trials"
        detail = (
            f"{rk}/{rn} = {rk / rn:.3g} < allowed {kmin}/{rn} ({what}; baseline {bk}/{bn}; one-sided "
            f"Fisher exact {_p(p)} <= alpha {a:.3g})"
        )
        return {
            "metric": f"modes.{label}.success_rate",
            "better": "higher",
            "expected": bk / bn,
            "bound": kmin / rn,
            "value": rk / rn,
            "status": "regressed" if regressed else "ok",
            "test": "fisher-exact, one-sided",
            "p": p,
            "alpha": a,
            **({"detail": detail} if regressed else {}),
        }

    def _clearance_row(self, label: str, base: ModeFigures, run: ModeFigures, a: float) -> dict[str, Any]:
        s_base = max(base.clearance_std or 0.0, self.std_floor)
        s_run = max(run.clearance_std if run.clearance_std is not None else s_base, self.std_floor)
        bound = welch_lower_bound(base.clearance_mean, s_base, base.trials, s_run, run.trials, a)
        se = math.sqrt(s_base**2 / base.trials + s_run**2 / run.trials)
        p = NormalDist().cdf((run.clearance_mean - base.clearance_mean) / se)
        regressed = run.clearance_mean < bound
        detail = (
            f"{1000 * run.clearance_mean:.1f} mm < allowed {1000 * bound:.1f} mm (baseline "
            f"{1000 * base.clearance_mean:.1f} mm over {base.trials} trials, this run {run.trials}; "
            f"one-sided Welch z-test {_p(p)} <= alpha {a:.3g})"
        )
        return {
            "metric": f"modes.{label}.min_clearance.mean",
            "better": "higher",
            "expected": base.clearance_mean,
            "bound": bound,
            "value": run.clearance_mean,
            "status": "regressed" if regressed else "ok",
            "test": "welch-z, one-sided",
            "p": p,
            "alpha": a,
            **({"detail": detail} if regressed else {}),
        }


def _kind(prof: Mapping[str, Any]) -> str:
    return str(prof.get("kind", "exact"))


def load_baseline(path: Path) -> dict[str, Any]:
    """Read and validate ``baseline/1`` (raises :class:`ConfigError`/:class:`SchemaError` naming it)."""
    obj = load_json(path)
    if obj.get("schema") != BASELINE_SCHEMA:
        raise SchemaError(f"{path}: schema is {obj.get('schema')!r}, expected {BASELINE_SCHEMA!r}")
    profiles = obj.get("profiles")
    if not isinstance(profiles, list) or not profiles:
        raise ConfigError(f"{path}: 'profiles' must be a non-empty list")
    for i, prof in enumerate(profiles):
        where = f"{path}: profiles[{i}]"
        if not isinstance(prof, Mapping) or not isinstance(prof.get("name"), str):
            raise ConfigError(f"{where}: a profile needs a 'name'")
        if not isinstance(prof.get("match", {}), Mapping):
            raise ConfigError(f"{where}: 'match' must be an object of dotted path -> value")
        if _kind(prof) == "statistical":
            StatProfile.parse(prof, where)
            continue
        if _kind(prof) != "exact":
            raise ConfigError(f"{where}: 'kind' must be 'exact' or 'statistical', got {prof.get('kind')!r}")
        checks = prof.get("checks")
        if not isinstance(checks, list) or not checks:
            raise ConfigError(f"{where}: 'checks' must be a non-empty list")
        for j, c in enumerate(checks):
            _parse_check(c, f"{where}.checks[{j}]")
    return obj


def _matches(metrics: Mapping[str, Any], match: Mapping[str, Any]) -> bool:
    for key, want in match.items():
        try:
            if get_path(metrics, key) != want:
                return False
        except KeyError:
            return False
    return True


def select_profile(baseline: Mapping[str, Any], metrics: Mapping[str, Any], path: Path) -> dict[str, Any]:
    """The profile that gates ``metrics``: the first exact profile whose ``match`` holds, else the
    first statistical profile that applies to one of its modes; :class:`ConfigError` if none."""
    for prof in baseline["profiles"]:
        if _kind(prof) == "exact" and _matches(metrics, prof.get("match", {})):
            return dict(prof)
    modes = metrics.get("modes", {})
    for i, prof in enumerate(baseline["profiles"]):
        if _kind(prof) == "statistical":
            sp = StatProfile.parse(prof, f"{path}: profiles[{i}]")
            if isinstance(modes, Mapping) and any(sp.applies(m) for m in modes.values()):
                return dict(prof)

    def wants(p: Mapping[str, Any]) -> str:
        if _kind(p) == "statistical":
            m = ", ".join(f"{k}={v!r}" for k, v in p.get("match", {}).items())
            return f"{p['name']}: modes {', '.join(p['modes'])}" + (f" with {m}" if m else "")
        return f"{p['name']}: " + ", ".join(f"{k}={v!r}" for k, v in p.get("match", {}).items())

    raise ConfigError(
        f"{path}: no profile matches this report (profiles: {'; '.join(wants(p) for p in baseline['profiles'])})"
    )


def check_baseline(metrics: Mapping[str, Any], baseline_path: Path) -> GateResult:
    """Compare ``metrics`` with the matching profile of the baseline at ``baseline_path``."""
    baseline = load_baseline(baseline_path)
    prof = select_profile(baseline, metrics, baseline_path)
    if _kind(prof) == "statistical":
        sp = StatProfile.parse(prof, f"{baseline_path}: {prof['name']}")
        return GateResult(baseline_path, sp.name, tuple(sp.rows(metrics)), kind="statistical")
    rows = []
    for j, c in enumerate(prof["checks"]):
        chk = _parse_check(c, f"{baseline_path}: {prof['name']}.checks[{j}]")
        row: dict[str, Any] = {
            "metric": chk.metric,
            "better": chk.better,
            "expected": chk.expected,
            "bound": chk.bound(),
        }
        try:
            value = get_path(metrics, chk.metric)
        except KeyError:
            row.update(value=None, status="ok" if chk.optional else "missing")
            rows.append(row)
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            row.update(value=value, status="missing")
        else:
            row.update(value=float(value), status="regressed" if chk.regressed(float(value)) else "ok")
        rows.append(row)
    return GateResult(baseline=baseline_path, profile=str(prof["name"]), rows=tuple(rows))


def _update_statistical(prof: dict[str, Any], metrics: Mapping[str, Any]) -> list[str]:
    """Rewrite a statistical profile's figures of every mode the report has (first label per mode)."""
    lines = []
    new = dict(prof["modes"])
    seen: set[str] = set()
    for m in metrics.get("modes", {}).values():
        mode = m["avoidance"]
        if mode in seen or not _matches(m, prof.get("match", {})):
            continue
        seen.add(mode)
        fig = ModeFigures.of_mode(m).to_json()
        old = new.get(mode)
        if old != fig:
            was = f"{old['successes']}/{old['trials']}" if isinstance(old, Mapping) else "none"
            lines.append(
                f"baseline {prof['name']}: {mode} {was} -> {fig['successes']}/{fig['trials']}, "
                f"min clearance mean {1000 * fig['min_clearance_mean']:.1f} mm"
            )
        new[mode] = {**(old if isinstance(old, Mapping) else {}), **fig}
    prof["modes"] = new
    return lines


def update_baseline(metrics: Mapping[str, Any], baseline_path: Path) -> list[str]:
    """Rewrite the matching profile's ``expected`` values from ``metrics`` (tolerances kept); for
    a statistical profile, its figures of the report's modes.

    The deliberate way to accept new figures; returns one line per changed value.
    """
    baseline = load_baseline(baseline_path)
    prof = select_profile(baseline, metrics, baseline_path)
    lines = []
    if _kind(prof) == "statistical":
        lines = _update_statistical(prof, metrics)
    else:
        for c in prof["checks"]:
            try:
                value = get_path(metrics, c["metric"])
            except KeyError:
                if c.get("optional"):
                    continue
                raise DataError(
                    f"{baseline_path}: cannot update {c['metric']!r}: not in this report"
                ) from None
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise DataError(
                    f"{baseline_path}: {c['metric']!r} is not a number in this report ({value!r})"
                )
            if c["expected"] != value:
                lines.append(f"baseline {prof['name']}: {c['metric']} {_fmt(c['expected'])} -> {_fmt(value)}")
            c["expected"] = value
    baseline["profiles"] = [prof if p["name"] == prof["name"] else p for p in baseline["profiles"]]
    save_json(baseline_path, baseline)
    return lines or [f"baseline {prof['name']}: unchanged"]


__all__ = [
    "Check",
    "GateResult",
    "ModeFigures",
    "ModeRun",
    "RegressionError",
    "StatProfile",
    "check_baseline",
    "discover_runs",
    "get_path",
    "load_baseline",
    "load_mode_run",
    "mode_metrics",
    "trial_rows",
    "update_baseline",
]
