"""Figures of the report as plotly.js JSON (``{"data": [...], "layout": {...}}``), no I/O.

Only trace types of plotly.js's ``gl3d`` partial bundle are used (``scatter``, ``scatter3d``,
``surface``, ``mesh3d``). A figure with ``"lazy": True`` is a WebGL scene the page draws only when
asked (each costs about a second in a browser without a GPU); the trial viewer's 3D scene and
every 2D figure are drawn at once. Large numeric arrays go out as plotly.js typed-array specs
(``{"dtype": "f4", "bdata": base64}``), float32, with NaN separating line pieces. Every string in a
figure that comes from an input is HTML-escaped by the caller's :func:`label` (plotly renders a
subset of HTML in labels).
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.geometry.kinds import Shape
from pipeline.geometry.superquadric import Superquadric
from pipeline.seds.model import SedsModel
from pipeline.so3 import quat_angular_speed, quat_to_matrix

Figure = dict[str, Any]

#: Each avoidance mode's colour in every figure.
COLORS: dict[AvoidanceMode, str] = {
    AvoidanceMode.DYNAMIC: "#1f77b4",
    AvoidanceMode.QUASI_STATIC: "#ff7f0e",
    AvoidanceMode.NONE: "#7f7f7f",
    AvoidanceMode.CBF: "#2ca02c",
}
#: The colours of runs whose label is no mode's (e.g. an ablation's variant), by position.
_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf")
_MODES = {m.label: m for m in AvoidanceMode}


def label(s: Any) -> str:
    """An input-derived string made safe for plotly labels and HTML (escaped)."""
    return html.escape(str(s), quote=True)


def mode_color(mode: AvoidanceMode | str, i: int = 0) -> str:
    """The colour of ``mode`` (an :class:`AvoidanceMode`, or the label a run folder records); a
    label that is no mode's gets the ``i``-th colour of a palette."""
    m = mode if isinstance(mode, AvoidanceMode) else _MODES.get(mode)
    return COLORS[m] if m is not None else _PALETTE[i % len(_PALETTE)]


def arr(a: npt.ArrayLike) -> dict[str, str]:
    """A plotly.js typed-array spec of ``a`` (float32, C order; ``shape`` for 2D)."""
    x = np.ascontiguousarray(np.asarray(a, dtype=np.float32))
    spec = {"dtype": "f4", "bdata": base64.b64encode(x.tobytes()).decode("ascii")}
    if x.ndim == 2:
        spec["shape"] = f"{x.shape[0]},{x.shape[1]}"
    return spec


def iarr(a: npt.ArrayLike) -> dict[str, str]:
    """A plotly.js typed-array spec of the non-negative integers ``a`` (uint16 when they fit, else
    uint32; e.g. mesh triangle indices)."""
    x = np.asarray(a)
    small = x.size == 0 or int(x.max()) < 2**16
    x = np.ascontiguousarray(x, dtype=np.uint16 if small else np.uint32)
    return {"dtype": "u2" if small else "u4", "bdata": base64.b64encode(x.tobytes()).decode("ascii")}


def _xyz(P: np.ndarray) -> dict[str, dict[str, str]]:
    """A trace's ``x``, ``y``, ``z``: the last axis of the points ``P`` (..., 3), as typed arrays."""
    return {"x": arr(P[..., 0]), "y": arr(P[..., 1]), "z": arr(P[..., 2])}


def scatter3d(name: str, pts: npt.ArrayLike, mode: str = "lines", **style: Any) -> dict[str, Any]:
    """A plotly ``scatter3d`` trace through the points ``pts`` (N, 3), as typed arrays."""
    return {"type": "scatter3d", "mode": mode, "name": name, **_xyz(np.asarray(pts)), **style}


def scatter2d(
    name: str, x: npt.ArrayLike, y: npt.ArrayLike, mode: str = "lines", **style: Any
) -> dict[str, Any]:
    """A plotly ``scatter`` trace through ``(x, y)`` (N,) each, as typed arrays."""
    return {"type": "scatter", "mode": mode, "name": name, "x": arr(x), "y": arr(y), **style}


def marker3d(name: str, p: Sequence[float] | np.ndarray, marker: Mapping[str, Any]) -> dict[str, Any]:
    """A plotly ``scatter3d`` trace of one marked point ``p`` (3,) (plain numbers, not typed arrays)."""
    return {
        "type": "scatter3d",
        "mode": "markers",
        "name": name,
        "x": [float(p[0])],
        "y": [float(p[1])],
        "z": [float(p[2])],
        "marker": dict(marker),
    }


def surface(name: str, S: np.ndarray, opacity: float) -> dict[str, Any]:
    """A light-blue plotly ``surface`` trace of the grid of points ``S`` (n_el, n_az, 3), no hover."""
    return {
        "type": "surface",
        "name": name,
        "showlegend": True,
        **_xyz(S),
        "opacity": opacity,
        "showscale": False,
        "colorscale": [[0, "#9ecae1"], [1, "#9ecae1"]],
        "hoverinfo": "skip",
    }


def mesh(name: str, S: np.ndarray, opacity: float) -> dict[str, Any]:
    """A light-blue plotly ``mesh3d`` trace of the grid of points ``S`` (n_el, n_az, 3): two
    triangles per grid cell, no hover. Draws the same surface as :func:`surface` at about half its
    cost in a browser without a GPU (no contour and colour-scale passes)."""
    n, m, _ = S.shape
    idx = np.arange(n * m).reshape(n, m)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return {
        "type": "mesh3d",
        "name": name,
        "showlegend": True,
        **_xyz(S.reshape(-1, 3)),
        "i": iarr(tri[:, 0]),
        "j": iarr(tri[:, 1]),
        "k": iarr(tri[:, 2]),
        "opacity": opacity,
        "color": "#9ecae1",
        "hoverinfo": "skip",
    }


def _base_layout(title: str, **kw: Any) -> dict[str, Any]:
    layout: dict[str, Any] = {
        "title": {"text": title, "font": {"size": 14}, "x": 0.01, "xanchor": "left"},
        "margin": {"l": 50, "r": 20, "t": 40, "b": 40},
        "legend": {"orientation": "h", "y": -0.22},
        "template": None,
        "paper_bgcolor": "white",
        "plot_bgcolor": "white",
    }
    layout.update(kw)
    return layout


def _axis(title: str, **kw: Any) -> dict[str, Any]:
    return {"title": {"text": title}, "gridcolor": "#e5e5e5", "zerolinecolor": "#cccccc", **kw}


def _scene(**kw: Any) -> dict[str, Any]:
    return {
        "aspectmode": "data",
        "xaxis": {"title": {"text": "x [m]"}},
        "yaxis": {"title": {"text": "y [m]"}},
        "zaxis": {"title": {"text": "z [m]"}},
        "camera": {"eye": {"x": 1.4, "y": -1.6, "z": 0.9}},
        **kw,
    }


def _figure_3d(data: list[dict[str, Any]], title: str, height: int, **extra: Any) -> Figure:
    """A figure of the 3D traces ``data`` in the x/y/z [m] scene, no side margins; ``extra``: more
    of the figure's keys (``lazy=True``: drawn on demand)."""
    layout = _base_layout(title, scene=_scene(), height=height, margin={"l": 0, "r": 0, "t": 40, "b": 0})
    return {"data": data, "layout": layout, **extra}


def _lines_3d(
    name: str, group: str, paths: Sequence[np.ndarray], points: int, line: Mapping[str, Any]
) -> list[dict[str, Any]]:
    """One 3D line per path (N_i, 3) [m], thinned to ``points``, all under one legend entry ``name``."""
    return [
        scatter3d(name, _thin(np.asarray(x), points), legendgroup=group, showlegend=n == 0, line=dict(line))
        for n, x in enumerate(paths)
    ]


# --------------------------------------------------------------------------- geometry helpers


def resample(t: np.ndarray, values: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``values`` (T, ...) linearly resampled at ``n`` uniform times over ``t``; (n,), (n, ...)."""
    tn = np.linspace(t[0], t[-1], min(n, t.size))
    flat = values.reshape(values.shape[0], -1).astype(float)
    out = np.stack([np.interp(tn, t, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return tn, out.reshape((tn.size, *values.shape[1:]))


def envelope_surface(
    shape: Shape, safety_factor: npt.ArrayLike = 1.0, grid: tuple[int, int] = (28, 14)
) -> np.ndarray:
    """Points on ``Γ = 1`` (safety factor η applied) in the shape's local frame, (n_el, n_az, 3).

    Along each direction of an azimuth x elevation grid, at the radius
    :meth:`~pipeline.geometry.superquadric.Superquadric.boundary_radius`.
    """
    n_az, n_el = grid
    az = np.linspace(0, 2 * np.pi, n_az)
    el = np.linspace(-np.pi / 2, np.pi / 2, n_el)
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)
    return shape.boundary_radius(d, safety_factor)[..., None] * d


def box_outline(center: np.ndarray, R: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The 12 edges of a box as one line with NaN breaks: (36, 3) world points."""
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(corners[i] != corners[j]) == 1]
    pts = corners * half @ R.T + center
    out = np.full((3 * len(edges), 3), np.nan)
    for k, (i, j) in enumerate(edges):
        out[3 * k] = pts[i]
        out[3 * k + 1] = pts[j]
    return out


def box_speeds(arrays: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Box linear speed [m/s] and angular speed [rad/s], (T,) each (logged or differentiated)."""
    t = arrays["t"]
    if "box_linvel" in arrays and arrays["box_linvel"].shape == arrays["box_position"].shape:
        v = np.linalg.norm(arrays["box_linvel"], axis=1)
    else:
        v = np.linalg.norm(np.gradient(arrays["box_position"], t, axis=0), axis=1)
    if "box_angvel" in arrays and arrays["box_angvel"].shape == arrays["box_position"].shape:
        w = np.linalg.norm(arrays["box_angvel"], axis=1)
    else:
        w = quat_angular_speed(t, arrays["box_orientation"])
    return v, w


def reference_points(
    box_position: np.ndarray, box_orientation: np.ndarray, offset: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Γ reference points (T, 3) = box position + R·offset, and the rotations (T, 3, 3).

    ``box_orientation`` (T, 4): quaternions ``(w, x, y, z)`` (normalised here).
    """
    R = quat_to_matrix(box_orientation)
    return box_position + R @ offset, R


# --------------------------------------------------------------------------- summary


def summary_figure(modes: Mapping[str, Mapping[str, Any]]) -> Figure:
    """Success rate per mode with its 95 % Wilson interval (asymmetric error bars)."""
    names = list(modes)
    rate = [modes[m]["success_rate"] for m in names]
    lo = [modes[m]["success_ci95"][0] for m in names]
    hi = [modes[m]["success_ci95"][1] for m in names]
    trace = {
        "type": "scatter",
        "mode": "markers",
        "x": [label(m) for m in names],
        "y": rate,
        "marker": {"size": 14, "color": [mode_color(m, i) for i, m in enumerate(names)]},
        "error_y": {
            "type": "data",
            "symmetric": False,
            "array": [h - r for h, r in zip(hi, rate, strict=True)],
            "arrayminus": [r - low for r, low in zip(rate, lo, strict=True)],
            "thickness": 2,
            "width": 8,
        },
        "text": [f"{modes[m]['successes']}/{modes[m]['trials']}" for m in names],
        "hovertemplate": "%{x}: %{text} (%{y:.2f})<extra></extra>",
        "name": "success rate",
    }
    return {
        "data": [trace],
        "layout": _base_layout(
            "Success rate, 95 % Wilson interval",
            yaxis=_axis("successes / trials", range=[-0.02, 1.02]),
            xaxis=_axis("avoidance mode"),
            showlegend=False,
            height=300,
        ),
    }


def margin_figure(modes: Mapping[str, Mapping[str, Any]], bins: int = 8) -> Figure:
    """Success against the physical-limit margin [s]: per mode, the fraction of threatened trials
    dodged among those whose margin is at least x (x over the trials' margins; x = 0: the feasible
    dodges), and the fraction dodged per margin bin (quantile bins)."""
    data = []
    for i, (name, m) in enumerate(modes.items()):
        pairs = np.array([[float(a), float(b)] for a, b in m.get("threat_margins", [])])
        if not len(pairs):
            continue
        order = np.argsort(pairs[:, 0])
        mg, ok = pairs[order, 0], pairs[order, 1]
        # fraction dodged among the trials with margin >= x (suffix means)
        frac = np.cumsum(ok[::-1])[::-1] / np.arange(len(ok), 0, -1)
        data.append(
            {
                "type": "scatter",
                "mode": "lines",
                "line": {"shape": "hv", "color": mode_color(name, i)},
                "x": mg.tolist(),
                "y": frac.tolist(),
                "name": f"{label(name)}: dodged among margin ≥ x",
            }
        )
        edges = np.unique(np.quantile(mg, np.linspace(0, 1, bins + 1)))
        if len(edges) > 1:
            idx = np.clip(np.searchsorted(edges, mg, side="right") - 1, 0, len(edges) - 2)
            centre = [(edges[k] + edges[k + 1]) / 2 for k in range(len(edges) - 1)]
            rate = [float(ok[idx == k].mean()) if np.any(idx == k) else None for k in range(len(edges) - 1)]
            data.append(
                {
                    "type": "scatter",
                    "mode": "markers",
                    "marker": {"size": 9, "color": mode_color(name, i)},
                    "x": centre,
                    "y": rate,
                    "name": f"{label(name)}: dodged per margin bin",
                }
            )
    return {
        "data": data,
        "layout": _base_layout(
            "Success vs physical-limit margin",
            xaxis=_axis("margin = time had − least time needed [s]"),
            yaxis=_axis("fraction dodged", range=[-0.02, 1.02]),
            height=340,
        ),
    }


def link_names(modes: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The links of every mode's ``links`` metrics, in the order they first appear."""
    return list(dict.fromkeys(n for m in modes.values() for n in (m.get("links") or {})))


def link_clearance_figure(modes: Mapping[str, Mapping[str, Any]]) -> Figure:
    """Per link, the least minimum clearance over a mode's trials [mm] as a bar, one bar per mode
    side by side (grouped), the median over the trials as a hollow marker on it, and a zero line
    (below it: the link penetrated the obstacle). ``modes``: label -> mode metrics with ``links``
    (``{link: {"min": m, "median": m, "closest": count}}``, :func:`pipeline.runs.link_stats`).

    2D only, and the bars are thick ``scatter`` line segments: the plotly bundle has no ``bar``
    trace (see the module docstring)."""
    names = link_names(modes)
    withl = [m for m in modes if modes[m].get("links")]
    width = 0.8 / max(len(withl), 1)  # of a link's slot on the x axis, per mode
    bar_px = int(np.clip(560 / max(len(names), 1) * width, 4, 24))  # about the slot share at ~700 px
    data: list[dict[str, Any]] = []
    for j, m in enumerate(withl):
        links = modes[m]["links"]
        off = -0.4 + width * (j + 0.5)
        xs = [i + off for i, n in enumerate(names) if n in links]
        lo = [1000 * float(links[n]["min"]) for n in names if n in links]
        med = [1000 * float(links[n]["median"]) for n in names if n in links]
        hover = [
            f"{label(m)} · {label(n)}: min {1000 * links[n]['min']:.1f} mm, median "
            f"{1000 * links[n]['median']:.1f} mm, closest in {links[n]['closest']} trial(s)"
            for n in names
            if n in links
        ]
        color = mode_color(modes[m].get("avoidance", m), j)
        bx = [v for x in xs for v in (x, x, None)]
        by = [v for y in lo for v in (0.0, y, None)]
        data.append(
            {
                "type": "scatter",
                "mode": "lines",
                "name": label(m),
                "legendgroup": label(m),
                "x": bx,
                "y": by,
                "line": {"color": color, "width": bar_px},
                "hoverinfo": "skip",
            }
        )
        data.append(
            {
                "type": "scatter",
                "mode": "markers",
                "name": f"{label(m)}: median",
                "legendgroup": label(m),
                "showlegend": False,
                "x": xs,
                "y": med,
                "text": hover,
                "hovertemplate": "%{text}<extra></extra>",
                "marker": {"symbol": "diamond-open", "size": 8, "color": "#222222", "line": {"width": 1.5}},
            }
        )
        data.append(
            {
                "type": "scatter",
                "mode": "markers",
                "name": f"{label(m)}: min",
                "legendgroup": label(m),
                "showlegend": False,
                "x": xs,
                "y": lo,
                "text": hover,
                "hovertemplate": "%{text}<extra></extra>",
                "marker": {"size": 4, "color": color},
            }
        )
    zero = {
        "type": "line",
        "xref": "paper",
        "x0": 0,
        "x1": 1,
        "y0": 0,
        "y1": 0,
        "line": {"color": "#a8071a", "width": 1.5, "dash": "dash"},
    }
    return {
        "data": data,
        "layout": _base_layout(
            "Minimum clearance per link over the trials (bar: least, ◇: median)",
            xaxis=_axis(
                "link (base to flange)",
                tickvals=list(range(len(names))),
                ticktext=[label(n) for n in names],
                range=[-0.6, len(names) - 0.4],
                zeroline=False,
            ),
            yaxis=_axis("min clearance [mm]", zeroline=False),
            shapes=[zero],
            hovermode="closest",
            height=340,
        ),
    }


# --------------------------------------------------------------------------- one trial


def trial_figures(
    arrays: Mapping[str, np.ndarray],
    info: Mapping[str, Any],
    shape: Shape,
    safety_factor: npt.ArrayLike,
    offset: np.ndarray,
    box_half: np.ndarray,
    *,
    title: str,
    points: int = 160,
    snapshots: int = 3,
    grid: tuple[int, int] = (28, 14),
    target: Sequence[float] | None = None,
) -> tuple[Figure, Figure]:
    """The paper's Fig. 4 for one trial (3D, :func:`trial_3d_figure`), and the box speeds over time
    (2D, :func:`speed_figure`).

    ``arrays``: a ``trial/1`` npz (``t`` (T,) [s], ``ee`` (T, 3) [m], ``box_position`` (T, 3) [m],
    ``box_orientation`` (T, 4) w x y z, ``box_position_est`` (T, 3) [m], ``contact`` (T,), optionally
    ``clearance`` (T,) [m], ``box_linvel``/``box_angvel`` (T, 3)). ``offset`` is the Γ reference point
    in the box frame [m], ``box_half`` the box half sizes [m]. ``info``: the trial's JSON, whose
    ``link_clearance`` names the links (the columns of the npz's ``link_clearance`` (T, L)) so that
    the speed plot can name the link closest at the closest approach (:func:`closest_link_at`).
    """
    k_close = closest_approach(arrays)
    fig3d = trial_3d_figure(
        arrays,
        shape,
        safety_factor,
        offset,
        box_half,
        k_close,
        title=title,
        points=points,
        snapshots=snapshots,
        grid=grid,
        target=target,
    )
    return fig3d, speed_figure(arrays, k_close, points, link=closest_link_at(arrays, info, k_close))


def closest_link_at(arrays: Mapping[str, np.ndarray], info: Mapping[str, Any], k: int) -> str | None:
    """The link of least clearance at sample ``k``: the npz's ``link_clearance`` (T, L) with the link
    names of the JSON's ``link_clearance`` (same order), else the JSON's ``closest_link``; None for
    trials that record neither."""
    names = list(info.get("link_clearance") or {})
    lc = arrays.get("link_clearance")
    if lc is not None and lc.ndim == 2 and lc.shape == (arrays["t"].size, len(names)) and names:
        return str(names[int(np.argmin(lc[k]))])
    closest = info.get("closest_link")
    return closest if isinstance(closest, str) else None


def closest_approach(arrays: Mapping[str, np.ndarray]) -> int:
    """Index of the least clearance (logged), else of the least end-effector–box-centre distance."""
    t = arrays["t"]
    if "clearance" in arrays and arrays["clearance"].shape == t.shape:
        return int(np.argmin(arrays["clearance"]))
    return int(np.argmin(np.linalg.norm(arrays["ee"] - arrays["box_position"], axis=1)))


def snapshot_indices(n: int, k_close: int, snapshots: int) -> list[int]:
    """About ``snapshots`` sample indices of a series of ``n``, spread out, always with ``k_close``."""
    ks = sorted({0, k_close, n - 1} | set(np.linspace(0, n - 1, snapshots).astype(int).tolist()))
    if len(ks) > snapshots:
        rest = [k for k in ks if k != k_close]
        pick = np.linspace(0, len(rest) - 1, max(snapshots - 1, 1)).round().astype(int)
        ks = sorted({k_close, *(rest[i] for i in pick)})
    return ks


def trial_3d_figure(
    arrays: Mapping[str, np.ndarray],
    shape: Shape,
    safety_factor: npt.ArrayLike,
    offset: np.ndarray,
    box_half: np.ndarray,
    k_close: int,
    *,
    title: str,
    points: int = 160,
    snapshots: int = 3,
    grid: tuple[int, int] = (28, 14),
    target: Sequence[float] | None = None,
) -> Figure:
    """End-effector path, box reference-point path (true and filtered), the box outline and its frame
    axes at ``snapshots`` times including the closest approach ``k_close``, its Γ envelope (η applied)
    at the closest approach, contact samples and the target."""
    t, ee = arrays["t"], arrays["ee"]
    ref, R = reference_points(arrays["box_position"], arrays["box_orientation"], offset)
    ks = snapshot_indices(t.size, k_close, snapshots)
    _, ee_s = resample(t, ee, points)
    _, ref_s = resample(t, ref, points)
    _, est_s = resample(t, arrays["box_position_est"] + R @ offset, points)
    data: list[dict[str, Any]] = [
        scatter3d("end-effector", ee_s, line={"color": "#d62728", "width": 5}),
        scatter3d("box (true)", ref_s, line={"color": "#1f77b4", "width": 4}),
        scatter3d("box (filtered)", est_s, line={"color": "#17becf", "width": 2, "dash": "dash"}),
    ]
    outline = np.concatenate([box_outline(arrays["box_position"][k], R[k], box_half) for k in ks])
    data.append(scatter3d("box outline", outline, line={"color": "#555555", "width": 3}))
    data += box_frame_traces(ref[ks], R[ks], float(np.max(box_half)))
    # the envelope at the closest approach only (the same shape at other poses would triple the data)
    S = envelope_surface(shape, safety_factor, grid) @ R[k_close].T + ref[k_close]
    data.append(mesh(f"Γ = 1 envelope (η) at t = {t[k_close]:.2f} s, closest approach", S, 0.4))
    contact = np.asarray(arrays["contact"]).astype(bool)
    if contact.any():
        marker = {"color": "#000000", "size": 3, "symbol": "x"}
        data.append(scatter3d("contact", ee[contact], mode="markers", marker=marker))
    if target is not None:
        data.append(marker3d("target x*", target, {"color": "#d62728", "size": 5, "symbol": "diamond"}))
    return _figure_3d(data, title, 520)


def box_frame_traces(origins: np.ndarray, R: np.ndarray, length: float) -> list[dict[str, Any]]:
    """The box frame's x, y, z axes (red, green, blue) of ``length`` [m] at origins (S, 3), rotations
    (S, 3, 3): one ``scatter3d`` trace per axis, NaN between the snapshots, one legend entry."""
    traces = []
    for j, (name, color) in enumerate((("x", "#e41a1c"), ("y", "#4daf4a"), ("z", "#377eb8"))):
        seg = np.full((3 * len(origins), 3), np.nan)
        seg[0::3] = origins
        seg[1::3] = origins + length * R[:, :, j]
        traces.append(
            scatter3d(
                f"box frame {name}",
                seg,
                legendgroup="frame",
                showlegend=j == 0,
                line={"color": color, "width": 4},
            )
        )
    return traces


def speed_figure(
    arrays: Mapping[str, np.ndarray], k_close: int, points: int = 160, *, link: str | None = None
) -> Figure:
    """Box |v| [m/s], end-effector |v| [m/s] and box |ω| [deg/s] over time, closest approach marked
    (and labelled with the closest ``link`` when given)."""
    t = arrays["t"]
    v, w = box_speeds(arrays)
    ts, vs = resample(t, np.column_stack([v, np.rad2deg(w)]), max(points, 200))
    ee_speed = np.linalg.norm(np.gradient(arrays["ee"], t, axis=0), axis=1)
    _, es = resample(t, ee_speed, max(points, 200))
    return {
        "data": [
            scatter2d("box |v| [m/s]", ts, vs[:, 0], line={"color": "#1f77b4"}),
            scatter2d("end-effector |v| [m/s]", ts, es, line={"color": "#d62728"}),
            scatter2d("box |ω| [deg/s]", ts, vs[:, 1], yaxis="y2", line={"color": "#9467bd", "dash": "dot"}),
        ],
        "layout": _base_layout(
            "Speeds over time",
            xaxis=_axis("t [s]"),
            yaxis=_axis("linear speed [m/s]", rangemode="tozero"),
            yaxis2={**_axis("angular speed [deg/s]", rangemode="tozero"), "overlaying": "y", "side": "right"},
            shapes=[
                {
                    "type": "line",
                    "x0": float(t[k_close]),
                    "x1": float(t[k_close]),
                    "yref": "paper",
                    "y0": 0,
                    "y1": 1,
                    "line": {"color": "#999999", "dash": "dash", "width": 1},
                }
            ],
            annotations=[]
            if link is None
            else [
                {
                    "x": float(t[k_close]),
                    "xref": "x",
                    "y": 1,
                    "yref": "paper",
                    "yanchor": "bottom",
                    "text": f"closest: {label(link)}",
                    "showarrow": False,
                    "font": {"size": 11, "color": "#555555"},
                }
            ],
            height=340,
            margin={"l": 55, "r": 60, "t": 40, "b": 40},
        ),
    }


# --------------------------------------------------------------------------- SEDS


def as_model(model: SedsModel | Mapping[str, Any]) -> SedsModel:
    """A :class:`SedsModel`, from a ``seds/1`` object if need be (validated by ``SedsModel.from_json``)."""
    return model if isinstance(model, SedsModel) else SedsModel.from_json(model)


def streamlines(
    model: SedsModel | Mapping[str, Any],
    lo: np.ndarray,
    hi: np.ndarray,
    seeds: int,
    steps: int,
    plane: tuple[int, int],
    fixed: np.ndarray,
) -> np.ndarray:
    """Streamlines of ``f`` in the plane of dims ``plane`` through ``fixed``: (M*(steps+1), 2) with NaN rows.

    Fixed-length steps along the normalised in-plane field ``f`` (:meth:`SedsModel.f`, eq. 8) from a
    ``seeds`` x ``seeds`` grid over ``[lo, hi]`` (2,) each, all seeds at once.
    """
    m = as_model(model)
    i, j = plane
    g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], seeds), np.linspace(lo[1], hi[1], seeds)), -1)
    P = g.reshape(-1, 2)
    h = 0.8 * float(np.max(hi - lo)) / seeds / max(steps / 4, 1)
    path = np.empty((steps + 1, P.shape[0], 2))
    path[0] = P
    X = np.tile(fixed, (P.shape[0], 1)).astype(float)
    for s in range(steps):
        X[:, i], X[:, j] = P[:, 0], P[:, 1]
        f = m.f(X)[:, [i, j]]
        n = np.linalg.norm(f, axis=1, keepdims=True)
        P = P + h * np.where(n > 1e-12, f / np.maximum(n, 1e-12), 0.0)
        path[s + 1] = P
    lines = np.concatenate([path, np.full((1, P.shape[0], 2), np.nan)], axis=0)
    return lines.transpose(1, 0, 2).reshape(-1, 2)


def seds_figures(
    model: SedsModel | Mapping[str, Any],
    demos: Sequence[np.ndarray] | None,
    *,
    seeds: int = 12,
    steps: int = 36,
    dt: float = 0.01,
    rollout_steps: int = 600,
    points: int = 160,
) -> list[Figure]:
    """Streamlines in 2D (plane of the first two dims through the attractor,
    :func:`seds_streamline_figure`) and, for 3D models, rollouts from the demonstrations' starts next
    to the demonstrations: seen from the side (x–z, 2D, :func:`seds_side_figure`) and in 3D
    (:func:`seds_rollout_figure`, drawn on demand: ``"lazy": True``). ``demos``: trajectories
    (T_i, d) [m]."""
    m = as_model(model)
    pts = [np.asarray(x, float) for x in (demos or [])]
    figs = [seds_streamline_figure(m, pts, seeds=seeds, steps=steps, points=points)]
    if m.dim == 3:
        roll = seds_rollouts(m, pts, dt=dt, rollout_steps=rollout_steps)
        figs.append(seds_side_figure(m, pts, roll, points=points))
        figs.append(seds_rollout_figure(m, pts, dt=dt, rollout_steps=rollout_steps, points=points, roll=roll))
    return figs


def seds_rollouts(
    m: SedsModel, demos: Sequence[np.ndarray], *, dt: float = 0.01, rollout_steps: int = 600
) -> np.ndarray:
    """Forward-Euler rollouts (:meth:`SedsModel.rollout`, step ``dt`` [s]) from the demonstrations'
    starts (the component means without demonstrations): (rollout_steps + 1, n_starts, d) [m]."""
    starts = np.array([x[0] for x in demos]) if demos else m.means
    return m.rollout(starts, dt=dt, max_points=rollout_steps + 1)


def _roll_lines(roll: np.ndarray, points: int) -> np.ndarray:
    """The rollouts (S, n, d) as one line of at most ``points`` samples each, NaN between."""
    step = max(1, roll.shape[0] // max(points, 1))
    return (
        np.concatenate([roll[::step], np.full((1, *roll.shape[1:]), np.nan)])
        .transpose(1, 0, 2)
        .reshape(-1, roll.shape[2])
    )


def seds_side_figure(
    m: SedsModel, demos: Sequence[np.ndarray], roll: np.ndarray, *, points: int = 160
) -> Figure:
    """The 3D rollouts ``roll`` (S, n, 3) [m] and the demonstrations seen from the side: x–z (2D)."""
    data = _demo_traces_2d(demos, (0, 2), points)
    r = _roll_lines(roll, points)
    data.append(scatter2d("SEDS rollouts", r[:, 0], r[:, 2], line={"color": "#1f77b4", "width": 2}))
    data.append(_attractor_2d(m.attractor, (0, 2)))
    return {
        "data": data,
        "layout": _base_layout(
            "SEDS rollouts, side view (x–z)",
            xaxis=_axis("x [m]"),
            yaxis=_axis("z [m]", scaleanchor="x"),
            height=420,
        ),
    }


def _demo_traces_2d(demos: Sequence[np.ndarray], axes: tuple[int, int], points: int) -> list[dict[str, Any]]:
    """One 2D line per demonstration (thinned to ``points``) on the coordinate ``axes``, one legend entry."""
    i, j = axes
    return [
        scatter2d(
            "demonstrations",
            x[:, i],
            x[:, j],
            legendgroup="demos",
            showlegend=n == 0,
            line={"color": "#d62728", "width": 2},
        )
        for n, x in enumerate(_thin(x, points) for x in demos)
    ]


def _attractor_2d(xs: np.ndarray, axes: tuple[int, int]) -> dict[str, Any]:
    """The attractor ``x*`` as a star marker on the coordinate ``axes``."""
    return {
        "type": "scatter",
        "mode": "markers",
        "name": "attractor x*",
        "x": [float(xs[axes[0]])],
        "y": [float(xs[axes[1]])],
        "marker": {"symbol": "star", "size": 14, "color": "#000000"},
    }


def _thin(x: np.ndarray, points: int) -> np.ndarray:
    """At most ``points`` rows of ``x``, evenly spaced, first and last included."""
    return x[np.linspace(0, len(x) - 1, min(points, len(x))).astype(int)]


def seds_streamline_figure(
    m: SedsModel, demos: Sequence[np.ndarray], *, seeds: int = 12, steps: int = 36, points: int = 160
) -> Figure:
    """Streamlines of ``f`` in the (x, y) plane through the attractor, the demonstrations, ``x*``."""
    xs = m.attractor
    cloud = np.concatenate(demos) if demos else m.means
    lo = np.minimum(cloud.min(axis=0), xs)
    hi = np.maximum(cloud.max(axis=0), xs)
    pad = 0.15 * np.maximum(hi - lo, 1e-3)
    lo, hi = lo - pad, hi + pad
    sl = streamlines(m, lo[:2], hi[:2], seeds, steps, (0, 1), xs)
    data: list[dict[str, Any]] = [
        scatter2d(
            "streamlines of f", sl[:, 0], sl[:, 1], line={"color": "#9ecae1", "width": 1}, hoverinfo="skip"
        )
    ]
    data += _demo_traces_2d(demos, (0, 1), points)
    data.append(_attractor_2d(xs, (0, 1)))
    plane = "" if m.dim == 2 else f" (slice z = {xs[2]:.3f} m)"
    return {
        "data": data,
        "layout": _base_layout(
            f"SEDS model, streamlines{plane}",
            xaxis=_axis("x [m]"),
            yaxis=_axis("y [m]", scaleanchor="x"),
            height=420,
        ),
    }


def seds_rollout_figure(
    m: SedsModel,
    demos: Sequence[np.ndarray],
    *,
    dt: float = 0.01,
    rollout_steps: int = 600,
    points: int = 160,
    roll: np.ndarray | None = None,
) -> Figure:
    """3D: forward-Euler rollouts (:func:`seds_rollouts`, or ``roll`` when given) from the
    demonstrations' starts, the demonstrations and ``x*``. An on-demand figure (``"lazy": True``):
    the page draws it when asked, a WebGL scene costs about a second without a GPU."""
    roll = seds_rollouts(m, demos, dt=dt, rollout_steps=rollout_steps) if roll is None else roll
    data = _lines_3d("demonstrations", "demos", demos, points, {"color": "#d62728", "width": 4})
    data.append(scatter3d("SEDS rollouts", _roll_lines(roll, points), line={"color": "#1f77b4", "width": 4}))
    data.append(marker3d("attractor x*", m.attractor, {"size": 5, "color": "#000000"}))
    return _figure_3d(data, "SEDS rollouts from the demonstrations' starts (3D)", 460, lazy=True)


# --------------------------------------------------------------------------- envelope


def _cloud_groups(shape: Superquadric, cloud: np.ndarray | None) -> list[tuple[str, str, np.ndarray]]:
    """``(name, colour, points)`` of the cloud's points inside and outside ``Γ = 1`` (non-empty ones)."""
    if cloud is None or not len(cloud):
        return []
    inside = shape.gamma(cloud) <= 1.0 + 1e-9
    out = []
    for mask, name, color in ((inside, "points inside", "#2ca02c"), (~inside, "points outside", "#d62728")):
        if mask.any():
            out.append((f"{name} ({int(mask.sum())})", color, cloud[mask]))
    return out


def envelope_figure(
    shape: Superquadric, cloud: np.ndarray | None, *, grid: tuple[int, int] = (28, 14), title: str = ""
) -> Figure:
    """The fitted envelope (Γ = 1, no safety factor) against its point cloud in 3D, in the cloud's
    frame. An on-demand figure (``"lazy": True``); :func:`envelope_projection_figure` is drawn at once."""
    S = envelope_surface(shape, 1.0, grid) @ shape.rotation.T + shape.center
    data: list[dict[str, Any]] = [mesh("Γ = 1", S, 0.35)]
    for name, color, P in _cloud_groups(shape, cloud):
        data.append(scatter3d(name, P, mode="markers", marker={"size": 2, "color": color}))
    return _figure_3d(data, title or "Envelope against its point cloud", 460, lazy=True)


#: The planes of :func:`envelope_projection_figure`: (horizontal, vertical) local axes.
PROJECTIONS = ((0, 1), (0, 2), (1, 2))


def envelope_outline(shape: Superquadric, axes: tuple[int, int], n: int = 181) -> np.ndarray:
    """The outline of ``Γ = 1`` seen along the remaining local axis, in the shape's frame: (n, 2) [m].

    For ``Γ = Σ (u_i / a_i)^p_i`` the projection onto the plane of local axes ``(i, j)`` is the
    superellipse ``(u_i / a_i)^p_i + (u_j / a_j)^p_j = 1`` (the maximum over the third coordinate
    is at 0), traced at :meth:`~Superquadric.boundary_radius` along ``n`` directions."""
    i, j = axes
    powers = shape.powers or (2,) * shape.dim
    flat = Superquadric(half_axes=(shape.half_axes[i], shape.half_axes[j]), powers=(powers[i], powers[j]))
    phi = np.linspace(0, 2 * np.pi, n)
    d = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    return flat.boundary_radius(d)[:, None] * d


def envelope_projection_figure(shape: Superquadric, cloud: np.ndarray | None, *, title: str = "") -> Figure:
    """The envelope against its point cloud in the shape's own frame (centre at 0, axes along its
    half axes), seen along each axis: three 2D views (u1–u2, u1–u3, u2–u3) of the cloud's points
    (inside green, outside red) with the outline of ``Γ = 1`` (:func:`envelope_outline`). A point
    outside the outline in any view is outside the envelope."""
    local = [(name, color, shape.to_local(P)) for name, color, P in _cloud_groups(shape, cloud)]
    data: list[dict[str, Any]] = []
    layout = _base_layout(title or "Envelope against its point cloud, in the envelope's frame", height=400)
    names = ("u1", "u2", "u3")
    for k, (i, j) in enumerate(PROJECTIONS):
        sfx = "" if k == 0 else str(k + 1)
        o = envelope_outline(shape, (i, j))
        data.append(
            scatter2d(
                "Γ = 1",
                o[:, 0],
                o[:, 1],
                xaxis=f"x{sfx}",
                yaxis=f"y{sfx}",
                legendgroup="outline",
                showlegend=k == 0,
                line={"color": "#1f77b4", "width": 2},
                hoverinfo="skip",
            )
        )
        for name, color, U in local:
            data.append(
                scatter2d(
                    name,
                    U[:, i],
                    U[:, j],
                    mode="markers",
                    xaxis=f"x{sfx}",
                    yaxis=f"y{sfx}",
                    legendgroup=name,
                    showlegend=k == 0,
                    marker={"size": 3, "color": color},
                )
            )
        lo, hi = k / 3 + 0.02, (k + 1) / 3 - 0.04
        layout[f"xaxis{sfx}"] = _axis(f"{names[i]} [m]", domain=[lo, hi], anchor=f"y{sfx}")
        layout[f"yaxis{sfx}"] = _axis(f"{names[j]} [m]", anchor=f"x{sfx}", scaleanchor=f"x{sfx}")
    return {"data": data, "layout": layout}


# --------------------------------------------------------------------------- LASA


def lasa_figure(
    per_shape: Mapping[str, Mapping[str, Any]], key: str, reference: float | None, unit: str
) -> Figure:
    """One LASA figure per shape (markers) with the published reference mean as a line."""
    names = list(per_shape)
    vals = [per_shape[s].get(key) for s in names]
    data: list[dict[str, Any]] = [
        {
            "type": "scatter",
            "mode": "markers",
            "name": f"ours: {key}",
            "x": [label(s) for s in names],
            "y": [v if isinstance(v, int | float) else None for v in vals],
            "marker": {"size": 10, "color": "#1f77b4"},
        }
    ]
    shapes = []
    if reference is not None:
        shapes.append(
            {
                "type": "line",
                "xref": "paper",
                "x0": 0,
                "x1": 1,
                "y0": reference,
                "y1": reference,
                "line": {"color": "#d62728", "dash": "dash"},
            }
        )
        data.append(
            {
                "type": "scatter",
                "mode": "lines",
                "name": f"published mean {reference:g}",
                "x": [None],
                "y": [None],
                "line": {"color": "#d62728", "dash": "dash"},
            }
        )
    return {
        "data": data,
        "layout": _base_layout(
            f"LASA benchmark: {label(key)} per shape",
            xaxis=_axis("shape"),
            yaxis=_axis(f"{label(key)} [{unit}]", rangemode="tozero"),
            shapes=shapes,
            height=320,
        ),
    }


# --------------------------------------------------------------------------- reach task


def reach_figure(
    paths: Sequence[tuple[str, int, bool, np.ndarray]],
    nominal: Mapping[int, np.ndarray],
    demos: Sequence[np.ndarray] | None,
    target: np.ndarray,
    meets: Mapping[int, np.ndarray] | None = None,
    *,
    points: int = 160,
) -> Figure:
    """3D: the reach task's executed flange paths with the demonstrations and the nominal paths.

    ``paths``: ``(mode, trial index, success, ee (T, 3) [m])`` per trial drawn, one legend entry per
    mode (failures dotted); ``nominal``: trial index -> the model's obstacle-free rollout (T', 3)
    from that trial's start (the path the box was timed against); ``demos``: (N_i, 3) positions
    per demonstration (None: not given); ``target`` (3,) the attractor; ``meets``: trial index ->
    the planned meeting point (3,).
    """
    data = _lines_3d("demonstrations", "demos", demos or [], points, {"color": "#d62728", "width": 5})
    data += _lines_3d(
        "nominal (obstacle-free rollout)",
        "nominal",
        [x for _i, x in sorted(nominal.items())],
        points,
        {"color": "#555555", "width": 2, "dash": "dash"},
    )
    seen: set[str] = set()
    for k, (mode, i, ok, x) in enumerate(paths):
        data.append(
            scatter3d(
                label(mode),
                _thin(np.asarray(x), points),
                legendgroup=label(mode),
                showlegend=mode not in seen,
                hovertext=label(f"{mode} trial {i}: {'success' if ok else 'failure'}"),
                line={"color": mode_color(mode, k), "width": 4, "dash": "solid" if ok else "dot"},
            )
        )
        seen.add(mode)
    if meets:
        M = np.array([meets[i] for i in sorted(meets)])
        data.append(
            scatter3d("planned meeting points", M, mode="markers", marker={"size": 4, "color": "#9467bd"})
        )
    data.append(marker3d("target x*", np.asarray(target, float), {"size": 6, "color": "#000000"}))
    return _figure_3d(
        data, "Reach task: executed flange paths (failures dotted), nominal paths, demonstrations", 520
    )
