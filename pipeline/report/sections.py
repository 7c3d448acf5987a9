"""The sections of the report page, one builder each.

Every builder takes the report's :class:`~pipeline.report.inputs.ReportInputs` (or the part it
needs) and returns its ``<section>``; those that draw plots add their figures to ``figs`` (id ->
plotly figure dict) and those that add figures to ``metrics.json`` return them.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.report import figures as F
from pipeline.report import html as H
from pipeline.report.config import ReportConfig
from pipeline.report.inputs import ReportInputs
from pipeline.report.keyframes import KeyframeRenderer, KeyframeUnavailable, data_uri, render_in_subprocess
from pipeline.report.metrics import GateResult, ModeRun, trial_rows
from pipeline.report.obstacle import BoxGeometry, box_geometry, describe
from pipeline.report.scene import run_scene, scene_mapper
from pipeline.runs import TrialSummary, notable_trials, threat_text

Progress = Callable[[int, int, str], None]


# --------------------------------------------------------------------------- trial selection


def viewer_trials(run: ModeRun, n: int) -> list[TrialSummary]:
    """Failures first (lowest clearance first), then successes with the smallest clearance
    (:func:`pipeline.runs.notable_trials`, the trials ``pipeline simulate`` records)."""
    return notable_trials(run.trials, n)


def keyframe_trials(runs: list[ModeRun]) -> list[tuple[str, ModeRun, TrialSummary]]:
    """A dodge (of the first mode that has one, preferring ``dynamic``) and a failure."""
    order = sorted(runs, key=lambda r: (r.mode != AvoidanceMode.DYNAMIC.label, runs.index(r)))
    out: list[tuple[str, ModeRun, TrialSummary]] = []
    dodge = next(
        ((r, t) for r in order for t in sorted(r.trials, key=lambda t: t.min_clearance) if t.success), None
    )
    if dodge:
        out.append(("dodge", *dodge))
    fail = next(
        ((r, t) for r in order for t in sorted(r.trials, key=lambda t: t.min_clearance) if not t.success),
        None,
    )
    if fail:
        out.append(("failure", *fail))
    return out


# --------------------------------------------------------------------------- the page


def _speed_cells(params: Mapping[str, Any]) -> list[str]:
    sp = params.get("box_speed", params.get("speed"))
    spin = params.get("box_spin_deg", params.get("spin_deg"))
    return [H.fmt(sp, 2), H.fmt(spin, 0)]


def _g(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, int | float) and not isinstance(v, bool) else "–"


def summary_section(modes: Mapping[str, Mapping[str, Any]], gate: GateResult | None) -> H.Markup:
    """Per-mode figures (and the gate's checks once it ran) and the summary plot."""
    with_ctrl = any("control_time_us" in m for m in modes.values())  # only when the trials record it
    rows = []
    for label, m in modes.items():
        lo, hi = m["success_ci95"]
        c = m["min_clearance"]
        row = [
            label,
            f"{m['successes']} / {m['trials']}",
            f"{100 * m['success_rate']:.0f} %",
            f"[{100 * lo:.0f} %, {100 * hi:.0f} %]",
            H.fmt(c["min"], 1, 1000),
            H.fmt(c["median"], 1, 1000),
            H.fmt(m["time_saturated_mean"], 3),
            H.fmt(m["max_ee_deviation_mean"], 1, 1000),
            str(m["contacts"]),
            *threat_cells(m),
        ]
        if with_ctrl:
            row.append(H.fmt(m.get("control_time_us", {}).get("mean"), 0))
        rows.append(row)
    headers = [
        "avoidance",
        "successes / trials",
        "rate",
        "95 % Wilson interval",
        "min clearance [mm]",
        "median min clearance [mm]",
        "time saturated, mean [s]",
        "max EE deviation, mean [mm]",
        "trials with contact",
        *THREAT_HEADERS,
    ]
    tbl = H.table([*headers, "control tick, mean [µs]"] if with_ctrl else headers, rows)
    parts: list[Any] = [tbl, *threat_warnings(modes)]
    if gate is not None:
        parts.append(
            H.table(
                ["gated metric", "value", "allowed", "baseline", "test", "status"],
                [
                    [
                        row["metric"],
                        _g(row["value"]),
                        ("≥ " if row["better"] == "higher" else "≤ ") + _g(row["bound"])
                        if row["bound"] is not None
                        else "–",
                        _g(row["expected"]),
                        f"{row['test']}, p = {row['p']:.2g}, α = {row['alpha']:.3g}"
                        if "test" in row
                        else "tolerance",
                        H.tag(
                            "span",
                            "not gated: " + row.get("detail", "")
                            if row["status"] == "skipped"
                            else row["status"],
                            class_="bad" if row["status"] in ("regressed", "missing", "refused") else "ok",
                        ),
                    ]
                    for row in gate.rows
                ],
            )
        )
        if gate.regressions:
            parts.append(H.tag("p", f"Regression gate FAILED: {gate.message()}", class_="bad"))
            parts.append(
                H.Markup("<ul>") + H.join(H.tag("li", ln) for ln in gate.lines()) + H.Markup("</ul>")
            )
        else:
            parts.append(
                H.tag(
                    "p",
                    f"Regression gate passed: {len(gate.checked)} checks of {gate.baseline} [{gate.profile}].",
                    class_="ok",
                )
            )
    parts.append(H.plot_div("summary"))
    return H.section("summary", "Summary per avoidance mode", *parts)


#: the threat columns of the summary table (:func:`threat_cells`)
THREAT_HEADERS = ("threatened (95 % Wilson)", "dodges / threatened", "feasible dodges / feasible")


def threat_cells(m: Mapping[str, Any]) -> list[str]:
    """The threat rate beside a mode's success count: threatened / trials with its Wilson interval,
    the dodges among the threatened trials, and among those the physical limit calls feasible
    (``–`` for trials written before the flag)."""
    th = m.get("threatened")
    if not isinstance(th, Mapping):
        return ["–", "–", "–"]
    lo, hi = th["ci95"]
    rate = th["fraction"] or 0.0
    return [
        f"{th['count']} / {th['trials']} = {100 * rate:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]",
        f"{th['successes']} / {th['count']}",
        f"{th['feasible_successes']} / {th['feasible']}",
    ]


def threat_line(m: Mapping[str, Any]) -> str:
    """``  threatened k/n (r %), dodged j/k (feasible a/b)`` for a mode's metrics (empty without
    the flag; :func:`pipeline.runs.threat_text`)."""
    t = threat_text(m)
    return f"  {t}" if t else ""


def threat_warnings(modes: Mapping[str, Mapping[str, Any]]) -> list[H.Markup]:
    """A warning line per mode whose threat rate is below :data:`~pipeline.report.metrics.THREAT_WARN`
    (its success rate then says little about dodging) or whose trials do not record it."""
    from pipeline.report.metrics import THREAT_WARN

    out = []
    for label, m in modes.items():
        th = m.get("threatened")
        if not isinstance(th, Mapping):
            out.append(
                H.tag("p", f"{label}: the trials do not record whether the arm was threatened.", class_="bad")
            )
        elif (th["fraction"] or 0.0) < THREAT_WARN:
            out.append(
                H.tag(
                    "p",
                    f"warning: {label}: only {th['count']} of {th['trials']} trials threatened the arm "
                    f"({100 * (th['fraction'] or 0.0):.0f} % < {100 * THREAT_WARN:.0f} %): its success rate "
                    "says little about dodging.",
                    class_="bad",
                )
            )
    return out


def threat_section(modes: Mapping[str, Mapping[str, Any]], figs: dict[str, Any]) -> H.Markup | None:
    """Success against the physical-limit margin (:mod:`pipeline.sim.threat`): per mode the
    fraction of threatened trials dodged, by margin ``t_had − t_need`` [s] (a dodge with a
    negative margin is ruled out by the arm's joint limits). None when no mode records margins."""
    withm = {k: m for k, m in modes.items() if m.get("threat_margins")}
    if not withm:
        return None
    figs["threat_margin"] = F.margin_figure(withm)
    rows = []
    for label, m in withm.items():
        th = m["threatened"]
        rows.append(
            [
                label,
                f"{th['count']} / {th['trials']}",
                f"{th['feasible']} / {th['count']}",
                f"{th['feasible_successes']} / {th['feasible']}"
                + (f" = {100 * th['feasible_successes'] / th['feasible']:.0f} %" if th["feasible"] else ""),
            ]
        )
    return H.section(
        "threat",
        "Threat and the physical limit",
        H.tag(
            "p",
            "A trial is threatened when the object's true path comes within contact of the arm's nominal "
            "motion (the none mode's arm). Margin = the time the arm had (from the object's first frame to "
            "its deepest penetration of the nominal arm) minus a lower bound of the time it needs to move "
            "the threatened link that deep at its joint speed and acceleration limits; feasible: margin ≥ 0.",
        ),
        H.table(["avoidance", "threatened", "feasible / threatened", "dodged / feasible"], rows),
        H.plot_div("threat_margin"),
    )


def links_section(modes: Mapping[str, Mapping[str, Any]], figs: dict[str, Any]) -> H.Markup | None:
    """Whole-arm trials: the minimum clearance per link and mode (figure ``links``) and the table
    of how often each link was the closest to the obstacle; None when no mode records links."""
    withl = {k: m for k, m in modes.items() if m.get("links")}
    if not withl:
        return None
    figs["links"] = F.link_clearance_figure(withl)
    names = F.link_names(withl)
    rows = []
    for label, m in withl.items():
        links = m["links"]
        n = sum(int(v["closest"]) for v in links.values())
        rows.append([label, *(str(links[k]["closest"]) if k in links else "–" for k in names), str(n)])
    return H.section(
        "links",
        "Clearance per link (whole arm)",
        H.para(
            "Per link of the arm, the least of its minimum clearances to the obstacles over a mode's trials "
            "(bar) and their median (◇), in mm; below the dashed zero line the link penetrated. The table "
            "counts the trials in which each link came closest."
        ),
        H.plot_div("links"),
        H.tag("h3", "closest link: counts"),
        H.table(["avoidance", *names, "trials"], rows),
    )


def trial_table_section(runs: list[ModeRun]) -> H.Markup:
    """Every trial: sampled scenario, outcome, clearance, contacts."""
    rows = []
    for run in runs:
        for r in trial_rows(run):
            rows.append(
                H.Markup(
                    H.Markup('<tr class="fail">' if not r["success"] else "<tr>")
                    + H.join(
                        H.tag("td", c)
                        for c in [
                            run.label,
                            f"{r['index']:03d}",
                            *_speed_cells(r["params"]),
                            H.tag("span", "dodged", class_="ok")
                            if r["success"]
                            else H.tag("span", "hit", class_="bad"),
                            H.fmt(r["min_clearance"], 1, 1000),
                            H.fmt(r["time_saturated"], 3),
                            ", ".join(r["contact_bodies"]) or "–",
                        ]
                    )
                    + H.Markup("</tr>")
                )
            )
    head = H.join(
        H.tag("th", h)
        for h in [
            "mode",
            "trial",
            "box speed [m/s]",
            "box spin [deg/s]",
            "outcome",
            "min clearance [mm]",
            "time saturated [s]",
            "contact with",
        ]
    )
    tbl = H.Markup(f"<table><thead><tr>{head}</tr></thead><tbody>{H.join(rows)}</tbody></table>")
    return H.section(
        "trials",
        "Trials",
        H.para("Sampled scenario (peak box speeds), outcome and clearance of every trial."),
        H.Markup('<div class="scroll">') + tbl + H.Markup("</div>"),
    )


# --------------------------------------------------------------------------- trajectories


@dataclass
class Viewer:
    """The trial viewer's data: per trial its 3D and speed figures and caption (``entries``, by
    key), the ``<option>`` of each, and which trials they are (``picked``: mode label, index)."""

    entries: dict[str, Any] = field(default_factory=dict)
    options: list[H.Markup] = field(default_factory=list)
    picked: list[dict[str, Any]] = field(default_factory=list)


def _viewer_entry(
    r: ModeRun, t: TrialSummary, geo: BoxGeometry, cfg: ReportConfig
) -> tuple[dict[str, Any], str]:
    arrays = t.arrays()
    outcome = "dodged" if t.success else "hit"
    closest = ""
    if t.closest_link is not None and t.link_clearance:
        closest = f" (link {t.closest_link})"
    caption = (
        f"{r.label} · trial {t.index:03d} · {outcome} · min clearance {1000 * t.min_clearance:.1f} mm"
        f"{closest} · envelope {describe(geo)} ({geo.source})"
    )
    fig3d, speed = F.trial_figures(
        arrays,
        dict(t.info),
        geo.shape,
        geo.eta,
        geo.offset,
        geo.half,
        title=F.label(f"{r.label}, trial {t.index:03d}: {outcome}"),
        points=cfg.path_points,
        snapshots=cfg.snapshots,
        grid=cfg.envelope_grid,
        target=(
            arrays["target"] if arrays.get("target", np.zeros(0)).shape == (3,) else arrays["ee"][0]
        ).tolist(),
    )
    return {
        "fig3d": fig3d,
        "speed": speed,
        "caption": caption,
    }, f"{r.label} · trial {t.index:03d} · {outcome}"


def trial_viewer(inputs: ReportInputs, progress: Progress | None = None) -> Viewer:
    """The trials offered in the viewer (:func:`viewer_trials` of each mode), drawn."""
    cfg = inputs.cfg
    todo = [(r, t) for r in inputs.runs for t in viewer_trials(r, cfg.viewer_trials_per_mode)]
    geos: dict[str, BoxGeometry] = {}
    viewer = Viewer()
    for i, (r, t) in enumerate(todo):
        if progress:
            progress(i, len(todo), "report: trials")
        where = str(r.path / "run.json")
        geo = geos.get(r.label) or box_geometry(
            r.run_info, inputs.shape_obj, where=where, mapper=scene_mapper(r.run_info, where, inputs.hooks)
        )
        geos[r.label] = geo
        key = f"{len(viewer.entries)}"
        viewer.entries[key], option = _viewer_entry(r, t, geo, cfg)
        viewer.options.append(H.tag("option", option, value=key))
    if progress:
        progress(len(todo), len(todo), "report: trials")
    viewer.picked = [{"mode": r.label, "index": t.index} for r, t in todo]
    return viewer


def trajectories_section(viewer: Viewer) -> H.Markup:
    """The trial viewer (the paper's Fig. 4): pick a trial, see its 3D paths and speeds."""
    return H.section(
        "trajectories",
        "End-effector and box trajectories (the paper's Fig. 4) and speeds",
        H.para(
            "The box outline and its frame (x red, y green, z blue) are drawn at the start, the closest "
            "approach and the end, its Γ = 1 envelope with the safety factor η at the closest approach; "
            "the box line follows the envelope's reference point. Pick a trial:"
        ),
        H.Markup('<select id="trial-select">') + H.join(viewer.options) + H.Markup("</select> "),
        H.tag("small", "", id="trial-caption"),
        H.Markup(
            '<div class="row"><div><div class="plot" id="trial-3d"></div></div>'
            '<div><div class="plot" id="trial-speed"></div></div></div>'
        ),
    )


# --------------------------------------------------------------------------- model, envelope, benchmarks


def seds_section(inputs: ReportInputs, sm: Mapping[str, Any] | None, figs: dict[str, Any]) -> H.Markup:
    """Streamlines and rollouts of the SEDS model (``sm``: its metrics) with its demos."""
    if inputs.model_obj is None or sm is None:
        return H.section(
            "seds", "SEDS model", H.note(f"No model to show ({inputs.model_from}); give one with --model.")
        )
    cfg = inputs.cfg
    sf = F.seds_figures(
        inputs.model_obj,
        inputs.demos_list,
        seeds=cfg.streamline_seeds,
        steps=cfg.streamline_steps,
        dt=cfg.rollout_dt,
        rollout_steps=cfg.rollout_steps,
        points=cfg.path_points,
    )
    ids: list[H.Markup] = []
    lazy: list[H.Markup] = []
    for j, f in enumerate(sf):
        figs[f"seds{j}"] = f
        (lazy if f.get("lazy") else ids).append(
            H.Markup("<div>") + H.plot_div(f"seds{j}") + H.Markup("</div>")
        )
    return H.section(
        "seds",
        "SEDS model and its demonstrations",
        H.para(
            f"{inputs.model} ({inputs.model_from or '--model'}): K = {sm['components']} components in {sm['dim']}D, attractor "
            f"({', '.join(f'{v:.3f}' for v in sm['attractor'])}) {sm['units']}; stability certificate "
            f"max eig sym(P A_k) = {sm['max_eig']:.3g} 1/s ({'ok' if sm['certified'] else 'FAILED'})"
            + (f"; fit time {sm['fit_time_s']:.2f} s" if "fit_time_s" in sm else "")
            + ("" if inputs.demos_list else "; no --demos given, rollouts start at the component means")
        ),
        H.Markup('<div class="row">') + H.join(ids) + H.Markup("</div>"),
        *lazy,
    )


def _subsample(points: np.ndarray | None, n: int) -> np.ndarray | None:
    if points is None or len(points) <= n:
        return points
    idx = np.random.default_rng(0).choice(len(points), n, replace=False)
    return points[np.sort(idx)]


def envelope_section(inputs: ReportInputs, em: Mapping[str, Any] | None, figs: dict[str, Any]) -> H.Markup:
    """The envelope against its point cloud (``em``: its metrics)."""
    sq = inputs.shape_sq
    if sq is None or em is None:
        return H.section(
            "envelope",
            "Envelope",
            H.note(f"No envelope to show ({inputs.shape_from}); give one with --shape."),
        )
    cloud = _subsample(inputs.cloud_pts, inputs.cfg.cloud_points)
    figs["envelope"] = F.envelope_projection_figure(
        sq, cloud, title=F.label(f"{sq.kind} envelope in its own frame (u along its half axes), three views")
    )
    figs["envelope3d"] = F.envelope_figure(
        sq, cloud, grid=inputs.cfg.envelope_grid, title=F.label(f"{sq.kind} envelope (frame {sq.frame}), 3D")
    )
    text = (
        f"{inputs.shape} ({inputs.shape_from or '--shape'}): {sq.kind}, a = {', '.join(f'{v:.4g}' for v in sq.half_axes)} m, p = "
        + (
            f"{', '.join(str(v) for v in sq.powers or ())}, volume {1e3 * em['volume']:.3g} L, frame {sq.frame!s}"
        )
    )
    if "cloud_points" in em:
        text += (
            f"; cloud {inputs.cloud} (frame {inputs.cloud_frame}): {em['cloud_points']} points, "
            f"{100 * em['cloud_inside_fraction']:.1f} % inside, max Γ {em['cloud_max_gamma']:.3f}"
        )
    title = "Envelope against its point cloud" if "cloud_points" in em else "Envelope"
    return H.section("envelope", title, H.para(text), H.plot_div("envelope"), H.plot_div("envelope3d"))


def _lasa_rows(lm: Mapping[str, Any]) -> list[list[str]]:
    ours, base, pub = lm["ours"], lm["baseline"], lm["published"]
    keys = ("test_rmse", "test_edot", "test_dtwd", "train_rmse")
    rows = [["ours", *(H.fmt(ours.get(k), 3) for k in keys), H.fmt(ours.get("fit_time_median"), 2)]]
    if base:
        rows.append(
            [
                "baseline (same run)",
                *(H.fmt(base.get(k), 3) for k in keys),
                H.fmt(base.get("fit_time_median"), 2),
            ]
        )
    for name, p in pub.items():
        if isinstance(p, Mapping):
            rows.append(
                [
                    f"{name} (published)",
                    H.fmt(p.get("rmse"), 3),
                    H.fmt(p.get("edot"), 3),
                    H.fmt(p.get("dtwd"), 0),
                    "–",
                    "–",
                ]
            )
    return rows


def lasa_section(inputs: ReportInputs, lm: Mapping[str, Any], figs: dict[str, Any]) -> H.Markup:
    """The LASA benchmark (``lm``: its metrics): table against published figures, per-shape plot."""
    pub = lm["published"]
    figs["lasa"] = F.lasa_figure(
        lm["per_shape"],
        "test_rmse",
        (pub.get("SEDS") or {}).get("rmse") if isinstance(pub, Mapping) else None,
        "mm/s",
    )
    return H.section(
        "lasa",
        "LASA benchmark",
        H.para(
            f"{inputs.lasa}: {len(lm['shapes'])} shapes ({', '.join(lm['shapes'])}), units {lm['units']}."
        ),
        H.table(
            [
                "",
                "test RMSE [mm/s]",
                "test e_dot",
                "test DTWD [mm]",
                "train RMSE [mm/s]",
                "fit time, median [s]",
            ],
            _lasa_rows(lm),
        ),
        H.plot_div("lasa"),
    )


def benchmarks_section(bench_figs: Mapping[str, Mapping[str, Any]]) -> H.Markup:
    """One table of figures per other benchmark."""
    parts: list[Any] = []
    for name, values in bench_figs.items():
        parts.append(H.tag("h3", name))
        parts.append(H.table(["figure", "value"], [[k, H.fmt(v, 4)] for k, v in values.items()]))
    return H.section("benchmarks", "Benchmarks", *parts)


# --------------------------------------------------------------------------- keyframes, recordings


class _Frames:
    """Keyframes of trials: one renderer per distinct box/robot configuration, in this process;
    once EGL fails here, OSMesa in a child process (:func:`render_in_subprocess`)."""

    def __init__(self, inputs: ReportInputs) -> None:
        self.cfg = inputs.cfg
        self.hooks = inputs.hooks
        self.renderers: dict[str, KeyframeRenderer] = {}
        self.gl_failed: dict[str, str] = {}

    def render(self, r: ModeRun, t: TrialSummary) -> list[tuple[float, bytes]]:
        cfg = self.cfg
        scene = run_scene(r.run_info, str(r.path / "run.json"), self.hooks)
        key = json.dumps([scene.box_size, scene.robot_args()] if scene else None)
        if key not in self.gl_failed:
            try:
                if key not in self.renderers:
                    self.renderers[key] = KeyframeRenderer(
                        scene,
                        cfg.keyframe_width,
                        cfg.keyframe_height,
                        build_scene=self.hooks.build_scene if self.hooks else None,
                    )
                return self.renderers[key].render(t.arrays(), cfg.keyframes)
            except KeyframeUnavailable as e:
                if "no offscreen OpenGL" not in str(e) or os.environ.get("MUJOCO_GL") == "osmesa":
                    raise
                self.gl_failed[key] = str(e)  # EGL missing here: OSMesa in a child process
        try:
            return render_in_subprocess(
                t.npz_path,
                command=self.hooks.keyframes_command if self.hooks else (),
                gl="osmesa",
                n=cfg.keyframes,
                width=cfg.keyframe_width,
                height=cfg.keyframe_height,
            )
        except KeyframeUnavailable as e:
            raise KeyframeUnavailable(f"{self.gl_failed[key]}; then {e}") from None

    def close(self) -> None:
        for rr in self.renderers.values():
            rr.close()


def _frames_parts(
    kind: str, r: ModeRun, t: TrialSummary, frames: list[tuple[float, bytes]]
) -> list[H.Markup]:
    return [
        H.tag(
            "h3",
            f"{kind.capitalize()}: {r.label}, trial {t.index:03d} (min clearance {1000 * t.min_clearance:.1f} mm)",
        ),
        H.Markup('<div class="frames">')
        + H.join(
            H.image(data_uri(png), f"t = {tk:.3f} s", f"{kind} keyframe at {tk:.3f} s") for tk, png in frames
        )
        + H.Markup("</div>"),
    ]


def keyframes_section(inputs: ReportInputs) -> tuple[H.Markup, list[dict[str, Any]]]:
    """MuJoCo keyframes of a dodge and a failure (:func:`keyframe_trials`), and what was rendered."""
    cfg = inputs.cfg
    parts: list[Any] = []
    meta: list[dict[str, Any]] = []
    picks = keyframe_trials(inputs.runs) if cfg.keyframes else []
    if not cfg.keyframes:
        parts.append(H.note("Keyframes switched off (keyframes = 0 in the report config)."))
    elif not picks:
        parts.append(H.note("No trials to render."))
    frames_of = _Frames(inputs)
    try:
        for kind, r, t in picks:
            try:
                frames = frames_of.render(r, t)
            except KeyframeUnavailable as e:
                parts.append(
                    H.note(f"Keyframes of the {kind} ({r.label}, trial {t.index:03d}) not rendered: {e}")
                )
                meta.append(
                    {"kind": kind, "mode": r.label, "index": t.index, "rendered": False, "reason": str(e)}
                )
                continue
            parts += _frames_parts(kind, r, t, frames)
            meta.append(
                {
                    "kind": kind,
                    "mode": r.label,
                    "index": t.index,
                    "rendered": True,
                    "times": [tk for tk, _ in frames],
                }
            )
    finally:
        frames_of.close()
    return H.section("keyframes", "MuJoCo keyframes of a dodge and a failure", *parts), meta


def recordings_section(runs: list[ModeRun]) -> tuple[H.Markup, list[str]]:
    """The rerun recordings found in the run folders, and their file names."""
    rows = []
    for r in runs:
        for p in sorted((r.path / "recordings").glob("*.rrd")):
            rows.append([r.label, p.name, H.tag("code", f"rerun {p}")])
    section = H.section(
        "recordings",
        "Rerun recordings",
        H.table(["mode", "file", "open with"], rows, cls="left")
        if rows
        else H.note("No recordings in these run folders."),
        H.para(
            "pipeline simulate records the notable trials (failures, closest dodges); record any other "
            "with: pipeline record RUN_DIR --trial N (or --all)."
        ),
    )
    return section, [str(row[1]) for row in rows]


def inputs_section(sources: list[str] | tuple[str, ...]) -> H.Markup:
    """Every input file of the report."""
    return H.section(
        "inputs",
        "Inputs",
        H.Markup("<ul>") + H.join(H.tag("li", str(i)) for i in sources) + H.Markup("</ul>"),
    )


# --------------------------------------------------------------------------- reach task


def reach_runs(runs: list[ModeRun]) -> list[ModeRun]:
    """The runs of the reach task (their trials record ``reached``)."""
    return [r for r in runs if r.trials and r.trials[0].reached is not None]


def _reach_pick(run: ModeRun, n: int) -> list[TrialSummary]:
    """The first ``n`` trials and up to ``n // 2`` more failures."""
    first = list(run.trials[:n])
    fails = [t for t in run.trials[n:] if not t.success][: n // 2]
    return first + fails


def reach_section(inputs: ReportInputs, figs: dict[str, Any], n: int = 8) -> H.Markup:
    """The reach task: executed flange paths with the demonstrations and the nominal paths, and
    per mode the successes, how many reached the target and in what time."""
    runs = reach_runs(inputs.runs)
    paths: list[tuple[str, int, bool, np.ndarray]] = []
    nominal: dict[int, np.ndarray] = {}
    meets: dict[int, np.ndarray] = {}
    target = np.zeros(3)
    for r in runs:
        for t in _reach_pick(r, n):
            a = t.arrays()
            paths.append((r.label, t.index, t.success, a["ee"]))
            target = a["target"]
            if "nominal" in a and t.index not in nominal:
                nominal[t.index] = a["nominal"]
                dt = float(a["t"][1] - a["t"][0])
                k = min(round(float(t.params.get("duration", 0.0)) / dt), len(a["nominal"]) - 1)
                meets[t.index] = a["nominal"][k]
    figs["reach"] = F.reach_figure(
        paths, nominal, inputs.demos_list, target, meets, points=inputs.cfg.path_points
    )
    rows = []
    for r in runs:
        k = sum(t.success for t in r.trials)
        reached = [t for t in r.trials if t.reached]
        ttr = [t.time_to_reach for t in reached if t.time_to_reach is not None]
        contacts = sum(1 for t in r.trials if t.contact_bodies)
        rows.append(
            [
                r.label,
                f"{k}/{len(r.trials)}",
                f"{len(reached)}/{len(r.trials)}",
                f"{contacts}",
                f"{np.mean(ttr):.2f} s" if ttr else "–",
            ]
        )
    return H.section(
        "reach",
        "Reach task: dodging while following the learned motion",
        H.para(
            "The arm starts at rest at a recorded demo start (plus a few cm) and follows the learned "
            "motion to its target; the box crosses the nominal path (the obstacle-free rollout, dashed) at "
            "the planned meeting point, timed so that the plain DS meets it. Success = no contact and the "
            "flange within the tolerance of the target at the end."
            + ("" if inputs.demos_list else " No --demos given: the demonstrations are not drawn.")
        ),
        H.table(["mode", "success", "reached", "trials with contact", "mean time to reach"], rows),
        H.plot_div("reach"),
    )
