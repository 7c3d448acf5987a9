"""The 1 kHz Cartesian controller of the dodge trials, as one fused, compiled tick.

One control tick (Khansari-Zadeh & Billard 2012, Sec. IV):

1. ``f(x)``: the SEDS model at the end-effector position ``x`` (``f(x) = Σ_k h_k(x)(A_k x + b_k)``,
   Gaussian gating in log-sum-exp form) from :meth:`pipeline.seds.model.SedsModel.packed`.
2. Avoidance (:class:`~pipeline.avoidance.modes.AvoidanceMode`): the modulation (Algorithm 1,
   eqs. 8–11) with the box (moving, spinning) and the table (static) by the shared kernel of
   :mod:`pipeline.avoidance.kernels` (``QUASI_STATIC`` zeroes the obstacle velocities), or the
   CBF-QP safety filter of :mod:`pipeline.avoidance.cbf` (``CBF``), or nothing (``NONE``).
3. Damped least-squares IK of the position task, ``q̇ = Jᵀ(JJᵀ + λ²I)⁻¹ ẋ + (I − J⁺J) k (q_rest − q)``;
   with extra control points (wrist, forearm) near the box, their avoiding velocities join the task.
4. Joint speed limits: the whole ``q̇`` is scaled by ``1/max_i(|q̇_i| / q̇max_i)`` when that exceeds 1
   (the direction in joint space is kept; components are never clipped).

The tick reads its parameters from one packed float vector (layout
:data:`pipeline.controller.layout.PARAMS`, packed by :func:`pipeline.controller.pack_params`),
so that a Python caller pays one dispatch per tick. The same maths in plain numpy is
:func:`pipeline.controller.reference_tick` (tests compare the two).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from pipeline import so3
from pipeline.avoidance.cbf import filter_kernel
from pipeline.avoidance.kernels import modulate_point3_kernel, scratch_size
from pipeline.avoidance.modes import AvoidanceMode, sees_obstacle_velocity
from pipeline.controller.layout import B_AT, O_AT, P_AT, ROW
from pipeline.controller.wholearm import wholearm_qdot
from pipeline.geometry.shapes import minkowski_factor3, shape_term
from pipeline.seds.model import packed_layout

__all__ = ["ArmArrays", "TickBuffers", "advance_reference", "arm_tick", "boxes_tick", "control_tick"]

_SEDS = packed_layout(3)
S_LOGW = _SEDS.offset("log_weight")
S_MU = _SEDS.offset("mean")
S_PREC = _SEDS.offset("precision")
S_A = _SEDS.offset("A")
S_B = _SEDS.offset("b")
_NONE, _CBF = AvoidanceMode.NONE, AvoidanceMode.CBF
#: the mode rule shared with the numpy reference, compiled from the one definition
_sees_velocity = numba.njit(inline="always")(sees_obstacle_velocity)


@numba.njit(cache=True, fastmath=False)
def _seds_f(x: np.ndarray, S: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``f(x)`` (3,) of the packed SEDS rows ``S`` (K, width) into ``out``."""
    K = S.shape[0]
    logw = np.empty(K)
    best = -1e300
    for k in range(K):
        d0 = x[0] - S[k, S_MU]
        d1 = x[1] - S[k, S_MU + 1]
        d2 = x[2] - S[k, S_MU + 2]
        q = (
            d0 * (S[k, S_PREC] * d0 + S[k, S_PREC + 1] * d1 + S[k, S_PREC + 2] * d2)
            + d1 * (S[k, S_PREC + 3] * d0 + S[k, S_PREC + 4] * d1 + S[k, S_PREC + 5] * d2)
            + d2 * (S[k, S_PREC + 6] * d0 + S[k, S_PREC + 7] * d1 + S[k, S_PREC + 8] * d2)
        )
        logw[k] = S[k, S_LOGW] - 0.5 * q
        if logw[k] > best:
            best = logw[k]
    tot = 0.0
    for k in range(K):
        logw[k] = math.exp(logw[k] - best)
        tot += logw[k]
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for k in range(K):
        h = logw[k] / tot
        for i in range(3):
            out[i] += h * (
                S[k, S_A + 3 * i] * x[0]
                + S[k, S_A + 3 * i + 1] * x[1]
                + S[k, S_A + 3 * i + 2] * x[2]
                + S[k, S_B + i]
            )


@numba.njit(cache=True)
def _fill_box_row(
    box: np.ndarray, P: np.ndarray, dynamic: bool, rows: np.ndarray, b: int
) -> None:  # pragma: no cover
    """Pose and twist of box row ``rows[b]`` from the box state: reference point, rotation
    R = R(q_box ⊗ q_shape), velocity of the reference point and skew(ω) (zero when not dynamic)."""
    qb = np.empty(4)  # q_box ⊗ q_shape
    qb[0], qb[1], qb[2], qb[3] = so3.qmul(
        box[3],
        box[4],
        box[5],
        box[6],
        P[P_AT.box_quat],
        P[P_AT.box_quat + 1],
        P[P_AT.box_quat + 2],
        P[P_AT.box_quat + 3],
    )
    Rb = np.empty((3, 3))
    R = np.empty((3, 3))
    so3.rotation_from_quat(box[3:7], Rb)
    so3.rotation_from_quat(qb, R)
    off = P[P_AT.box_offset : P_AT.box_offset + 3]
    r = np.empty(3)
    for i in range(3):
        r[i] = Rb[i, 0] * off[0] + Rb[i, 1] * off[1] + Rb[i, 2] * off[2]
        rows[b, ROW.c + i] = box[i] + r[i]
        for j in range(3):
            rows[b, ROW.R + 3 * i + j] = R[i, j]
    wx, wy, wz = box[10], box[11], box[12]
    if dynamic:
        rows[b, ROW.v + 0] = box[7] + wy * r[2] - wz * r[1]
        rows[b, ROW.v + 1] = box[8] + wz * r[0] - wx * r[2]
        rows[b, ROW.v + 2] = box[9] + wx * r[1] - wy * r[0]
    else:
        wx, wy, wz = 0.0, 0.0, 0.0
        for i in range(3):
            rows[b, ROW.v + i] = 0.0
    W = rows[b, ROW.W : ROW.W + 9]
    W[0], W[1], W[2] = 0.0, -wz, wy
    W[3], W[4], W[5] = wz, 0.0, -wx
    W[6], W[7], W[8] = -wy, wx, 0.0


@numba.njit(cache=True)
def _row_gamma(x: np.ndarray, row: np.ndarray, n: np.ndarray, v: np.ndarray) -> float:  # pragma: no cover
    """Γ of a packed obstacle at x (the shape model's :func:`pipeline.geometry.shapes.shape_term`,
    any kind), its world gradient (n) and the obstacle's point velocity (v)."""
    r0, r1, r2 = x[0] - row[ROW.c], x[1] - row[ROW.c + 1], x[2] - row[ROW.c + 2]
    kind = row[ROW.kind]
    hl = row[ROW.half_length]
    g = 0.0
    gl = np.empty(3)
    for j in range(3):
        xt = r0 * row[ROW.R + j] + r1 * row[ROW.R + 3 + j] + r2 * row[ROW.R + 6 + j]  # (Rᵀ r)_j
        gu, gl[j] = shape_term(
            kind, j == 2, xt, row[ROW.scale + j], row[ROW.umax + j], int(row[ROW.p + j]), hl
        )
        g += gu
    for i in range(3):
        n[i] = row[ROW.R + 3 * i] * gl[0] + row[ROW.R + 3 * i + 1] * gl[1] + row[ROW.R + 3 * i + 2] * gl[2]
        v[i] = (
            row[ROW.v + i]
            + row[ROW.W + 3 * i] * r0
            + row[ROW.W + 3 * i + 1] * r1
            + row[ROW.W + 3 * i + 2] * r2
        )
    return g


@numba.njit(cache=True)
def _avoid(
    mode: int, rows: np.ndarray, x: np.ndarray, f: np.ndarray, P: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover
    """The avoiding velocity of ``f`` at ``x`` around the packed ``rows`` into ``out``: the CBF-QP
    filter (pipeline.avoidance.cbf's exact active-set kernel) for ``CBF``, else Algorithm 1
    (pipeline.avoidance's fused single-point kernel; the rows carry zero twist when quasi-static)."""
    K = rows.shape[0]
    if mode == _CBF:
        filter_kernel(rows, x, f, P[P_AT.cbf_alpha], np.inf, 1e6, ROW, out, np.empty(K), np.empty(K))
    else:
        modulate_point3_kernel(rows, x, f, P[P_AT.slide], out, np.empty(scratch_size(K, 3)))


@numba.njit(cache=True, inline="always")
def _posture(P: np.ndarray, q: np.ndarray) -> np.ndarray:  # pragma: no cover
    """Null-space posture velocity ``z = k (q_rest − q)`` (7,)."""
    kn = P[P_AT.null_gain]
    z = np.empty(7)
    for k in range(7):
        z[k] = kn * (P[P_AT.q_rest + k] - q[k])
    return z


@numba.njit(cache=True, inline="always")
def _scale_to_limits(P: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """Joint speed limits: the ratio ``max_i |q̇_i| / (margin q̇max_i)`` into ``out[O_AT.ratio]``, and
    the whole ``q̇`` in ``out`` divided by it when it exceeds 1 (direction kept)."""
    ratio = 0.0
    for k in range(7):
        rk = abs(out[O_AT.qdot + k]) / (P[P_AT.speed_margin] * P[P_AT.qdot_max + k])
        if rk > ratio:
            ratio = rk
    out[O_AT.ratio] = ratio
    if ratio > 1.0:
        for k in range(7):
            out[O_AT.qdot + k] /= ratio


@numba.njit(cache=True)
def _dls_ik(
    J: np.ndarray, xdot: np.ndarray, q: np.ndarray, P: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover
    """End-effector DLS IK with the posture in the null space into ``out[O_AT.qdot:]`` (unscaled)."""
    lam = P[P_AT.ik_damping]
    # A = J Jᵀ + λ² I (3×3), solve by explicit inverse (symmetric positive definite)
    A = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(7):
                s += J[i, k] * J[j, k]
            A[i, j] = s
        A[i, i] += lam * lam
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c02 = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    det = A[0, 0] * c00 + A[1, 0] * c01 + A[2, 0] * c02
    Ai = np.empty((3, 3))
    Ai[0, 0] = c00 / det
    Ai[0, 1] = c01 / det
    Ai[0, 2] = c02 / det
    Ai[1, 0] = (A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]) / det
    Ai[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) / det
    Ai[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) / det
    Ai[2, 0] = (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]) / det
    Ai[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) / det
    Ai[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) / det
    # posture velocity z and task residual r = xdot − J z; q̇ = z + J⁺ r (the null-space projection of z)
    z = _posture(P, q)
    r = np.empty(3)
    for i in range(3):
        s = 0.0
        for k in range(7):
            s += J[i, k] * z[k]
        r[i] = xdot[i] - s
    y = np.empty(3)
    for i in range(3):
        y[i] = Ai[i, 0] * r[0] + Ai[i, 1] * r[1] + Ai[i, 2] * r[2]
    for k in range(7):
        out[O_AT.qdot + k] = z[k] + J[0, k] * y[0] + J[1, k] * y[1] + J[2, k] * y[2]


@numba.njit(cache=True)
def _point_tasks(
    J: np.ndarray,
    xd: np.ndarray,
    qe: np.ndarray,
    P: np.ndarray,
    rows: np.ndarray,
    mode: int,
    Xc: np.ndarray,
    Jc: np.ndarray,
    Js: np.ndarray,
    t: np.ndarray,
) -> int:  # pragma: no cover
    """Stack the EE task and the weighted tasks of the extra control points near the box into
    ``Js`` (rows, 7) and ``t`` (rows,); returns the number of rows (3: no point is near)."""
    n_rows = 3
    for i in range(3):
        for k in range(7):
            Js[i, k] = J[i, k]
        t[i] = xd[i]
    gon = P[P_AT.points_gamma]
    nn = np.empty(3)
    vv = np.empty(3)
    vc = np.empty(3)
    vs = np.empty(3)
    for c in range(Xc.shape[0]):
        g = _row_gamma(Xc[c], rows[0], nn, vv)
        w = (gon - g) / (gon - 1.0)
        if w <= 0.0:
            continue
        if w > 1.0:
            w = 1.0
        for i in range(3):
            acc = 0.0
            for k in range(7):
                acc += Jc[c, i, k] * qe[k]
            vc[i] = acc
        _avoid(mode, rows[:1], Xc[c], vc, P, vs)
        sw = math.sqrt(w)
        for i in range(3):
            for k in range(7):
                Js[n_rows + i, k] = sw * Jc[c, i, k]
            t[n_rows + i] = sw * vs[i]
        n_rows += 3
    return n_rows


@numba.njit(cache=True)
def _extra_points(
    J: np.ndarray,
    xd: np.ndarray,
    q: np.ndarray,
    P: np.ndarray,
    rows: np.ndarray,
    mode: int,
    Xc: np.ndarray,
    Jc: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover
    """Avoidance with more control points than the end-effector (wrist, forearm).

    The EE solution q̇_e (already in ``out``, before speed scaling) moves point c with
    ``v_c = J_c q̇_e``; its avoiding velocity ``v_c*`` is the box modulation (or CBF) of ``v_c`` at
    ``x_c``. Points near the box (Γ_c < Γ_on) join the EE task in one damped least-squares
    problem with weight ``w_c = clip((Γ_on − Γ_c)/(Γ_on − 1), 0, 1)`` (rows scaled by √w_c), the
    posture in its null space as before; then the joint speed scaling.
    """
    m = Xc.shape[0]
    ratio0 = out[O_AT.ratio]
    qe = np.empty(7)
    for k in range(7):
        qe[k] = out[O_AT.qdot + k] * (ratio0 if ratio0 > 1.0 else 1.0)
    Js = np.zeros((3 + 3 * m, 7))
    t = np.zeros(3 + 3 * m)
    n_rows = _point_tasks(J, xd, qe, P, rows, mode, Xc, Jc, Js, t)
    if n_rows == 3:
        return
    lam = P[P_AT.ik_damping]
    z = _posture(P, q)
    A = np.empty((n_rows, n_rows))
    r = np.empty(n_rows)
    for i in range(n_rows):
        acc = 0.0
        for k in range(7):
            acc += Js[i, k] * z[k]
        r[i] = t[i] - acc
        for j in range(n_rows):
            acc = 0.0
            for k in range(7):
                acc += Js[i, k] * Js[j, k]
            A[i, j] = acc
        A[i, i] += lam * lam
    y = np.linalg.solve(A, r)
    for k in range(7):
        qd = z[k]
        for i in range(n_rows):
            qd += Js[i, k] * y[i]
        out[O_AT.qdot + k] = qd
    _scale_to_limits(P, out)


@numba.njit(cache=True)
def _ds_velocity(
    x: np.ndarray, S: np.ndarray, P: np.ndarray, f: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover
    """``f(x − shift)`` (the attractor moved by ``P[P_AT.target_shift]``) into ``f``, its norm into
    ``out[O_AT.f_norm]``, then the DS's speed cap (direction kept)."""
    xs = np.empty(3)
    for i in range(3):
        xs[i] = x[i] - P[P_AT.target_shift + i]
    _seds_f(xs, S, f)
    out[O_AT.f_norm] = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    if P[P_AT.max_ds_speed] > 0.0 and out[O_AT.f_norm] > P[P_AT.max_ds_speed]:
        sc = P[P_AT.max_ds_speed] / out[O_AT.f_norm]
        for i in range(3):
            f[i] *= sc


class TickBuffers(NamedTuple):
    """The arrays of the control tick that a trial allocates once (the caller writes ``boxes``,
    ``Xc`` and ``Jc`` before each tick and reads ``out`` after it).

    ``boxes`` (nb, B_LEN) box state estimates (layout :data:`~pipeline.controller.layout.BOX`:
    body origin, quaternion w x y z, linear velocity [m/s], angular velocity [rad/s], world frame);
    ``S`` packed SEDS rows (:meth:`~pipeline.seds.model.SedsModel.packed` of a 3D model); ``P``
    packed parameters (:func:`~pipeline.controller.pack_params`); ``rows`` (nb + 1, width) packed
    obstacles, the boxes then the table (:func:`~pipeline.controller.pack_rows`; the box rows'
    pose and twist are written by the tick); ``out`` (O_LEN,) receives (layout
    :data:`~pipeline.controller.layout.OUT`) xdot (3) [m/s], qdot (7) [rad/s] after speed
    scaling, the speed ratio max|q̇_i|/q̇max_i before scaling, the smallest Γ of the boxes, Γ of
    the table, and |f(x)|; ``Xc`` (m, 3) positions and ``Jc`` (m, 3, 7) Jacobians of extra control
    points (m = 0: the end-effector only, the paper).

    The compiled ticks take it as a plain ``tuple(buffers)``: numba's dispatch of a namedtuple
    argument from Python costs microseconds a call (a plain tuple of arrays takes its fast path).
    """

    boxes: np.ndarray
    S: np.ndarray
    P: np.ndarray
    rows: np.ndarray
    out: np.ndarray
    Xc: np.ndarray
    Jc: np.ndarray


class ArmArrays(NamedTuple):
    """The whole-arm arrays of :func:`arm_tick` (passed as a plain ``tuple``, see :class:`TickBuffers`).

    ``xanchor`` … ``xmat``: MuJoCo's ``data`` arrays (read after ``mj_step1``); ``jnt`` (7,) joint
    ids; ``spheres`` / ``links``: :class:`~pipeline.controller.wholearm.ArmSpheres`; ``rows`` (nb + 1,
    width) the obstacle rows of the link barriers (rows 0..nb−1 written per tick from the boxes,
    the others static: the table, Γ centred on its top); ``params``:
    :func:`~pipeline.controller.wholearm.pack_wholearm`; ``info`` (WI_LEN + 1,): the QP's info, last entry
    1 when the whole-vector scaling is applied after the QP; ``link_gamma`` (nb + 1, L) each link's
    smallest inflated Γ per obstacle; ``ws`` / ``iws`` scratch
    (:func:`~pipeline.controller.wholearm.wholearm_workspace`).
    """

    xanchor: np.ndarray
    xaxis: np.ndarray
    jnt: np.ndarray
    xpos: np.ndarray
    xmat: np.ndarray
    spheres: np.ndarray
    links: np.ndarray
    rows: np.ndarray
    params: np.ndarray
    info: np.ndarray
    link_gamma: np.ndarray
    ws: np.ndarray
    iws: np.ndarray


_GROW = B_AT.grow  # the estimate's growth [m] (older callers pass the 13 entries before it)


@numba.njit(cache=True, inline="always")
def _box_scale(box: np.ndarray, P: np.ndarray, rows: np.ndarray, b: int) -> None:  # pragma: no cover
    """The scaled lengths of box row ``rows[b]``: ``η a`` times the speed margin
    ``1 + speed_gain |v|`` (a faster box gets a larger envelope), inflated by the estimate's
    ``grow`` distance (a lost object, :data:`~pipeline.controller.layout.BOX`) with the shape
    model's rule ``s + c ρ`` (:func:`~pipeline.geometry.shapes.minkowski_factor3`). Rewritten only
    when either applies or the row still carries an earlier tick's growth; else the packed
    lengths stay as they are."""
    gain = 1.0
    if P[P_AT.speed_gain] > 0.0:
        gain = 1.0 + P[P_AT.speed_gain] * math.sqrt(box[7] * box[7] + box[8] * box[8] + box[9] * box[9])
    grow = box[_GROW] if box.shape[0] > _GROW else 0.0
    s0 = P[P_AT.box_scale] * gain
    s1 = P[P_AT.box_scale + 1] * gain
    s2 = P[P_AT.box_scale + 2] * gain
    if grow > 0.0:
        c = minkowski_factor3(s0, s1, s2, rows[b, ROW.p], rows[b, ROW.p + 1], rows[b, ROW.p + 2])
        s0, s1, s2 = s0 + c * grow, s1 + c * grow, s2 + c * grow
    elif (
        gain == 1.0
        and rows[b, ROW.scale] == s0
        and rows[b, ROW.scale + 1] == s1
        and rows[b, ROW.scale + 2] == s2
    ):
        return
    rows[b, ROW.scale] = s0
    rows[b, ROW.scale + 1] = s1
    rows[b, ROW.scale + 2] = s2


@numba.njit(cache=True)
def control_tick(
    x: np.ndarray,
    J: np.ndarray,
    q: np.ndarray,
    box: np.ndarray,
    S: np.ndarray,
    P: np.ndarray,
    rows: np.ndarray,
    out: np.ndarray,
    Xc: np.ndarray,
    Jc: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """One control tick: f → modulation / CBF → DLS IK (+ extra control points) → joint speed scaling.

    x (3,) end-effector position [m]; J (3, 7) position Jacobian of the controlled joints;
    q (7,) joint positions [rad]; box (B_LEN,) the box state estimate; S, P, out, Xc, Jc and rows
    (2, width), box then table: as in :class:`TickBuffers`.
    """
    boxes = np.empty((1, box.shape[0]))
    for i in range(box.shape[0]):
        boxes[0, i] = box[i]
    _tick(x, J, q, TickBuffers(boxes, S, P, rows, out, Xc, Jc))


@numba.njit(cache=True)
def boxes_tick(
    x: np.ndarray, J: np.ndarray, q: np.ndarray, buffers: tuple[np.ndarray, ...]
) -> None:  # pragma: no cover - compiled
    """:func:`control_tick` with ``nb`` boxes, ``buffers`` a plain ``tuple`` of :class:`TickBuffers`:
    the modulation (or CBF) sees all nb + 1 obstacles (the K > 2 weights of Algorithm 1);
    ``out[O_AT.gamma_box]`` is the smallest Γ of the boxes."""
    _tick(x, J, q, TickBuffers(*buffers))


@numba.njit(cache=True)
def _tick(x: np.ndarray, J: np.ndarray, q: np.ndarray, b: TickBuffers) -> None:  # pragma: no cover
    """The tick of :func:`boxes_tick` on the buffers ``b``."""
    P, rows, out = b.P, b.rows, b.out
    f = np.empty(3)
    _ds_velocity(x, b.S, P, f, out)
    mode = int(P[P_AT.mode])
    nb = b.boxes.shape[0]
    K = nb + 1 if P[P_AT.table_on] != 0.0 else nb
    n = np.empty(3)
    v = np.empty(3)
    gbox = np.inf
    for i_box in range(nb):
        box = b.boxes[i_box]
        _fill_box_row(box, P, _sees_velocity(mode), rows, i_box)
        _box_scale(box, P, rows, i_box)
        gb = _row_gamma(x, rows[i_box], n, v)
        if gb < gbox:
            gbox = gb
    out[O_AT.gamma_box] = gbox
    out[O_AT.gamma_table] = _row_gamma(x, rows[nb], n, v) if K > nb else np.inf
    xd = out[O_AT.xdot : O_AT.xdot + 3]
    if mode == _NONE:
        for i in range(3):
            xd[i] = f[i]
    else:
        _avoid(mode, rows[:K], x, f, P, xd)
    _dls_ik(J, xd, q, P, out)
    _scale_to_limits(P, out)
    if mode != _NONE and b.Xc.shape[0] > 0:
        _extra_points(J, xd, q, P, rows, mode, b.Xc, b.Jc, out)


@numba.njit(cache=True)
def arm_tick(
    x: np.ndarray, J: np.ndarray, q: np.ndarray, buffers: tuple[np.ndarray, ...], arm: tuple[np.ndarray, ...]
) -> None:  # pragma: no cover - compiled
    """One control tick with whole-arm protection (:mod:`pipeline.controller.wholearm`); ``buffers`` and
    ``arm`` plain tuples of :class:`TickBuffers` and :class:`ArmArrays`.

    :func:`boxes_tick` gives the flange's desired velocity ẋ_d (the paper's modulation, the CBF
    filter, or f itself for ``NONE``) in ``out[O_AT.xdot]`` and the demand ratio of its DLS solution
    in ``out[O_AT.ratio]``; then one QP over q̇ (:func:`pipeline.controller.wholearm.wholearm_qdot`) tracks
    ẋ_d with the posture ``k_null (q_rest − q)`` in the null space, subject to a Γ-barrier row per
    moving link per obstacle of the arm's rows: rows 0..nb−1 get the box rows of this tick (the
    same pose, twist and speed margin the flange's modulation used; zero twist when quasi-static),
    the other rows are static; ``NONE`` uses no rows. Joint speed and position limits are the QP's
    bounds (for the ablation ``qp_limits = false`` the caller packs speed bounds far above the
    limits and the whole q̇ is scaled afterwards). The QP's q̇ replaces ``out[O_AT.qdot]``.
    """
    b = TickBuffers(*buffers)
    a = ArmArrays(*arm)
    qd = np.empty(7)  # the last tick's rates (the QP's acceleration window), before _tick writes its own
    for k in range(7):
        qd[k] = b.out[O_AT.qdot + k]
    _tick(x, J, q, b)
    P, rows, out = b.P, b.rows, b.out
    mode = int(P[P_AT.mode])
    n_rows = 0 if mode == _NONE else a.rows.shape[0]
    if n_rows > 0:
        for i_box in range(b.boxes.shape[0]):
            for j in range(rows.shape[1]):
                a.rows[i_box, j] = rows[i_box, j]
    qpost = _posture(P, q)
    wholearm_qdot(
        q,
        qpost,
        out[O_AT.xdot : O_AT.xdot + 3],
        J,
        a.xanchor,
        a.xaxis,
        a.jnt,
        a.xpos,
        a.xmat,
        a.spheres,
        a.links,
        a.rows[:n_rows],
        a.params,
        qd,
        a.info,
        a.link_gamma[:n_rows],
        a.ws,
        a.iws,
    )
    for k in range(7):
        out[O_AT.qdot + k] = qd[k]
    if P[P_AT.scale_after] != 0.0:  # the ablation: whole-vector scaling instead of QP bounds
        ratio = out[O_AT.ratio]
        _scale_to_limits(P, out)
        out[O_AT.ratio] = ratio


@numba.njit(cache=True)
def advance_reference(
    q_ref: np.ndarray, qdot: np.ndarray, dt: float, lo: np.ndarray, hi: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Integrate the servo reference ``q_ref += q̇ dt`` in place, clipped to the joint range ``[lo, hi]``."""
    for i in range(q_ref.shape[0]):
        q_ref[i] = min(max(q_ref[i] + qdot[i] * dt, lo[i]), hi[i])
