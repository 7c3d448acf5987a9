"""Whole-arm protection: every moving link kept off every obstacle by one small QP per tick.

Geometry (plain numpy, once per model, :func:`arm_spheres`): each collision geom of a body moved
by the controlled joints is covered by spheres (a conservative covering: the union of the spheres
contains the geom):

* sphere → itself; capsule (radius r, half length h) → ``k`` spheres evenly spaced on its axis,
  spacing ``s ≤ spacing · r``, radius ``√(r² + (s/2)²)``;
* cylinder (R, h) → spheres on the axis, each covering a slab of half height ``h/k ≤ spacing·R/2``,
  radius ``√(R² + (h/k)²)``;
* box (half sizes a) → a grid of cells (at most ``max_cells`` per axis, about cube shaped), one
  sphere per cell through its corners; ellipsoid → the cells of its bounding box that meet it;
  mesh → the box of its vertices in the geom frame (MuJoCo's mesh frame is the geom frame),
  which contains the mesh and its convex hull.

A sphere moves with the body it belongs to; the *link* of a body is the index ``i`` of the last
controlled joint among its ancestors (a point on link ``i`` moves with joints ``0..i``; the
controlled joints must form a serial chain).

Per tick (:func:`wholearm_qdot`, numba): sphere centres from the bodies' poses, then for each
obstacle row (layout of :mod:`pipeline.avoidance.layout`: any shape kind of
:mod:`pipeline.geometry.shapes`, scaled lengths ``s = η a`` (the row's ``scale``), pose, twist) and
each link, the link's sphere with the smallest *inflated* ``Γ_r``: ``Γ`` of the envelope with
scaled lengths ``s_i + c r`` (r the sphere's radius; the shape model's inflation rule)::

    Γ_r(p) = Σ_i (w_i / (s_i + c r))^{p_i},   w = the axis coordinates of Rᵀ(p − c_o)

(``w = Rᵀ(p − c_o)`` for a superquadric; for a capsule its offset from the axis segment, whose
length does not change: for a round capsule ``c = 1`` and ``Γ_r ≥ 1`` is exactly "the sphere does
not meet the capsule").

with ``c = (s_max + s_min) / (2 √(s_max s_min))`` when every power is 2 (an ellipsoid; ``c ≥ 1``)
and ``c = 1`` otherwise. For p = 2 the inflated ellipsoid contains the Minkowski sum of the
envelope and the ball of radius r (so ``Γ_r(p) ≥ 1`` ⇒ the sphere does not meet the envelope):
for a unit direction u the support functions satisfy ``h_E'(u)² = h_E(u)² + 2cr Σ s_i u_i² + c²r²
≥ (h_E(u) + r)²`` because ``h_E(u) = |s∘u| ≤ c Σ s_i u_i²`` (the largest ratio, attained on the
pair of extreme axes, is the arithmetic over the geometric mean of s_max and s_min). With c = 1
the plain ``s_i + r`` *under*-covers the Minkowski sum near the ends of an elongated ellipsoid
(by 2.8 mm for the project's box envelope and r = 6.5 cm), which is why c > 1 there. For higher
powers (box-like envelopes, e.g. the table's 6, 6, 4) ``s_i + r`` is exact on the faces and for
the limiting box, approximate near edges and corners (not a guarantee).

The chosen sphere at centre ``p`` gives one linear constraint on q̇ (a Γ-barrier in the spirit of
eqs. 8–11: the obstacle's point velocity ``v_o(p) = v + ω × (p − c_o)`` from the row's twist)::

    n̂ᵀ (J_p q̇ − v_o(p)) ≥ −α (Γ_r(p) − Γ_b) / |∇Γ_r(p)|,      n̂ = ∇Γ_r / |∇Γ_r|

(``∇Γ_r·(J_p q̇ − v_o) ≥ −α(Γ_r − Γ_b)`` divided by |∇Γ_r|: rows in m/s), included while
``Γ_r < Γ_on``; inside the envelope the quotient ``(Γ_r − Γ_b)/|∇Γ_r|`` (about the signed distance to
the barrier level) is bounded below by minus the shortest inflated half axis, so the push-out speed
stays finite near the centre, where ∇Γ → 0. Since ``dΓ_r/dt = ∇Γ_r·(ṗ − v_o)`` for a rigidly moving obstacle, it keeps
``Γ_r − Γ_b ≥ (Γ_r(0) − Γ_b) e^{−αt}`` in continuous time; ``Γ_b`` slightly above 1 leaves room for
the O(dt²) error of a discrete tick. Rows that q̇ cannot change (``|n̂ᵀJ_p| < row_eps``, e.g. a
sphere on the axis of joint 1) are left out and counted in ``info``.

**Fast objects** (predictive rows; :class:`WholeArmParams` ``motion`` and ``predict_*``). The
reactive row above can only hold Γ_r from falling faster than exponentially: for an object that
comes at the link at several m/s it asks the link to run away *along the object's path* at nearly
the object's speed, which no joint gives (and the rows of neighbouring links then conflict). An
obstacle row with a motion model (a thrown ball: ballistic under gravity while its centre is more
than ``flight_margin`` above its resting height, the path ending where it lands; a box: constant
velocity) whose speed is at least ``predict_speed``, and whose envelope is an ellipsoid, gets
predictive rows instead:

* its reference point's path ``ĉ(t) = c + v t + a t²/2`` is sampled over ``predict_horizon``; per
  link the sphere and time with the smallest ``Γ_r(p − ĉ(t))`` (the vertex of the parabola through
  the three samples around the least; exact for a straight path, where Γ_r is quadratic in t):
  the predicted closest approach ``Γ̂`` at ``t̂``, no row when nothing comes within Γ_on or the
  closest approach lies beyond the horizon. With the path known, ``Γ̂`` changes only by the link's
  own motion (envelope theorem: ``dΓ̂/dt = ∇Γ_r(p − ĉ(t̂))ᵀ J_p q̇``), so the object's speed does not
  enter the row;
* a link predicted *inside* (Γ̂ < Γ_b) must leave the envelope before ``t̂``: all such links of
  one obstacle escape along one direction ``e`` across the path (the links of a connected arm that
  the path crosses cannot leave to opposite sides), chosen among ``ESCAPE_DIRS`` directions in the
  plane normal to the path's velocity at ``t̂`` as the one the slowest of them completes soonest
  (its exit distance δ along e, the root of ``Γ̂(w + δ e) = Γ_b`` of :func:`exit_distance`, over
  the largest speed the joints' bounds give its point along e, ``Σ_j max(c_j lb_j, c_j ub_j)``,
  reached from its speed along e now ``Σ_j c_j q̇_j`` (the last command) at the point acceleration
  ``Σ_j |c_j| predict_accel``: a side the link is moving away from costs the time to stop first;
  a link that no joint moves along e — the base column on joint 1's axis, which nothing moves —
  is not timed but counted, and the direction leaving the fewest links stuck wins first; every
  link with a predictive row is timed, not only those predicted inside — one predicted just
  outside costs the time to cross the envelope when e points at it — so that a link flickering in
  and out of the prediction with the filter's noise does not flip the side);
  the last tick's e is kept unless a candidate is ``ESCAPE_HYSTERESIS`` sooner (kept in the
  workspace, so that noise in a near-zero miss distance cannot flip the side). Its row:
  ``eᵀ J_p q̇ ≥ k δ / τ``, τ = max(t̂ − ``predict_lead``, 1/α) the time left, k = ``predict_gain``
  (k = 2: twice the least constant speed at first, falling to zero at the closest approach: room
  for the servo's lag and the estimate's late corrections);
* a link predicted outside keeps out: ``n̂ᵀ J_p q̇ ≥ −k d / τ`` with ``n̂ = ∇Γ̂/|∇Γ̂|`` (across the path)
  and ``d = 2√Γ̂ (√Γ̂ − √Γ_b)/|∇Γ̂|`` (the signed distance to the level Γ_b, exact for a sphere);
* every predictive row asks at most ``predict_reach`` of the speed the bounds allow along its
  direction, so that no single row needs the slack.

Below ``predict_speed`` (the paper's boxes, ≤ 1.5 m/s) the rows are the reactive ones, bit for bit.

The QP over q̇ (n = 7) solved by :func:`pipeline.controller.qp.qp_solve`::

    minimise  ½ |J_ee q̇ − ẋ_d|² + ½ w |q̇ − q̇_post|² + ½ μ |q̇|²
    s.t.      max(−m q̇max, (q_min + δq − q)/τ) ≤ q̇ ≤ min(m q̇max, (q_max − δq − q)/τ),
              the link barriers.

Without active barriers and bounds, w = λ², μ = 0 this is exactly today's damped least squares
``q̇ = z + Jᵀ(JJᵀ + λ²I)⁻¹(ẋ − Jz)`` with ``z = q̇_post`` (``pipeline.controller``). When the
barriers and the bounds cannot all hold the bounds stay hard and every barrier is relaxed by one
common normal-velocity deficit t ≥ 0 [m/s] (weight ``relax``), reported in ``info``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from pipeline.avoidance.layout import obstacle_row
from pipeline.controller.qp import I_ITER, I_SLACK, INFO_LEN, qp_solve
from pipeline.controller.qp import _iws_size as _qp_iws_size
from pipeline.controller.qp import _ws_size as _qp_ws_size
from pipeline.errors import DataError
from pipeline.geometry.shapes import (
    SUPERQUADRIC,
    axis_coordinate,
    minkowski_factor,
    minkowski_factor3,
    odd_power,
    shape_term,
)
from pipeline.packed import PackedLayout
from pipeline.so3 import quat_to_matrix

__all__ = [
    "MOTION_LINEAR",
    "MOTION_NONE",
    "PRED_MAX",
    "WI_LEN",
    "ArmSpheres",
    "WholeArmParams",
    "arm_spheres",
    "inflation_factor",
    "last_qp",
    "pack_wholearm",
    "point_jacobian",
    "sphere_centres",
    "wholearm_qdot",
    "wholearm_workspace",
    "with_motion",
]

# ----------------------------------------------------------------------------- packed params
#: the scalar head of the packed params (:func:`pack_wholearm`); the per-joint arrays follow it:
#: qdot_max (n) | q_min (n) | q_max (n), from ``W_ARR``
PARAMS = PackedLayout(
    [
        ("alpha", 1),
        ("gamma_on", 1),
        ("gamma_barrier", 1),
        ("posture_weight", 1),
        ("damping", 1),
        ("limit_tau", 1),
        ("limit_margin", 1),
        ("speed_margin", 1),
        ("minkowski", 1),
        ("row_eps", 1),
        ("relax", 1),
        ("n", 1),  # number of joints n
        ("pred_speed", 1),  # predictive rows for a row with a motion model while its speed >= this [m/s]
        ("pred_horizon", 1),  # [s] how far ahead its path is predicted
        ("pred_samples", 1),  # samples of the path over the horizon (<= PRED_MAX)
        ("pred_lead", 1),  # [s] the escape is to be done this long before the closest approach
        ("pred_gain", 1),  # k: the escape's rate k / (time left)
        ("pred_reach", 1),  # fraction of the link's attainable normal speed a predictive row may ask
        ("gravity", 1),  # [m/s²] along −z, of a ballistic row in flight
        ("flight_margin", 1),  # [m] a ballistic row is in flight while its centre is this far above ground
        (
            "accel_step",
            1,
        ),  # [rad/s] the most a joint rate may change per tick (acceleration x period; 0: any)
        ("pred_accel", 1),  # [rad/s²] joint acceleration of the escape-time estimate (0: speed now ignored)
    ]
)
W_ALPHA, W_GON, W_GB = PARAMS.offset("alpha"), PARAMS.offset("gamma_on"), PARAMS.offset("gamma_barrier")
W_POST, W_DAMP, W_TAU = PARAMS.offset("posture_weight"), PARAMS.offset("damping"), PARAMS.offset("limit_tau")
W_QMARG, W_VMARG = PARAMS.offset("limit_margin"), PARAMS.offset("speed_margin")
W_MINK, W_ROWEPS, W_RELAX = PARAMS.offset("minkowski"), PARAMS.offset("row_eps"), PARAMS.offset("relax")
W_N = PARAMS.offset("n")
W_PSPEED, W_PHOR, W_PNS = (
    PARAMS.offset("pred_speed"),
    PARAMS.offset("pred_horizon"),
    PARAMS.offset("pred_samples"),
)
W_PLEAD, W_PGAIN, W_PREACH = (
    PARAMS.offset("pred_lead"),
    PARAMS.offset("pred_gain"),
    PARAMS.offset("pred_reach"),
)
W_GRAV, W_FMARG = PARAMS.offset("gravity"), PARAMS.offset("flight_margin")
W_ASTEP, W_PACCEL = PARAMS.offset("accel_step"), PARAMS.offset("pred_accel")
W_ARR = PARAMS.width  # qdot_max (n) | q_min (n) | q_max (n) | motion (K_m, optional)

#: the most path samples of a predictive row (``predict_samples`` is at most this)
PRED_MAX = 128
#: motion models of an obstacle row (``WholeArmParams.motion``): no prediction (a static obstacle,
#: or one left to the reactive barrier), constant velocity; any finite value is a ballistic object
#: whose centre rests at that height [m] (gravity while it flies)
MOTION_NONE = math.nan
MOTION_LINEAR = -math.inf

#: the info output (WI_LEN,) of :func:`wholearm_qdot`
INFO = PackedLayout(
    [
        ("status", 1),
        ("rows", 1),
        ("skipped", 1),
        ("slack", 1),
        ("iter", 1),
        ("gmin", 1),
        ("gmin_link", 1),
        ("gmin_obst", 1),
        ("task_err", 1),
        ("sat", 1),
    ]
)
WI_STATUS, WI_ROWS, WI_SKIPPED = INFO.offset("status"), INFO.offset("rows"), INFO.offset("skipped")
WI_SLACK, WI_ITER, WI_GMIN = INFO.offset("slack"), INFO.offset("iter"), INFO.offset("gmin")
WI_GMIN_LINK, WI_GMIN_OBST = INFO.offset("gmin_link"), INFO.offset("gmin_obst")
WI_TASK_ERR, WI_SAT = INFO.offset("task_err"), INFO.offset("sat")
WI_LEN = INFO.width

# sphere table columns: body id, link index, centre in the body frame (3), radius
S_BODY, S_LINK, S_C, S_R = 0, 1, 2, 5
S_WIDTH = 6

# obstacle row offsets, generated from the one packed row (pipeline.avoidance.layout), frozen by numba
_ROW = obstacle_row(3)
_R_C, _R_R, _R_SCALE, _R_P = _ROW.offset("c"), _ROW.offset("R"), _ROW.offset("scale"), _ROW.offset("p")
_R_V, _R_W, _R_UMAX = _ROW.offset("v"), _ROW.offset("W"), _ROW.offset("umax")
_R_KIND, _R_HL = _ROW.offset("kind"), _ROW.offset("half_length")


@dataclass(frozen=True)
class WholeArmParams:
    """Settings of :func:`wholearm_qdot` (units m, s, rad). Recommended defaults in brackets.

    ``alpha`` [1/s] barrier gain α (10); ``gamma_on`` rows only while Γ_r < this (25);
    ``gamma_barrier`` Γ_b, the level the barrier keeps (1.01: ~1 mm inside the envelope's
    surface for p = 2, s ≈ 0.2 m, room for the discrete tick); ``posture_weight`` w [m²/rad²]
    (λ² of the DLS, 0.05² = 0.0025); ``damping`` μ [m²/rad²] (0); ``limit_tau`` τ [s] (0.1) and
    ``limit_margin`` δq [rad] (0.02) of the position limits as velocity bounds; ``speed_margin``
    m (1.0); ``minkowski`` True: the p = 2 inflation factor c of the module docstring, False: c = 1;
    ``row_eps`` [m/s per rad/s] (1e-6); ``relax`` weight of the slack (1e6); per joint
    ``qdot_max`` [rad/s], ``q_min``, ``q_max`` [rad].

    Predictive rows (module docstring, "Fast objects"): ``motion`` one value per obstacle row
    (rows beyond it: none): :data:`MOTION_NONE` (NaN, the reactive barrier only),
    :data:`MOTION_LINEAR` (−inf, constant velocity) or the resting height [m] of a ballistic
    object's centre; a row with a motion model whose speed is at least ``predict_speed`` [m/s] (2)
    gets predictive rows instead of reactive ones: its path over ``predict_horizon`` [s] (1.0) in
    ``predict_samples`` samples (64, at most :data:`PRED_MAX`), gravity ``gravity`` [m/s²] (9.81)
    while a ballistic centre is more than ``flight_margin`` [m] (0.02) above its resting height;
    the escape is to be done ``predict_lead`` [s] (0.05) before the closest approach at the rate
    ``predict_gain`` / (time left) (2) [1/s], never more than ``predict_reach`` (0.9) of the
    normal speed the joints' bounds allow.

    ``accel_step`` [rad/s]: the most a joint rate may change from one tick to the next (the joint
    acceleration limit times the control period; 0: no limit, the rates may step).
    """

    qdot_max: tuple[float, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    alpha: float = 10.0
    gamma_on: float = 25.0
    gamma_barrier: float = 1.01
    posture_weight: float = 0.0025
    damping: float = 0.0
    limit_tau: float = 0.1
    limit_margin: float = 0.02
    speed_margin: float = 1.0
    minkowski: bool = True
    row_eps: float = 1e-6
    relax: float = 1e6
    motion: tuple[float, ...] = ()
    predict_speed: float = 2.0
    predict_horizon: float = 1.0
    predict_samples: int = 64
    predict_lead: float = 0.05
    predict_gain: float = 2.0
    predict_reach: float = 0.9
    gravity: float = 9.81
    flight_margin: float = 0.02
    accel_step: float = 0.0
    predict_accel: float = 0.0


def pack_wholearm(p: WholeArmParams) -> np.ndarray:
    """The packed parameter vector of :func:`wholearm_qdot` (W_ARR + 3 n + len(motion),)."""
    n = len(p.qdot_max)
    if n < 1 or len(p.q_min) != n or len(p.q_max) != n:
        raise DataError("whole-arm params: qdot_max, q_min and q_max need one value per joint")
    if not all(v > 0 for v in p.qdot_max) or not all(a < b for a, b in zip(p.q_min, p.q_max, strict=True)):
        raise DataError("whole-arm params: qdot_max must be > 0 and q_min < q_max")
    if not (p.alpha > 0 and p.limit_tau > 0 and p.posture_weight + p.damping > 0 and p.gamma_barrier >= 1):
        raise DataError(
            "whole-arm params: alpha, limit_tau, posture_weight + damping must be > 0, gamma_barrier >= 1"
        )
    if not (
        p.predict_speed >= 0
        and p.predict_horizon > 0
        and 2 <= p.predict_samples <= PRED_MAX
        and p.predict_lead >= 0
        and p.predict_gain > 0
        and 0 < p.predict_reach <= 1
        and p.gravity >= 0
        and p.flight_margin >= 0
        and p.accel_step >= 0
        and p.predict_accel >= 0
    ):
        raise DataError(
            "whole-arm params: predict_speed >= 0, predict_horizon > 0, "
            f"2 <= predict_samples <= {PRED_MAX}, predict_lead >= 0, predict_gain > 0, "
            "0 < predict_reach <= 1, gravity >= 0, flight_margin >= 0, accel_step >= 0, "
            "predict_accel >= 0"
        )
    if any(math.isinf(v) and v > 0 for v in p.motion):
        raise DataError("whole-arm params: a motion model is NaN, -inf or a finite resting height")
    P = np.zeros(W_ARR + 3 * n + len(p.motion))
    P[W_ALPHA] = p.alpha
    P[W_GON] = p.gamma_on
    P[W_GB] = p.gamma_barrier
    P[W_POST] = p.posture_weight
    P[W_DAMP] = p.damping
    P[W_TAU] = p.limit_tau
    P[W_QMARG] = p.limit_margin
    P[W_VMARG] = p.speed_margin
    P[W_MINK] = 1.0 if p.minkowski else 0.0
    P[W_ROWEPS] = p.row_eps
    P[W_RELAX] = p.relax
    P[W_N] = n
    P[W_ARR : W_ARR + n] = p.qdot_max
    P[W_ARR + n : W_ARR + 2 * n] = p.q_min
    P[W_ARR + 2 * n : W_ARR + 3 * n] = p.q_max
    P[W_PSPEED] = p.predict_speed
    P[W_PHOR] = p.predict_horizon
    P[W_PNS] = p.predict_samples
    P[W_PLEAD] = p.predict_lead
    P[W_PGAIN] = p.predict_gain
    P[W_PREACH] = p.predict_reach
    P[W_GRAV] = p.gravity
    P[W_FMARG] = p.flight_margin
    P[W_ASTEP] = p.accel_step
    P[W_PACCEL] = p.predict_accel
    P[W_ARR + 3 * n :] = p.motion
    return P


def with_motion(P: np.ndarray, motion: tuple[float, ...] | list[float]) -> np.ndarray:
    """A copy of the packed params ``P`` (:func:`pack_wholearm`) with the obstacle rows' motion
    models replaced by ``motion`` (one value per row, :class:`WholeArmParams`)."""
    n = int(P[W_N])
    if any(math.isinf(v) and v > 0 for v in motion):
        raise DataError("whole-arm params: a motion model is NaN, -inf or a finite resting height")
    return np.concatenate([P[: W_ARR + 3 * n], np.asarray(motion, dtype=float)])


# ----------------------------------------------------------------------------- sphere covering


@dataclass(frozen=True)
class ArmSpheres:
    """Spheres covering the moving links (see the module docstring).

    ``spheres`` (S, 6) float64: body id, link index, centre in the body frame (3) [m], radius [m],
    sorted by link; ``links`` (L, 2) int64: [start, end) rows of each link's spheres (L = number
    of controlled joints; a link without geometry has start == end); ``geoms`` (S,) geom id of each
    sphere; ``joints`` (L,) joint ids; ``link_names`` the body name of each joint.
    """

    spheres: np.ndarray
    links: np.ndarray
    geoms: np.ndarray
    joints: np.ndarray
    link_names: tuple[str, ...]


def _box_cells(half: np.ndarray, max_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres (k, 3) and cell half sizes (3,) of a grid over the box ``half`` (3,)."""
    amin = max(float(half.min()), 1e-9)
    counts = [int(min(max_cells, max(1, round(float(a) / amin)))) for a in half]
    e = half / np.asarray(counts)
    axes = [(-a + e_i * (2 * np.arange(k) + 1)) for a, e_i, k in zip(half, e, counts, strict=True)]
    cx, cy, cz = np.meshgrid(*axes, indexing="ij")
    return np.stack([cx.ravel(), cy.ravel(), cz.ravel()], axis=1), e


def geom_spheres(
    gtype: int,
    size: np.ndarray,
    mesh_vert: np.ndarray | None = None,
    spacing: float = 0.5,
    max_cells: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Covering spheres of one geom in its own frame: centres (k, 3) [m] and radii (k,) [m].

    ``gtype`` a ``mujoco.mjtGeom`` value; ``size`` MuJoCo's geom_size; ``mesh_vert`` (V, 3) the mesh's
    vertices (geom frame) for a mesh; ``spacing`` axial spacing of capsule / cylinder spheres in
    radii; ``max_cells`` the cap per axis of the box grid.
    """
    import mujoco

    T = mujoco.mjtGeom
    if gtype == T.mjGEOM_SPHERE:
        return np.zeros((1, 3)), np.array([float(size[0])])
    if gtype == T.mjGEOM_CAPSULE:
        r, h = float(size[0]), float(size[1])
        k = 1 if h <= 0 else math.ceil(2 * h / (spacing * r)) + 1
        z: np.ndarray = np.linspace(-h, h, k) if k > 1 else np.zeros(1)
        s = 2 * h / (k - 1) if k > 1 else 0.0
        return np.stack([np.zeros(k), np.zeros(k), z], axis=1), np.full(k, math.hypot(r, s / 2))
    if gtype == T.mjGEOM_CYLINDER:
        R, h = float(size[0]), float(size[1])
        k = max(1, math.ceil(2 * h / (spacing * R)))
        hc = h / k
        zc = -h + hc * (2 * np.arange(k) + 1)
        return np.stack([np.zeros(k), np.zeros(k), zc], axis=1), np.full(k, math.hypot(R, hc))
    if gtype == T.mjGEOM_BOX:
        c, e = _box_cells(np.asarray(size[:3], float), max_cells)
        return c, np.full(len(c), float(np.linalg.norm(e)))
    if gtype == T.mjGEOM_ELLIPSOID:
        a = np.asarray(size[:3], float)
        c, e = _box_cells(a, max_cells)
        near = np.clip(np.abs(c) - e, 0.0, None)  # the cell's point nearest the centre
        keep = np.sum((near / a) ** 2, axis=1) <= 1.0
        return c[keep], np.full(int(keep.sum()), float(np.linalg.norm(e)))
    if gtype == T.mjGEOM_MESH:
        if mesh_vert is None or len(mesh_vert) == 0:
            raise DataError("a mesh geom without vertices")
        lo, hi = mesh_vert.min(axis=0), mesh_vert.max(axis=0)
        mid = (lo + hi) / 2
        c, e = _box_cells(np.maximum((hi - lo) / 2, 1e-6), max_cells)
        return c + mid, np.full(len(c), float(np.linalg.norm(e)))
    raise DataError(
        f"geom type {int(gtype)} (plane, heightfield, SDF) cannot be a moving link's collision geometry"
    )


def arm_spheres(
    model: Any,
    joints: tuple[str, ...] | list[str],
    *,
    spacing: float = 0.5,
    max_cells: int = 4,
    collision_only: bool = True,
    where: str = "robot MJCF",
) -> ArmSpheres:
    """Cover the collision geometry of every body moved by ``joints`` (names, base to tip) by spheres.

    ``model``: a compiled ``mujoco.MjModel`` (the robot alone or the whole scene); geoms with
    ``contype == conaffinity == 0`` are skipped when ``collision_only``. Raises :class:`DataError`
    (naming ``where``) on a missing joint, joints that are not a serial chain of 1-DoF joints, or a
    moving geom that cannot be covered.
    """
    import mujoco

    jids = []
    for name in joints:
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise DataError(f"{where}: no joint named {name!r}")
        if int(model.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_HINGE):
            raise DataError(
                f"{where}: joint {name!r} is not a hinge joint (whole-arm protection needs revolute joints)"
            )
        jids.append(j)
    jbody = [int(model.jnt_bodyid[j]) for j in jids]

    def ancestors(b: int) -> list[int]:
        out = []
        while b > 0:
            out.append(b)
            b = int(model.body_parentid[b])
        return out

    for i in range(1, len(jids)):
        if jbody[i - 1] not in ancestors(jbody[i]):
            raise DataError(f"{where}: joints {joints[i - 1]!r} and {joints[i]!r} are not a serial chain")
    rows: list[list[float]] = []
    gids: list[int] = []
    for g in range(model.ngeom):
        if collision_only and model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue
        b = int(model.geom_bodyid[g])
        anc = set(ancestors(b))
        moved = [i for i, jb in enumerate(jbody) if jb in anc]
        if not moved:
            continue
        link = max(moved)
        if moved != list(range(link + 1)):
            raise DataError(f"{where}: body {model.body(b).name!r} is not on the serial chain of the joints")
        verts = None
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = int(model.geom_dataid[g])
            a, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
            verts = np.asarray(model.mesh_vert[a : a + nv], float)
        try:
            c, r = geom_spheres(int(model.geom_type[g]), model.geom_size[g], verts, spacing, max_cells)
        except DataError as e:
            raise DataError(f"{where}: geom {model.geom(g).name or g!r}: {e}") from None
        Rg = quat_to_matrix(np.asarray(model.geom_quat[g], float))
        cb = c @ Rg.T + model.geom_pos[g]
        for k in range(len(r)):
            rows.append([b, link, cb[k, 0], cb[k, 1], cb[k, 2], r[k]])
            gids.append(g)
    spheres = np.array(rows, dtype=float).reshape(-1, S_WIDTH)
    geoms = np.asarray(gids, dtype=np.int64)
    order = np.argsort(spheres[:, S_LINK], kind="stable")
    spheres, geoms = np.ascontiguousarray(spheres[order]), geoms[order]
    L = len(jids)
    links = np.zeros((L, 2), dtype=np.int64)
    for i in range(L):
        idx = np.nonzero(spheres[:, S_LINK] == i)[0]
        links[i] = (idx[0], idx[-1] + 1) if len(idx) else (0, 0)
    names = tuple(model.body(b).name for b in jbody)
    return ArmSpheres(spheres, links, geoms, np.asarray(jids, dtype=np.int64), names)


#: The factor c of the inflated lengths s_i + c r (module docstring): the shape model's
#: :func:`pipeline.geometry.shapes.minkowski_factor` (AM/GM of the extreme lengths when every power
#: is 2: ellipsoids and capsules, else 1).
inflation_factor = minkowski_factor


# ----------------------------------------------------------------------------- compiled core


@njit(cache=True)
def point_jacobian(
    xanchor: np.ndarray, xaxis: np.ndarray, jnt: np.ndarray, nj: int, p: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Position Jacobian (3, n) of a point p (3,) [m] moved by the first ``nj`` hinge joints.

    ``xanchor``, ``xaxis`` (njnt, 3) MuJoCo's ``data.xanchor`` / ``data.xaxis`` (world, unit axes);
    ``jnt`` (n,) joint ids of the controlled joints; column j = axis_j × (p − anchor_j) for j < nj,
    0 otherwise [m/rad].
    """
    n = jnt.shape[0]
    for j in range(n):
        if j < nj:
            a = xaxis[jnt[j]]
            o = xanchor[jnt[j]]
            r0, r1, r2 = p[0] - o[0], p[1] - o[1], p[2] - o[2]
            out[0, j] = a[1] * r2 - a[2] * r1
            out[1, j] = a[2] * r0 - a[0] * r2
            out[2, j] = a[0] * r1 - a[1] * r0
        else:
            out[0, j] = 0.0
            out[1, j] = 0.0
            out[2, j] = 0.0


@njit(cache=True)
def sphere_centres(
    xpos: np.ndarray, xmat: np.ndarray, spheres: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """World centres (S, 3) of the spheres from MuJoCo's ``data.xpos`` (nbody, 3), ``data.xmat`` (nbody, 9)."""
    for s in range(spheres.shape[0]):
        b = int(spheres[s, S_BODY])
        c0, c1, c2 = spheres[s, S_C], spheres[s, S_C + 1], spheres[s, S_C + 2]
        for i in range(3):
            out[s, i] = xpos[b, i] + xmat[b, 3 * i] * c0 + xmat[b, 3 * i + 1] * c1 + xmat[b, 3 * i + 2] * c2


@njit(cache=True)
def _row_factor(row: np.ndarray, mink: bool) -> float:  # pragma: no cover - compiled
    """The row's inflation factor c (:func:`pipeline.geometry.shapes.minkowski_factor3`; 1 when not ``mink``)."""
    if not mink:
        return 1.0
    return minkowski_factor3(
        row[_R_SCALE], row[_R_SCALE + 1], row[_R_SCALE + 2], row[_R_P], row[_R_P + 1], row[_R_P + 2]
    )


@njit(cache=True)
def _gamma_inflated(
    rows: np.ndarray, k: int, X: np.ndarray, s: int, infl: float, grad: np.ndarray
) -> float:  # pragma: no cover - compiled
    """Γ of obstacle row k's envelope (any kind, :func:`pipeline.geometry.shapes.shape_term`) with
    scaled lengths scale + infl at the point X[s]; its world gradient into grad."""
    r0 = X[s, 0] - rows[k, _R_C]
    r1 = X[s, 1] - rows[k, _R_C + 1]
    r2 = X[s, 2] - rows[k, _R_C + 2]
    g = 0.0
    gl0 = 0.0
    gl1 = 0.0
    gl2 = 0.0
    kind = rows[k, _R_KIND]
    hl = rows[k, _R_HL]
    for j in range(3):
        xt = rows[k, _R_R + j] * r0 + rows[k, _R_R + 3 + j] * r1 + rows[k, _R_R + 6 + j] * r2  # (Rᵀ r)_j
        gu, gj = shape_term(
            kind, j == 2, xt, rows[k, _R_SCALE + j] + infl, rows[k, _R_UMAX + j], int(rows[k, _R_P + j]), hl
        )
        g += gu
        if j == 0:
            gl0 = gj
        elif j == 1:
            gl1 = gj
        else:
            gl2 = gj
    for i in range(3):
        grad[i] = (
            rows[k, _R_R + 3 * i] * gl0 + rows[k, _R_R + 3 * i + 1] * gl1 + rows[k, _R_R + 3 * i + 2] * gl2
        )
    return g


@njit(cache=True)
def _gamma_about(
    row: np.ndarray, X: np.ndarray, s: int, infl: float, o0: float, o1: float, o2: float, grad: np.ndarray
) -> float:  # pragma: no cover - compiled
    """Γ of the obstacle ``row``'s envelope (scaled lengths scale + infl) at X[s] with the envelope's
    reference point moved to (o0, o1, o2) [m] (its orientation kept); its world gradient into grad."""
    r0 = X[s, 0] - o0
    r1 = X[s, 1] - o1
    r2 = X[s, 2] - o2
    g = 0.0
    gl0 = 0.0
    gl1 = 0.0
    gl2 = 0.0
    kind = row[_R_KIND]
    hl = row[_R_HL]
    for j in range(3):
        xt = row[_R_R + j] * r0 + row[_R_R + 3 + j] * r1 + row[_R_R + 6 + j] * r2  # (Rᵀ r)_j
        gu, gj = shape_term(
            kind, j == 2, xt, row[_R_SCALE + j] + infl, row[_R_UMAX + j], int(row[_R_P + j]), hl
        )
        g += gu
        if j == 0:
            gl0 = gj
        elif j == 1:
            gl1 = gj
        else:
            gl2 = gj
    for i in range(3):
        grad[i] = row[_R_R + 3 * i] * gl0 + row[_R_R + 3 * i + 1] * gl1 + row[_R_R + 3 * i + 2] * gl2
    return g


@njit(cache=True)
def predict_path(
    row: np.ndarray, motion: float, P: np.ndarray, path: np.ndarray
) -> tuple[int, float, float]:  # pragma: no cover - compiled
    """The predicted path of an obstacle row's reference point: ``path[i] = c + v t_i + a t_i² / 2``
    at ``t_i = i h``, ``h = horizon / (samples − 1)``, with ``a = (0, 0, −g)`` for a ballistic row
    (``motion`` finite: its resting height) whose centre is more than the flight margin above it
    (else 0: constant velocity); a ballistic path ends before the first sample below its resting
    height (it lands). Returns (valid samples, h [s], a_z [m/s²])."""
    ns = int(P[W_PNS])
    h = P[W_PHOR] / (ns - 1)
    c0, c1, c2 = row[_R_C], row[_R_C + 1], row[_R_C + 2]
    v0, v1, v2 = row[_R_V], row[_R_V + 1], row[_R_V + 2]
    az = 0.0
    ballistic = math.isfinite(motion)
    if ballistic and c2 > motion + P[W_FMARG]:
        az = -P[W_GRAV]
    nv = 0
    for i in range(ns):
        t = i * h
        z = c2 + v2 * t + 0.5 * az * t * t
        if ballistic and i > 0 and z < motion:
            break
        path[i, 0] = c0 + v0 * t
        path[i, 1] = c1 + v1 * t
        path[i, 2] = z
        nv += 1
    return nv, h, az


def wholearm_workspace(
    spheres: ArmSpheres | np.ndarray, n_obstacles: int, n_joints: int = 7
) -> tuple[np.ndarray, np.ndarray]:
    """Scratch (float64, int64) of :func:`wholearm_qdot` for these spheres and up to ``n_obstacles``."""
    sp = spheres.spheres if isinstance(spheres, ArmSpheres) else spheres
    L = spheres.links.shape[0] if isinstance(spheres, ArmSpheres) else n_joints
    return np.zeros(_ws_len(sp.shape[0], n_obstacles, L, n_joints)), np.zeros(
        _qp_iws_size(n_joints, n_obstacles * L), dtype=np.int64
    )


def last_qp(
    ws: np.ndarray, n_spheres: int, n_obstacles: int, n_links: int, n_rows: int, n_joints: int = 7
) -> tuple[np.ndarray, ...]:
    """Copies of the QP that the last :func:`wholearm_qdot` call with this workspace solved:
    H (n, n), g (n,), lb (n,), ub (n,), C (m, n), d (m,) with m = ``info[WI_ROWS]`` (benchmarks, debugging)."""
    n, m_max = n_joints, n_obstacles * n_links
    o = 3 * n_spheres
    H = ws[o : o + n * n].reshape(n, n).copy()
    o += n * n
    g, lb, ub = (ws[o + i * n : o + (i + 1) * n].copy() for i in range(3))
    o += 3 * n
    C = ws[o : o + m_max * n].reshape(m_max, n)[:n_rows].copy()
    o += m_max * n
    return H, g, lb, ub, C, ws[o : o + n_rows].copy()


@njit(cache=True)
def _ws_len(S: int, K: int, L: int, n: int) -> int:
    m = K * L
    # centres (3S) | H (n²) | g, lb, ub (3n) | C (m n) | d (m) | lam (2n + m) | Jp (3n) | grad, v (6)
    # | path (3 PRED_MAX) | per-link scratch (L (13 + 3n)) | escape directions (3K, kept between ticks)
    # | qinfo | qp ws
    head = 3 * S + n * n + 3 * n + m * n + m + 2 * n + m + 3 * n + 6
    return head + 3 * PRED_MAX + L * (_PJ + 3 * n) + 3 * K + INFO_LEN + _qp_ws_size(n, m)


@njit(cache=True, inline="always")
def _objective_terms(
    J_ee: np.ndarray, xd: np.ndarray, qdot_post: np.ndarray, P: np.ndarray, H: np.ndarray, g: np.ndarray
) -> None:  # pragma: no cover - compiled
    """H = J_eeᵀ J_ee + (w + μ) I (n, n), g = −J_eeᵀ ẋ_d − w q̇_post (n,)."""
    n = H.shape[0]
    w = P[W_POST]
    mu = P[W_DAMP]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(3):
                s += J_ee[k, i] * J_ee[k, j]
            H[i, j] = s
        H[i, i] += w + mu
        s = 0.0
        for k in range(3):
            s += J_ee[k, i] * xd[k]
        g[i] = -s - w * qdot_post[i]


@njit(cache=True, inline="always")
def _velocity_bounds(
    q: np.ndarray, P: np.ndarray, lb: np.ndarray, ub: np.ndarray, qdot_prev: np.ndarray
) -> None:  # pragma: no cover - compiled
    """lb, ub (n,) [rad/s]: speed limits and position limits as velocity bounds (q outside its range:
    move back at most at full speed; a range narrower than 2 δq: its middle); with ``accel_step``
    > 0 also within ``qdot_prev ± accel_step`` (the joint acceleration limit over one tick; where
    that window misses the other bounds, its end nearest them: the hardest allowed change
    towards them)."""
    n = q.shape[0]
    step = P[W_ASTEP]
    tau = P[W_TAU]
    dq = P[W_QMARG]
    for i in range(n):
        vmax = P[W_VMARG] * P[W_ARR + i]
        lo = (P[W_ARR + n + i] + dq - q[i]) / tau
        hi = (P[W_ARR + 2 * n + i] - dq - q[i]) / tau
        if lo < -vmax:
            lo = -vmax
        if hi > vmax:
            hi = vmax
        if lo > vmax:
            lo = vmax
        if hi < -vmax:
            hi = -vmax
        if lo > hi:
            mid = 0.5 * (lo + hi)
            lo = mid
            hi = mid
        if step > 0.0:
            wlo, whi = qdot_prev[i] - step, qdot_prev[i] + step
            if whi < lo:
                lo = whi
                hi = whi
            elif wlo > hi:
                lo = wlo
                hi = wlo
            else:
                lo = max(lo, wlo)
                hi = min(hi, whi)
        lb[i] = lo
        ub[i] = hi


#: candidate escape directions of a fast obstacle (evenly spaced in the plane across its path)
ESCAPE_DIRS = 16
#: the last tick's escape direction is kept unless a candidate's escape time is this much shorter
ESCAPE_HYSTERESIS = 0.25
# per-link scratch of the predictive rows: valid, sphere, t̂, Γ̂, centre ĉ (3), path velocity (3),
# ∇Γ̂ (3), J_p (3 n)
_PV, _PS, _PT, _PG, _PO, _PU, _PN, _PJ = 0, 1, 2, 3, 4, 7, 10, 13


@njit(cache=True, inline="always")
def _ellipsoid(row: np.ndarray) -> bool:  # pragma: no cover - compiled
    """The row's envelope is an ellipsoid (a superquadric with every power 2; its exit distance
    along a line is a quadratic's root)."""
    return row[_R_KIND] == SUPERQUADRIC and row[_R_P] == 2.0 and row[_R_P + 1] == 2.0 and row[_R_P + 2] == 2.0


@njit(cache=True)
def exit_distance(
    row: np.ndarray, infl: float, w0: float, w1: float, w2: float, e0: float, e1: float, e2: float, gb: float
) -> float:  # pragma: no cover - compiled
    """How far [m] a point at ``w`` from an ellipsoid row's reference point must move along the
    unit ``e`` to reach the level Γ_b of the envelope inflated by ``infl`` (the larger root of
    ``Γ(w + δ e) = Γ_b``, a quadratic ``A δ² + 2 B δ + C = Γ_b``); −inf when the line along ``e``
    never meets that level set (nothing to leave)."""
    A = 0.0
    B = 0.0
    C = 0.0
    for j in range(3):
        sc = row[_R_SCALE + j] + infl
        wa = (row[_R_R + j] * w0 + row[_R_R + 3 + j] * w1 + row[_R_R + 6 + j] * w2) / sc
        ea = (row[_R_R + j] * e0 + row[_R_R + 3 + j] * e1 + row[_R_R + 6 + j] * e2) / sc
        A += ea * ea
        B += wa * ea
        C += wa * wa
    disc = B * B - A * (C - gb)
    if not (A > 0.0) or disc < 0.0:
        return -np.inf
    return (-B + math.sqrt(disc)) / A


@njit(cache=True, inline="always")
def _travel_time(d: float, v0: float, v: float, a: float) -> float:  # pragma: no cover - compiled
    """Least time [s] to travel ``d`` ≥ 0 [m] along a line starting at speed ``v0`` (negative:
    moving the other way), at most ``v`` > 0 [m/s] and accelerating at most ``a`` [m/s²]; ``a``
    ≤ 0: at ``v`` at once (``d / v``, the speed now ignored)."""
    if not (a > 0.0):
        return d / v
    t = 0.0
    if v0 < 0.0:  # stop first, then come back the way it went
        t = -v0 / a
        d += 0.5 * v0 * v0 / a
        v0 = 0.0
    ramp = 0.5 * (v * v - v0 * v0) / a  # the distance covered while reaching v
    if d <= ramp:
        return t + (math.sqrt(v0 * v0 + 2.0 * a * d) - v0) / a
    return t + (v - v0) / a + (d - ramp) / v


@njit(cache=True)
def _escape_time(
    e0: float,
    e1: float,
    e2: float,
    pws: np.ndarray,
    X: np.ndarray,
    spheres: np.ndarray,
    row: np.ndarray,
    c: float,
    n: int,
    lb: np.ndarray,
    ub: np.ndarray,
    gb: float,
    qdot: np.ndarray,
    acc: float,
) -> tuple[int, float]:  # pragma: no cover - compiled
    """(links that cannot move along ``e`` at all, the time [s] the slowest of the others needs
    to be out of the predicted envelope along ``e`` at the largest speed the joints' bounds give
    its point along ``e``, from its speed along ``e`` now). Every link with a predictive row counts,
    not only those predicted inside: one predicted just outside has to cross the envelope when
    ``e`` points at it (the larger root of :func:`exit_distance`) and costs nothing when ``e``
    points away — so that a link flickering in and out of the prediction with the estimate's
    noise does not flip the side. A link no joint moves along ``e`` (the base column on joint 1's
    axis, which no joint moves at all) is counted, not timed: it must not make every direction
    equally bad for the links that can get out."""  # fmt: skip
    worst = 0.0
    stuck = 0
    for li in range(pws.shape[0]):
        if pws[li, _PV] == 0.0:  # every link with a predictive row: inside, or near the path
            continue
        sb = int(pws[li, _PS])
        d = exit_distance(
            row, c * spheres[sb, S_R], X[sb, 0] - pws[li, _PO], X[sb, 1] - pws[li, _PO + 1],
            X[sb, 2] - pws[li, _PO + 2], e0, e1, e2, gb,
        )  # fmt: skip
        if not (d > 0.0):
            continue
        vmax = 0.0
        v0 = 0.0  # the point's speed along e now (the last command's joint rates)
        apt = 0.0  # the most its speed along e changes per second at the joints' acceleration acc
        for j in range(n):
            cj = e0 * pws[li, _PJ + j] + e1 * pws[li, _PJ + n + j] + e2 * pws[li, _PJ + 2 * n + j]
            vmax += max(cj * lb[j], cj * ub[j])
            v0 += cj * qdot[j]
            apt += abs(cj) * acc
        if not (vmax > 1e-9):
            stuck += 1
            continue
        t = _travel_time(d, min(v0, vmax), vmax, apt)
        if t > worst:
            worst = t
    return stuck, worst


@njit(cache=True)
def _predict_links(
    X: np.ndarray,
    spheres: np.ndarray,
    links: np.ndarray,
    row: np.ndarray,
    mot: float,
    k: int,
    xanchor: np.ndarray,
    xaxis: np.ndarray,
    jnt: np.ndarray,
    P: np.ndarray,
    link_gamma: np.ndarray,
    grad: np.ndarray,
    Jp: np.ndarray,
    path: np.ndarray,
    pws: np.ndarray,
    c: float,
) -> tuple[int, int, float, float]:  # pragma: no cover - compiled
    """Per link of the fast obstacle ``row``: the sphere with the smallest Γ_r over the predicted
    path and where on it, into ``pws`` (``_PV`` … ``_PJ``); link_gamma[k] the links' Γ_r now.
    Returns (links predicted inside, the deepest of them, min Γ_r now, its link)."""  # fmt: skip
    n = jnt.shape[0]
    L = links.shape[0]
    gon = P[W_GON]
    gb = P[W_GB]
    nv, h, az = predict_path(row, mot, P, path)
    landed = nv < int(P[W_PNS])
    R00, R01, R02 = row[_R_R], row[_R_R + 1], row[_R_R + 2]
    R10, R11, R12 = row[_R_R + 3], row[_R_R + 4], row[_R_R + 5]
    R20, R21, R22 = row[_R_R + 6], row[_R_R + 7], row[_R_R + 8]
    s0, s1, s2 = row[_R_SCALE], row[_R_SCALE + 1], row[_R_SCALE + 2]
    v0, v1, v2 = row[_R_V], row[_R_V + 1], row[_R_V + 2]
    gmin = np.inf
    gmin_l = -1.0
    n_in = 0
    lstar = -1
    gstar = np.inf
    rad = -1.0
    i0 = i1 = i2 = 0.0
    # ---- per link: the sphere with the smallest Γ_r over the predicted path, and where on it
    for li in range(L):
        pws[li, _PV] = 0.0
        best = np.inf
        now = np.inf
        sb = -1
        ib = -1
        for si in range(links[li, 0], links[li, 1]):
            if spheres[si, S_R] != rad:
                rad = spheres[si, S_R]
                i0 = 1.0 / (s0 + c * rad)
                i1 = 1.0 / (s1 + c * rad)
                i2 = 1.0 / (s2 + c * rad)
            for it in range(nv):
                r0 = X[si, 0] - path[it, 0]
                r1 = X[si, 1] - path[it, 1]
                r2 = X[si, 2] - path[it, 2]
                u0 = (R00 * r0 + R10 * r1 + R20 * r2) * i0
                u1 = (R01 * r0 + R11 * r1 + R21 * r2) * i1
                u2 = (R02 * r0 + R12 * r1 + R22 * r2) * i2
                gs = u0 * u0 + u1 * u1 + u2 * u2
                if it == 0 and gs < now:
                    now = gs
                if gs < best:
                    best = gs
                    sb = si
                    ib = it
        link_gamma[k, li] = now
        if now < gmin:
            gmin = now
            gmin_l = li
        # no row: nothing near, or the closest approach lies beyond the horizon
        if sb < 0 or not (best < gon) or (ib == nv - 1 and not landed and nv > 1):
            continue
        infl = c * spheres[sb, S_R]
        tb = ib * h
        if 0 < ib < nv - 1:  # the vertex of the parabola through the three samples around the least
            gm = _gamma_about(row, X, sb, infl, path[ib - 1, 0], path[ib - 1, 1], path[ib - 1, 2], grad)
            gp = _gamma_about(row, X, sb, infl, path[ib + 1, 0], path[ib + 1, 1], path[ib + 1, 2], grad)
            den = gm - 2.0 * best + gp
            if den > 0.0:
                tb += h * min(max(0.5 * (gm - gp) / den, -1.0), 1.0)
        o0 = row[_R_C] + v0 * tb
        o1 = row[_R_C + 1] + v1 * tb
        o2 = row[_R_C + 2] + v2 * tb + 0.5 * az * tb * tb
        gam = _gamma_about(row, X, sb, infl, o0, o1, o2, grad)
        point_jacobian(xanchor, xaxis, jnt, int(spheres[sb, S_LINK]) + 1, X[sb], Jp)
        pws[li, _PV] = 1.0
        pws[li, _PS] = sb
        pws[li, _PT] = tb
        pws[li, _PG] = gam
        pws[li, _PO], pws[li, _PO + 1], pws[li, _PO + 2] = o0, o1, o2
        pws[li, _PU], pws[li, _PU + 1], pws[li, _PU + 2] = v0, v1, v2 + az * tb
        for i in range(3):
            pws[li, _PN + i] = grad[i]
            for j in range(n):
                pws[li, _PJ + i * n + j] = Jp[i, j]
        if gam < gb:
            n_in += 1
            if gam < gstar:
                gstar = gam
                lstar = li
    return n_in, lstar, gmin, gmin_l


@njit(cache=True)
def _choose_escape(
    pws: np.ndarray,
    lstar: int,
    X: np.ndarray,
    spheres: np.ndarray,
    row: np.ndarray,
    c: float,
    n: int,
    lb: np.ndarray,
    ub: np.ndarray,
    gb: float,
    esc: np.ndarray,
    qdot: np.ndarray,
    acc: float,
) -> None:  # pragma: no cover - compiled
    """The escape direction ``esc`` (3,) across the path at the deepest link ``lstar``: of
    ESCAPE_DIRS candidates the one along which the fewest links inside cannot move at all, and of
    those the one the slowest link inside completes soonest; the last tick's kept unless a
    candidate is ESCAPE_HYSTERESIS sooner (or leaves fewer links stuck)."""  # fmt: skip
    ux, uy, uz = pws[lstar, _PU], pws[lstar, _PU + 1], pws[lstar, _PU + 2]
    un = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / un, uy / un, uz / un
    # a ⊥ u from the world axis least along u, b = u × a
    if abs(ux) <= abs(uy) and abs(ux) <= abs(uz):
        a0, a1, a2 = 0.0, uz, -uy
    elif abs(uy) <= abs(uz):
        a0, a1, a2 = -uz, 0.0, ux
    else:
        a0, a1, a2 = uy, -ux, 0.0
    an = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    a0, a1, a2 = a0 / an, a1 / an, a2 / an
    b0, b1, b2 = uy * a2 - uz * a1, uz * a0 - ux * a2, ux * a1 - uy * a0
    nbest = 1 << 30
    tbest = np.inf
    e0 = e1 = e2 = 0.0
    for j in range(ESCAPE_DIRS):
        th = 2.0 * math.pi * j / ESCAPE_DIRS
        ct, st = math.cos(th), math.sin(th)
        f0, f1, f2 = ct * a0 + st * b0, ct * a1 + st * b1, ct * a2 + st * b2
        nj, tj = _escape_time(f0, f1, f2, pws, X, spheres, row, c, n, lb, ub, gb, qdot, acc)
        if nj < nbest or (nj == nbest and tj < tbest):  # fewest links stuck, then soonest
            nbest, tbest = nj, tj
            e0, e1, e2 = f0, f1, f2
    # the last tick's direction (made ⊥ u again) stays unless a candidate is clearly sooner
    du = esc[0] * ux + esc[1] * uy + esc[2] * uz
    p0, p1, p2 = esc[0] - du * ux, esc[1] - du * uy, esc[2] - du * uz
    pn = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    if pn > 0.5:
        p0, p1, p2 = p0 / pn, p1 / pn, p2 / pn
        npv, tp = _escape_time(p0, p1, p2, pws, X, spheres, row, c, n, lb, ub, gb, qdot, acc)
        if npv < nbest or (npv == nbest and tp <= (1.0 + ESCAPE_HYSTERESIS) * tbest):
            e0, e1, e2 = p0, p1, p2
    esc[0], esc[1], esc[2] = e0, e1, e2


@njit(cache=True)
def _predictive_rows(
    X: np.ndarray,
    spheres: np.ndarray,
    links: np.ndarray,
    row: np.ndarray,
    mot: float,
    k: int,
    xanchor: np.ndarray,
    xaxis: np.ndarray,
    jnt: np.ndarray,
    P: np.ndarray,
    link_gamma: np.ndarray,
    grad: np.ndarray,
    Jp: np.ndarray,
    Cm: np.ndarray,
    dv: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    path: np.ndarray,
    pws: np.ndarray,
    esc: np.ndarray,
    m: int,
    c: float,
    qdot: np.ndarray,
) -> tuple[int, int, float, float]:  # pragma: no cover - compiled
    """The predictive rows of the fast obstacle ``row`` (index k, motion model ``mot``) from row
    ``m`` on (module docstring, "Fast objects"); ``esc`` (3,) its escape direction, kept between
    ticks (zero: none). Returns (rows m, rows skipped, min Γ_r now over the links, its link)."""
    n = jnt.shape[0]
    L = links.shape[0]
    gb = P[W_GB]
    plead = P[W_PLEAD]
    pgain = P[W_PGAIN]
    preach = P[W_PREACH]
    tmin = 1.0 / P[W_ALPHA]
    sgb = math.sqrt(gb)
    s0, s1, s2 = row[_R_SCALE], row[_R_SCALE + 1], row[_R_SCALE + 2]
    skipped = 0
    n_in, lstar, gmin, gmin_l = _predict_links(
        X, spheres, links, row, mot, k, xanchor, xaxis, jnt, P, link_gamma, grad, Jp, path, pws, c
    )
    if n_in == 0:
        esc[0] = 0.0
        esc[1] = 0.0
        esc[2] = 0.0
    else:
        _choose_escape(pws, lstar, X, spheres, row, c, n, lb, ub, gb, esc, qdot, P[W_PACCEL])
    # ---- the rows: along the escape direction for a link inside, a predictive barrier for the others
    for li in range(L):
        if pws[li, _PV] == 0.0:
            continue
        sb = int(pws[li, _PS])
        gam = pws[li, _PG]
        infl = c * spheres[sb, S_R]
        inside = gam < gb and n_in > 0
        gn = math.sqrt(pws[li, _PN] ** 2 + pws[li, _PN + 1] ** 2 + pws[li, _PN + 2] ** 2)
        if inside:
            d0, d1, d2 = esc[0], esc[1], esc[2]
        else:
            if not (gn > 0.0):
                skipped += 1
                continue
            d0, d1, d2 = pws[li, _PN] / gn, pws[li, _PN + 1] / gn, pws[li, _PN + 2] / gn
        nrm = 0.0
        vmax = 0.0  # the largest speed along the row's direction that the joints' bounds allow
        for j in range(n):
            sj = d0 * pws[li, _PJ + j] + d1 * pws[li, _PJ + n + j] + d2 * pws[li, _PJ + 2 * n + j]
            Cm[m, j] = sj
            nrm += sj * sj
            vmax += max(sj * lb[j], sj * ub[j])
        if math.sqrt(nrm) < P[W_ROWEPS]:
            skipped += 1
            continue
        left = max(pws[li, _PT] - plead, tmin)
        if inside:  # leave the predicted envelope along the escape direction in the time left
            dist = exit_distance(
                row, infl, X[sb, 0] - pws[li, _PO], X[sb, 1] - pws[li, _PO + 1], X[sb, 2] - pws[li, _PO + 2],
                d0, d1, d2, gb,
            )  # fmt: skip
            need = pgain * max(dist, 0.0) / left
        else:  # stay out of it: the signed distance to the level Γ_b, 2√Γ(√Γ − √Γ_b)/|∇Γ| (exact for a sphere)
            sg = math.sqrt(gam)
            dist = 2.0 * sg * (sg - sgb) / gn
            depth = min(s0, min(s1, s2)) + infl
            if dist < -depth:
                dist = -depth
            need = -pgain * dist / left
        dv[m] = min(need, vmax - (1.0 - preach) * abs(vmax))
        m += 1
    return m, skipped, gmin, gmin_l


@njit(cache=True, inline="always")
def _fast_motion(row: np.ndarray, k: int, P: np.ndarray, n: int) -> float:  # pragma: no cover - compiled
    """Obstacle row k's motion model (``P`` after the joint arrays) when it gets predictive rows:
    it has one, its speed is at least ``pred_speed`` and its envelope is an ellipsoid; else NaN."""
    i = W_ARR + 3 * n + k
    if i >= P.shape[0] or not _ellipsoid(row):
        return np.nan
    v2 = row[_R_V] * row[_R_V] + row[_R_V + 1] * row[_R_V + 1] + row[_R_V + 2] * row[_R_V + 2]
    return P[i] if v2 > 0.0 and v2 >= P[W_PSPEED] * P[W_PSPEED] else np.nan


@njit(cache=True, inline="always")
def _barrier_rows(
    X: np.ndarray,
    spheres: np.ndarray,
    links: np.ndarray,
    rows: np.ndarray,
    xanchor: np.ndarray,
    xaxis: np.ndarray,
    jnt: np.ndarray,
    P: np.ndarray,
    link_gamma: np.ndarray,
    grad: np.ndarray,
    vo: np.ndarray,
    Jp: np.ndarray,
    Cm: np.ndarray,
    dv: np.ndarray,
    lb: np.ndarray, ub: np.ndarray, path: np.ndarray, pws: np.ndarray, escape: np.ndarray,
    qdot: np.ndarray,
) -> tuple[int, int, float, float, float]:  # pragma: no cover - compiled  # fmt: skip
    """All barrier rows: per obstacle and link the sphere with the smallest Γ_r (into link_gamma),
    a row for it while Γ_r < Γ_on (a fast obstacle: :func:`_predictive_rows`). Returns (rows m,
    rows skipped, min Γ_r, its link, its obstacle).

    One piece on purpose: helpers called per link or per row (inlined or not) made the tick ~25 %
    slower (measured; numba's reference counting of their array arguments in the hot loop)."""
    n = jnt.shape[0]
    alpha = P[W_ALPHA]
    gon = P[W_GON]
    gb = P[W_GB]
    mink = P[W_MINK] != 0.0
    m = 0
    skipped = 0
    gmin = np.inf
    gmin_l = -1.0
    gmin_k = -1.0
    L = links.shape[0]
    for k in range(rows.shape[0]):
        row = rows[k]
        c = _row_factor(row, mink)
        # the row's pose and shape in locals: the screening below is the tick's innermost loop
        c0, c1, c2 = row[_R_C], row[_R_C + 1], row[_R_C + 2]
        R00, R01, R02 = row[_R_R], row[_R_R + 1], row[_R_R + 2]
        R10, R11, R12 = row[_R_R + 3], row[_R_R + 4], row[_R_R + 5]
        R20, R21, R22 = row[_R_R + 6], row[_R_R + 7], row[_R_R + 8]
        s0, s1, s2 = row[_R_SCALE], row[_R_SCALE + 1], row[_R_SCALE + 2]
        m0, m1, m2 = row[_R_UMAX], row[_R_UMAX + 1], row[_R_UMAX + 2]
        p0, p1, p2 = int(row[_R_P]), int(row[_R_P + 1]), int(row[_R_P + 2])
        kind, hl = row[_R_KIND], row[_R_HL]
        rad = -1.0
        i0 = i1 = i2 = 0.0
        mot = _fast_motion(row, k, P, n)
        if mot == mot:  # a fast obstacle with a motion model: its predictive rows
            m, sk, gk, gl = _predictive_rows(
                X, spheres, links, row, mot, k, xanchor, xaxis, jnt, P, link_gamma, grad, Jp, Cm, dv,
                lb, ub, path, pws, escape[k], m, c, qdot,
            )  # fmt: skip
            skipped += sk
            if gk < gmin:
                gmin, gmin_l, gmin_k = gk, gl, k
            continue
        for li in range(L):
            a, b = links[li, 0], links[li, 1]
            best = np.inf
            sb = -1
            for si in range(a, b):
                if spheres[si, S_R] != rad:
                    rad = spheres[si, S_R]
                    i0 = 1.0 / (s0 + c * rad)
                    i1 = 1.0 / (s1 + c * rad)
                    i2 = 1.0 / (s2 + c * rad)
                r0 = X[si, 0] - c0
                r1 = X[si, 1] - c1
                r2 = X[si, 2] - c2
                u0 = min(max((R00 * r0 + R10 * r1 + R20 * r2) * i0, -m0), m0)
                u1 = min(max((R01 * r0 + R11 * r1 + R21 * r2) * i1, -m1), m1)
                t2 = axis_coordinate(kind, True, R02 * r0 + R12 * r1 + R22 * r2, hl)  # a capsule's axis
                u2 = min(max(t2 * i2, -m2), m2)
                gs = odd_power(u0, p0) * u0 + odd_power(u1, p1) * u1 + odd_power(u2, p2) * u2
                if gs < best:
                    best = gs
                    sb = si
            link_gamma[k, li] = best
            if best < gmin:
                gmin = best
                gmin_l = li
                gmin_k = k
            if sb < 0 or not (best < gon):
                continue
            p = X[sb]
            gam = _gamma_inflated(rows, k, X, sb, c * spheres[sb, S_R], grad)
            gn = math.sqrt(grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2])
            if not (gn > 0.0):
                skipped += 1  # at the envelope's centre: no direction
                continue
            r0, r1, r2 = p[0] - row[_R_C], p[1] - row[_R_C + 1], p[2] - row[_R_C + 2]
            for i in range(3):
                vo[i] = (
                    row[_R_V + i]
                    + row[_R_W + 3 * i] * r0
                    + row[_R_W + 3 * i + 1] * r1
                    + row[_R_W + 3 * i + 2] * r2
                )
            point_jacobian(xanchor, xaxis, jnt, int(spheres[sb, S_LINK]) + 1, p, Jp)
            nrm = 0.0
            for j in range(n):
                s = (grad[0] * Jp[0, j] + grad[1] * Jp[1, j] + grad[2] * Jp[2, j]) / gn
                Cm[m, j] = s
                nrm += s * s
            if math.sqrt(nrm) < P[W_ROWEPS]:
                skipped += 1
                continue
            # (Γ_r − Γ_b)/|∇Γ_r| ~ the signed distance to the barrier level; inside, no deeper than the
            # shortest inflated half axis (near the centre ∇Γ → 0 and the quotient would explode)
            dist = (gam - gb) / gn
            depth = min(s0, min(s1, s2)) + c * spheres[sb, S_R]
            if dist < -depth:
                dist = -depth
            dv[m] = (grad[0] * vo[0] + grad[1] * vo[1] + grad[2] * vo[2]) / gn - alpha * dist
            m += 1
    return m, skipped, gmin, gmin_l, gmin_k


@njit(cache=True, inline="always")
def _task_report(
    status: int, xd: np.ndarray, J_ee: np.ndarray, lb: np.ndarray, ub: np.ndarray, qdot: np.ndarray
) -> tuple[float, float]:  # pragma: no cover - compiled
    """Make qdot usable after QP status 3 (stop) or 2 (the last iterate), projected on the bounds,
    never NaN; returns (task error |J_ee q̇ − ẋ_d| [m/s], 1 if a bound is active else 0)."""
    n = qdot.shape[0]
    if status == 3 or status == 2:
        for i in range(n):
            v = qdot[i] if status == 2 and math.isfinite(qdot[i]) else 0.0
            qdot[i] = min(max(v, lb[i]), ub[i])
    err = 0.0
    for k in range(3):
        s = -xd[k]
        for j in range(n):
            s += J_ee[k, j] * qdot[j]
        err += s * s
    sat = 0.0
    for i in range(n):
        if qdot[i] <= lb[i] + 1e-12 or qdot[i] >= ub[i] - 1e-12:
            sat = 1.0
    return math.sqrt(err), sat


@njit(cache=True)
def wholearm_qdot(
    q: np.ndarray,
    qdot_post: np.ndarray,
    xd: np.ndarray,
    J_ee: np.ndarray,
    xanchor: np.ndarray,
    xaxis: np.ndarray,
    jnt: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    spheres: np.ndarray,
    links: np.ndarray,
    rows: np.ndarray,
    P: np.ndarray,
    qdot: np.ndarray,
    info: np.ndarray,
    link_gamma: np.ndarray,
    ws: np.ndarray,
    iws: np.ndarray,
) -> int:  # pragma: no cover - compiled
    """Joint velocities of one tick with every link kept off every obstacle (module docstring).

    q (n,) joint positions [rad]; qdot_post (n,) posture velocity [rad/s] (e.g.
    ``k_null (q_rest − q)``); xd (3,) desired flange velocity [m/s] (the modulated DS output);
    J_ee (3, n) the flange's position Jacobian; xanchor, xaxis (njnt, 3), xpos (nbody, 3), xmat
    (nbody, 9): MuJoCo's ``data`` arrays after ``mj_kinematics`` (world frame); jnt (n,) int64 joint
    ids; spheres (S, 6), links (L, 2): :class:`ArmSpheres`; rows (K, 38) packed obstacles (pose and
    twist of this tick; K may be 0); P: :func:`pack_wholearm`. qdot (n,) [rad/s]: in the last
    tick's rates (read with ``accel_step`` > 0), out this tick's; info
    (WI_LEN,): QP status (:mod:`pipeline.controller.qp`), barrier rows, rows skipped (q̇ cannot change
    them), slack t [m/s], QP iterations, min Γ_r over links and obstacles, its link and obstacle,
    task error |J_ee q̇ − ẋ_d| [m/s], 1 if a speed or position bound is active; link_gamma (K, L)
    the smallest Γ_r of each link per obstacle (inf: no spheres); ws, iws:
    :func:`wholearm_workspace`. Returns the QP status.
    """
    n = q.shape[0]
    S = spheres.shape[0]
    K = rows.shape[0]
    L = links.shape[0]
    m_max = K * L
    if (
        ws.shape[0] < _ws_len(S, K, L, n)
        or iws.shape[0] < _qp_iws_size(n, m_max)
        or link_gamma.shape[0] != K
        or link_gamma.shape[1] != L
        or qdot.shape[0] != n
        or qdot_post.shape[0] != n
        or J_ee.shape[1] != n
        or jnt.shape[0] != n
        or P.shape[0] < W_ARR + 3 * n
        or info.shape[0] < WI_LEN
    ):
        raise ValueError(
            "wholearm_qdot: array shapes do not match (see wholearm_workspace and the docstring)"
        )
    # ---- ws layout (_ws_len)
    o = 0
    X = ws[o : o + 3 * S].reshape((S, 3))
    o += 3 * S
    H = ws[o : o + n * n].reshape((n, n))
    o += n * n
    g = ws[o : o + n]
    lb = ws[o + n : o + 2 * n]
    ub = ws[o + 2 * n : o + 3 * n]
    o += 3 * n
    Cm = ws[o : o + m_max * n].reshape((m_max, n))
    o += m_max * n
    dv = ws[o : o + m_max]
    o += m_max
    lam = ws[o : o + 2 * n + m_max]
    o += 2 * n + m_max
    Jp = ws[o : o + 3 * n].reshape((3, n))
    o += 3 * n
    grad = ws[o : o + 3]
    vo = ws[o + 3 : o + 6]
    o += 6
    path, o = ws[o : o + 3 * PRED_MAX].reshape((PRED_MAX, 3)), o + 3 * PRED_MAX
    pws, o = ws[o : o + L * (_PJ + 3 * n)].reshape((L, _PJ + 3 * n)), o + L * (_PJ + 3 * n)
    escape, o = ws[o : o + 3 * K].reshape((K, 3)), o + 3 * K  # kept between ticks
    qinfo = ws[o : o + INFO_LEN]
    qws = ws[o + INFO_LEN :]
    _objective_terms(J_ee, xd, qdot_post, P, H, g)
    _velocity_bounds(q, P, lb, ub, qdot)
    sphere_centres(xpos, xmat, spheres, X)
    m, skipped, gmin, gmin_l, gmin_k = _barrier_rows(
        X, spheres, links, rows, xanchor, xaxis, jnt, P, link_gamma, grad, vo, Jp, Cm, dv, lb, ub,
        path, pws, escape, qdot,
    )  # fmt: skip
    status = qp_solve(
        H, g, lb, ub, Cm[:m], dv[:m], qdot, lam[: 2 * n + m], qinfo, qws, iws, P[W_RELAX], 1e-11, 0
    )
    err, sat = _task_report(status, xd, J_ee, lb, ub, qdot)
    info[WI_STATUS] = status
    info[WI_ROWS] = m
    info[WI_SKIPPED] = skipped
    info[WI_SLACK] = qinfo[I_SLACK]
    info[WI_ITER] = qinfo[I_ITER]
    info[WI_GMIN] = gmin
    info[WI_GMIN_LINK] = gmin_l
    info[WI_GMIN_OBST] = gmin_k
    info[WI_TASK_ERR] = err
    info[WI_SAT] = sat
    return status
