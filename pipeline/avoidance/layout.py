"""The packed obstacle row shared by the numpy code and the compiled kernels, defined once.

The obstacle row (:func:`obstacle_row`, a :class:`pipeline.packed.PackedLayout`) is the packed form of one
:class:`~pipeline.avoidance.Obstacle` that the modulation and CBF kernels read, for dimension d:

``c`` centre (d) · ``R`` world-from-obstacle rotation, row major (d²) · ``scale`` η·a (d) ·
``p`` powers (d) · ``rho`` · ``sigma`` · ``v`` linear velocity (d) · ``W`` angular velocity as a
skew matrix, row major (d², so that ``ω × r = W r`` in any dimension) · ``tail`` (1.0 = tail
effect on) · ``tau`` extraction time [s] · ``exit`` index of the shortest scaled axis (the exit
direction at the centre, where ∇Γ = 0) · ``umax`` (d) the bound ``10^(250/p_i)`` on ``|x̃_i/(η_i a_i)|``
that keeps Γ and ∇Γ finite at any finite point (it changes Γ only beyond ~10^15 half axes) · ``kind``
the shape kind's code (:mod:`pipeline.geometry.shapes`: 0 superquadric, 1 capsule) · ``half_length``
L [m] of a capsule's segment along its last local axis (0 for a superquadric).

For a capsule ``scale`` is ``η r`` per axis and ``p`` is 2 on every axis: its Γ is the same sum of
terms on the axis coordinates ``w`` of :func:`pipeline.geometry.shapes.axis_coordinate`.

The kernels get the offsets as :class:`RowOffsets` (``obstacle_row(d).offsets``, a namedtuple of
ints): as an argument (the CBF kernels) or frozen as a compile-time constant (the modulation
kernels, the control tick); numpy code uses :meth:`~pipeline.packed.PackedLayout.slice` and
:meth:`~pipeline.packed.PackedLayout.view`.

Numba's on-disk cache does not notice a change of this module in the kernels that froze its
offsets; :mod:`pipeline.kernel_cache` does: a fingerprint of the layout modules (and of the
kernels other kernels call) is kept beside the cache, and the cached kernels are deleted (and
compile again) once one of them changes.
"""

from __future__ import annotations

import collections
import functools

import numpy as np
import numpy.typing as npt

from pipeline.geometry.shapes import CAPSULE, SUPERQUADRIC, umax
from pipeline.packed import PackedLayout

__all__ = ["ROW_FIELDS", "RowOffsets", "obstacle_row", "pack_row", "row_width", "scratch_size"]

#: fields of the obstacle row in order, with their length: "d" (the dimension), "d*d", or 1
ROW_FIELDS: tuple[tuple[str, str | int], ...] = (
    ("c", "d"),
    ("R", "d*d"),
    ("scale", "d"),
    ("p", "d"),
    ("rho", 1),
    ("sigma", 1),
    ("v", "d"),
    ("W", "d*d"),
    ("tail", 1),
    ("tau", 1),
    ("exit", 1),
    ("umax", "d"),
    ("kind", 1),
    ("half_length", 1),
)

#: offsets of the obstacle row's fields and its ``width``, as a namedtuple of ints (a numba
#: argument type and a constant that kernels can freeze)
RowOffsets = collections.namedtuple("RowOffsets", [name for name, _ in ROW_FIELDS] + ["width"])  # type: ignore[misc]


@functools.lru_cache(maxsize=16)
def obstacle_row(d: int) -> PackedLayout:
    """The packed obstacle row for dimension ``d`` (fields in the module docstring)."""
    sizes = {"d": d, "d*d": d * d}
    return PackedLayout(
        [(name, n if isinstance(n, int) else sizes[n]) for name, n in ROW_FIELDS], offsets_type=RowOffsets
    )


def pack_row(
    center: npt.ArrayLike,
    rotation: npt.ArrayLike,
    scale: npt.ArrayLike,
    powers: npt.ArrayLike,
    rho: float,
    sigma: float,
    tail: bool = False,
    tau: float = 0.1,
    kind: int = SUPERQUADRIC,
    half_length: float = 0.0,
) -> np.ndarray:
    """A packed obstacle row (width,) with zero twist: centre ``c`` (d,) [m], world-from-obstacle
    ``rotation`` (d, d), scaled half axes ``scale`` = η a (d,) [m] (a capsule: η r), even ``powers``
    (d,) (a capsule: all 2), ``rho``, ``sigma``, tail effect, extraction time ``tau`` [s], the shape
    ``kind`` code and a capsule's ``half_length`` L [m]; ``exit`` (the shortest scaled axis; a
    capsule's shortest radial axis: its own axis has no exit at the segment) and ``umax`` derived."""
    c = np.asarray(center, dtype=float).reshape(-1)
    d = c.shape[0]
    lay = obstacle_row(d)
    sc = np.asarray(scale, dtype=float)
    p = np.asarray(powers, dtype=float)
    row = lay.zeros()
    row[lay.slice("c")] = c
    row[lay.slice("R")] = np.asarray(rotation, dtype=float).reshape(-1)
    row[lay.slice("scale")] = sc
    row[lay.slice("p")] = p
    row[lay.slice("rho")] = float(rho)
    row[lay.slice("sigma")] = float(sigma)
    row[lay.slice("tail")] = 1.0 if tail else 0.0
    row[lay.slice("tau")] = float(tau)
    row[lay.slice("exit")] = float(np.argmin(sc[:-1]) if kind == CAPSULE else np.argmin(sc))
    row[lay.slice("umax")] = umax(p)
    row[lay.slice("kind")] = float(kind)
    row[lay.slice("half_length")] = float(half_length)
    return row


def row_width(d: int) -> int:
    """Number of floats in one packed obstacle row of dimension ``d``."""
    return obstacle_row(d).width


def scratch_size(K: int, d: int) -> int:
    """Floats of scratch that the compiled modulation kernel needs for K obstacles in dimension d:
    Γ, |∇Γ|, w, order (4 K) · normals, surface velocities (2 K d) · ẋ_o, f_rel, y, r, t (5 d)."""
    return 4 * K + 2 * K * d + 5 * d
