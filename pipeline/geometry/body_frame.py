"""The slid object's Γ-envelope in the object's body frame: the one mapping the simulation and the report use.

An ``envelope/1`` file was fitted to a point cloud of the object at some pose in the cloud's
frame; its own position and yaw are that pose and are not used. :func:`envelope_in_body_frame`
puts the shape into the object's body frame (origin at the object's centre, z up) by the rules
below; :mod:`pipeline.sim.envelope` calls it with the simulation's config (the controller's rows),
:mod:`pipeline.report.obstacle` with the values of a run's ``run.json`` (the page's drawing), so
the page draws the envelope where the trial put it.

Superquadrics (and ellipsoids), the box:

* the local axes are matched to the box's: the one most aligned with the cloud's vertical is the
  box's z, the shorter of the other two the box's x (for a box no longer in x than in y);
* the powers are capped at ``max_power`` (0: no cap);
* the reference point goes where the file's ``reference`` says: ``"base"`` on the table under the
  box centre (offset ``(0, 0, −h/2)``, the paper's convention), ``"centre"`` at the box centre. A
  file without ``reference`` is ``"centre"`` (:data:`DEFAULT_REFERENCE`: what the simulation, and so
  every trial so far, did);
* with ``anchor = "base"`` a centre-referenced envelope is re-anchored the paper's way: reference on
  the table, z half axis = the envelope's top above the table.

Capsules (a pole lying on the table): the capsule's axis (its local z) becomes the body's y axis
(quaternion ``(√½, −√½, 0, 0)``, a −90° turn about x), its reference point is its centre (the
body origin; ``reference`` and ``anchor`` do not apply), powers are 2, and the object's size in the
body frame is ``(2r, 2(h + r), 2r)`` — the scene builds a capsule geom of that radius and half
length lying on the table, the body origin ``r`` above it.

The paper's box and the defaults (Khansari-Zadeh & Billard 2012, Sec. IV) are defined once in
:mod:`pipeline.geometry.paper` (re-exported here): :data:`PAPER_BOX_SIZE`, :data:`PAPER_ETA`,
:data:`PAPER_ENVELOPE`, :data:`DEFAULT_REFERENCE`, ...; the simulation's config defaults and the
report's fallbacks are these.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.errors import DataError
from pipeline.geometry.capsule import Capsule
from pipeline.geometry.kinds import shape_from_json
from pipeline.geometry.paper import (
    ANCHORS,
    DEFAULT_ANCHOR,
    DEFAULT_MAX_POWER,
    DEFAULT_REFERENCE,
    PAPER_BOX_SIZE,
    PAPER_ENVELOPE,
    PAPER_ETA,
)

__all__ = [
    "ANCHORS",
    "CAPSULE_QUAT",
    "DEFAULT_ANCHOR",
    "DEFAULT_MAX_POWER",
    "DEFAULT_REFERENCE",
    "PAPER_BOX_SIZE",
    "PAPER_ENVELOPE",
    "PAPER_ETA",
    "BoxEnvelope",
    "envelope_in_body_frame",
]

#: the capsule's orientation in the body frame: its axis (local z) along the body's y
CAPSULE_QUAT: tuple[float, float, float, float] = (math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0)


@dataclass(frozen=True)
class BoxEnvelope:
    """The object's envelope in its body frame (before the safety factor η).

    ``half_axes`` (3,) [m] and ``powers`` (3,): the per-axis lengths and powers of Γ's terms along
    the envelope's local axes (a superquadric's half axes and powers; a capsule's radius on every
    axis and powers 2, :mod:`pipeline.geometry.shapes`); ``offset`` (3,) [m] the Γ reference point in
    the body frame; ``quat`` (4,) envelope orientation in the body frame (w x y z; identity: the axes
    are matched); ``reference``: ``"base"`` (on the table under the box centre) or ``"centre"``;
    ``kind``: ``"superquadric"`` or ``"capsule"``; ``half_length`` [m] a capsule's segment (0 else);
    ``size`` (3,) [m] the object's full dimensions in the body frame when the envelope defines them
    (a capsule: ``(2r, 2(h + r), 2r)``), None for a box (its size is the config's).
    """

    half_axes: tuple[float, float, float]
    powers: tuple[float, float, float]
    offset: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    reference: str = "base"
    kind: str = "superquadric"
    half_length: float = 0.0
    size: tuple[float, float, float] | None = None


def _matched_axes(
    a0: np.ndarray, p0: np.ndarray, R: np.ndarray, box_size: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Half axes and powers reordered to the box's axes: the local axis most aligned with the
    cloud's vertical is z, the shorter (or longer, for a box longer in x) of the others x."""
    iz = int(np.argmax(np.abs(R[2])))
    rest = [i for i in range(3) if i != iz]
    short_first = box_size[0] <= box_size[1]
    rest.sort(key=lambda i: a0[i], reverse=not short_first)
    order = [rest[0], rest[1], iz]
    return a0[order], p0[order]


def envelope_in_body_frame(
    shape: Mapping[str, Any],
    box_size: tuple[float, float, float] = PAPER_BOX_SIZE,
    max_power: int = DEFAULT_MAX_POWER,
    anchor: str = DEFAULT_ANCHOR,
    where: str = "shape",
) -> BoxEnvelope:
    """The object's Γ in its body frame from an ``envelope/1`` JSON (or a bare shape dict, or one
    under a ``"shape"`` key), by the rules of the module docstring.

    ``box_size`` (3,) [m] the box's full dimensions (the config's); ``max_power`` the power cap (0:
    none); ``anchor`` ``"base"`` or ``"as-fitted"``. Raises :class:`DataError` naming ``where`` for a
    shape that does not parse, is not 3D, or has an unknown ``reference``.
    """
    obj = shape.get("shape", shape) if isinstance(shape, Mapping) else shape
    if not isinstance(obj, Mapping):
        raise DataError(f"{where}: expected a JSON object with the envelope's shape")
    if anchor not in ANCHORS:
        raise DataError(f"{where}: unknown anchor {anchor!r} (expected one of {', '.join(ANCHORS)})")
    sq = shape_from_json(obj, where=where)
    if sq.dim != 3:
        raise DataError(f"{where}: the object's envelope must be 3D, got dimension {sq.dim}")
    if isinstance(sq, Capsule):
        r, h = sq.radius, sq.half_length
        return BoxEnvelope(
            half_axes=(r, r, r),
            powers=(2.0, 2.0, 2.0),
            offset=(0.0, 0.0, 0.0),
            quat=CAPSULE_QUAT,
            reference="centre",
            kind="capsule",
            half_length=h,
            size=(2 * r, 2 * (h + r), 2 * r),
        )
    reference = str(obj.get("reference", shape.get("reference", DEFAULT_REFERENCE)))
    if reference not in ("centre", "center", "base"):
        raise DataError(f"{where}: unknown reference {reference!r} (expected 'centre' or 'base')")
    a, p = _matched_axes(np.asarray(sq.half_axes, float), np.asarray(sq.powers, float), sq.rotation, box_size)
    if max_power:
        p = np.minimum(p, max_power)
    h = box_size[2]
    off_z = -h / 2 if reference == "base" else 0.0
    if anchor == "base" and reference != "base":
        # the paper's construction: reference point on the table under the box centre, z half
        # axis = the envelope's top above the table (so Γ's level sets slant up over the box
        # and the arm is pushed up and over rather than back)
        a = a.copy()
        a[2] = h / 2 + a[2]
        off_z = -h / 2
        reference = "base"
    return BoxEnvelope(
        half_axes=(float(a[0]), float(a[1]), float(a[2])),
        powers=(float(p[0]), float(p[1]), float(p[2])),
        offset=(0.0, 0.0, float(off_z)),
        reference="base" if reference == "base" else "centre",
    )
