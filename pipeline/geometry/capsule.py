"""The capsule (capped cylinder) Γ-envelope: a forearm, a bottle, a pole.

A capsule of radius ``r`` [m] and half length ``h`` [m] along its last local axis (z in 3D, y in
2D) is the set of points within ``r`` of the segment ``{t e_z : |t| <= h}``. Its Γ (the shape model
of :mod:`pipeline.geometry.shapes`, kind ``capsule``)::

    Γ(x̃) = |w ⊘ (η r)|²,   w = x̃ − clamp(x̃_z, −h, h) e_z,   x̃ = Rᵀ (x − c)

i.e. ``(dist(x̃, segment) / (η r))²`` with one safety factor η: ``Γ < 1`` inside, ``= 1`` on the
boundary, ``> 1`` outside, ``Γ = 0`` on the segment. η scales the radius only (per axis: the
segment swept by the ellipsoid ``η r``); the segment keeps its length. The class mirrors
:class:`pipeline.geometry.Superquadric` (pose, Γ, gradient, boundary points, volume, JSON), and
:class:`pipeline.avoidance.Obstacle` packs it with the row's ``kind = 1``, ``scale = η r``, powers 2
and ``half_length = h``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.errors import DataError
from pipeline.geometry.shapes import CAPSULE, bisect_boundary, local_gamma_and_gradient, orientation_json
from pipeline.geometry.superquadric import rotation_matrix

__all__ = ["Capsule"]


@dataclass(frozen=True, eq=False)
class Capsule:
    """A capsule Γ-envelope with a pose (module docstring).

    Parameters
    ----------
    radius : r > 0 [m].
    half_length : h >= 0 [m] of the axis segment (0: a sphere).
    position : (d,) centre ``c`` [m] in the world frame (the segment's midpoint; default: origin).
    orientation : angle [rad] in 2D, unit quaternion ``(w, x, y, z)`` in 3D, or None; the capsule's
        axis is the last local axis.
    frame : name of the frame ``position``/``orientation`` are given in.
    dim : 2 or 3 (default 3; taken from ``position`` when given).
    """

    radius: float
    half_length: float
    position: tuple[float, ...] | None = None
    orientation: Any = None
    frame: str = "world"
    dim: int = 3
    _c: np.ndarray = field(init=False, repr=False)
    _R: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        r, h = self.radius, self.half_length
        for name, v, lo in (("radius", r, "> 0"), ("half_length", h, ">= 0")):
            ok = isinstance(v, int | float | np.floating) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or (v <= 0 if lo == "> 0" else v < 0):
                raise DataError(f"capsule {name} must be a finite number {lo}, got {v!r}")
        d = int(self.dim) if self.position is None else int(np.asarray(self.position).size)
        if d not in (2, 3):
            raise DataError(f"a capsule is 2D or 3D, got dimension {d}")
        c = np.zeros(d) if self.position is None else np.asarray(self.position, dtype=float).reshape(-1)
        if not np.all(np.isfinite(c)):
            raise DataError(f"position must be {d} finite numbers, got {self.position!r}")
        object.__setattr__(self, "radius", float(r))
        object.__setattr__(self, "half_length", float(h))
        object.__setattr__(self, "dim", d)
        object.__setattr__(self, "position", tuple(c.tolist()))
        object.__setattr__(self, "_c", c)
        object.__setattr__(self, "_R", rotation_matrix(self.orientation, d))

    # ------------------------------------------------------------------ the shape model's view
    kind = "capsule"
    kind_code = CAPSULE

    @property
    def term_axes(self) -> np.ndarray:
        """The per-axis lengths the safety factor multiplies (d,) [m]: the radius on every axis."""
        return np.full(self.dim, self.radius)

    @property
    def term_powers(self) -> np.ndarray:
        """Powers of Γ's terms (d,): 2."""
        return np.full(self.dim, 2, dtype=np.int64)

    @property
    def rotation(self) -> np.ndarray:
        """World-from-local rotation matrix (d, d)."""
        return self._R

    @property
    def center(self) -> np.ndarray:
        return self._c

    def volume(self) -> float:
        """Volume [m³] (3D: ``π r² 2h + 4/3 π r³``) or area [m²] (2D: ``4 r h + π r²``) of Γ <= 1."""
        r, h = self.radius, self.half_length
        if self.dim == 3:
            return math.pi * r * r * 2 * h + 4.0 / 3.0 * math.pi * r**3
        return 4 * r * h + math.pi * r * r

    def with_pose(self, position: npt.ArrayLike | None = None, orientation: Any = None) -> Capsule:
        """Same capsule at another pose."""
        return Capsule(
            self.radius,
            self.half_length,
            position=None if position is None else tuple(np.asarray(position, float).tolist()),
            orientation=orientation,
            frame=self.frame,
            dim=self.dim,
        )

    # ------------------------------------------------------------------ Γ
    def to_local(self, x: npt.ArrayLike) -> np.ndarray:
        """Points in the capsule frame, ``x̃ = Rᵀ (x − c)``; same shape as ``x``."""
        return (np.asarray(x, dtype=float) - self._c) @ self._R

    def gamma_and_gradient(
        self, x: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Γ(x) and its world-frame gradient (same shape as ``x``), safety factor η on the radius."""
        scale = np.broadcast_to(np.asarray(safety_factor, float) * self.radius, (self.dim,))
        g, grad = local_gamma_and_gradient(
            CAPSULE, self.to_local(x), scale, self.term_powers, self.half_length
        )
        return g, grad @ self._R.T

    def gamma(self, x: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0) -> np.ndarray:
        """Γ(x): scalar for (d,) input, (N,) for (N, d)."""
        return self.gamma_and_gradient(x, safety_factor)[0]

    def gradient(self, x: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0) -> np.ndarray:
        """World-frame gradient ∇Γ(x), same shape as ``x``."""
        return self.gamma_and_gradient(x, safety_factor)[1]

    def contains(self, x: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0, tol: float = 1e-9) -> np.ndarray:
        """Boolean mask: Γ(x) <= 1 + tol."""
        return self.gamma(x, safety_factor) <= 1.0 + tol

    def boundary_radius(self, directions: npt.ArrayLike, safety_factor: npt.ArrayLike = 1.0) -> np.ndarray:
        """Distance ``s`` from the centre along local directions ``u`` (..., d) at which Γ = 1: (...,).

        Γ is convex with its minimum 0 at the centre, so it grows monotonically along a ray; bisection
        on ``[0, (h + |η r|) / |u|]``, vectorised over the directions.
        """
        u = np.asarray(directions, dtype=float)
        scale = np.broadcast_to(np.asarray(safety_factor, float) * self.radius, (self.dim,))
        hi = (self.half_length + float(np.linalg.norm(scale))) / np.linalg.norm(u, axis=-1)
        return bisect_boundary(
            lambda s: (
                local_gamma_and_gradient(
                    CAPSULE, s[..., None] * u, scale, self.term_powers, self.half_length
                )[0]
                < 1.0
            ),
            hi,
        )

    def surface_points(self, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """``n`` points on the boundary Γ = 1 (world frame), from random directions."""
        rng = rng or np.random.default_rng(0)
        v = rng.normal(size=(n, self.dim))
        local = self.boundary_radius(v)[:, None] * v
        return local @ self._R.T + self._c

    # ------------------------------------------------------------------ serialisation
    def to_json(self) -> dict[str, Any]:
        """The shape part of the ``envelope/1`` JSON (no header): ``kind: "capsule"``, ``radius``,
        ``half_length`` [m], ``position``, ``orientation``, ``frame`` (docs/geometry.md)."""
        orient = orientation_json(self.orientation, self.dim)
        return {
            "kind": "capsule",
            "dim": self.dim,
            "radius": self.radius,
            "half_length": self.half_length,
            "position": list(self.position or ()),
            "orientation": orient,
            "frame": self.frame,
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any], where: str = "shape") -> Capsule:
        """Inverse of :meth:`to_json`; raises :class:`DataError` naming ``where`` on bad content."""
        for key in ("radius", "half_length"):
            if key not in obj:
                raise DataError(f"{where}: a capsule needs the field {key!r}")
        try:
            pos = obj.get("position")
            return Capsule(
                radius=obj["radius"],
                half_length=obj["half_length"],
                position=None if pos is None else tuple(pos),
                orientation=obj.get("orientation"),
                frame=str(obj.get("frame", "world")),
                dim=int(obj.get("dim", 3)),
            )
        except DataError as e:
            raise DataError(f"{where}: {e}") from None
        except (TypeError, ValueError) as e:
            raise DataError(f"{where}: malformed capsule ({e})") from None
