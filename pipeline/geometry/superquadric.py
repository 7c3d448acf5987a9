"""Convex Γ-functions of obstacles: superquadrics (and ellipsoids, all powers 2).

The paper's distance function (Khansari-Zadeh & Billard 2012, Sec. II)::

    Γ(x̃) = Σ_i (x̃_i / (η_i a_i))^(p_i),     x̃ = Rᵀ (x − c)

with half axes ``a``, even integer powers ``p >= 2``, safety factor ``η >= 1``, centre (reference
point) ``c`` and orientation ``R`` (world-from-obstacle rotation). ``Γ < 1`` inside, ``Γ = 1`` on
the boundary, ``Γ > 1`` outside. Every function takes one point (d,) or a batch (N, d) and returns
a matching scalar/(N,) or (d,)/(N, d).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.errors import DataError
from pipeline.geometry.shapes import (
    SUPERQUADRIC,
    bisect_boundary,
    int_power,
    local_gamma_and_gradient,
    orientation_json,
)
from pipeline.so3 import matrix_to_quat, quat_to_matrix

__all__ = [
    "Ellipsoid",
    "Superquadric",
    "angle_to_matrix",
    "int_power",
    "log_volume",
    "matrix_to_quaternion",
    "orientation_from_matrix",
    "quaternion_to_matrix",
    "rotation_matrix",
]

#: Rotation matrix of unit quaternions ``(w, x, y, z)``: (4,) -> (3, 3), (..., 4) -> (..., 3, 3)
#: (:func:`pipeline.so3.quat_to_matrix`, the project's one SO(3) module).
quaternion_to_matrix = quat_to_matrix
#: Unit quaternion ``(w, x, y, z)``, ``w >= 0``, of a proper rotation matrix (3, 3)
#: (:func:`pipeline.so3.matrix_to_quat`).
matrix_to_quaternion = matrix_to_quat


def orientation_from_matrix(R: npt.ArrayLike) -> Any:
    """The ``orientation`` argument of :class:`Superquadric` for a rotation (2, 2) or (3, 3).

    2D: the angle [rad]; 3D: the quaternion ``(w, x, y, z)`` as a tuple.
    """
    m = np.asarray(R, dtype=float)
    if m.shape == (2, 2):
        return float(math.atan2(m[1, 0], m[0, 0]))
    if m.shape == (3, 3):
        return tuple(float(v) for v in matrix_to_quaternion(m))
    raise DataError(f"orientation is only defined in 2D and 3D, got a rotation of shape {m.shape}")


def angle_to_matrix(theta: float) -> np.ndarray:
    """Rotation matrix (2, 2) of a planar angle [rad]."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def rotation_matrix(orientation: Any, dim: int) -> np.ndarray:
    """World-from-local rotation for an orientation: angle (2D), quaternion w x y z (3D), None."""
    if orientation is None:
        return np.eye(dim)
    if dim == 2:
        return angle_to_matrix(float(np.asarray(orientation, dtype=float).reshape(())))
    if dim == 3:
        q = np.asarray(orientation, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-12:
            raise DataError(
                f"orientation must be a finite non-zero quaternion (w, x, y, z), got {orientation!r}"
            )
        return quaternion_to_matrix(q)
    raise DataError(
        f"orientation is only defined in 2D and 3D (dimension {dim}); use None for axis-aligned shapes"
    )


def log_volume(a: npt.ArrayLike, p: npt.ArrayLike) -> float:
    """log of the volume of ``Σ (x_i/a_i)^{p_i} <= 1``: ``d log 2 + Σ log a + Σ lgamma(1+1/p) - lgamma(1+Σ 1/p)``."""
    a = np.asarray(a, float)
    inv = 1.0 / np.asarray(p, float)
    return float(
        a.size * math.log(2.0)
        + np.sum(np.log(a))
        + sum(math.lgamma(1 + v) for v in inv)
        - math.lgamma(1 + float(np.sum(inv)))
    )


@dataclass(frozen=True, eq=False)
class Superquadric:
    """A superquadric Γ-envelope with a pose.

    Parameters
    ----------
    half_axes : (d,) half axes ``a`` [m], all > 0.
    powers : (d,) even integer powers ``p`` >= 2 (default: all 2, an ellipsoid).
    position : (d,) reference point ``c`` [m] in the world frame (default: origin).
    orientation : planar angle [rad] in 2D, unit quaternion ``(w, x, y, z)`` in 3D, or None
        (axis aligned; the only choice for d > 3).
    frame : name of the frame ``position``/``orientation`` are given in.
    """

    half_axes: tuple[float, ...]
    powers: tuple[int, ...] | None = None
    position: tuple[float, ...] | None = None
    orientation: Any = None
    frame: str = "world"
    _a: np.ndarray = field(init=False, repr=False)
    _p: np.ndarray = field(init=False, repr=False)
    _c: np.ndarray = field(init=False, repr=False)
    _R: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        a = np.asarray(self.half_axes, dtype=float).reshape(-1)
        d = a.size
        if d < 2:
            raise DataError(f"a shape needs dimension >= 2, got half_axes {self.half_axes!r}")
        if not np.all(np.isfinite(a)) or np.any(a <= 0):
            raise DataError(f"half_axes must be finite and > 0, got {a.tolist()}")
        p_raw = np.full(d, 2) if self.powers is None else np.asarray(self.powers).reshape(-1)
        if p_raw.size != d:
            raise DataError(f"powers must have {d} entries like half_axes, got {list(p_raw)}")
        if not np.all(np.isfinite(p_raw.astype(float))) or np.any(p_raw != np.round(p_raw)):
            raise DataError(f"powers must be even integers >= 2, got {list(p_raw)}")
        p = p_raw.astype(np.int64)
        if np.any(p < 2) or np.any(p % 2):
            raise DataError(f"powers must be even integers >= 2, got {p.tolist()}")
        c = np.zeros(d) if self.position is None else np.asarray(self.position, dtype=float).reshape(-1)
        if c.shape != (d,) or not np.all(np.isfinite(c)):
            raise DataError(f"position must be {d} finite numbers, got {self.position!r}")
        R = rotation_matrix(self.orientation, d)
        object.__setattr__(self, "half_axes", tuple(a.tolist()))
        object.__setattr__(self, "powers", tuple(int(v) for v in p))
        object.__setattr__(self, "position", tuple(c.tolist()))
        object.__setattr__(self, "_a", a)
        object.__setattr__(self, "_p", p)
        object.__setattr__(self, "_c", c)
        object.__setattr__(self, "_R", R)

    # ------------------------------------------------------------------ properties
    @property
    def dim(self) -> int:
        return int(self._a.size)

    @property
    def kind(self) -> str:
        return "ellipsoid" if np.all(self._p == 2) else "superquadric"

    # the shape model's view (pipeline.geometry.shapes): Γ = Σ (x̃_j / (η_j a_j))^(p_j)
    kind_code = SUPERQUADRIC
    #: a superquadric has no axis segment (the capsule's ``half_length``)
    half_length = 0.0

    @property
    def term_axes(self) -> np.ndarray:
        """The per-axis lengths the safety factor multiplies (d,) [m]: the half axes."""
        return self._a

    @property
    def term_powers(self) -> np.ndarray:
        """Powers of Γ's terms (d,)."""
        return self._p

    @property
    def rotation(self) -> np.ndarray:
        """World-from-local rotation matrix (d, d)."""
        return self._R

    @property
    def center(self) -> np.ndarray:
        return self._c

    def volume(self) -> float:
        """Volume of ``Γ <= 1``: ``2^d Π a_i Π Γf(1 + 1/p_i) / Γf(1 + Σ 1/p_i)`` (Γf: gamma function)."""
        return math.exp(log_volume(self._a, self._p))

    def with_pose(self, position: npt.ArrayLike | None = None, orientation: Any = None) -> Superquadric:
        """Same shape at another pose."""
        return type(self)(
            half_axes=self.half_axes,
            powers=self.powers,
            position=None if position is None else tuple(np.asarray(position, float).tolist()),
            orientation=orientation,
            frame=self.frame,
        )

    # ------------------------------------------------------------------ Γ
    def to_local(self, x: npt.ArrayLike) -> np.ndarray:
        """Points in the obstacle frame, ``x̃ = Rᵀ (x − c)``; same shape as ``x``."""
        X = np.asarray(x, dtype=float)
        return (X - self._c) @ self._R

    def gamma(self, x: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0) -> np.ndarray:
        """Γ(x) with safety factor η (scalar or (d,)): scalar for (d,) input, (N,) for (N, d)."""
        u = self.to_local(x) / (np.asarray(safety_factor, float) * self._a)
        return np.sum(int_power(u, self._p), axis=-1)

    def gamma_and_gradient(
        self, x: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Γ(x) and its world-frame gradient ∇Γ(x) (same shape as ``x``)."""
        scale = np.asarray(safety_factor, float) * self._a
        g, grad_local = local_gamma_and_gradient(SUPERQUADRIC, self.to_local(x), scale, self._p)
        return g, grad_local @ self._R.T

    def gradient(self, x: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0) -> np.ndarray:
        """World-frame gradient ∇Γ(x), same shape as ``x``."""
        return self.gamma_and_gradient(x, safety_factor)[1]

    def contains(self, x: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0, tol: float = 1e-9) -> np.ndarray:
        """Boolean mask: Γ(x) <= 1 + tol."""
        return self.gamma(x, safety_factor) <= 1.0 + tol

    def boundary_radius(self, directions: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0) -> np.ndarray:
        """Distance ``s`` along local directions ``u`` (..., d) at which ``Γ = 1``, η applied: (...,).

        ``Σ_i (s |u_i| / (η_i a_i))^p_i = 1``, solved by bisection on ``[0, |η a| / |u|]`` (Γ grows
        monotonically along a ray and the boundary lies in the box ``|x̃_i| <= η_i a_i``), vectorised
        over the directions. ``s u`` is then a boundary point in the obstacle frame [m].
        """
        u = np.abs(np.asarray(directions, dtype=float))
        scale = np.asarray(safety_factor, float) * self._a
        hi = float(np.linalg.norm(np.broadcast_to(scale, (self.dim,)))) / np.linalg.norm(u, axis=-1)
        return bisect_boundary(
            lambda s: np.sum(int_power(s[..., None] * u / scale, self._p), axis=-1) < 1.0, hi
        )

    def surface_points(self, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """``n`` points exactly on the boundary Γ = 1 (world frame), from random directions."""
        rng = rng or np.random.default_rng(0)
        v = rng.normal(size=(n, self.dim))
        local = self.boundary_radius(v)[:, None] * v
        return local @ self._R.T + self._c

    # ------------------------------------------------------------------ serialisation
    def to_json(self) -> dict[str, Any]:
        """The shape part of the ``envelope/1`` JSON (no header)."""
        orient = orientation_json(self.orientation, self.dim)
        return {
            "kind": self.kind,
            "dim": self.dim,
            "half_axes": list(self.half_axes),
            "powers": list(self.powers or ()),
            "position": list(self.position or ()),
            "orientation": orient,
            "frame": self.frame,
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any], where: str = "shape") -> Superquadric:
        """Inverse of :meth:`to_json`; raises :class:`DataError` naming ``where`` on bad content."""
        for key in ("half_axes", "powers"):
            if key not in obj:
                raise DataError(f"{where}: missing field {key!r}")
        try:
            return Superquadric(
                half_axes=tuple(obj["half_axes"]),
                powers=tuple(obj["powers"]),
                position=None if obj.get("position") is None else tuple(obj["position"]),
                orientation=obj.get("orientation"),
                frame=str(obj.get("frame", "world")),
            )
        except DataError as e:
            raise DataError(f"{where}: {e}") from None
        except (TypeError, ValueError) as e:
            raise DataError(f"{where}: malformed shape ({e})") from None


class Ellipsoid(Superquadric):
    """A superquadric with all powers 2: ``Ellipsoid(half_axes, position=..., orientation=...)``."""

    def __init__(
        self,
        half_axes: tuple[float, ...],
        position: tuple[float, ...] | None = None,
        orientation: Any = None,
        frame: str = "world",
        powers: tuple[int, ...] | None = None,
    ) -> None:
        if powers is not None and any(int(p) != 2 for p in powers):
            raise DataError(f"an Ellipsoid has all powers 2, got {list(powers)}")
        super().__init__(
            half_axes=half_axes, powers=None, position=position, orientation=orientation, frame=frame
        )
