"""Controller settings of the dodge trials and their packing for the compiled tick."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.avoidance.layout import pack_row
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.controller.layout import PARAMS
from pipeline.errors import DataError

__all__ = ["ControlParams", "ObstacleParams", "pack_params", "pack_rows"]


@dataclass(frozen=True)
class ObstacleParams:
    """One obstacle of the tick: ``scale`` η·a (3,) [m], even ``powers`` (3,), ``center`` (3,) [m],
    reactivity ``rho`` and tangential ``sigma``, the shape ``kind`` (a code of
    :data:`pipeline.geometry.shapes.KIND_CODES`) and a capsule's ``half_length`` [m]
    (:func:`pipeline.avoidance.layout.pack_row`)."""

    scale: tuple[float, float, float]
    powers: tuple[float, float, float]
    center: tuple[float, float, float]
    rho: float
    sigma: float
    kind: int = 0
    half_length: float = 0.0

    def row(
        self, center: tuple[float, float, float], tail_effect: bool, extraction_time: float
    ) -> np.ndarray:
        """The packed obstacle row (width,) at ``center`` [m], axes along the world's, zero twist."""
        return pack_row(
            center,
            np.eye(3),
            self.scale,
            self.powers,
            self.rho,
            self.sigma,
            tail_effect,
            extraction_time,
            kind=self.kind,
            half_length=self.half_length,
        )


@dataclass(frozen=True)
class ControlParams:
    """Controller settings (units: s, m, rad).

    ``mode``: an :class:`~pipeline.avoidance.modes.AvoidanceMode` (or its label, parsed here);
    ``box`` / ``table``: the two obstacles (:class:`ObstacleParams`; the box's ``center`` is its Γ
    reference point in the box frame, the table's in the world); ``tail_effect``: both obstacles
    stop modulating behind them (Γ tail effect); ``ik_damping`` λ [m]; ``null_gain``
    [1/s]; ``qdot_max`` (7,) [rad/s]; ``speed_margin``: fraction of ``qdot_max`` allowed;
    ``q_rest`` (7,) [rad] null-space posture; ``cbf_alpha`` [1/s] class-K gain; ``table_on``: the
    table is an obstacle; ``box_quat``: envelope orientation in the box frame (w x y z); ``slide``: the
    modulation's tangential slide; ``extraction_time`` τ [s]; ``speed_gain`` [s/m]: box envelope
    scaled by ``1 + gain |v_box|``; ``max_ds_speed`` [m/s]: cap on ``|f(x)|`` (0: none);
    ``points_gamma``: extra control points join the IK while their Γ of the box is below it;
    ``scale_after``: the whole-arm tick scales q̇ to the speed limits after its QP (the
    ``[control] qp_limits = false`` ablation); ``target_shift`` [m]: the attractor moved by this much (the learned motion translated with it,
    ``f(x − shift)``; a new target of the node's ``target`` topic).
    """

    mode: AvoidanceMode
    box: ObstacleParams
    table: ObstacleParams
    tail_effect: bool
    ik_damping: float
    null_gain: float
    qdot_max: tuple[float, ...]
    speed_margin: float
    q_rest: tuple[float, ...]
    cbf_alpha: float
    table_on: bool = True
    box_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    slide: float = 0.1
    extraction_time: float = 0.1
    speed_gain: float = 0.0
    max_ds_speed: float = 0.0
    target_shift: tuple[float, float, float] = (0.0, 0.0, 0.0)
    points_gamma: float = 3.0
    scale_after: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", AvoidanceMode.parse(self.mode))
        if len(self.qdot_max) != 7 or len(self.q_rest) != 7:
            raise DataError("the controller drives 7 joints: qdot_max and q_rest need 7 values")


def pack_rows(c: ControlParams) -> np.ndarray:
    """Packed obstacle rows (2, width) of :func:`pipeline.avoidance.layout.obstacle_row` ``(3)``: the
    box (pose and twist filled per tick) and the static table."""
    box = c.box.row((0.0, 0.0, 0.0), c.tail_effect, c.extraction_time)  # pose and twist set per tick
    table = c.table.row(c.table.center, c.tail_effect, c.extraction_time)
    return np.stack([box, table])


def pack_params(c: ControlParams) -> np.ndarray:
    """The packed parameter vector (layout :data:`pipeline.controller.layout.PARAMS`) of the tick."""
    P = PARAMS.zeros()
    values = {
        "mode": int(c.mode),
        "ik_damping": c.ik_damping,
        "null_gain": c.null_gain,
        "box_scale": c.box.scale,
        "box_offset": c.box.center,
        "box_quat": c.box_quat,
        "cbf_alpha": c.cbf_alpha,
        "speed_margin": c.speed_margin,
        "qdot_max": c.qdot_max,
        "q_rest": c.q_rest,
        "table_on": 1.0 if c.table_on else 0.0,
        "slide": c.slide,
        "speed_gain": c.speed_gain,
        "max_ds_speed": c.max_ds_speed,
        "points_gamma": c.points_gamma,
        "target_shift": c.target_shift,
        "scale_after": 1.0 if c.scale_after else 0.0,
    }
    for name in PARAMS.names:
        P[PARAMS.slice(name)] = values[name]
    return P
