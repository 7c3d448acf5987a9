"""The packed obstacle row shared by the numpy code and the compiled kernels, defined once.

The obstacle row (:func:`obstacle_row`, a :class:`pipeline.packed.PackedLayout`) is the packed form of one
:class:`~pipeline.avoidance.Obstacle` that the modulation and CBF kernels read, for dimension d:

``c`` centre (d) · ``R`` world-from-obstacle rotation, row major (d²) · ``scale`` η·a (d) ·
``p`` powers (d) · ``rho`` · ``sigma`` · ``v`` linear velocity (d) · ``W`` angular velocity as a
skew matrix, row major (d², so that ``ω × r = W r`` in any dimension) · ``tail`` (1.0 = tail
effect on) · ``tau`` extraction time [s] · ``exit`` index of the shortest scaled axis (the exit
direction at the centre, where ∇Γ = 0) · ``umax`` (d) the bound ``10^(250/p_i)`` on ``|x̃_i/(η_i a_i)|``
that keeps Γ and ∇Γ finite at any finite point (it changes Γ only beyond ~10^15 half axes).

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
) -> np.ndarray:
    """A packed obstacle row (width,) with zero twist: centre ``c`` (d,) [m], world-from-obstacle
    ``rotation`` (d, d), scaled half axes ``scale`` = η a (d,) [m], even ``powers`` (d,), ``rho``,
    ``sigma``, tail effect, extraction time ``tau`` [s]; ``exit`` and ``umax`` derived."""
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
    row[lay.slice("exit")] = float(np.argmin(sc))
    row[lay.slice("umax")] = 10.0 ** (250.0 / p)
    return row


def row_width(d: int) -> int:
    """Number of floats in one packed obstacle row of dimension ``d``."""
    return obstacle_row(d).width


def scratch_size(K: int, d: int) -> int:
    """Floats of scratch that the compiled modulation kernel needs for K obstacles in dimension d:
    Γ, |∇Γ|, w, order (4 K) · normals, surface velocities (2 K d) · ẋ_o, f_rel, y, r, t (5 d)."""
    return 4 * K + 2 * K * d + 5 * d
