"""The shape classes by kind (:mod:`pipeline.geometry.shapes`): one type and one JSON reader for all."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pipeline.errors import DataError
from pipeline.geometry.capsule import Capsule
from pipeline.geometry.superquadric import Superquadric

__all__ = ["Shape", "shape_from_json"]

#: an obstacle shape of any kind
Shape = Superquadric | Capsule


def shape_from_json(obj: Mapping[str, Any], where: str = "shape") -> Shape:
    """The shape of an ``envelope/1`` object (or a bare shape dict) by its ``kind``: ``capsule``
    (``radius``, ``half_length``), else a superquadric (``half_axes``, ``powers``; ``kind``
    ``superquadric``, ``ellipsoid`` or absent). Raises :class:`DataError` naming ``where``."""
    if not isinstance(obj, Mapping):
        raise DataError(f"{where}: expected a JSON object with the shape")
    kind = obj.get("kind")
    if kind == "capsule":
        return Capsule.from_json(dict(obj), where=where)
    if kind not in (None, "superquadric", "ellipsoid"):
        raise DataError(f"{where}: unknown shape kind {kind!r} (expected superquadric, ellipsoid or capsule)")
    return Superquadric.from_json(dict(obj), where=where)
