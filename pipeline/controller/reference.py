"""The control tick in plain numpy: the readable specification the compiled tick is tested against."""

from __future__ import annotations

import math

import numpy as np

from pipeline import so3
from pipeline.avoidance import Obstacle, modulate
from pipeline.avoidance.cbf import cbf_filter
from pipeline.avoidance.modes import AvoidanceMode, sees_obstacle_velocity
from pipeline.controller.params import ControlParams
from pipeline.geometry.superquadric import Superquadric
from pipeline.seds.model import SedsModel

__all__ = ["reference_tick"]


def _obstacles(box: np.ndarray, c: ControlParams) -> list[Obstacle]:
    """The box (posed by the state ``box`` (13,), envelope scaled by the speed margin) and the table."""
    Rb = so3.quat_to_matrix(box[3:7])
    cb = box[:3] + Rb @ np.asarray(c.box.center)
    q_env = so3.quat_multiply(box[3:7], np.asarray(c.box_quat, float))
    v_ref = box[7:10] + np.cross(box[10:13], cb - box[:3])
    box_scale = np.asarray(c.box.scale) * (1.0 + c.speed_gain * float(np.linalg.norm(box[7:10])))
    obstacles = [
        Obstacle(
            Superquadric(half_axes=tuple(box_scale), powers=tuple(int(p) for p in c.box.powers)),
            position=tuple(cb),
            orientation=tuple(q_env),
            linear_velocity=tuple(v_ref),
            angular_velocity=tuple(box[10:13]),
            reactivity=c.box.rho,
            tail_effect=c.tail_effect,
            sigma=c.box.sigma,
            extraction_time=c.extraction_time,
        )
    ]
    if c.table_on:
        obstacles.append(
            Obstacle(
                Superquadric(half_axes=tuple(c.table.scale), powers=tuple(int(p) for p in c.table.powers)),
                position=tuple(c.table.center),
                reactivity=c.table.rho,
                tail_effect=c.tail_effect,
                sigma=c.table.sigma,
                extraction_time=c.extraction_time,
            )
        )
    return obstacles


def _avoid(x: np.ndarray, f: np.ndarray, obstacles: list[Obstacle], c: ControlParams) -> np.ndarray:
    dynamic = sees_obstacle_velocity(c.mode)
    if c.mode == AvoidanceMode.CBF:
        return cbf_filter(x, f, obstacles, c.cbf_alpha, dynamic=dynamic)
    return modulate(x, f, obstacles, dynamic=dynamic, slide=c.slide, backend="numpy")


def _with_points(
    J: np.ndarray,
    xdot: np.ndarray,
    qdot: np.ndarray,
    z: np.ndarray,
    box: Obstacle,
    c: ControlParams,
    Xc: np.ndarray,
    Jc: np.ndarray,
) -> np.ndarray:
    """The DLS solution with the extra control points near the box as weighted tasks."""
    Js, t = [J], [xdot]
    for xc, jc in zip(Xc, Jc, strict=True):
        g = float(box.gamma(xc))
        w = min(1.0, (c.points_gamma - g) / (c.points_gamma - 1.0))
        if w <= 0:
            continue
        vs = _avoid(xc, jc @ qdot, [box], c)
        Js.append(math.sqrt(w) * jc)
        t.append(math.sqrt(w) * vs)
    if len(Js) == 1:
        return qdot
    JS, T = np.vstack(Js), np.concatenate(t)
    return z + JS.T @ np.linalg.solve(JS @ JS.T + c.ik_damping**2 * np.eye(len(T)), T - JS @ z)  # type: ignore[no-any-return]


def reference_tick(
    x: np.ndarray,
    J: np.ndarray,
    q: np.ndarray,
    box: np.ndarray,
    model: SedsModel,
    c: ControlParams,
    Xc: np.ndarray | None = None,
    Jc: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Plain-numpy version of :func:`pipeline.controller.control_tick` (slow; for tests and as the
    readable spec).

    ``f`` is :meth:`SedsModel.f`, the modulation :func:`pipeline.avoidance.modulate` (numpy backend)
    on :class:`~pipeline.avoidance.Obstacle` objects, the CBF :func:`pipeline.avoidance.cbf.cbf_filter`,
    the IK plain numpy. Returns ``xdot`` (3,), ``qdot`` (7,), ``ratio``.
    """
    x = np.asarray(x, float)
    f = model.f(x - np.asarray(c.target_shift, float))
    fn = float(np.linalg.norm(f))
    if c.max_ds_speed > 0 and fn > c.max_ds_speed:
        f = f * (c.max_ds_speed / fn)
    obstacles = _obstacles(box, c)
    xdot = f if c.mode == AvoidanceMode.NONE else _avoid(x, f, obstacles, c)
    z = c.null_gain * (np.asarray(c.q_rest) - q)
    Jp = J.T @ np.linalg.inv(J @ J.T + c.ik_damping**2 * np.eye(3))
    qdot = z + Jp @ (xdot - J @ z)
    if c.mode != AvoidanceMode.NONE and Xc is not None and Jc is not None and len(Xc):
        qdot = _with_points(J, xdot, qdot, z, obstacles[0], c, Xc, Jc)
    ratio = float(np.max(np.abs(qdot) / (c.speed_margin * np.asarray(c.qdot_max))))
    if ratio > 1:
        qdot = qdot / ratio
    return {"xdot": xdot, "qdot": qdot, "ratio": np.asarray(ratio)}
