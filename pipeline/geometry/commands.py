"""``pipeline envelope``: read a point cloud, fit a Γ-envelope that contains it, write ``envelope/1``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipeline.errors import DataError
from pipeline.geometry.capsule import Capsule
from pipeline.geometry.clouds import Cloud, read_cloud
from pipeline.geometry.envelope import REFERENCES, EnvelopeFit, fit_envelope
from pipeline.geometry.io import save_envelope


def _fmt(v: object) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in np.asarray(v, float).reshape(-1)) + ")"


def run_envelope(
    cloud: str,
    out: Path,
    *,
    topic: str | None = None,
    shape: str = "superquadric",
    index: int | None = None,
    window: str | None = None,
    trim: float | None = None,
    max_power: int | None = None,
    powers: str | None = None,
    reference: str = "centre",
    progress: Callable[[int, int, str], None] | None = None,
) -> list[str]:
    """Fit an envelope to ``cloud`` and write it to ``out`` (JSON, schema ``envelope/1``).

    See :func:`pipeline.geometry.envelope.fit_envelope` for ``shape``, ``trim``, ``max_power`` and
    ``reference``; :func:`pipeline.geometry.clouds.read_cloud` for ``topic``, ``index``, ``window``.
    ``powers``: fixed powers as a comma-separated string (``"2,2,4"``).
    Returns the lines to print. Nothing is written when reading or fitting fails.
    """
    out = Path(out)
    if out.suffix.lower() != ".json":
        raise DataError(f"{out}: output must be a .json file")
    if reference not in REFERENCES:
        raise DataError(f"unknown --reference {reference!r}; use one of {', '.join(REFERENCES)}")
    fixed = _parse_powers(powers)
    c = read_cloud(cloud, topic=topic, index=index, window=window)
    fit = fit_envelope(
        c.points,
        shape,
        max_power=16 if max_power is None else max_power,
        powers=fixed,
        reference=reference,
        trim=trim,
        frame=c.frame,
        where=str(cloud),
        progress=progress,
    )
    params = {
        "shape": shape,
        "reference": reference,
        "max_power": max_power,
        "powers": None if fixed is None else list(fixed),
        "trim": trim,
        "topic": topic,
        "index": index,
        "window": window,
    }
    save_envelope(out, fit, params=params, inputs=[c.source])
    return _summary(c, cloud, fit, reference, trim, out)


def _parse_powers(powers: str | None) -> tuple[int, ...] | None:
    """``"2,2,4"`` -> ``(2, 2, 4)``; None stays None (the checks of the values are fit_envelope's)."""
    if powers is None:
        return None
    try:
        return tuple(int(v) for v in powers.replace(" ", "").split(","))
    except ValueError:
        raise DataError(
            f"--powers must be comma-separated even integers like 2,2,4, got {powers!r}"
        ) from None


def _summary(
    c: Cloud, cloud: str, fit: EnvelopeFit, reference: str, trim: float | None, out: Path
) -> list[str]:
    """The lines ``pipeline envelope`` prints: points read, shape, tightness, containment."""
    s, st = fit.shape, fit.stats
    src = c.source
    lines = [
        f"read {src.get('points')} points ({c.dim}D, frame {c.frame!r}) from {cloud}"
        + (
            f", topic {src['topic']} message(s) {src['messages']} of {src['messages_on_topic']}"
            if "topic" in src
            else ""
        )
        + (f"; skipped {src['skipped_nonfinite']} non-finite points" if src.get("skipped_nonfinite") else ""),
    ]
    if st["trimmed"]:
        lines.append(
            f"robust mode: dropped {st['trimmed']} outliers ({trim:.3g}); the other {st['points_used']} are inside"
        )
    orient = _fmt(s.orientation) if s.orientation is not None else "none"
    if isinstance(s, Capsule):
        what = f"capsule: radius {s.radius:.4g} m, half length {s.half_length:.4g} m, axis {_fmt(st['axis'])}"
    else:
        what = f"{s.kind}: half axes {_fmt(s.half_axes)} m, powers {tuple(s.powers or ())}"
    lines += [
        f"{what}, reference point ({reference}) {_fmt(s.center)} m, orientation {orient}",
        f"tightness {st['tightness']:.3f} = volume {st['volume_above_base'] or st['volume']:.4g} m^{c.dim}"
        + (" (part above the base)" if reference == "base" else "")
        + f" / convex hull {st['hull_volume']:.4g} m^{c.dim} ({st['hull_vertices']} vertices)",
        f"containment verified on {st['points_used']} points: max Gamma {st['gamma_max']:.12f}, margin {st['margin']:.2e}"
        + (f" after {st['inflations']} float-error inflation(s)" if st["inflations"] else ""),
        f"wrote {out}",
    ]
    return lines
