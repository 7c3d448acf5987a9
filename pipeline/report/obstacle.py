"""The box and its Γ envelope as a run used them: shape, safety factor η, reference-point offset.

Read from the run's ``run.json`` when it says (``shape`` as an ``envelope/1`` object or a path,
``config.box.size``, ``config.avoidance.eta``, ``max_power``, ``anchor``), else the paper's values
(:mod:`pipeline.geometry.paper`: box 0.11 x 0.33 x 0.23 m, envelope ``a = (0.055, 0.165, 0.23)``,
``p = (2, 2, 4)``, ``η = (3.5, 2.0, 1.5)``, reference point on the table under the box centre). The
envelope goes into the box's body frame by the simulation's own rules,
:func:`pipeline.geometry.body_frame.envelope_in_body_frame` (axes matched to the box, the power
cap, ``reference`` base/centre — a file without one is ``"centre"``, as in the simulation — and the
paper's re-anchoring; a capsule lies along the body's y axis): the page draws the envelope where
the trial put it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.artifacts import load_json
from pipeline.errors import DataError
from pipeline.geometry.body_frame import envelope_in_body_frame
from pipeline.geometry.capsule import Capsule
from pipeline.geometry.paper import (
    ANCHORS,
    DEFAULT_ANCHOR,
    DEFAULT_MAX_POWER,
    PAPER_BOX_SIZE,
    PAPER_ENVELOPE,
    PAPER_ETA,
)
from pipeline.geometry.superquadric import Superquadric
from pipeline.report.hooks import EnvelopeMapper

#: kept for existing importers: the paper's values (:mod:`pipeline.geometry.paper`)
DEFAULT_BOX_SIZE = PAPER_BOX_SIZE
DEFAULT_SHAPE = PAPER_ENVELOPE
DEFAULT_ETA = PAPER_ETA


class BodyFrameCapsule(Capsule):
    """A capsule posed in the object's body frame whose :meth:`boundary_radius` takes body-frame
    directions: the page draws envelope surfaces along body-frame directions (``envelope_surface``),
    and a capsule's own axis is not a body axis (it lies along the body's y)."""

    def boundary_radius(self, directions: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0) -> np.ndarray:
        """Distance to Γ = 1 along body-frame directions (..., 3) (the safety factor per capsule axis)."""
        return super().boundary_radius(np.asarray(directions, float) @ self.rotation, safety_factor)


@dataclass(frozen=True)
class BoxGeometry:
    """shape: Γ envelope in the reference frame (no pose; a capsule is a :class:`BodyFrameCapsule`,
    its axis along the body's y); eta (3,); offset (3,) reference point in the box body frame
    [m]; half (3,) the object's half sizes [m]; frame: the shape's frame id (input)."""

    shape: Superquadric | Capsule
    eta: np.ndarray
    offset: np.ndarray
    half: np.ndarray
    frame: str
    source: str


def _find(cfg: Any, keys: tuple[str, ...]) -> Any:
    """The first value under one of ``keys`` in a nested mapping (``box`` table searched first)."""
    if not isinstance(cfg, Mapping):
        return None
    box = cfg.get("box")
    for scope in (box, cfg):
        if isinstance(scope, Mapping):
            for k in keys:
                if k in scope:
                    return scope[k]
    for v in cfg.values():
        if isinstance(v, Mapping):
            found = _find(v, keys)
            if found is not None:
                return found
    return None


def _vec3(v: Any, where: str, name: str) -> np.ndarray | None:
    if v is None:
        return None
    if isinstance(v, int | float) and not isinstance(v, bool):
        v = [v, v, v]
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise DataError(f"{where}: {name} must be 3 numbers, got {v!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise DataError(f"{where}: {name} must be 3 finite positive numbers, got {v!r}")
    return a


def _shape_source(
    run_info: Mapping[str, Any], shape_json: Mapping[str, Any] | None, where: str
) -> tuple[Mapping[str, Any], str]:
    """The envelope JSON the run used (``run.json``'s ``shape`` file or object), else ``--shape``,
    else the paper's box."""
    obj: Any = run_info.get("shape")
    if isinstance(obj, str) and Path(obj).is_file():
        return load_json(obj, "envelope"), obj
    if isinstance(obj, Mapping) and "half_axes" in obj:
        return obj, where
    if shape_json is not None:
        return shape_json, "--shape"
    return {**PAPER_ENVELOPE, "frame": "box"}, "defaults (the paper's box)"


def box_geometry(
    run_info: Mapping[str, Any],
    shape_json: Mapping[str, Any] | None = None,
    where: str = "run.json",
    *,
    mapper: EnvelopeMapper | None = None,
) -> BoxGeometry:
    """The box geometry of a run, as its controller saw it.

    With a ``mapper`` (the simulation's, :class:`~pipeline.report.hooks.SimHooks`), the envelope
    is mapped to the box's body frame by the simulation's own rules (axes matched to the box,
    power cap, ``reference`` base/centre) under the run's config. Without one, or when the
    mapper cannot read the run's config, by the rules in this module's docstring.
    """
    cfg = run_info.get("config", {}) if isinstance(run_info.get("config"), Mapping) else {}
    shape_obj, source = _shape_source(run_info, shape_json, where)
    frame = str(shape_obj.get("frame", "box"))
    # the simulation's mapping carries no shape kind: a capsule is mapped here (by the same function)
    capsule = shape_obj.get("kind") == "capsule"
    mapped = mapper(cfg, shape_obj, where, source) if mapper is not None and not capsule else None
    if mapped is not None:
        shape = Superquadric(half_axes=mapped.half_axes, powers=mapped.powers)
        return BoxGeometry(
            shape, mapped.eta, mapped.offset, mapped.half, frame, f"{source}, mapped by {mapped.by}"
        )
    return _local_geometry(cfg, shape_obj, source, frame, where)


def _local_geometry(
    cfg: Mapping[str, Any], shape_obj: Mapping[str, Any], source: str, frame: str, where: str
) -> BoxGeometry:
    """The envelope in the box's body frame by :func:`pipeline.geometry.body_frame.envelope_in_body_frame`
    under the values found in the run's config (the paper's and the simulation's defaults else)."""
    size = _vec3(_find(cfg, ("size", "box_size")), where, "box size")
    size = np.asarray(PAPER_BOX_SIZE) if size is None else size
    eta = _vec3(_find(cfg, ("safety_factor", "eta")), where, "safety factor")
    eta = np.asarray(PAPER_ETA) if eta is None else eta
    cap = _find(cfg, ("max_power",))
    if not (isinstance(cap, int) and not isinstance(cap, bool) and (cap == 0 or cap >= 2)):
        cap = DEFAULT_MAX_POWER
    anchor = _find(cfg, ("anchor",))
    anchor = anchor if anchor in ANCHORS else DEFAULT_ANCHOR
    env = envelope_in_body_frame(
        shape_obj, (float(size[0]), float(size[1]), float(size[2])), cap, anchor, where=f"{source} shape"
    )
    shape: Superquadric | Capsule
    if env.kind == "capsule":
        shape = BodyFrameCapsule(env.half_axes[0], env.half_length, orientation=env.quat)
        size = np.asarray(env.size, float)
    else:
        shape = Superquadric(half_axes=env.half_axes, powers=tuple(int(p) for p in env.powers))
    return BoxGeometry(shape, eta, np.asarray(env.offset, float), size / 2, frame, source)


def describe(g: BoxGeometry) -> str:
    e = ", ".join(f"{v:.3g}" for v in g.eta)
    vol = g.shape.volume()
    if isinstance(g.shape, Capsule):
        r, h = g.shape.radius, g.shape.half_length
        return f"capsule r = {r:.3g} m, half length {h:.3g} m, η = ({e}), envelope volume {vol * 1e3:.3g} L (η = 1)"
    a = ", ".join(f"{v:.3g}" for v in g.shape.half_axes)
    p = ", ".join(str(v) for v in g.shape.powers or ())
    return f"a = ({a}) m, p = ({p}), η = ({e}), envelope volume {vol * 1e3:.3g} L (η = 1)"
