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
    axis_coordinate,
    minkowski_factor,
    minkowski_factor3,
    odd_power,
    shape_term,
)
from pipeline.packed import PackedLayout
from pipeline.so3 import quat_to_matrix

__all__ = [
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
    ]
)
W_ALPHA, W_GON, W_GB = PARAMS.offset("alpha"), PARAMS.offset("gamma_on"), PARAMS.offset("gamma_barrier")
W_POST, W_DAMP, W_TAU = PARAMS.offset("posture_weight"), PARAMS.offset("damping"), PARAMS.offset("limit_tau")
W_QMARG, W_VMARG = PARAMS.offset("limit_margin"), PARAMS.offset("speed_margin")
W_MINK, W_ROWEPS, W_RELAX = PARAMS.offset("minkowski"), PARAMS.offset("row_eps"), PARAMS.offset("relax")
W_N = PARAMS.offset("n")
W_ARR = PARAMS.width  # qdot_max (n) | q_min (n) | q_max (n)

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


def pack_wholearm(p: WholeArmParams) -> np.ndarray:
    """The packed parameter vector of :func:`wholearm_qdot` (W_ARR + 3 n,)."""
    n = len(p.qdot_max)
    if n < 1 or len(p.q_min) != n or len(p.q_max) != n:
        raise DataError("whole-arm params: qdot_max, q_min and q_max need one value per joint")
    if not all(v > 0 for v in p.qdot_max) or not all(a < b for a, b in zip(p.q_min, p.q_max, strict=True)):
        raise DataError("whole-arm params: qdot_max must be > 0 and q_min < q_max")
    if not (p.alpha > 0 and p.limit_tau > 0 and p.posture_weight + p.damping > 0 and p.gamma_barrier >= 1):
        raise DataError(
            "whole-arm params: alpha, limit_tau, posture_weight + damping must be > 0, gamma_barrier >= 1"
        )
    P = np.zeros(W_ARR + 3 * n)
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
    return P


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
    # centres (3S) | H (n²) | g, lb, ub (3n) | C (m n) | d (m) | lam (2n + m) | Jp (3n) | grad, v (6) | qinfo | qp ws
    return 3 * S + n * n + 3 * n + m * n + m + 2 * n + m + 3 * n + 6 + INFO_LEN + _qp_ws_size(n, m)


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
    q: np.ndarray, P: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> None:  # pragma: no cover - compiled
    """lb, ub (n,) [rad/s]: speed limits and position limits as velocity bounds (q outside its range:
    move back at most at full speed; a range narrower than 2 δq: its middle)."""
    n = q.shape[0]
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
        lb[i] = lo
        ub[i] = hi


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
) -> tuple[int, int, float, float, float]:  # pragma: no cover - compiled
    """All barrier rows: per obstacle and link the sphere with the smallest Γ_r (into link_gamma),
    a row for it while Γ_r < Γ_on. Returns (rows m, rows skipped, min Γ_r, its link, its obstacle).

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
    twist of this tick; K may be 0); P: :func:`pack_wholearm`. Out: qdot (n,) [rad/s]; info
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
        or P.shape[0] != W_ARR + 3 * n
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
    qinfo = ws[o : o + INFO_LEN]
    qws = ws[o + INFO_LEN :]
    _objective_terms(J_ee, xd, qdot_post, P, H, g)
    _velocity_bounds(q, P, lb, ub)
    sphere_centres(xpos, xmat, spheres, X)
    m, skipped, gmin, gmin_l, gmin_k = _barrier_rows(
        X, spheres, links, rows, xanchor, xaxis, jnt, P, link_gamma, grad, vo, Jp, Cm, dv
    )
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
