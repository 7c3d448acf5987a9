"""The ``envelope/1`` artifact: one JSON object with the shape and how it was fitted.

Layout (top level; :meth:`Superquadric.from_json` reads the shape fields directly)::

    {"schema": "envelope/1", "created", "version", "params": {...}, "inputs": [{file, format, topic, ...}],
     "kind": "superquadric" | "ellipsoid", "dim": d, "half_axes": [d] (m), "powers": [d] (even ints),
     "position": [d] (m, the Γ reference point), "orientation": quaternion [w, x, y, z] (3D) | angle (2D) | null,
     "frame": frame id, "reference": "centre" | "base", "units": "m",
     "fit": {"tightness", "volume", "hull_volume", "gamma_max", "margin", "points_used", "trimmed", ...}}

``Γ(x) = Σ_i (x̃_i / a_i)^{p_i}`` with ``x̃ = Rᵀ (x − position)``; every fitted point has ``Γ <= 1``.

A capsule (``pipeline envelope --shape capsule``) has ``"kind": "capsule"`` and, instead of
``half_axes`` and ``powers``, ``"radius"`` r (m) and ``"half_length"`` h (m) of its axis segment along
the local z axis (the third column of ``orientation``'s rotation); ``position`` is its centre,
``reference`` is ``"centre"``: ``Γ = (dist(x̃, segment) / r)²`` (:mod:`pipeline.geometry.capsule`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from pipeline.artifacts import load_json, make_header, save_json
from pipeline.errors import SchemaError
from pipeline.geometry.envelope import EnvelopeFit
from pipeline.geometry.kinds import Shape, shape_from_json
from pipeline.geometry.superquadric import Superquadric


def envelope_document(
    fit: EnvelopeFit, params: dict[str, Any] | None = None, inputs: list[Any] | None = None
) -> dict[str, Any]:
    """The ``envelope/1`` JSON object of a fit (header + shape + statistics)."""
    doc = make_header("envelope", params=params, inputs=inputs)
    doc.update(fit.shape.to_json())
    doc["reference"] = fit.stats.get("reference", "centre")
    doc["units"] = "m"
    doc["fit"] = dict(fit.stats)
    return doc


def save_envelope(
    path: str | os.PathLike[str],
    fit: EnvelopeFit,
    params: dict[str, Any] | None = None,
    inputs: list[Any] | None = None,
) -> Path:
    """Write the ``envelope/1`` JSON atomically; return the path."""
    return save_json(path, envelope_document(fit, params, inputs))


def load_envelope(path: str | os.PathLike[str]) -> tuple[Shape, dict[str, Any]]:
    """Read an ``envelope/1`` file: ``(shape, whole document)`` (a :class:`Superquadric` or a
    :class:`~pipeline.geometry.capsule.Capsule` by its ``kind``); errors name the file."""
    doc = load_json(path, schema="envelope")
    shape = shape_from_json(doc, where=str(path))
    kind = doc.get("kind")
    if isinstance(shape, Superquadric) and kind is not None and kind != shape.kind:
        raise SchemaError(f"{path}: kind {kind!r} does not match its powers {list(shape.powers or ())}")
    return shape, doc
