"""The project's own MJCF model of the Franka Emika Panda arm (without the hand).

Written from Franka's published kinematics and limits (no CAD meshes, no copied model file): the
modified (Craig) DH table of the Panda, d1 = 0.333, d3 = 0.316, a4 = 0.0825, a5 = -0.0825,
d5 = 0.384, a7 = 0.088 m, flange 0.107 m along z7, alpha = 0, -90, 90, 90, -90, 90, 90 deg. At
q = 0 (outside the range of joints 4 and 6, but the kinematic reference) the joint axes are
z, +y, z, -y, z, -y, -z in the base frame and the flange points down. Joint ranges (asymmetric for
joints 4 and 6) and speed limits from Franka's documented limits. Collision geometry: capsules and
a flange cylinder sized to the link housings (radius 0.06-0.065 m for links 1-4, 0.045-0.06 m for
the forearm and wrist, 0.05 m at the flange), including the offset joint housings of the elbow and
the wrist. docs/robots.md tabulates the values and their sources.
"""

from __future__ import annotations

import math

from pipeline.robots._chain import ChainArm, Shape, Vec3, chain_links, chain_mjcf, round_base

__all__ = ["PANDA", "PANDA_Q_SEED", "panda_mjcf"]


def _cap(a: tuple[float, float, float], b: tuple[float, float, float], r: float) -> Shape:
    return Shape("capsule", a, b, r)


_Q_MIN = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
_Q_MAX = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
_SPEED_RAD = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
_MASS = (4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522)
_ARMATURE = (0.605721456, 0.605721456, 0.462474144, 0.462474144, 0.205544064, 0.205544064, 0.205544064)

#: joint positions and axes at q = 0 in the base frame (from the DH table above)
_ORIGIN = (
    (0.0, 0.0, 0.333),
    (0.0, 0.0, 0.333),
    (0.0, 0.0, 0.649),
    (0.0825, 0.0, 0.649),
    (0.0, 0.0, 1.033),
    (0.0, 0.0, 1.033),
    (0.088, 0.0, 1.033),
)
_AXES: tuple[Vec3, ...] = ((0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1), (0, -1, 0), (0, 0, -1))
_FLANGE = (0.088, 0.0, 0.926)
_SHAPES: tuple[tuple[Shape, ...], ...] = (
    # link1: the column from the base up to the shoulder, and the A2 housing on its -y side
    (_cap((0, 0, 0.19), (0, 0, 0.333), 0.065), _cap((0, -0.07, 0.333), (0, 0, 0.333), 0.06)),
    # link2: the A2 housing on the +y side, the lower upper arm
    (_cap((0, 0, 0.333), (0, 0.07, 0.333), 0.06), _cap((0, 0, 0.333), (0, 0, 0.49), 0.06)),
    # link3: the upper upper arm, the elbow housing around A4 (offset 0.0825 m forward)
    (_cap((0, 0, 0.55), (0, 0, 0.649), 0.06), _cap((0.0825, 0, 0.649), (0.0825, 0.07, 0.649), 0.055)),
    # link4: the other side of the elbow housing, the bend back to the forearm axis
    (_cap((0.0825, -0.07, 0.649), (0.0825, 0, 0.649), 0.055), _cap((0.0825, 0, 0.649), (0, 0, 0.73), 0.055)),
    # link5: the forearm, its upper part offset to +y towards the A6 housing
    (_cap((0, 0, 0.79), (0, 0, 0.86), 0.06), _cap((0, 0.06, 0.86), (0, 0.08, 1.0), 0.045)),
    # link6: the A6 housing and the offset (0.088 m) to A7
    (_cap((0, -0.04, 1.033), (0, 0.04, 1.033), 0.055), _cap((0, 0, 1.033), (0.088, 0, 1.033), 0.05)),
    # link7: A7 housing down to the flat flange face
    (Shape("cylinder", (0.088, 0, 1.075), _FLANGE, 0.05),),
)

PANDA = ChainArm(
    name="franka_panda",
    base_shapes=round_base(0.14, 0.08, connector=(-0.1, 0.0, 0.06), connector_half=(0.05, 0.07, 0.058)),
    base_mass=3.0,
    links=chain_links(
        origins=_ORIGIN,
        axes=_AXES,
        ranges=list(zip(_Q_MIN, _Q_MAX, strict=True)),
        speeds_deg=[math.degrees(v) for v in _SPEED_RAD],
        masses=_MASS,
        armatures=_ARMATURE,
        shapes=_SHAPES,
    ),
    flange=_FLANGE,
    flange_quat=(0.0, 1.0, 0.0, 0.0),  # flange z axis = -base z at q = 0
    rgba="0.92 0.92 0.92 1",
)

#: an elbow-up posture with the flange pointing down, near the default dodge target (an IK hint)
PANDA_Q_SEED = (0.0, 0.3, 0.0, -2.2, 0.0, 2.5, 0.785)


def panda_mjcf() -> str:
    """MJCF string of the Panda alone (joints ``joint1..joint7``, site ``ee`` at the flange)."""
    return chain_mjcf(PANDA)
