"""``pipeline report RUN_DIR... -o REPORT.html``: the HTML report, its metrics.json and the gate.

Writes ``REPORT.html`` (self-contained, works offline) and ``metrics.json`` (``metrics/1``, every
figure the page shows) beside it, both atomically. With ``--check BASELINE`` the metrics are
compared with the baseline's matching profile; the report is still written (to look at), then
:class:`~pipeline.report.metrics.RegressionError` names each regressed metric (exit 1). With
``--update-baseline`` the matching profile's expected values are rewritten from this report
instead (the deliberate way to accept new figures; see docs/report.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline import __version__
from pipeline.artifacts import make_header, save_json, write_bytes_atomic
from pipeline.config import load_config, to_dict
from pipeline.errors import ConfigError
from pipeline.report import figures as F
from pipeline.report import html as H
from pipeline.report import sections as S
from pipeline.report.config import ReportConfig
from pipeline.report.hooks import SimHooks
from pipeline.report.inputs import ReportInputs, envelope_metrics, read_inputs, seds_metrics
from pipeline.report.metrics import (
    GateResult,
    check_baseline,
    mode_metrics,
    trial_rows,
    update_baseline,
)

__all__ = ["ReportOptions", "build_report", "run_report"]

Progress = Callable[[int, int, str], None]


@dataclass(frozen=True)
class ReportOptions:
    """What ``pipeline report`` is asked to do besides the run folders and the page: built once by
    the command line, passed through :func:`pipeline.compose.report` to :func:`run_report` (and
    its inputs to :func:`~pipeline.report.inputs.read_inputs`).

    ``check``: the baseline to gate against (``update``: rewrite its expected values instead);
    ``lasa``: a LASA benchmark JSON; ``model`` / ``demos``: the SEDS model to plot (None: the
    runs') and its demos; ``shape`` / ``cloud``: the envelope to plot (None: the runs') and its
    point cloud; ``config``: the report config TOML; ``bench``: other ``bench/1`` JSONs.
    """

    check: Path | None = None
    lasa: Path | None = None
    model: Path | None = None
    demos: Path | None = None
    shape: Path | None = None
    cloud: str | None = None
    config: Path | None = None
    bench: tuple[Path, ...] = ()
    update: bool = False


def _metrics_head(inputs: ReportInputs, modes: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """metrics.json's header, the first mode's figures at the top level, every mode and trial."""
    first = next(iter(modes.values()))
    metrics: dict[str, Any] = make_header(
        "metrics", params=to_dict(inputs.cfg), inputs=[str(r.path) for r in inputs.runs]
    )
    metrics.update(
        kind="report",
        avoidance=first["avoidance"],
        trials=first["trials"],
        successes=first["successes"],
        success_rate=first["success_rate"],
        success_ci95=first["success_ci95"],
        min_clearance=first["min_clearance"],
        modes=modes,
        trial_table=[row for r in inputs.runs for row in trial_rows(r)],
    )
    for name, values, is_lasa in inputs.extra_metrics:  # LASA and other benchmarks, in the order given
        metrics["lasa" if is_lasa else name if name not in metrics else f"bench_{name}"] = values
    if inputs.model_obj:
        metrics["seds"] = seds_metrics(inputs.model_obj)
    if inputs.shape_sq is not None and inputs.shape_obj is not None:
        metrics["envelope"] = envelope_metrics(inputs.shape_sq, inputs.shape_obj, inputs.cloud_pts)
    return metrics


def build_report(
    inputs: ReportInputs,
    *,
    gate_path: Path | None = None,
    do_gate: bool = True,
    progress: Progress | None = None,
) -> tuple[str, dict[str, Any], GateResult | None]:
    """Build the page and its metrics from checked inputs; returns ``(html, metrics, gate)``. No writes."""
    t0 = time.perf_counter()
    modes = {r.label: mode_metrics(r) for r in inputs.runs}
    metrics = _metrics_head(inputs, modes)
    figs: dict[str, Any] = {"summary": F.summary_figure(modes)}
    viewer = S.trial_viewer(inputs, progress)
    metrics["viewer_trials"] = viewer.picked
    sections = [
        S.summary_section(modes, None),  # replaced below once the gate ran
        S.trial_table_section(inputs.runs),
        S.trajectories_section(viewer),
        S.seds_section(inputs, metrics.get("seds"), figs),
        S.envelope_section(inputs, metrics.get("envelope"), figs),
    ]
    if S.reach_runs(inputs.runs):
        sections.insert(3, S.reach_section(inputs, figs))
    links = S.links_section(modes, figs)
    if links is not None:
        sections.insert(1, links)
    threat = S.threat_section(modes, figs)
    if threat is not None:
        sections.insert(1, threat)
    if inputs.lasa_obj:
        sections.append(S.lasa_section(inputs, metrics["lasa"], figs))
    if inputs.bench_figs:
        sections.append(S.benchmarks_section(inputs.bench_figs))
    keyframes, metrics["keyframes"] = S.keyframes_section(inputs)
    recordings, metrics["recordings"] = S.recordings_section(inputs.runs)
    sections += [keyframes, recordings]
    gate = check_baseline(metrics, gate_path) if (gate_path and do_gate) else None
    if gate is not None:
        metrics["gate"] = gate.to_json()
        sections[0] = S.summary_section(modes, gate)
    library, lib_desc = H.plotly_js()
    metrics["page"] = {"library": lib_desc, "build_s": time.perf_counter() - t0}
    subtitle = H.esc(
        f"{len(inputs.runs)} mode(s), {sum(len(r.trials) for r in inputs.runs)} trials · "
        f"created {metrics['created']} · dodge-pipeline {__version__} · plots: {lib_desc}"
    )
    page = H.page(
        title="Dodge report",
        subtitle=subtitle,
        sections=[*sections, S.inputs_section(inputs.sources)],
        figures=figs,
        viewer=viewer.entries,
        library=library,
    )
    return page, metrics, gate


def run_report(
    runs: list[Path],
    out: Path,
    options: ReportOptions,
    *,
    progress: Progress | None = None,
    hooks: SimHooks | None = None,
) -> list[str]:
    """Write ``out`` (HTML) and ``metrics.json`` beside it; gate against ``options.check``; return
    the lines to print.

    ``hooks``: the simulation's scene builder and envelope mapping (``pipeline report`` gives
    them; without, keyframes are left out and the envelope is placed by the report's own rules).
    """
    out = Path(out)
    check, update = options.check, options.update
    if out.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"{out}: the report must be an .html file")
    if update and check is None:
        raise ConfigError("--update-baseline needs --check BASELINE (the file to update)")
    cfg = load_config(ReportConfig, options.config)
    inputs = read_inputs([Path(r) for r in runs], options, cfg=cfg, hooks=hooks)
    page, metrics, gate = build_report(inputs, gate_path=check, do_gate=not update, progress=progress)
    data = page.encode("utf-8")
    metrics["page"]["bytes"] = len(data)
    metrics_path = out.with_name("metrics.json")
    write_bytes_atomic(out, data)
    save_json(metrics_path, metrics)
    lines = [f"wrote {out} ({len(data) / 1e6:.2f} MB) and {metrics_path}"]
    for label, m in metrics["modes"].items():
        lo, hi = m["success_ci95"]
        c = m["min_clearance"]["min"]
        lines.append(
            f"{label:<14} {m['successes']:>3}/{m['trials']:<3} dodged  95% CI [{lo:.2f}, {hi:.2f}]  "
            f"min clearance {1000 * c:.1f} mm" + S.threat_line(m)
            if c is not None and math.isfinite(c)
            else f"{label}: no clearance"
        )
    if update and check is not None:
        lines += update_baseline(metrics, check)
    if gate is not None:
        if gate.regressions:
            raise gate.error()
        skipped = len(gate.rows) - len(gate.checked)
        lines.append(
            f"gate passed: {len(gate.checked)} checks against {check} [{gate.profile}]"
            + (f" ({skipped} mode(s) without baseline figures not gated)" if skipped else "")
        )
    return lines
