"""Control-barrier-function (CBF) safety filter on the end-effector velocity.

The peer method a roboticist would pick instead of DS modulation (Ames et al. 2017/2019, "Control
barrier functions: theory and applications"): keep the nominal velocity ``u_nom = f(x)`` unless it
would leave the safe set, with the obstacles' Γ-functions as barriers, ``h_k(x, t) = Γ_k(x, t) − 1``
(``h >= 0`` outside the envelope). With a moving, rotating obstacle the surface point at ``x`` moves
with ``v_k(x) = v_L + ω × (x − c)`` (the paper's eq. 9), so ``ḣ_k = ∇Γ_k · (u − v_k(x))`` and the
filter solves the quadratic program::

    u* = argmin_u ||u − u_nom||²
         s.t.  ∇Γ_k(x) · (u − v_k(x)) >= −α (Γ_k(x) − 1)      for every obstacle k      (CBF)
               ||u|| <= u_max                                 (optional speed bound)

Each constraint row is divided by ``|∇Γ_k|`` (same feasible set, rows in m/s), so
``n_k · u >= n_k · v_k − α (Γ_k − 1)/|∇Γ_k|`` with the unit normal ``n_k``. ``α`` [1/s] is the
linear class-K gain: ``ḣ >= −α h`` makes ``h`` decay at most exponentially, so a trajectory that
starts outside never reaches ``Γ = 1`` (forward invariance) while the QP is feasible.

Solver (exact, no iterations): the optimum is the projection of ``u_nom`` onto a polyhedron
intersected with a ball. For the small problems of a control loop (K obstacles, d <= 3) every
candidate active set ``S`` (``|S| <= d``) is enumerated; its candidate is the projection of
``u_nom`` onto ``{A_S u = b_S} ∩ ball`` in closed form, and the answer is the cheapest candidate
that satisfies all constraints (it is the optimum: the optimum is the candidate of its own active
set, and every feasible candidate costs at least as much). When no candidate is feasible
(conflicting obstacles, or a speed bound too low to escape) the constraints are relaxed with
slacks ``s_k`` weighted by ``relaxation_weight`` ρ::

    min ||u − u_nom||² + ρ Σ_k s_k²   s.t.  n_k · u + s_k >= b_k,  ||u|| <= u_max

solved the same way (per active set a ball-constrained least squares, a 1-D secular equation): the
least-violation velocity (ρ → ∞), tie-broken towards ``u_nom``. Always finite, never NaN.

One point per call; 1 kHz control loops call :func:`cbf_filter` (or :func:`cbf_solve` for the
diagnostics) with a :class:`pipeline.avoidance.Scene` or a list of
:class:`pipeline.avoidance.Obstacle`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

from pipeline.avoidance.layout import obstacle_row
from pipeline.avoidance.modulation import Scene
from pipeline.avoidance.obstacle import Obstacle
from pipeline.config import require
from pipeline.errors import DataError
from pipeline.geometry.shapes import shape_term

__all__ = [
    "CBFConfig",
    "CBFResult",
    "cbf_constraints",
    "cbf_filter",
    "cbf_solve",
    "filter_kernel",
    "qp_kernel",
    "rows_kernel",
    "solve_cbf_qp",
]

#: status codes of :class:`CBFResult`
NOMINAL, CONSTRAINED, RELAXED = 0, 1, 2
_STATUS = {NOMINAL: "nominal", CONSTRAINED: "constrained", RELAXED: "relaxed"}
_MAX_K = 16


@dataclass(frozen=True)
class CBFConfig:
    """Settings of the CBF safety filter.

    Parameters
    ----------
    alpha : class-K gain α [1/s] of ``ḣ >= −α h``; larger lets the point approach faster/closer
        before the filter acts (roughly: it acts once the normal closing speed exceeds α times the
        distance to the envelope).
    max_speed : bound on ``||u||`` [m/s]; ``inf`` for none.
    relaxation_weight : ρ of the slack penalty used only when the constraints are infeasible
        (dimensionless, rows are normalised to m/s); larger is closer to least violation.
    dynamic : False ignores the obstacle velocities (the quasi-static variant).
    """

    alpha: float = 10.0
    max_speed: float = math.inf
    relaxation_weight: float = 1e6
    dynamic: bool = True

    def __post_init__(self) -> None:
        require(
            math.isfinite(self.alpha) and self.alpha > 0,
            f"alpha must be a finite number > 0 [1/s], got {self.alpha}",
        )
        require(
            not math.isnan(self.max_speed) and self.max_speed > 0,
            f"max_speed must be > 0 [m/s] (inf: none), got {self.max_speed}",
        )
        require(
            math.isfinite(self.relaxation_weight) and self.relaxation_weight >= 1.0,
            f"relaxation_weight must be a finite number >= 1, got {self.relaxation_weight}",
        )


class CBFResult(NamedTuple):
    """Output of :func:`cbf_solve`.

    ``u`` (d,) filtered velocity [m/s] · ``status`` ``"nominal"`` (no barrier active: ``u`` is
    ``u_nom``, clipped to the speed bound), ``"constrained"`` (QP optimum with active barriers) or
    ``"relaxed"`` (infeasible: least-violation solution) · ``gamma`` (K,) Γ_k(x) · ``violation``
    (K,) ``max(0, b_k − n_k·u)`` [m/s], the normalised constraint violation at ``u`` (0 unless
    relaxed).
    """

    u: np.ndarray
    status: str
    gamma: np.ndarray
    violation: np.ndarray


# --------------------------------------------------------------------------- numba kernels
@njit(cache=True)
def _chol_solve(G: np.ndarray, m: int, rhs: np.ndarray, out: np.ndarray, L: np.ndarray) -> bool:
    """Solve G[:m,:m] out = rhs (SPD) by Cholesky into ``out``; False if (near) singular."""
    for i in range(m):
        for j in range(i + 1):
            s = G[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 1e-12 * max(1.0, G[i, i]):
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for i in range(m):
        s = rhs[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(m - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, m):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
    return True


@njit(cache=True)
def _ball_lsq(
    H: np.ndarray, g: np.ndarray, d: int, s: float, u: np.ndarray, W: np.ndarray, L: np.ndarray
) -> None:
    """u = argmin ½uᵀHu − gᵀu s.t. ||u|| <= s (H SPD with eigenvalues >= 1), written into ``u``.

    When the unconstrained minimiser lies outside the ball, ``u = (H + μI)⁻¹ g`` with the root
    μ > 0 of ``1/s − 1/||u(μ)||`` (the trust-region secular equation), found by safeguarded Newton
    steps (Moré & Sorensen 1983) inside the bracket ``[0, |g|/s]``. ``W``, ``L`` (d, d) scratch."""
    _chol_solve(H, d, g, u, L)
    nu2 = 0.0
    for i in range(d):
        nu2 += u[i] * u[i]
    if not (nu2 > s * s):
        return
    ng = 0.0
    for i in range(d):
        ng += g[i] * g[i]
    lo, hi = 0.0, math.sqrt(ng) / s
    mu = 0.0
    w = np.empty(d)
    for _ in range(60):
        nu = math.sqrt(nu2)
        if nu > s:
            lo = mu
        else:
            hi = mu
        if abs(nu - s) <= 1e-14 * s or hi - lo <= 1e-15 * hi:
            break
        # w = L⁻¹ u, so uᵀ(H + μI)⁻¹u = |w|²
        ww = 0.0
        for i in range(d):
            acc = u[i]
            for k in range(i):
                acc -= L[i, k] * w[k]
            w[i] = acc / L[i, i]
            ww += w[i] * w[i]
        step = nu2 * (nu - s) / (s * ww) if ww > 0.0 else 0.0
        mu_new = mu + step
        if not (lo < mu_new < hi):
            mu_new = 0.5 * (lo + hi)
        mu = mu_new
        for i in range(d):
            for j in range(d):
                W[i, j] = H[i, j] + (mu if i == j else 0.0)
        _chol_solve(W, d, g, u, L)
        nu2 = 0.0
        for i in range(d):
            nu2 += u[i] * u[i]
    if nu2 > 0.0:
        f = s / math.sqrt(nu2)
        for i in range(d):
            u[i] *= f


@njit(cache=True, inline="always")
def _feasible(A: np.ndarray, b: np.ndarray, c: np.ndarray, skip_mask: int) -> bool:
    """``A[k] · c >= b[k]`` (to 1e-9 relative) for every k not in ``skip_mask``."""
    K, d = A.shape
    for k in range(K):
        if skip_mask >> k & 1:
            continue
        acc = 0.0
        for i in range(d):
            acc += A[k, i] * c[i]
        if acc < b[k] - 1e-9 * (1.0 + abs(b[k])):
            return False
    return True


@njit(cache=True, inline="always")
def _active_set(K: int, d: int, mask: int, idx: np.ndarray) -> int:
    """The obstacles of ``mask`` into ``idx``; their number, or d + 1 when more than d."""
    m = 0
    for k in range(K):
        if mask >> k & 1:
            if m == d:
                return d + 1
            idx[m] = k
            m += 1
    return m


@njit(cache=True, inline="always")
def _candidate(
    A: np.ndarray,
    b: np.ndarray,
    u0: np.ndarray,
    s: float,
    idx: np.ndarray,
    m: int,
    work: np.ndarray,
    G: np.ndarray,
    L: np.ndarray,
    c: np.ndarray,
) -> bool:
    """Projection ``c`` of ``u0`` onto ``{A_S u = b_S}`` (S = ``idx[:m]``) intersected with the ball
    ``||u|| <= s``; False when S is degenerate or the affine set misses the ball.
    ``work`` (3, d) scratch rows: rhs, y, p0."""
    d = A.shape[1]
    finite_s = s < np.inf
    rhs, y, p0 = work[0], work[1], work[2]
    for a in range(m):
        for bb in range(m):
            acc = 0.0
            for i in range(d):
                acc += A[idx[a], i] * A[idx[bb], i]
            G[a, bb] = acc
        if G[a, a] == 0.0:
            return False
    # c = u0 − A_Sᵀ G⁻¹ (A_S u0 − b_S)
    for a in range(m):
        acc = -b[idx[a]]
        for i in range(d):
            acc += A[idx[a], i] * u0[i]
        rhs[a] = acc
    if not _chol_solve(G, m, rhs, y, L):
        return False
    nc = 0.0
    for i in range(d):
        acc = u0[i]
        for a in range(m):
            acc -= A[idx[a], i] * y[a]
        c[i] = acc
        nc += acc * acc
    if finite_s and nc > s * s:
        # project onto the ball within the affine set: p0 = min-norm point, radius √(s² − |p0|²)
        for a in range(m):
            rhs[a] = b[idx[a]]
        _chol_solve(G, m, rhs, y, L)
        np0 = 0.0
        for i in range(d):
            acc = 0.0
            for a in range(m):
                acc += A[idx[a], i] * y[a]
            p0[i] = acc
            np0 += acc * acc
        if np0 >= s * s:
            return False
        nw = 0.0
        for i in range(d):
            nw += (c[i] - p0[i]) ** 2
        if nw == 0.0:
            return False
        r = math.sqrt((s * s - np0) / nw)
        for i in range(d):
            c[i] = p0[i] + r * (c[i] - p0[i])
    return True


@njit(cache=True, inline="always")
def _relaxed(
    A: np.ndarray, b: np.ndarray, u0: np.ndarray, s: float, rho: float, u: np.ndarray, work: np.ndarray
) -> None:
    """Phase 2 (infeasible): the slack relaxation over every subset S (k in S: slack
    ``s_k = b_k − n_k·u``), the cheapest candidate that satisfies the other rows into ``u``."""
    K, d = A.shape
    finite_s = s < np.inf
    G = np.empty((d, d))
    L = np.empty((d, d))
    W = np.empty((d, d))
    rhs, y, c = work[0], work[1], work[2]
    big = np.inf
    for i in range(d):
        y[i] = u[i]
    for mask in range(1, 1 << K):
        for i in range(d):
            rhs[i] = u0[i]
            for j in range(d):
                G[i, j] = 1.0 if i == j else 0.0
        for k in range(K):
            if mask >> k & 1:
                for i in range(d):
                    rhs[i] += rho * A[k, i] * b[k]
                    for j in range(d):
                        G[i, j] += rho * A[k, i] * A[k, j]
        if finite_s:
            _ball_lsq(G, rhs, d, s, c, W, L)
        else:
            _chol_solve(G, d, rhs, c, L)
        if not _feasible(A, b, c, mask):
            continue
        cost = 0.0
        for i in range(d):
            cost += (c[i] - u0[i]) ** 2
        for k in range(K):
            if mask >> k & 1:
                acc = 0.0
                for i in range(d):
                    acc += A[k, i] * c[i]
                cost += rho * (b[k] - acc) ** 2
        if cost < big:
            big = cost
            for i in range(d):
                y[i] = c[i]
    for i in range(d):
        u[i] = y[i]


@njit(cache=True)
def qp_kernel(A: np.ndarray, b: np.ndarray, u0: np.ndarray, s: float, rho: float, u: np.ndarray) -> int:
    """min ||u − u0||² s.t. A u >= b, ||u|| <= s (s = inf: none); relaxed with weight ρ when
    infeasible (numba-callable). Rows of A (K, d) should be unit (or zero: ignored). Writes ``u``;
    returns the status (0 nominal, 1 constrained, 2 relaxed)."""
    K, d = A.shape
    # ---- the nominal velocity (clipped to the ball) when it is feasible: the common case
    n0 = 0.0
    for i in range(d):
        n0 += u0[i] * u0[i]
    f = s / math.sqrt(n0) if s < np.inf and n0 > s * s else 1.0
    ok = True
    for k in range(K):
        acc = 0.0
        for i in range(d):
            acc += A[k, i] * u0[i] * f
        if acc < b[k] - 1e-9 * (1.0 + abs(b[k])):
            ok = False
            break
    for i in range(d):
        u[i] = u0[i] * f
    if ok:
        return 0
    idx = np.empty(K, dtype=np.int64)
    G = np.empty((d, d))
    L = np.empty((d, d))
    work = np.empty((3, d))
    c = np.empty(d)
    best = np.inf
    # ---- phase 1: exact, enumerate active sets of size 1..d
    for mask in range(1, 1 << K):
        m = _active_set(K, d, mask, idx)
        if m > d or not _candidate(A, b, u0, s, idx, m, work, G, L, c):
            continue
        if not _feasible(A, b, c, 0):
            continue
        cost = 0.0
        for i in range(d):
            cost += (c[i] - u0[i]) ** 2
        if cost < best:
            best = cost
            for i in range(d):
                u[i] = c[i]
    if best < np.inf:
        return 1
    _relaxed(A, b, u0, s, rho, u, work)
    return 2


@njit(cache=True)
def rows_kernel(
    P: np.ndarray, x: np.ndarray, alpha: float, o: Any, A: np.ndarray, b: np.ndarray, gam: np.ndarray
) -> None:
    """Normalised CBF rows: ``A[k] = n_k``, ``b[k] = n_k·v_k(x) − α (Γ_k − 1)/|∇Γ_k|``, ``gam[k] = Γ_k``.

    ``P`` (K, width) packed obstacles, ``o`` their :class:`~pipeline.avoidance.layout.RowOffsets`
    (``obstacle_row(d).offsets``), ``x`` (d,). At the centre (∇Γ = 0) the normal is the shortest scaled axis and the distance term is
    ``α (1 − Γ) · min scale`` (push out)."""
    K = P.shape[0]
    d = x.shape[0]
    r = np.empty(d)
    gl = np.empty(d)
    for k in range(K):
        for i in range(d):
            r[i] = x[i] - P[k, o.c + i]
        g = 0.0
        m = 0.0
        kind = P[k, o.kind]
        hl = P[k, o.half_length]
        for j in range(d):
            xt = 0.0
            for i in range(d):
                xt += P[k, o.R + i * d + j] * r[i]
            gu, gl[j] = shape_term(
                kind, j == d - 1, xt, P[k, o.scale + j], P[k, o.umax + j], int(P[k, o.p + j]), hl
            )
            g += gu
            if abs(gl[j]) > m:
                m = abs(gl[j])
        gam[k] = g
        if m > 0.0 and m < np.inf:
            ss = 0.0
            for j in range(d):
                gl[j] /= m
                ss += gl[j] * gl[j]
            ns = math.sqrt(ss)
            for j in range(d):
                gl[j] /= ns
            dist = (g - 1.0) / (m * ns)
        else:
            for j in range(d):
                gl[j] = 0.0
            ex = int(P[k, o.exit])
            gl[ex] = 1.0
            dist = (g - 1.0) * P[k, o.scale + ex]
        bk = -alpha * dist
        for i in range(d):
            acc = 0.0
            vi = P[k, o.v + i]
            for j in range(d):
                acc += P[k, o.R + i * d + j] * gl[j]
                vi += P[k, o.W + i * d + j] * r[j]
            A[k, i] = acc
            bk += acc * vi
        b[k] = bk


@njit(cache=True)
def filter_kernel(
    P: np.ndarray,
    x: np.ndarray,
    u0: np.ndarray,
    alpha: float,
    s: float,
    rho: float,
    o: Any,
    u: np.ndarray,
    gam: np.ndarray,
    viol: np.ndarray,
) -> int:
    """The CBF filter of one point on packed obstacles (numba-callable): ``P`` (K, width), ``o``
    their :class:`~pipeline.avoidance.layout.RowOffsets`, ``x``/``u0`` (d,), gain α, speed bound
    ``s`` (inf: none), slack weight ρ; writes ``u`` (d,), ``gam`` (K,) Γ_k and ``viol`` (K,).
    Returns the status (0 nominal, 1 constrained, 2 relaxed) or −1 for non-finite input."""
    K = P.shape[0]
    d = x.shape[0]
    for i in range(d):
        if not (math.isfinite(x[i]) and math.isfinite(u0[i])):
            return -1
    A = np.empty((K, d))
    b = np.empty(K)
    rows_kernel(P, x, alpha, o, A, b, gam)
    st = qp_kernel(A, b, u0, s, rho, u)
    for k in range(K):
        acc = 0.0
        for i in range(d):
            acc += A[k, i] * u[i]
        viol[k] = max(0.0, b[k] - acc)
    return st


# --------------------------------------------------------------------------- python API


def _as_obstacle(o: Any) -> Obstacle:
    if isinstance(o, Obstacle):
        return o
    try:
        return Obstacle(
            o.shape,
            position=getattr(o, "position", None),
            orientation=getattr(o, "orientation", None),
            linear_velocity=getattr(o, "linear_velocity", None),
            angular_velocity=getattr(o, "angular_velocity", None),
            safety_factor=getattr(o, "safety_factor", 1.0),
        )
    except AttributeError:
        raise DataError(
            f"obstacles must be Obstacle objects (or have .shape, .linear_velocity, ...), got {type(o).__name__}"
        ) from None


def _packed(obstacles: Sequence[Any] | Scene, dynamic: bool) -> tuple[np.ndarray, int]:
    if isinstance(obstacles, Scene):
        return obstacles.P, obstacles.d
    obs = [_as_obstacle(o) for o in obstacles]
    if not obs:
        return np.zeros((0, 1)), 0
    dims = {o.dim for o in obs}
    if len(dims) > 1:
        raise DataError(f"all obstacles must have the same dimension, got {sorted(dims)}")
    return np.ascontiguousarray(np.stack([o.row(dynamic) for o in obs])), dims.pop()


def _point(v: npt.ArrayLike, d: int | None, name: str, check_finite: bool = True) -> np.ndarray:
    a = np.ascontiguousarray(v, dtype=np.float64)
    if a.ndim != 1 or (d is not None and a.shape[0] != d):
        want = f"({d},)" if d is not None else "(d,)"
        raise DataError(f"{name} must be a finite {want} vector, got shape {a.shape}")
    if check_finite and not np.isfinite(a).all():
        raise DataError(f"{name} must be finite, got {a.tolist()}")
    return a


def cbf_solve(
    x: npt.ArrayLike,
    u_nom: npt.ArrayLike,
    obstacles: Sequence[Any] | Scene,
    alpha: float = 10.0,
    max_speed: float = math.inf,
    *,
    dynamic: bool = True,
    relaxation_weight: float = 1e6,
) -> CBFResult:
    """Filter one nominal velocity through the CBF QP (module docstring) and report diagnostics.

    Parameters
    ----------
    x : (d,) point [m] (the end-effector or another control point).
    u_nom : (d,) nominal velocity ``f(x)`` [m/s].
    obstacles : list of :class:`~pipeline.avoidance.Obstacle` (or duck-typed objects with
        ``shape``, pose, ``linear_velocity``, ``angular_velocity``, ``safety_factor``), or a prebuilt
        :class:`~pipeline.avoidance.Scene` (then ``dynamic`` is the scene's).
    alpha : class-K gain α [1/s]; max_speed : bound on ``||u||`` [m/s] (inf: none).
    dynamic : False ignores the obstacle velocities (quasi-static CBF).
    relaxation_weight : slack weight ρ when infeasible.
    """
    if not (math.isfinite(alpha) and alpha > 0):
        raise DataError(f"alpha must be a finite number > 0, got {alpha!r}")
    if math.isnan(max_speed) or max_speed <= 0:
        raise DataError(f"max_speed must be > 0 (inf: none), got {max_speed!r}")
    P, d = _packed(obstacles, dynamic)
    K = P.shape[0]
    if K > _MAX_K:
        raise DataError(f"cbf_filter enumerates active sets: at most {_MAX_K} obstacles, got {K}")
    xa = _point(x, d or None, "x", check_finite=K == 0)
    u0 = _point(u_nom, xa.shape[0], "u_nom", check_finite=K == 0)  # else: checked in the kernel
    d = xa.shape[0]
    u = np.empty(d)
    gam = np.empty(K)
    viol = np.empty(K)
    if K == 0:
        st = qp_kernel(np.zeros((0, d)), np.zeros(0), u0, float(max_speed), float(relaxation_weight), u)
    else:
        o = obstacle_row(d).offsets
        st = filter_kernel(
            P, xa, u0, float(alpha), float(max_speed), float(relaxation_weight), o, u, gam, viol
        )
        if st < 0:
            raise DataError(f"x and u_nom must be finite, got {xa.tolist()} and {u0.tolist()}")
    return CBFResult(u, _STATUS[st], gam, viol)


def cbf_filter(
    x: npt.ArrayLike,
    u_nom: npt.ArrayLike,
    obstacles: Sequence[Any] | Scene,
    alpha: float = 10.0,
    max_speed: float = math.inf,
    *,
    dynamic: bool = True,
    relaxation_weight: float = 1e6,
) -> np.ndarray:
    """The CBF-filtered velocity (d,) [m/s] for point ``x`` and nominal ``u_nom``; see :func:`cbf_solve`."""
    return cbf_solve(
        x, u_nom, obstacles, alpha, max_speed, dynamic=dynamic, relaxation_weight=relaxation_weight
    ).u


def cbf_constraints(
    x: npt.ArrayLike, obstacles: Sequence[Any] | Scene, alpha: float = 10.0, *, dynamic: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The normalised CBF constraints ``A u >= b`` at ``x``: ``A`` (K, d) unit normals ``n_k``,
    ``b`` (K,) [m/s] and ``Γ`` (K,), for inspection and tests."""
    P, d = _packed(obstacles, dynamic)
    xa = _point(x, d or None, "x")
    d = xa.shape[0]
    K = P.shape[0]
    A, b, gam = np.empty((K, d)), np.empty(K), np.empty(K)
    if K:
        rows_kernel(P, xa, float(alpha), obstacle_row(d).offsets, A, b, gam)
    return A, b, gam


def solve_cbf_qp(
    u_nom: npt.ArrayLike,
    A: npt.ArrayLike,
    b: npt.ArrayLike,
    max_speed: float = math.inf,
    relaxation_weight: float = 1e6,
) -> tuple[np.ndarray, str]:
    """The QP of the filter for given constraints ``A u >= b`` (rows normalised here; zero rows
    ignored): ``min ||u − u_nom||²`` s.t. ``A u >= b``, ``||u|| <= max_speed``, relaxed when
    infeasible. Returns ``(u, status)``; ``A`` (K, d) with K <= 16."""
    u0 = _point(u_nom, None, "u_nom")
    Am = np.array(A, dtype=np.float64, ndmin=2)
    bm = np.array(b, dtype=np.float64).reshape(-1)
    if Am.size == 0:
        Am = np.zeros((0, u0.shape[0]))
    if Am.ndim != 2 or Am.shape[1] != u0.shape[0] or bm.shape[0] != Am.shape[0] or Am.shape[0] > _MAX_K:
        raise DataError(
            f"A must be (K, {u0.shape[0]}) with K <= {_MAX_K} and b (K,), got {Am.shape}, {bm.shape}"
        )
    if not (np.isfinite(Am).all() and np.isfinite(bm).all()):
        raise DataError("A and b must be finite")
    norms = np.linalg.norm(Am, axis=1)
    nz = norms > 0
    Am[nz] /= norms[nz, None]
    bm = np.where(nz, bm / np.where(nz, norms, 1.0), 0.0)
    u = np.empty(u0.shape[0])
    st = qp_kernel(np.ascontiguousarray(Am), bm, u0, float(max_speed), float(relaxation_weight), u)
    return u, _STATUS[st]
