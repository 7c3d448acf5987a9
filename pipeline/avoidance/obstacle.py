"""A moving, rotating obstacle for the DS modulation (Khansari-Zadeh & Billard 2012, Sec. II–III).

An :class:`Obstacle` couples a convex Γ-envelope of any shape kind (:class:`pipeline.geometry.Superquadric`,
:class:`pipeline.geometry.Capsule`; their Γ is the shape model of :mod:`pipeline.geometry.shapes`) with
its current pose, its rigid-body velocity and the modulation parameters of Algorithm 1:
safety factor η, reactivity ρ, tail effect κ and the velocity decay σ of eq. 10. It is an
immutable value: a new pose is a new obstacle (:meth:`Obstacle.advanced`, :meth:`Obstacle.at_pose`).

Every obstacle packs itself once, at construction, into one row of floats
(:meth:`Obstacle.row`, layout :func:`pipeline.avoidance.layout.obstacle_row`) that the fused
kernels of :mod:`pipeline.avoidance.kernels` and :mod:`pipeline.avoidance.cbf` read directly.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.avoidance.layout import obstacle_row, pack_row
from pipeline.errors import DataError
from pipeline.geometry.capsule import Capsule
from pipeline.geometry.shapes import local_gamma_and_gradient
from pipeline.geometry.superquadric import Superquadric, rotation_matrix

#: what an obstacle reads from its shape (any kind of :mod:`pipeline.geometry.shapes`): the kind's
#: code, the per-axis lengths η multiplies, the terms' powers, a capsule's half length, the dimension,
#: the default pose, and the shape's own Γ/gradient at another pose
_SHAPE_MODEL = (
    "kind_code",
    "term_axes",
    "term_powers",
    "half_length",
    "dim",
    "position",
    "orientation",
    "with_pose",
    "gamma_and_gradient",
)


def skew(omega: np.ndarray, d: int) -> np.ndarray:
    """(d, d) matrix ``W`` with ``W r = ω × r``: 2D ``ω (−r_y, r_x)``, 3D the cross product."""
    if d == 2:
        w = float(omega.reshape(()))
        return np.array([[0.0, -w], [w, 0.0]])
    if d == 3:
        wx, wy, wz = (float(v) for v in omega)
        return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
    return np.zeros((d, d))


def _vector(value: Any, d: int, name: str) -> np.ndarray:
    v = np.zeros(d) if value is None else np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (d,) or not np.all(np.isfinite(v)):
        raise DataError(f"{name} must be {d} finite numbers, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class Obstacle:
    """One obstacle of Algorithm 1: a Γ-envelope with pose, twist and modulation parameters.

    Parameters
    ----------
    shape : the envelope, a :class:`Superquadric` (half axes ``a`` [m], even powers ``p``) or a
        :class:`Capsule` (radius, half length [m]); its own pose is the default pose.
    position : (d,) reference point ``c`` [m] in the world frame (default: ``shape.position``).
    orientation : angle [rad] in 2D, unit quaternion ``(w, x, y, z)`` in 3D, None for axis aligned
        (default: ``shape.orientation``).
    linear_velocity : (d,) ``v_L`` [m/s] of the reference point (default 0).
    angular_velocity : ω, a scalar [rad/s] in 2D, a 3-vector [rad/s] in the world frame in 3D
        (default 0; only 0 for d > 3).
    safety_factor : η >= 1, scalar or one value per axis: Γ uses the half axes ``η_i a_i`` (a
        capsule: the radius ``η_i r``; its segment keeps its length).
    reactivity : ρ > 0; ``λ = 1 ∓ w/|Γ|^(1/ρ)``: larger ρ deflects earlier (Algorithm 1, with the
        ``1/ρ`` of the precursor paper and the reference code; see docs/avoidance.md).
    tail_effect : κ = 1 when True. When False (κ = 0) the normal eigenvalue is 1 once the relative
        velocity leaves the obstacle, and a surface receding from the point (``n·v_k < 0``) adds no
        velocity shift (eqs. 8–11).
    sigma : σ > 0 of the decay ``exp(−(Γ − 1)/σ)`` of the obstacle's velocity field (eq. 10).
    extraction_time : τ > 0 [s]; inside the envelope the normal velocity relative to the surface is
        raised to at least ``depth/τ`` (the push out; see :func:`pipeline.avoidance.modulate`).

    Attributes (set from the parameters, read only)
    -----------------------------------------------
    center : reference point ``c`` (d,) [m].
    rotation : world-from-obstacle rotation (d, d).
    eta : safety factor per axis (d,).
    velocity : linear velocity ``v_L`` (d,) [m/s].
    omega : angular velocity: (1,) in 2D, (3,) in 3D [rad/s].
    """

    shape: Superquadric | Capsule
    position: Any = None
    orientation: Any = None
    linear_velocity: Any = None
    angular_velocity: Any = None
    safety_factor: Any = 1.0
    reactivity: float = 2.0
    tail_effect: bool = False
    sigma: float = 30.0
    extraction_time: float = 0.1
    center: np.ndarray = field(init=False, repr=False)
    rotation: np.ndarray = field(init=False, repr=False)
    eta: np.ndarray = field(init=False, repr=False)
    velocity: np.ndarray = field(init=False, repr=False)
    omega: np.ndarray = field(init=False, repr=False)
    _row: np.ndarray = field(init=False, repr=False)
    _row_static: np.ndarray = field(init=False, repr=False)
    _a: np.ndarray = field(init=False, repr=False)
    _p: np.ndarray = field(init=False, repr=False)
    _W: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.shape, Superquadric | Capsule) and not all(
            hasattr(self.shape, a) for a in _SHAPE_MODEL
        ):
            raise DataError(
                f"an obstacle needs a shape of the shape model (Superquadric, Capsule, ...), "
                f"got {type(self.shape).__name__}"
            )
        d = self.shape.dim
        position = self.shape.position if self.position is None else self.position
        orientation = self.shape.orientation if self.orientation is None else self.orientation
        c = _vector(position, d, "position")
        if d == 2 and orientation is not None:
            theta = np.asarray(orientation, dtype=float)
            if theta.size != 1 or not np.isfinite(theta).all():
                raise DataError(f"orientation in 2D is one finite angle [rad], got {orientation!r}")
        R = rotation_matrix(orientation, d)
        v = _vector(self.linear_velocity, d, "linear_velocity")
        if d == 2:
            om = np.zeros(1) if self.angular_velocity is None else np.asarray(self.angular_velocity, float)
            if om.size != 1 or not np.isfinite(om).all():
                raise DataError(
                    f"angular_velocity in 2D is one finite number [rad/s], got {self.angular_velocity!r}"
                )
            om = om.reshape(1)
        elif d == 3:
            om = _vector(self.angular_velocity, 3, "angular_velocity")
        else:
            om = np.zeros(1) if self.angular_velocity is None else np.asarray(self.angular_velocity, float)
            if np.any(om != 0):
                raise DataError(f"angular_velocity is only defined in 2D and 3D (dimension {d})")
            om = np.zeros(1)
        eta = np.asarray(self.safety_factor, dtype=float).reshape(-1)
        if eta.size == 1:
            eta = np.full(d, float(eta[0]))
        if eta.shape != (d,) or not np.all(np.isfinite(eta)) or np.any(eta < 1.0):
            raise DataError(f"safety_factor must be a number >= 1 or {d} of them, got {self.safety_factor!r}")
        for name, value in (
            ("reactivity", self.reactivity),
            ("sigma", self.sigma),
            ("extraction_time", self.extraction_time),
        ):
            if (
                not isinstance(value, numbers.Real)
                or isinstance(value, bool)
                or not math.isfinite(value)
                or value <= 0
            ):
                raise DataError(f"{name} must be a finite number > 0, got {value!r}")
        object.__setattr__(self, "position", tuple(c.tolist()))
        object.__setattr__(self, "orientation", orientation)
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "rotation", R)
        object.__setattr__(self, "eta", eta)
        object.__setattr__(self, "velocity", v)
        object.__setattr__(self, "omega", om)
        axes = np.asarray(self.shape.term_axes, float)
        scale = eta * axes
        static = pack_row(
            c,
            R,
            scale,
            np.asarray(self.shape.term_powers, float),
            self.reactivity,
            self.sigma,
            self.tail_effect,
            self.extraction_time,
            kind=self.shape.kind_code,
            half_length=self.shape.half_length,
        )
        row = static.copy()
        lay = obstacle_row(d)
        row[lay.slice("v")] = v
        row[lay.slice("W")] = skew(om, d).reshape(-1)
        row.setflags(write=False)
        static.setflags(write=False)
        object.__setattr__(self, "_row", row)
        object.__setattr__(self, "_a", axes)
        object.__setattr__(self, "_p", np.asarray(self.shape.term_powers, np.int64))
        object.__setattr__(self, "_W", skew(om, d))
        object.__setattr__(self, "_row_static", static)

    # ------------------------------------------------------------------ properties
    @property
    def dim(self) -> int:
        return self.shape.dim

    @property
    def scale(self) -> np.ndarray:
        """Scaled half axes ``η a`` (d,) [m]."""
        return self._row[obstacle_row(self.dim).slice("scale")]

    @property
    def exit_axis(self) -> int:
        """The local axis along which a point at Γ's minimum (∇Γ = 0) leaves (the row's ``exit``)."""
        return int(self._row[obstacle_row(self.dim).slice("exit")][0])

    def row(self, dynamic: bool = True) -> np.ndarray:
        """Packed read-only row for the kernels; ``dynamic=False`` zeroes the velocities."""
        return self._row if dynamic else self._row_static

    # ------------------------------------------------------------------ geometry
    def to_local(self, x: npt.ArrayLike) -> np.ndarray:
        """``x̃ = Rᵀ (x − c)`` for (d,) or (N, d) points."""
        return (np.asarray(x, dtype=float) - self.center) @ self.rotation

    def gamma(self, x: npt.ArrayLike, safety: bool = True) -> np.ndarray:
        """Γ(x) of the envelope with (``safety=True``) or without the safety factor."""
        return self.local_gamma(self.to_local(x), safety)

    def gammas(self, x: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(Γ without, Γ with the safety factor) at (d,) or (N, d) points, from one transform."""
        xt = self.to_local(x)
        return self.local_gamma(xt, False), self.local_gamma(xt, True)

    def local_gamma(self, xt: npt.ArrayLike, safety: bool = True) -> np.ndarray:
        """Γ at points ``xt`` (..., d) given in the obstacle frame [m], with or without the safety
        factor, by the shape model's numpy twin (:func:`pipeline.geometry.shapes.local_gamma_and_gradient`)."""
        eta = self.eta if safety else 1.0
        scale = np.broadcast_to(np.asarray(eta, float) * self._a, (self.dim,))
        return local_gamma_and_gradient(self.shape.kind_code, xt, scale, self._p, self.shape.half_length)[0]

    def gamma_and_gradient(self, x: npt.ArrayLike, safety: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Γ(x) and the world-frame gradient ∇Γ(x) of the posed envelope."""
        moved = self.shape.with_pose(self.center, self.orientation)
        return moved.gamma_and_gradient(x, self.eta if safety else 1.0)

    def point_velocity(self, x: npt.ArrayLike) -> np.ndarray:
        """Rigid-body velocity ``v_L + ω × (x − c)`` of the obstacle at (d,) or (N, d) points (eq. 9)."""
        r = np.asarray(x, dtype=float) - self.center
        return self.velocity + r @ self._W.T

    # ------------------------------------------------------------------ motion
    def at_pose(self, position: npt.ArrayLike, orientation: Any = None) -> Obstacle:
        """The same obstacle (shape, twist, parameters) at another pose."""
        return Obstacle(
            self.shape,
            position=tuple(np.asarray(position, float).reshape(-1).tolist()),
            orientation=orientation,
            linear_velocity=tuple(self.velocity.tolist()),
            angular_velocity=self.angular_velocity if self.dim > 3 else tuple(self.omega.tolist()),
            safety_factor=tuple(self.eta.tolist()),
            reactivity=self.reactivity,
            tail_effect=self.tail_effect,
            sigma=self.sigma,
            extraction_time=self.extraction_time,
        )

    def advanced(self, dt: float) -> Obstacle:
        """The obstacle after moving ``dt`` seconds at its constant twist (exact for a constant twist
        about the reference point: ``c + v dt``, orientation rotated by ``ω dt``)."""
        c = self.center + self.velocity * dt
        d = self.dim
        if d == 2:
            theta = (
                0.0 if self.orientation is None else float(np.asarray(self.orientation, float).reshape(()))
            )
            return self.at_pose(c, theta + float(self.omega[0]) * dt)
        if d == 3:
            q = (
                np.array([1.0, 0.0, 0.0, 0.0])
                if self.orientation is None
                else np.asarray(self.orientation, float) / np.linalg.norm(self.orientation)
            )
            if np.any(self.omega != 0):
                from pipeline import so3  # compiled: imported on first use, like the kernels

                q = so3.quat_multiply(so3.quat_exp(self.omega * dt), q)
            return self.at_pose(c, tuple(q.tolist()))
        return self.at_pose(c, None)
