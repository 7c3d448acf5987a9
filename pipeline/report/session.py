"""The page of one recorded session (``pipeline.runtime.session``'s MCAP): self-contained HTML in
the campaign report's look (:mod:`pipeline.report.html`, plotly.js embedded, works offline).

Read with the ``mcap`` package and ``mcap-ros2-support``'s CDR decoder (the report never imports
the runtime): ``joint_states``, ``joint_command``, ``flange/pose``, ``obstacles/<name>/pose``,
``dodge/status`` (a JSON object in a ``std_msgs/String``) and, when the live view was recorded,
its JSON plots ``live/clearance`` and ``live/gamma``; the ``session`` metadata record gives the
obstacles' Γ-envelopes, so Γ at the flange is computed here even without the live view.

Clocks: the time axis is the log time (the host's wall clock) from the first joint state; the
period error is measured on the robot clock (header stamps of ``joint_states``), the latency on
the host's (a command's log time minus the log time of the state with the same header stamp).
Dodges: the intervals in which ``dodge/status`` says ``dodging`` (truthy); watchdog events: every
change of its ``watchdog`` field (``ok`` is the quiet state).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import so3
from pipeline.artifacts import write_bytes_atomic
from pipeline.errors import DataError
from pipeline.report import html as H
from pipeline.report.figures import label, scatter2d

__all__ = ["Session", "read_session", "session_metrics", "session_report"]

_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf")
_POINTS = 1500  # samples per trace at most


@dataclass
class Session:
    """What a session file holds, as arrays; ``*_log`` [ns] (host clock), ``*_stamp`` [s] (robot)."""

    path: Path
    meta: dict[str, str] = field(default_factory=dict)
    js_log: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    js_stamp: np.ndarray = field(default_factory=lambda: np.zeros(0))
    js_stamp_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    cmd_log: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    cmd_stamp_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    flange_log: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    flange: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    obstacles: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    status: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    plots: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


def _ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def read_session(path: str | Path) -> Session:
    """Read a session MCAP (:class:`DataError` naming the file if it is not one)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    p = Path(path)
    s = Session(path=p)
    js_log, js_stamp, q, cmd_log, cmd_stamp, fl_log, fl = [], [], [], [], [], [], []
    obs: dict[str, list[tuple[int, int, list[float], list[float]]]] = {}
    try:
        with open(p, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for rec in reader.iter_metadata():
                if rec.name == "session":
                    s.meta.update(rec.metadata)
            summary = reader.get_summary()
            if summary is None:
                raise DataError(f"{p}: MCAP file without a summary (unfinished recording?)")
            ros = [c.topic for c in summary.channels.values() if c.message_encoding == "cdr"]
            js = [c.topic for c in summary.channels.values() if c.message_encoding == "json"]
            for _, ch, msg, m in reader.iter_decoded_messages(topics=ros):
                t = ch.topic
                s.counts[t] = s.counts.get(t, 0) + 1
                if t == "joint_states":
                    js_log.append(msg.log_time)
                    js_stamp.append(_ns(m.header))
                    q.append(list(m.position))
                elif t == "joint_command":
                    cmd_log.append(msg.log_time)
                    cmd_stamp.append(_ns(m.header))
                elif t == "flange/pose":
                    fl_log.append(msg.log_time)
                    pp = m.pose.position
                    fl.append((pp.x, pp.y, pp.z))
                elif t.startswith("obstacles/") and t.endswith("/pose"):
                    name = t[len("obstacles/") : -len("/pose")]
                    o = m.pose.orientation
                    pp = m.pose.position
                    obs.setdefault(name, []).append(
                        (msg.log_time, _ns(m.header), [pp.x, pp.y, pp.z], [o.w, o.x, o.y, o.z])
                    )
                elif t == "dodge/status":
                    s.status.append((msg.log_time, _status_values(m)))
            for _, ch, msg in reader.iter_messages(topics=js):
                s.counts[ch.topic] = s.counts.get(ch.topic, 0) + 1
                s.plots.setdefault(ch.topic, []).append((msg.log_time, json.loads(msg.data)))
    except DataError:
        raise
    except Exception as e:  # mcap raises its own, struct and decompression errors on bad input
        raise DataError(f"{p}: not a readable session MCAP ({type(e).__name__}: {e})") from None
    if not js_log:
        raise DataError(f"{p}: no joint_states in this recording")
    order = np.argsort(np.array(js_log, np.int64), kind="stable")
    s.js_log = np.array(js_log, np.int64)[order]
    s.js_stamp_ns = np.array(js_stamp, np.int64)[order]
    s.js_stamp = s.js_stamp_ns * 1e-9
    s.q = np.array(q, float)[order]
    s.cmd_log = np.array(cmd_log, np.int64)
    s.cmd_stamp_ns = np.array(cmd_stamp, np.int64)
    if fl_log:
        o = np.argsort(np.array(fl_log, np.int64), kind="stable")
        s.flange_log = np.array(fl_log, np.int64)[o]
        s.flange = np.array(fl, float)[o]
    for name, rows in obs.items():
        rows.sort(key=lambda r: r[0])
        s.obstacles[name] = (
            np.array([r[0] for r in rows], np.int64),
            np.array([r[2] for r in rows], float),
            np.array([r[3] for r in rows], float),
        )
    s.status.sort(key=lambda r: r[0])
    return s


# --------------------------------------------------------------------------- figures of merit


def gamma_at_flange(s: Session, name: str, envelope: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Γ of obstacle ``name`` at the flange, ``Γ(x̃) = Σ (x̃_i/(η_i a_i))^{p_i}``, x̃ the flange in
    the obstacle's frame at its newest tracker pose: (log times [ns], Γ) over the flange samples
    after the obstacle's first pose."""
    t_o, p_o, q_o = s.obstacles[name]
    if not len(s.flange_log) or not len(t_o):
        return np.zeros(0, np.int64), np.zeros(0)
    a = np.asarray(envelope.get("half_axes", (1.0, 1.0, 1.0)), float)
    p = np.asarray(envelope.get("powers", (2, 2, 2)), float)
    eta = np.asarray(envelope.get("eta", (1.0, 1.0, 1.0)), float)
    k = np.searchsorted(t_o, s.flange_log, side="right") - 1
    ok = k >= 0
    k = k[ok]
    R = so3.quat_to_matrix(q_o[k])
    xt = np.einsum("nji,nj->ni", R, s.flange[ok] - p_o[k])
    g = np.sum(np.abs(xt / (eta * a)) ** p, axis=1)
    return s.flange_log[ok], g


def _stats_ms(v: np.ndarray) -> dict[str, float | None]:
    if not len(v):
        return {"p50_ms": None, "p99_ms": None, "max_ms": None}
    a = np.abs(v) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


def latencies(s: Session) -> np.ndarray:
    """Per command: its log time minus the log time of the state with the same stamp [s]."""
    if not len(s.cmd_log):
        return np.zeros(0)
    by_stamp = dict(zip(s.js_stamp_ns.tolist(), s.js_log.tolist(), strict=True))
    pairs = [
        (c, by_stamp[st])
        for c, st in zip(s.cmd_log.tolist(), s.cmd_stamp_ns.tolist(), strict=True)
        if st in by_stamp
    ]
    return np.array([c - j for c, j in pairs], float) * 1e-9


def period_errors(s: Session) -> tuple[np.ndarray, float]:
    """Differences of consecutive joint-state stamps minus the nominal period [s] (the metadata's
    ``period_s``, else the median difference), and that period."""
    d = np.diff(s.js_stamp_ns) * 1e-9  # integer nanoseconds first: no rounding of large stamps
    if not len(d):
        return np.zeros(0), float("nan")
    nominal = float(s.meta.get("period_s") or np.median(d))
    return d - nominal, nominal


def intervals(times: Sequence[int], flags: Sequence[bool], end: int) -> list[tuple[int, int]]:
    """The [start, stop) runs of True in ``flags`` sampled at ``times`` [ns] (the last closes at ``end``)."""
    out, start = [], None
    for t, f in zip(times, flags, strict=True):
        if f and start is None:
            start = t
        elif not f and start is not None:
            out.append((start, t))
            start = None
    if start is not None:
        out.append((start, end))
    return out


def _status_values(m: Any) -> dict[str, Any]:
    """The fields of one ``dodge/status``: a ``diagnostic_msgs/DiagnosticArray`` (what the node
    publishes: the key/value pairs of its first status, ``controller.dodging`` as ``dodging``) or a
    ``std_msgs/String`` holding a JSON object."""
    if hasattr(m, "status"):
        out: dict[str, Any] = {}
        for st in list(m.status)[:1]:
            for kv in st.values:
                out[str(kv.key)] = str(kv.value)
            out.setdefault("level", int(st.level))
        flag = out.get("dodging", out.get("controller.dodging"))
        if flag is not None:  # KeyValues are text: "0" / "False" mean no
            out["dodging"] = str(flag) not in ("0", "0.0", "False", "false", "")
        return out
    try:
        return dict(json.loads(m.data))
    except (ValueError, TypeError):
        return {"text": str(m.data)}


def watchdog_events(s: Session) -> list[tuple[int, str, str]]:
    """(log time [ns], from, to) for every change of the status's ``watchdog`` field."""
    out, prev = [], "ok"
    for t, st in s.status:
        if "watchdog" not in st:
            continue
        w = str(st["watchdog"])
        if w != prev:
            out.append((t, prev, w))
            prev = w
    return out


def dodges(s: Session) -> list[tuple[int, int]]:
    """Intervals [ns] in which the status says ``dodging``."""
    rows = [(t, bool(st.get("dodging"))) for t, st in s.status if "dodging" in st]
    end = int(s.js_log[-1])
    return intervals([r[0] for r in rows], [r[1] for r in rows], end)


def session_metrics(s: Session) -> dict[str, Any]:
    """The session's figures: counts, duration, rates, period error and latency [ms], flange path,
    closest approach per obstacle (centre distance and Γ at the flange), clearances, events."""
    t0 = int(s.js_log[0])
    pe, nominal = period_errors(s)
    lat = latencies(s)
    envs = _obstacle_meta(s)
    obst: dict[str, Any] = {}
    for name, (t_o, p_o, _) in s.obstacles.items():
        row: dict[str, Any] = {"samples": len(t_o)}
        if len(s.flange_log):
            k = np.clip(np.searchsorted(t_o, s.flange_log, side="right") - 1, 0, len(t_o) - 1)
            dist = np.linalg.norm(s.flange - p_o[k], axis=1)
            row["min_centre_distance_m"] = float(dist.min())
            if name in envs:
                _, g = gamma_at_flange(s, name, envs[name])
                row["min_gamma"] = float(g.min()) if len(g) else None
        obst[name] = row
    clear: dict[str, float] = {}
    for _t, vals in s.plots.get("live/clearance", []):
        for k2, v in vals.items():
            if v is not None:
                clear[k2] = min(clear.get(k2, np.inf), float(v))
    path = float(np.sum(np.linalg.norm(np.diff(s.flange, axis=0), axis=1))) if len(s.flange) > 1 else 0.0
    d = dodges(s)
    return {
        "file": str(s.path),
        "duration_s": float((s.js_log[-1] - t0) * 1e-9),
        "joint_states": len(s.js_log),
        "commands": len(s.cmd_log),
        "flange_samples": len(s.flange_log),
        "rate_hz": float(1.0 / nominal) if np.isfinite(nominal) and nominal > 0 else None,
        "period_error": _stats_ms(pe),
        "latency": {**_stats_ms(lat), "matched": len(lat)},
        "flange_path_m": path,
        "obstacles": obst,
        "min_clearance_m": {k2: float(v) for k2, v in clear.items()},
        "dodges": len(d),
        "dodge_s": float(sum(b - a for a, b in d) * 1e-9),
        "watchdog_events": len(watchdog_events(s)),
        "dropped": int(s.meta.get("dropped", "0") or 0),
        "counts": dict(sorted(s.counts.items())),
    }


def _obstacle_meta(s: Session) -> dict[str, Any]:
    try:
        obj = json.loads(s.meta.get("obstacles", "{}") or "{}")
    except ValueError:
        return {}
    return obj if isinstance(obj, dict) else {}


# --------------------------------------------------------------------------- figures


def _layout(title: str, ytitle: str, *, height: int = 320, **kw: Any) -> dict[str, Any]:
    return {
        "title": {"text": title, "font": {"size": 14}, "x": 0.01, "xanchor": "left"},
        "margin": {"l": 55, "r": 20, "t": 40, "b": 40},
        "legend": {"orientation": "h", "y": -0.25},
        "template": None,
        "paper_bgcolor": "white",
        "plot_bgcolor": "white",
        "xaxis": {"title": {"text": "t [s]"}, "gridcolor": "#e5e5e5", "zerolinecolor": "#cccccc"},
        "yaxis": {"title": {"text": ytitle}, "gridcolor": "#e5e5e5", "zerolinecolor": "#cccccc"},
        "height": height,
        **kw,
    }


def _thin(n: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, _POINTS)).astype(int)) if n else np.zeros(0, int)


def _marks(s: Session, t0: int) -> list[dict[str, Any]]:
    """Dodge intervals (shaded) and watchdog events (red lines) as plotly shapes."""
    shapes: list[dict[str, Any]] = [
        {
            "type": "rect",
            "xref": "x",
            "yref": "paper",
            "x0": (a - t0) * 1e-9,
            "x1": (b - t0) * 1e-9,
            "y0": 0,
            "y1": 1,
            "fillcolor": "#ffd591",
            "opacity": 0.35,
            "line": {"width": 0},
            "layer": "below",
        }
        for a, b in dodges(s)
    ]
    shapes += [
        {
            "type": "line",
            "xref": "x",
            "yref": "paper",
            "x0": (t - t0) * 1e-9,
            "x1": (t - t0) * 1e-9,
            "y0": 0,
            "y1": 1,
            "line": {"color": "#cf1322" if to != "ok" else "#389e0d", "dash": "dot", "width": 1},
        }
        for t, _, to in watchdog_events(s)
    ]
    return shapes


def _histogram(name: str, v_ms: np.ndarray, color: str) -> dict[str, Any]:
    """A histogram as a step line (the embedded plotly bundle has no histogram trace)."""
    if not len(v_ms):
        return scatter2d(name, [], [], line={"color": color})
    lo, hi = float(v_ms.min()), float(v_ms.max())
    if hi <= lo:
        hi = lo + 1e-6
    counts, edges = np.histogram(v_ms, bins=min(60, max(5, int(np.sqrt(len(v_ms))))), range=(lo, hi))
    x = np.repeat(edges, 2)[1:-1]
    y = np.repeat(counts, 2).astype(float)
    return scatter2d(name, x, y, fill="tozeroy", line={"color": color, "width": 1})


def session_figures(s: Session) -> dict[str, Any]:
    """The page's figures (plotly JSON): flange, obstacles, clearance/Γ, latency, period error."""
    t0 = int(s.js_log[0])
    shapes = _marks(s, t0)
    figs: dict[str, Any] = {}
    data = []
    i = _thin(len(s.flange_log))
    tf = (s.flange_log[i] - t0) * 1e-9
    for j, ax in enumerate("xyz"):
        data.append(scatter2d(f"flange {ax}", tf, s.flange[i, j], line={"color": _COLORS[j]}))
    for n, (name, (t_o, p_o, _)) in enumerate(s.obstacles.items()):
        k = _thin(len(t_o))
        for j, ax in enumerate("xyz"):
            data.append(
                scatter2d(
                    f"{label(name)} {ax}",
                    (t_o[k] - t0) * 1e-9,
                    p_o[k, j],
                    line={"color": _COLORS[j], "dash": ("dot", "dash", "dashdot")[n % 3], "width": 1},
                )
            )
    figs["timeline"] = {
        "data": data,
        "layout": _layout("Flange and obstacles over time", "position [m]", shapes=shapes, height=360),
    }

    data = []
    envs = _obstacle_meta(s)
    for n, name in enumerate(s.obstacles):
        if name in envs:
            tg, g = gamma_at_flange(s, name, envs[name])
            k = _thin(len(tg))
            data.append(
                scatter2d(
                    f"Γ {label(name)} at the flange",
                    (tg[k] - t0) * 1e-9,
                    g[k],
                    line={"color": _COLORS[(n + 3) % 8]},
                )
            )
    for n, (t, vals) in enumerate(_series(s.plots.get("live/gamma", [])).items()):
        tt, vv = vals
        data.append(
            scatter2d(
                f"Γ {label(t)} (controller)",
                (tt - t0) * 1e-9,
                vv,
                line={"color": _COLORS[(n + 5) % 8], "dash": "dot"},
            )
        )
    figs["gamma"] = {
        "data": data,
        "layout": _layout(
            "Γ of each obstacle (1 = on the envelope)",
            "Γ",
            yaxis={"type": "log", "title": {"text": "Γ"}, "gridcolor": "#e5e5e5"},
            shapes=shapes,
        ),
    }
    data = [
        scatter2d(label(name), (tt - t0) * 1e-9, vv, line={"color": _COLORS[n % 8]})
        for n, (name, (tt, vv)) in enumerate(_series(s.plots.get("live/clearance", [])).items())
    ]
    figs["clearance"] = {
        "data": data,
        "layout": _layout("Clearance per link (live view)", "clearance [m]", shapes=shapes),
    }
    lat = latencies(s) * 1e3
    pe, _ = period_errors(s)
    figs["latency"] = {
        "data": [_histogram("latency [ms]", lat, "#1f77b4")],
        "layout": _layout(
            "Latency: command sent − state received",
            "count",
            xaxis={"title": {"text": "latency [ms]"}, "gridcolor": "#e5e5e5"},
            height=300,
        ),
    }
    figs["period"] = {
        "data": [_histogram("period error [ms]", pe * 1e3, "#9467bd")],
        "layout": _layout(
            "Period error of the joint states",
            "count",
            xaxis={"title": {"text": "period error [ms]"}, "gridcolor": "#e5e5e5"},
            height=300,
        ),
    }
    i = _thin(len(s.flange))
    data = [scatter2d("flange", s.flange[i, 0], s.flange[i, 1], line={"color": "#1f77b4"})]
    for n, (name, (_, p_o, _)) in enumerate(s.obstacles.items()):
        k = _thin(len(p_o))
        data.append(
            scatter2d(label(name), p_o[k, 0], p_o[k, 1], line={"color": _COLORS[(n + 1) % 8], "dash": "dot"})
        )
    figs["top"] = {
        "data": data,
        "layout": _layout(
            "Top view",
            "y [m]",
            xaxis={"title": {"text": "x [m]"}, "gridcolor": "#e5e5e5", "scaleanchor": "y"},
            height=380,
        ),
    }
    return figs


def _series(rows: list[tuple[int, dict[str, Any]]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """JSON plot messages -> per field: (log times [ns], values), None as NaN, thinned."""
    keys: dict[str, None] = {}
    for _, r in rows:
        keys.update(dict.fromkeys(k for k, v in r.items() if isinstance(v, int | float) or v is None))
    out = {}
    t = np.array([r[0] for r in rows], np.int64)
    i = _thin(len(rows))
    for k in keys:
        v = np.array([np.nan if r[1].get(k) is None else float(r[1][k]) for r in rows])
        out[k] = (t[i], v[i])
    return out


# --------------------------------------------------------------------------- the page


def _ms(d: Mapping[str, Any]) -> list[str]:
    return [H.fmt(d.get("p50_ms"), 3), H.fmt(d.get("p99_ms"), 3), H.fmt(d.get("max_ms"), 3)]


def session_page(s: Session, m: Mapping[str, Any]) -> str:
    """The whole HTML document of a session."""
    t0 = int(s.js_log[0])
    figs = session_figures(s)
    summary = H.table(
        ["", "value"],
        [
            ["duration", H.fmt(m["duration_s"], 2, unit="s")],
            [
                "joint states / commands / flange poses",
                f"{m['joint_states']} / {m['commands']} / {m['flange_samples']}",
            ],
            ["joint-state rate", H.fmt(m["rate_hz"], 1, unit="Hz")],
            ["flange path", H.fmt(m["flange_path_m"], 3, unit="m")],
            ["dodges (total time)", f"{m['dodges']} ({H.fmt(m['dodge_s'], 2, unit='s')})"],
            ["watchdog events", m["watchdog_events"]],
            ["messages dropped by the recorder", m["dropped"]],
        ],
        cls="left",
    )
    timing = H.table(
        ["", "p50 [ms]", "p99 [ms]", "max [ms]"],
        [["latency", *_ms(m["latency"])], ["|period error|", *_ms(m["period_error"])]],
    )
    obst_rows = [
        [
            name,
            r.get("samples"),
            H.fmt(r.get("min_centre_distance_m"), 3, unit="m"),
            H.fmt(r.get("min_gamma"), 3),
        ]
        for name, r in m["obstacles"].items()
    ]
    clear_rows = [[k, H.fmt(v, 3, unit="m")] for k, v in m["min_clearance_m"].items()]
    events = watchdog_events(s)
    ev_rows = [[H.fmt((t - t0) * 1e-9, 3, unit="s"), a, b] for t, a, b in events]
    dodge_rows = [
        [H.fmt((a - t0) * 1e-9, 3, unit="s"), H.fmt((b - a) * 1e-9, 3, unit="s")] for a, b in dodges(s)
    ]
    sections = [
        H.section(
            "summary",
            "Session",
            H.para(
                f"{s.path.name}: robot {s.meta.get('robot', '–')}, joints {', '.join(json.loads(s.meta.get('joints', '[]')))}"
            ),
            summary,
            timing,
        ),
        H.section(
            "timeline",
            "Timeline",
            H.para(
                "Shaded: dodges (status dodging). Dotted lines: watchdog events (red: tripped, green: back to ok)."
            ),
            H.plot_div("timeline"),
            H.plot_div("gamma"),
            H.plot_div("clearance")
            if figs["clearance"]["data"]
            else H.note("No live view recorded: no per-link clearance."),
        ),
        H.section(
            "obstacles",
            "Obstacles",
            H.table(["obstacle", "tracker samples", "closest centre", "min Γ at the flange"], obst_rows)
            if obst_rows
            else H.note("No obstacle was tracked."),
            H.table(["link", "min clearance"], clear_rows) if clear_rows else "",
            H.plot_div("top"),
        ),
        H.section(
            "timing",
            "Latency and period",
            H.Markup('<div class="row"><div>')
            + H.plot_div("latency")
            + H.Markup("</div><div>")
            + H.plot_div("period")
            + H.Markup("</div></div>"),
        ),
        H.section(
            "events",
            "Watchdog events and dodges",
            H.table(["t", "from", "to"], ev_rows) if ev_rows else H.para("No watchdog event."),
            H.table(["dodge start", "duration"], dodge_rows) if dodge_rows else H.para("No dodge."),
        ),
        H.section("topics", "Topics", H.table(["topic", "messages"], list(m["counts"].items()), cls="left")),
    ]
    library, libinfo = H.plotly_js()
    return H.page(
        title="Dodge session",
        subtitle=H.esc(f"{s.path.name} · {m['duration_s']:.2f} s · {libinfo}"),
        sections=sections,
        figures=figs,
        viewer={},
        library=library,
    )


def session_report(mcap_path: str | Path, out_html: str | Path) -> dict[str, Any]:
    """Write the page of the session ``mcap_path`` to ``out_html`` (atomically); its metrics."""
    s = read_session(mcap_path)
    m = session_metrics(s)
    write_bytes_atomic(out_html, session_page(s, m).encode("utf-8"))
    return m
