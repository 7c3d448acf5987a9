"""A serial 7-joint arm described at its zero posture, written out as MJCF.

The built-in iiwa 14 and Panda models are described the way a data-sheet drawing shows an arm:
at q = 0, in the base frame (z up, the mounting plane at z = 0), each joint's position and axis
and each link's collision shapes (capsules, cylinders, spheres, boxes). :func:`chain_mjcf` turns
that into nested MJCF bodies whose frames are parallel to the base frame at q = 0 (body origin =
the joint's position; the joint axis is given in the body frame), so every shape is written
relative to its body by a plain subtraction. The end-effector site ``ee`` carries the flange frame
(its position and orientation at q = 0).

Masses: each link's mass is spread over its shapes in proportion to their volumes and MuJoCo
computes the inertia from the geometry (``inertiafromgeom``), so inertias are of the right order,
not identified values. Every moving body is gravity compensated (``gravcomp="1"``), as on the LWR
model (the arms' own controllers compensate gravity). No actuators: :mod:`pipeline.sim.scene` adds
the joint servos for the named joints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["ChainArm", "ChainLink", "Shape", "Vec3", "chain_links", "chain_mjcf", "round_base"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Shape:
    """One collision shape in the base frame at q = 0 [m].

    ``capsule`` / ``cylinder``: axis segment from ``a`` to ``b`` and ``radius`` (a cylinder ends
    flat at ``a`` and ``b``, a capsule is rounded ``radius`` beyond them); ``sphere``: centre ``a``
    and ``radius``; ``box``: centre ``a`` and half sizes ``half`` along the base axes.
    """

    kind: Literal["capsule", "cylinder", "sphere", "box"]
    a: Vec3
    b: Vec3 | None = None
    radius: float = 0.0
    half: Vec3 | None = None

    def volume(self) -> float:
        """Volume [m^3] (used to share a link's mass among its shapes)."""
        if self.kind == "box":
            assert self.half is not None
            return 8.0 * self.half[0] * self.half[1] * self.half[2]
        r = self.radius
        if self.kind == "sphere":
            return 4.0 / 3.0 * math.pi * r**3
        assert self.b is not None
        length = float(np.linalg.norm(np.subtract(self.b, self.a)))
        cyl = math.pi * r * r * length
        return cyl + (4.0 / 3.0 * math.pi * r**3 if self.kind == "capsule" else 0.0)


def round_base(height: float, radius: float, connector: Vec3, connector_half: Vec3) -> tuple[Shape, ...]:
    """The fixed base of an arm as the data sheets draw it: a cylinder of ``radius`` from 2 mm
    above the mounting plane up to ``height``, and the connector housing on its side, a box
    centred at ``connector`` with half sizes ``connector_half`` [m]."""
    return (
        Shape("cylinder", (0.0, 0.0, 0.002), (0.0, 0.0, height), radius),
        Shape("box", connector, half=connector_half),
    )


@dataclass(frozen=True)
class ChainLink:
    """One moving link and the joint at its proximal end, at q = 0 in the base frame.

    ``origin`` [m]: a point of the joint axis (the body frame's origin); ``axis``: joint axis
    (unit, base frame at q = 0); ``range`` [rad]: (lower, upper); ``speed_deg`` [deg/s]: joint
    speed limit (goes to the registry, not to the MJCF); ``mass`` [kg]; ``armature`` [kg m^2]:
    reflected rotor inertia; ``shapes``: collision shapes.
    """

    name: str
    joint: str
    origin: Vec3
    axis: Vec3
    range: tuple[float, float]
    speed_deg: float
    mass: float
    armature: float
    shapes: tuple[Shape, ...]


def chain_links(
    *,
    origins: Sequence[Vec3],
    axes: Sequence[Vec3],
    ranges: Sequence[tuple[float, float]],
    speeds_deg: Sequence[float],
    masses: Sequence[float],
    armatures: Sequence[float],
    shapes: Sequence[tuple[Shape, ...]],
) -> tuple[ChainLink, ...]:
    """The links ``link1..linkN`` with joints ``joint1..jointN`` (base to flange) from per-joint
    tables, one entry per joint in the units of :class:`ChainLink` (a data sheet's columns)."""
    columns = zip(origins, axes, ranges, speeds_deg, masses, armatures, shapes, strict=True)
    return tuple(ChainLink(f"link{i + 1}", f"joint{i + 1}", *row) for i, row in enumerate(columns))


@dataclass(frozen=True)
class ChainArm:
    """A serial arm at q = 0: fixed base shapes, seven links, flange pose.

    ``flange`` [m]: flange centre at q = 0; ``flange_quat``: flange frame orientation at q = 0
    (w, x, y, z) in the base frame; ``damping`` [N m s/rad]: joint damping of every joint.
    """

    name: str
    base_shapes: tuple[Shape, ...]
    base_mass: float
    links: tuple[ChainLink, ...]
    flange: Vec3
    flange_quat: tuple[float, float, float, float]
    damping: float = 0.5
    rgba: str = "0.93 0.55 0.13 1"
    base_rgba: str = "0.3 0.3 0.3 1"

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(lk.joint for lk in self.links)

    @property
    def speed_limits_deg(self) -> tuple[float, ...]:
        """Joint speed limits [deg/s]."""
        return tuple(lk.speed_deg for lk in self.links)


def _f(v: float) -> str:
    # 12 significant digits: positions exact to ~1e-12 m, far below the 1e-9 m kinematics tests
    v = float(v)
    return "0" if abs(v) < 1e-15 else f"{v:.12g}"


def _v(xs: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(_f(x) for x in xs)


def _geom(name: str, s: Shape, origin: np.ndarray, mass: float, extra: str = "") -> str:
    def rel(p: Vec3) -> np.ndarray:
        return np.asarray(p, dtype=float) - origin

    if s.kind in ("capsule", "cylinder"):
        assert s.b is not None
        ft = np.concatenate([rel(s.a), rel(s.b)])
        geo = f'type="{s.kind}" fromto="{_v(ft)}" size="{_f(s.radius)}"'
    elif s.kind == "sphere":
        geo = f'type="sphere" pos="{_v(rel(s.a))}" size="{_f(s.radius)}"'
    else:
        assert s.half is not None
        geo = f'type="box" pos="{_v(rel(s.a))}" size="{_v(s.half)}"'
    return f'<geom name="{name}" {geo} mass="{_f(mass)}"{extra}/>'


def _shapes(
    prefix: str, shapes: tuple[Shape, ...], origin: np.ndarray, mass: float, extra: str = ""
) -> list[str]:
    vols = np.array([s.volume() for s in shapes])
    masses = mass * vols / vols.sum()
    names = [prefix] if len(shapes) == 1 else [f"{prefix}_{k}" for k in range(len(shapes))]
    return [_geom(n, s, origin, float(m), extra) for n, s, m in zip(names, shapes, masses, strict=True)]


def chain_mjcf(arm: ChainArm) -> str:
    """MJCF string of the arm alone: base body ``base`` at the world origin, bodies
    ``link1..link7`` (frames parallel to the base frame at q = 0), hinge joints with ``range``,
    collision geoms ``<link>_geom[_k]`` in ``group 1``, site ``ee`` at the flange."""
    lines = [
        f'<mujoco model="{arm.name}">',
        '  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>',
        "  <default>",
        f'    <geom rgba="{arm.rgba}" friction="1 0.005 0.0001" group="1"/>',
        f'    <joint damping="{_f(arm.damping)}" limited="true"/>',
        "  </default>",
        "  <worldbody>",
        '    <body name="base" pos="0 0 0">',
    ]
    zero = np.zeros(3)
    lines += [
        "      " + g
        for g in _shapes("base_geom", arm.base_shapes, zero, arm.base_mass, f' rgba="{arm.base_rgba}"')
    ]
    indent = "      "
    parent = zero
    for lk in arm.links:
        origin = np.asarray(lk.origin, dtype=float)
        axis = np.asarray(lk.axis, dtype=float)
        axis = axis / np.linalg.norm(axis)
        lines.append(f'{indent}<body name="{lk.name}" pos="{_v(origin - parent)}" gravcomp="1">')
        lines.append(
            f'{indent}  <joint name="{lk.joint}" type="hinge" axis="{_v(axis)}" '
            f'range="{_f(lk.range[0])} {_f(lk.range[1])}" armature="{_f(lk.armature)}"/>'
        )
        lines += [f"{indent}  " + g for g in _shapes(f"{lk.name}_geom", lk.shapes, origin, lk.mass)]
        indent += "  "
        parent = origin
    flange = np.asarray(arm.flange, dtype=float) - parent
    lines.append(
        f'{indent}<site name="ee" pos="{_v(flange)}" quat="{_v(arm.flange_quat)}" size="0.01" rgba="0 1 0 1"/>'
    )
    for _ in arm.links:
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += ["    </body>", "  </worldbody>", "</mujoco>", ""]
    return "\n".join(lines)
