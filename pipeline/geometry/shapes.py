"""The obstacle-shape model: each shape *kind*'s Γ, ∇Γ and inflation, defined once.

Every Γ-function of the project is a sum of per-axis terms in the obstacle frame
(``x̃ = Rᵀ (x − c)``, [m])::

    Γ(x̃) = Σ_j (w_j / s_j)^(p_j),      w = axis_coordinates(kind, x̃, L)

with ``s = η a`` the scaled per-axis lengths [m] (η the safety factor) and even powers ``p``. A kind
says what ``w`` is:

* ``superquadric`` (code 0; ellipsoids are superquadrics with all powers 2): ``w = x̃``, ``s = η a``
  the scaled half axes, ``p`` the powers (Khansari-Zadeh & Billard 2012, eq. 2).
* ``capsule`` (code 1; a capped cylinder of radius ``r`` and half length ``L`` along the last local
  axis, z in 3D): ``w = x̃ − clamp(x̃_z, −L, L) e_z`` (x̃ minus its nearest point on the segment),
  ``s = η r`` per axis, ``p = 2``, so ``Γ = |w ⊘ (η r)|²`` — with one η, ``(dist(x̃, segment) / (η r))²``.
  Γ < 1 inside, = 1 on the boundary, > 1 outside; Γ = 0 on the whole segment. With η per axis it is
  the segment swept by the ellipsoid of semi-axes ``η r`` (Γ is then the squared distance to the
  segment in that ellipsoid's metric: only the axial term depends on the point of the segment, and
  it is minimised by the clamp). The gradient is the terms' gradient at ``w`` (the clamp's own
  derivative drops out: the segment point is a minimiser), continuous everywhere (Γ is C¹ and convex).

**Inflation by a sphere** of radius ``ρ`` [m] (the whole-arm barrier rows, :mod:`pipeline.controller.wholearm`):
every scaled length grows by ``c ρ``, ``s_j → s_j + c ρ`` (the capsule's L stays), with the Minkowski
factor ``c`` of :func:`minkowski_factor`: for an ellipsoid and for a capsule ``c = (s_max + s_min) /
(2 √(s_max s_min))`` (the inflated ellipsoid contains the Minkowski sum of the ellipsoid and the ball;
see the whole-arm module), which is 1 for a round capsule: ``r → r + ρ`` is then exact, the capsule
of radius ``r + ρ`` around the same segment *is* the Minkowski sum. For higher powers ``c = 1``
(exact on the faces, approximate at edges and corners).

The compiled scalar functions (:func:`odd_power`, :func:`gamma_term`, :func:`axis_coordinate`,
:func:`shape_term`, :func:`minkowski_factor3`) are what every kernel calls: the modulation
(:mod:`pipeline.avoidance.kernels`), the CBF rows (:mod:`pipeline.avoidance.cbf`), the whole-arm rows
(:mod:`pipeline.controller.wholearm`) and the control tick (:mod:`pipeline.controller.tick`); they read the
``kind`` and ``half_length`` fields of the packed obstacle row (:mod:`pipeline.avoidance.layout`). The
numpy twins beside them (:func:`axis_coordinates`, :func:`gamma_terms`, :func:`local_gamma_and_gradient`,
:func:`minkowski_factor`, :func:`inflated_scale`) are what the numpy code calls (the shapes'
classes, :class:`pipeline.avoidance.Obstacle`, the numpy reference, the report). The superquadric
arithmetic is the one the trials were pinned with: a kind branch never touches it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

from pipeline.errors import DataError

__all__ = [
    "CAPSULE",
    "KIND_CODES",
    "KIND_NAMES",
    "SUPERQUADRIC",
    "axis_coordinate",
    "axis_coordinates",
    "bisect_boundary",
    "gamma_term",
    "gamma_terms",
    "int_power",
    "kind_code",
    "local_gamma_and_gradient",
    "minkowski_factor",
    "minkowski_factor3",
    "odd_power",
    "orientation_json",
    "shape_term",
    "umax",
]

#: kind codes of the packed obstacle row's ``kind`` field
SUPERQUADRIC = 0
CAPSULE = 1
#: kind name (``envelope/1``'s ``kind``) -> code
KIND_CODES: dict[str, int] = {"superquadric": SUPERQUADRIC, "ellipsoid": SUPERQUADRIC, "capsule": CAPSULE}
#: code -> canonical name
KIND_NAMES: dict[int, str] = {SUPERQUADRIC: "superquadric", CAPSULE: "capsule"}


def kind_code(kind: str | int, where: str = "shape") -> int:
    """The code of a kind name (or a code), :class:`DataError` naming ``where`` for an unknown one."""
    if isinstance(kind, int | np.integer) and not isinstance(kind, bool) and int(kind) in KIND_NAMES:
        return int(kind)
    if isinstance(kind, str) and kind in KIND_CODES:
        return KIND_CODES[kind]
    raise DataError(f"{where}: unknown shape kind {kind!r} (expected one of {sorted(KIND_CODES)})")


# ----------------------------------------------------------------------------- compiled (numba)


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def odd_power(u: float, p: int) -> float:
    """``u ** (p − 1)`` for an even integer ``p >= 2``: ``u (u²)^((p−2)/2)``, exponent bits as selects
    (branch free for p <= 16; a generic ``**`` here makes the whole loop several times slower)."""
    e = (p - 2) >> 1
    b = u * u
    r = u
    r *= b if e & 1 else 1.0
    b *= b
    r *= b if e & 2 else 1.0
    b *= b
    r *= b if e & 4 else 1.0
    if e >= 8:
        b *= b
        e >>= 3
        while e > 0:
            if e & 1:
                r *= b
            b *= b
            e >>= 1
    return r


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def gamma_term(xt: float, sc: float, um: float, p: int) -> tuple[float, float]:
    """Axis ``j``'s term of Γ (eq. 2) and of its local gradient at the axis coordinate ``xt`` [m]:
    ``u = clip(xt / sc, ±um)`` (``sc`` = η a_j [m], ``um`` the overflow clip), ``(u^p, p u^(p−1) / sc)``."""
    u = xt / sc
    if u > um:
        u = um
    elif u < -um:
        u = -um
    up = odd_power(u, p)
    return up * u, p * up / sc


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def axis_coordinate(kind: float, last: bool, xt: float, half_length: float) -> float:
    """The coordinate ``w_j`` that enters Γ's term on a local axis, from the local coordinate ``xt``
    [m]: ``xt`` itself, except on a capsule's axis (``last``: the last local axis) ``xt − clamp(xt, ±L)``
    (``half_length`` L [m]). ``kind`` is the row's float code."""
    if kind == 1.0 and last:
        return xt - min(max(xt, -half_length), half_length)
    return xt


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def shape_term(
    kind: float, last: bool, xt: float, sc: float, um: float, p: int, half_length: float
) -> tuple[float, float]:
    """One axis's term of Γ and of its local gradient for any kind (module docstring): the
    :func:`gamma_term` of the :func:`axis_coordinate`. A superquadric row gets exactly
    ``gamma_term(xt, ...)``."""
    return gamma_term(axis_coordinate(kind, last, xt, half_length), sc, um, p)


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def minkowski_factor3(s0: float, s1: float, s2: float, p0: float, p1: float, p2: float) -> float:
    """The inflation factor ``c`` (module docstring) of a 3D row's scaled lengths and powers: the
    ellipsoid factor ``(s_max + s_min) / (2 √(s_max s_min))`` when every power is 2 (ellipsoids and
    capsules, whose rows carry powers 2; 1 for a round capsule), else 1."""
    if p0 != 2.0 or p1 != 2.0 or p2 != 2.0:
        return 1.0
    smax = max(s0, max(s1, s2))
    smin = min(s0, min(s1, s2))
    return (smax + smin) / (2.0 * math.sqrt(smax * smin))


# ----------------------------------------------------------------------------- numpy twins


def int_power(u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``u ** p`` column-wise for non-negative integer powers ``p`` (d,) by repeated squaring.

    Same shape as ``u`` (..., d); about 3x faster than ``np.power`` with an integer array exponent.
    """
    out = np.empty_like(u)
    for i, e in enumerate(np.asarray(p).tolist()):
        b = u[..., i]
        r = np.ones_like(b)
        e = int(e)
        while e:
            if e & 1:
                r = r * b
            e >>= 1
            if e:
                b = b * b
        out[..., i] = r
    return out


def umax(powers: npt.ArrayLike) -> np.ndarray:
    """The overflow clip ``10^(250/p_i)`` on ``|w_i / s_i|`` (the packed row's ``umax``)."""
    return 10.0 ** (250.0 / np.asarray(powers, dtype=float))


def axis_coordinates(kind: int, xt: npt.ArrayLike, half_length: float = 0.0) -> np.ndarray:
    """Numpy twin of :func:`axis_coordinate` for local points ``xt`` (..., d) [m]: ``w`` (..., d)."""
    w = np.array(xt, dtype=float)
    if kind == CAPSULE:
        z = w[..., -1]
        w[..., -1] = z - np.clip(z, -half_length, half_length)
    return w


def gamma_terms(
    w: np.ndarray, scale: np.ndarray, powers: np.ndarray, clip: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Numpy twin of the sum of :func:`gamma_term`: Γ = Σ (w/s)^p (...,) and the local gradient
    ``p (w/s)^(p−1) / s`` (..., d), for axis coordinates ``w`` (..., d), scaled lengths ``s`` (d,) [m]
    and even powers ``p`` (d,); ``clip`` (d,) the overflow clip on ``|w/s|`` (the row's ``umax``;
    None: none, finite for |w/s| below :func:`umax`)."""
    u = w / scale
    if clip is not None:
        u = np.clip(u, -clip, clip)
    up = int_power(u, powers - 1)
    return np.sum(up * u, axis=-1), powers * up / scale


def local_gamma_and_gradient(
    kind: int,
    xt: npt.ArrayLike,
    scale: npt.ArrayLike,
    powers: npt.ArrayLike,
    half_length: float = 0.0,
    clip: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Γ (...,) and its obstacle-frame gradient (..., d) at local points ``xt`` (..., d) [m] for a
    shape of ``kind`` with scaled lengths ``scale`` (d,) [m], powers (d,), capsule half length [m]
    and optional overflow ``clip`` (see :func:`gamma_terms`)."""
    p = np.asarray(powers).astype(np.int64)
    return gamma_terms(axis_coordinates(kind, xt, half_length), np.asarray(scale, float), p, clip)


def minkowski_factor(scale: npt.ArrayLike, powers: npt.ArrayLike) -> float:
    """Numpy twin of :func:`minkowski_factor3` in any dimension."""
    s = np.asarray(scale, dtype=float)
    if np.any(np.asarray(powers) != 2):
        return 1.0
    return float((s.max() + s.min()) / (2.0 * math.sqrt(s.max() * s.min())))


def inflated_scale(
    scale: npt.ArrayLike, powers: npt.ArrayLike, radius: float, minkowski: bool = True
) -> np.ndarray:
    """The scaled lengths ``s + c ρ`` (d,) [m] of a shape inflated by a sphere of ``radius`` ρ [m]
    (module docstring; ``minkowski=False``: c = 1). The capsule's half length is not changed."""
    s = np.asarray(scale, dtype=float)
    c = minkowski_factor(s, powers) if minkowski else 1.0
    return s + c * float(radius)


# ----------------------------------------------------------------------------- what every kind's class shares
def bisect_boundary(inside: Any, hi: np.ndarray, steps: int = 60) -> np.ndarray:
    """The distance ``s`` along rays at which a shape's Γ reaches 1, by bisection on ``[0, hi]``
    (vectorised over the rays): ``inside(s)`` is True where Γ(s u) < 1. Γ is convex with its minimum
    at the centre, so it grows monotonically along every ray."""
    lo = np.zeros(np.shape(hi))
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        ins = inside(mid)
        lo, hi = np.where(ins, mid, lo), np.where(ins, hi, mid)
    return 0.5 * (lo + hi)  # type: ignore[no-any-return]


def orientation_json(orientation: Any, dim: int) -> Any:
    """A shape's orientation as ``envelope/1`` writes it: None, the angle (2D), or the unit
    quaternion ``w x y z`` (3D)."""
    if orientation is None:
        return None
    if dim == 2:
        return float(np.asarray(orientation, float).reshape(()))
    q = np.asarray(orientation, float)
    return (q / np.linalg.norm(q)).tolist()
