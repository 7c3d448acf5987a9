"""The project's own MJCF model of the KUKA LBR iiwa 14 R820.

Written from the arm's published kinematics and specification (no CAD meshes, no copied model
file): seven revolute joints, axes z, +y, z, -y, z, +y, z at q = 0 (the standard DH table of the
iiwa with alpha = -90, 90, 90, -90, -90, 90, 0 deg); A2 0.360 m above the mounting plane, A4 0.420 m
above A2, A6 0.400 m above A4, the flange 0.126 m beyond A6 (KUKA "LBR iiwa 7 R800, LBR iiwa 14
R820 Specification"); the roll joints A1, A3, A5, A7 at the heights of KUKA's link frames (0.1575,
0.5645, 0.9645, 1.261 m). Joint ranges and speed limits from the specification's axis data.
Collision geometry: capsules, a sphere and a cylinder sized to the link housings (radius about
0.10 m at the shoulder, 0.09 m at the elbow, 0.075 m at the wrist, 0.055 m at the flange; the
flange face is flat, so the geometry ends at the ``ee`` site). docs/robots.md tabulates the values
and their sources.
"""

from __future__ import annotations

import math

from pipeline.robots._chain import ChainArm, Shape, Vec3, chain_links, chain_mjcf, round_base

__all__ = ["IIWA14", "IIWA14_Q_SEED", "iiwa14_mjcf"]


def _deg(lo: float, hi: float) -> tuple[float, float]:
    return (math.radians(lo), math.radians(hi))


def _cap(z0: float, z1: float, r: float) -> Shape:
    return Shape("capsule", (0.0, 0.0, z0), (0.0, 0.0, z1), r)


#: joint heights above the mounting plane at q = 0 [m]
_Z = (0.1575, 0.36, 0.5645, 0.78, 0.9645, 1.18, 1.261)
_FLANGE = 1.306
_AXES: tuple[Vec3, ...] = ((0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1))
_RANGE_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)
_SPEED_DEG = (85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0)
_MASS = (6.4, 7.9, 2.5, 4.8, 1.8, 2.5, 0.4)
_ARMATURE = (0.3, 0.3, 0.2, 0.2, 0.1, 0.1, 0.05)
_SHAPES: tuple[tuple[Shape, ...], ...] = (
    (_cap(0.25, 0.36, 0.10),),  # link1: column from the base to the A2 housing
    (_cap(0.36, 0.47, 0.10),),  # link2: A2 housing and the lower upper arm
    (_cap(0.65, 0.78, 0.09),),  # link3: upper arm up to the A4 housing
    (_cap(0.78, 0.87, 0.09),),  # link4: A4 housing and the lower forearm
    (_cap(1.03, 1.12, 0.075),),  # link5: forearm up to the wrist
    (Shape("sphere", (0.0, 0.0, 1.18), radius=0.08),),  # link6: wrist housing around A6
    (Shape("cylinder", (0.0, 0.0, 1.235), (0.0, 0.0, _FLANGE), 0.055),),  # link7: A7 and flange
)

IIWA14 = ChainArm(
    name="kuka_iiwa14",
    base_shapes=round_base(0.15, 0.11, connector=(-0.13, 0.0, 0.055), connector_half=(0.05, 0.07, 0.05)),
    base_mass=4.0,
    links=chain_links(
        origins=[(0.0, 0.0, z) for z in _Z],
        axes=_AXES,
        ranges=[_deg(-r, r) for r in _RANGE_DEG],
        speeds_deg=_SPEED_DEG,
        masses=_MASS,
        armatures=_ARMATURE,
        shapes=_SHAPES,
    ),
    flange=(0.0, 0.0, _FLANGE),
    flange_quat=(1.0, 0.0, 0.0, 0.0),
)

#: an elbow-up posture with the flange pointing down, near the default dodge target (an IK hint)
IIWA14_Q_SEED = (0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0)


def iiwa14_mjcf() -> str:
    """MJCF string of the iiwa 14 alone (joints ``joint1..joint7``, site ``ee`` at the flange)."""
    return chain_mjcf(IIWA14)
