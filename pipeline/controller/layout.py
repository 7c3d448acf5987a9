"""Packed vectors of the control tick: its parameters, the box state it reads, the output it writes.

Each is one :class:`~pipeline.packed.PackedLayout` with its offsets record, a namedtuple of the
field offsets and ``width`` (:data:`P_AT`, :data:`B_AT`, :data:`O_AT`: ``P[P_AT.ik_damping]``,
``out[O_AT.qdot : O_AT.qdot + 7]``), like the obstacle rows' :data:`ROW` (numba freezes these
records into the compiled tick). The obstacle rows the tick modulates around are
:func:`pipeline.avoidance.layout.obstacle_row` ``(3)`` (:data:`ROW`).
"""

from __future__ import annotations

import collections
from collections.abc import Sequence

from pipeline.avoidance.layout import obstacle_row
from pipeline.packed import PackedLayout

__all__ = ["BOX", "B_AT", "B_LEN", "OUT", "O_AT", "O_LEN", "PARAMS", "P_AT", "P_LEN", "ROW"]


def _layout(name: str, fields: Sequence[tuple[str, int]]) -> PackedLayout:
    """A layout whose ``offsets`` is a namedtuple ``name`` of the field offsets and ``width``."""
    record = collections.namedtuple(name, [field for field, _ in fields] + ["width"])  # type: ignore[misc]
    return PackedLayout(fields, offsets_type=record)


#: the parameter vector of :func:`pipeline.controller.control_tick` (:func:`~pipeline.controller.pack_params`)
PARAMS = _layout(
    "ParamOffsets",
    [
        ("mode", 1),  # AvoidanceMode value
        ("ik_damping", 1),  # λ [m] of the damped least squares
        ("null_gain", 1),  # [1/s] posture gain in the null space
        ("box_scale", 3),  # η a of the box [m] (scaled per tick by the speed margin)
        ("box_offset", 3),  # Γ reference point in the box body frame [m]
        ("box_quat", 4),  # envelope orientation in the box frame (w x y z)
        ("cbf_alpha", 1),  # [1/s] class-K gain of the CBF
        ("speed_margin", 1),  # fraction of the joint speed limits used
        ("qdot_max", 7),  # [rad/s] joint speed limits
        ("q_rest", 7),  # [rad] null-space posture
        ("table_on", 1),  # 1: the table is an obstacle
        ("slide", 1),  # tangential slide of the shared modulation kernel (0: the paper's field)
        ("speed_gain", 1),  # [s/m] box envelope scaled by (1 + gain |v_box|)
        ("max_ds_speed", 1),  # [m/s] cap on |f(x)| (0: none)
        ("target_shift", 3),  # [m] the attractor moved by this much: f evaluated at x - shift
        ("points_gamma", 1),  # extra control points join the IK while their Γ of the box < this
        ("scale_after", 1),  # 1: the whole-arm q̇ is scaled to the speed limits after the QP (ablation)
    ],
)
#: the box state estimate the tick reads: body origin [m], quaternion w x y z, linear velocity
#: [m/s] and angular velocity [rad/s], world frame; ``grow`` [m]: the envelope inflated by this
#: distance (the shape model's inflation by a sphere), what a lost object could have travelled
#: since its hold (0 while it is tracked)
BOX = _layout("BoxOffsets", [("p", 3), ("q", 4), ("v", 3), ("w", 3), ("grow", 1)])
#: what the tick writes: commanded xdot [m/s], qdot [rad/s] after speed scaling, the speed ratio
#: max|q̇_i|/q̇max_i before scaling, Γ of the box and the table, |f(x)| [m/s]
OUT = _layout(
    "OutOffsets",
    [("xdot", 3), ("qdot", 7), ("ratio", 1), ("gamma_box", 1), ("gamma_table", 1), ("f_norm", 1)],
)
#: offsets of the packed obstacle rows (box, table), frozen into the tick
ROW = obstacle_row(3).offsets

#: the offsets records of the three vectors (``P_AT.mode`` … ``O_AT.f_norm``) and their lengths
P_AT, B_AT, O_AT = PARAMS.offsets, BOX.offsets, OUT.offsets
P_LEN, B_LEN, O_LEN = PARAMS.width, BOX.width, OUT.width
