"""A small dense convex QP solver, compiled with numba, for the whole-arm control tick.

Problem (n variables, m general inequality rows; n ≲ 10, m ≲ 40 is the intended size)::

    minimise   ½ xᵀ H x + gᵀ x
    subject to lb ≤ x ≤ ub          (entries may be ±inf)
               C x ≥ d              (C: (m, n))

with ``H`` symmetric positive definite. Method: the dual active-set method of Goldfarb & Idnani
(1983, "A numerically stable dual method for solving strictly convex quadratic programs",
Math. Programming 27): start at the unconstrained minimum ``x = −H⁻¹g`` and add the most
violated constraint (violation measured as a distance, ``(n_iᵀx − b_i)/|n_i|``) one at a time,
dropping active constraints whose multiplier would turn negative; the active set's factors are
kept as ``J = L⁻ᵀ Q`` and the upper triangular ``R`` with ``Jᵀ N_A = [R; 0]`` and updated by
Givens rotations (O(n²) per change). Every iterate is dual feasible, so the method needs no
feasible starting point and proves infeasibility when a violated constraint cannot be added.

Infeasible problems (status :data:`INFEASIBLE`): when ``relax_weight > 0`` the bounds are kept hard
and *every general row* is relaxed by one common slack ``t ≥ 0``::

    minimise ½ xᵀHx + gᵀx + ½ W t²   s.t. lb ≤ x ≤ ub,  C x + t ≥ d,  t ≥ 0,

solved by the same method in n + 1 variables (always feasible when lb ≤ ub). With ``W`` large
(:func:`qp_solve` uses ``W = relax_weight · max(1, max_i H_ii)``) this minimises the largest
violation first and the objective second (approximately: the objective can buy a violation
larger than the minimal one by O(|∇f|/W)). The returned ``x`` satisfies the bounds (it is clipped
to them at the end, which moves it by rounding errors only); ``info`` reports ``t`` and the largest
residual violation.

Allocation-free in the solve: all scratch lives in the caller's ``ws`` / ``iws``
(:func:`qp_workspace`), so the solver can be called from another compiled kernel every tick.
``lam`` receives the multipliers (≥ 0) in the order [lower bounds (n) | upper bounds (n) | rows (m)],
so that ``H x + g = λ_lb − λ_ub + Cᵀ λ_C`` at the solution.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "INFEASIBLE",
    "INFO_LEN",
    "INVALID",
    "I_ITER",
    "I_OBJ",
    "I_SLACK",
    "I_VIOL",
    "MAXITER",
    "SOLVED",
    "qp_solve",
    "qp_workspace",
]

#: status codes returned by :func:`qp_solve`
SOLVED, INFEASIBLE, MAXITER, INVALID = 0, 1, 2, 3
#: layout of the ``info`` output (INFO_LEN,): iterations, objective, largest violation of
#: bounds and rows (max of 0, lb − x, x − ub, d − Cx), the common slack t of the relaxation (0 if none)
I_ITER, I_OBJ, I_VIOL, I_SLACK = 0, 1, 2, 3
INFO_LEN = 4


def qp_workspace(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Scratch arrays (float64, int64) for :func:`qp_solve` with up to ``n`` variables and ``m`` rows."""
    return np.zeros(_ws_size(n, m)), np.zeros(_iws_size(n, m), dtype=np.int64)


@njit(cache=True)
def _ws_core(nv: int) -> int:
    """Floats that :func:`_gi` uses for nv variables: L, J, R (nv² each) | dvec, z, r, n_p, u (nv + 1 each)."""
    return 3 * nv * nv + 5 * (nv + 1)


@njit(cache=True)
def _ws_size(n: int, m: int) -> int:
    """Floats of ``ws`` for n variables, m rows: the core for n + 1, then the relaxation's iterate
    (n + 1) and multipliers (2 (n + 1) + m)."""
    nv = n + 1
    return _ws_core(nv) + nv + 2 * nv + m


@njit(cache=True)
def _iws_size(n: int, m: int) -> int:
    """Ints of ``iws``: active list (n + 2) | active flags (2 (n + 1) + m)."""
    nv = n + 1
    return nv + 1 + 2 * nv + m


@njit(cache=True, inline="always")
def _normal(c: int, n: int, nv: int, C: np.ndarray, out: np.ndarray) -> float:
    """Normal n_c (nv,) of constraint c into ``out``; returns |n_c|. ``nv = n + relax``."""
    for i in range(nv):
        out[i] = 0.0
    if c < nv:
        out[c] = 1.0
        return 1.0
    if c < 2 * nv:
        out[c - nv] = -1.0
        return 1.0
    k = c - 2 * nv
    s = 0.0
    for i in range(n):
        out[i] = C[k, i]
        s += C[k, i] * C[k, i]
    if nv > n:
        out[n] = 1.0
        s += 1.0
    return math.sqrt(s)


@njit(cache=True, inline="always")
def _factor(
    H: np.ndarray, relax: int, W: float, nv: int, ws: np.ndarray
) -> bool:  # pragma: no cover - compiled
    """Zero L, J, R, then H = L Lᵀ (lower, row major in ws[0:nv²]; the slack's block is √W) and
    J = L⁻ᵀ (upper triangular, in ws[nv²:2nv²]). False when H is not positive definite."""
    n = H.shape[0]
    oL = 0
    oJ = nv * nv
    oR = 2 * nv * nv
    for i in range(nv * nv):
        ws[oL + i] = 0.0
        ws[oJ + i] = 0.0
        ws[oR + i] = 0.0
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s -= ws[oL + j * nv + k] * ws[oL + j * nv + k]
        if not (s > 0.0):
            return False
        ljj = math.sqrt(s)
        ws[oL + j * nv + j] = ljj
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s -= ws[oL + i * nv + k] * ws[oL + j * nv + k]
            ws[oL + i * nv + j] = s / ljj
    if relax:
        ws[oL + n * nv + n] = math.sqrt(W)
    # columns of L⁻ᵀ = rows of L⁻¹; solve L Y = I, J = Yᵀ
    for c in range(nv):
        # column c of L⁻¹: y_i = (δ_ic − Σ_{k<i} L_ik y_k) / L_ii for i ≥ c
        for i in range(c, nv):
            s = 1.0 if i == c else 0.0
            for k in range(c, i):
                s -= ws[oL + i * nv + k] * ws[oJ + c * nv + k]  # J[c, k] = Linv[k, c]
            ws[oJ + c * nv + i] = s / ws[oL + i * nv + i]
    return True


@njit(cache=True, inline="always")
def _unconstrained(
    g: np.ndarray, nv: int, x: np.ndarray, ws: np.ndarray
) -> None:  # pragma: no cover - compiled
    """The unconstrained minimum x = −J Jᵀ g (the slack's gradient is 0); dvec as scratch."""
    n = g.shape[0]
    oJ = nv * nv
    od = 3 * nv * nv
    for k in range(nv):
        s = 0.0
        for i in range(nv):
            gi = g[i] if i < n else 0.0
            s += ws[oJ + i * nv + k] * gi
        ws[od + k] = s
    for i in range(nv):
        s = 0.0
        for k in range(nv):
            s += ws[oJ + i * nv + k] * ws[od + k]
        x[i] = -s


@njit(cache=True, inline="always")
def _most_violated(
    x: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    C: np.ndarray,
    d: np.ndarray,
    inA: np.ndarray,
    relax: int,
    tol: float,
) -> int:  # pragma: no cover - compiled
    """The inactive constraint with the most negative scaled slack (n_cᵀx − b_c)/|n_c| < −tol; −1: none."""
    n = lb.shape[0]
    nv = n + relax
    p = -1
    smin = -tol
    for c in range(inA.shape[0]):
        if inA[c]:
            continue
        if c < nv:
            lo = lb[c] if c < n else 0.0
            s = x[c] - lo
        elif c < 2 * nv:
            i = c - nv
            hi = ub[i] if i < n else np.inf
            s = hi - x[i]
        else:
            k = c - 2 * nv
            s = -d[k]
            nn = 0.0
            for i in range(n):
                s += C[k, i] * x[i]
                nn += C[k, i] * C[k, i]
            if relax:
                s += x[n]
                nn += 1.0
            if nn <= 0.0:
                continue
            s /= math.sqrt(nn)
        if s < smin:
            smin = s
            p = c
    return p


@njit(cache=True, inline="always")
def _step_lengths(
    p: int,
    x: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    d: np.ndarray,
    nv: int,
    q: int,
    dd: float,
    dd2: float,
    ws: np.ndarray,
) -> tuple[float, int, float]:  # pragma: no cover - compiled
    """(t1, kd, t2): the partial (dual) step length t1 and the active constraint kd that limits it
    (−1: none), the full step length t2 = −s_p(x) / (zᵀ n_p) with zᵀ n_p = |d₂|² (inf: z = 0)."""
    n = lb.shape[0]
    od = 3 * nv * nv
    orr = od + 2 * (nv + 1)
    onp = orr + nv + 1
    ou = onp + nv + 1
    t1 = np.inf
    kd = -1
    for j in range(q):
        if ws[orr + j] > 0.0:
            tj = ws[ou + j] / ws[orr + j]
            if tj < t1:
                t1 = tj
                kd = j
    if dd2 > 1e-14 * dd:
        sp = 0.0
        for i in range(nv):
            sp += ws[onp + i] * x[i]
        if p < nv:
            sp -= lb[p] if p < n else 0.0
        elif p < 2 * nv:
            i = p - nv
            sp += ub[i]
        else:
            sp -= d[p - 2 * nv]
        t2 = -sp / dd2
        if t2 < 0.0:
            t2 = 0.0
    else:
        t2 = np.inf
    return t1, kd, t2


@njit(cache=True, inline="always")
def _add_active(
    p: int, nv: int, q: int, A: np.ndarray, inA: np.ndarray, ws: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Add p as active constraint q: rotate dvec[q+1:] into dvec[q] (the same Givens rotations on
    J's columns), dvec[:q+1] becomes R's column q."""
    oJ = nv * nv
    oR = 2 * nv * nv
    od = 3 * nv * nv
    for j in range(nv - 1, q, -1):
        a = ws[od + j - 1]
        b = ws[od + j]
        if b == 0.0:
            continue
        rho = math.hypot(a, b)
        cs = a / rho
        sn = b / rho
        ws[od + j - 1] = rho
        ws[od + j] = 0.0
        for i in range(nv):
            ja = ws[oJ + i * nv + j - 1]
            jb = ws[oJ + i * nv + j]
            ws[oJ + i * nv + j - 1] = cs * ja + sn * jb
            ws[oJ + i * nv + j] = -sn * ja + cs * jb
    for i in range(q + 1):
        ws[oR + i * nv + q] = ws[od + i]
    A[q] = p
    inA[p] = 1


@njit(cache=True, inline="always")
def _drop_active(
    kd: int, nv: int, q: int, A: np.ndarray, inA: np.ndarray, ws: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Drop active constraint kd of q: remove R's column, restore triangularity with Givens rotations
    on rows kd.. (the same rotations on J's columns), shift A and u (the candidate's u[q] included)."""
    oJ = nv * nv
    oR = 2 * nv * nv
    ou = 3 * nv * nv + 4 * (nv + 1)
    inA[A[kd]] = 0
    for j in range(kd, q - 1):
        A[j] = A[j + 1]
        ws[ou + j] = ws[ou + j + 1]
        for i in range(q):
            ws[oR + i * nv + j] = ws[oR + i * nv + j + 1]
    ws[ou + q - 1] = ws[ou + q]  # the candidate's multiplier moves down with it
    for i in range(q):
        ws[oR + i * nv + q - 1] = 0.0
    for j in range(kd, q - 1):
        a = ws[oR + j * nv + j]
        b = ws[oR + (j + 1) * nv + j]
        if b == 0.0:
            continue
        rho = math.hypot(a, b)
        cs = a / rho
        sn = b / rho
        for k in range(j, q - 1):
            ra = ws[oR + j * nv + k]
            rb = ws[oR + (j + 1) * nv + k]
            ws[oR + j * nv + k] = cs * ra + sn * rb
            ws[oR + (j + 1) * nv + k] = -sn * ra + cs * rb
        ws[oR + (j + 1) * nv + j] = 0.0
        for i in range(nv):
            ja = ws[oJ + i * nv + j]
            jb = ws[oJ + i * nv + j + 1]
            ws[oJ + i * nv + j] = cs * ja + sn * jb
            ws[oJ + i * nv + j + 1] = -sn * ja + cs * jb


@njit(cache=True)
def _gi(
    H: np.ndarray,
    g: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    C: np.ndarray,
    d: np.ndarray,
    relax: int,
    W: float,
    x: np.ndarray,
    lam: np.ndarray,
    ws: np.ndarray,
    iws: np.ndarray,
    tol: float,
    maxit: int,
) -> tuple[int, int]:  # pragma: no cover - compiled
    """Goldfarb–Idnani on the problem in n + relax variables (see the module docstring).

    x (n + relax,), lam (2 (n + relax) + m,). Returns (status, iterations). ``ws`` layout
    (:func:`_ws_core`): L, J, R (nv² each, row major) | dvec, z, r, n_p, u (nv + 1 each).

    The step's directions (dvec = Jᵀ n_p, z = J₂ d₂, r = R⁻¹ d₁) stay inline here on purpose: as
    a helper (inlined or not) they cost ~10 % of a solve (measured).
    """
    n = H.shape[0]
    m = C.shape[0]
    nv = n + relax
    nc = 2 * nv + m
    oJ = nv * nv
    oR = 2 * nv * nv
    od = 3 * nv * nv
    oz = od + nv + 1
    orr = oz + nv + 1
    onp = orr + nv + 1
    ou = onp + nv + 1
    A = iws[0 : nv + 1]
    inA = iws[nv + 1 : nv + 1 + nc]
    if not _factor(H, relax, W, nv, ws):
        return 3, 0
    _unconstrained(g, nv, x, ws)
    for i in range(nc):
        inA[i] = 0
        lam[i] = 0.0
    q = 0
    it = 0
    while True:
        p = _most_violated(x, lb, ub, C, d, inA, relax, tol)
        if p < 0:
            break
        if it >= maxit:
            return 2, it
        # ---- add p: u_{q} (candidate's multiplier) starts at 0
        ws[ou + q] = 0.0
        _normal(p, n, nv, C, ws[onp : onp + nv])
        while True:
            it += 1
            if it > maxit:
                return 2, it
            for k in range(nv):
                s = 0.0
                for i in range(nv):
                    s += ws[oJ + i * nv + k] * ws[onp + i]
                ws[od + k] = s
            dd2 = 0.0
            dd = 0.0
            for k in range(nv):
                dd += ws[od + k] * ws[od + k]
                if k >= q:
                    dd2 += ws[od + k] * ws[od + k]
            for i in range(nv):
                s = 0.0
                for k in range(q, nv):
                    s += ws[oJ + i * nv + k] * ws[od + k]
                ws[oz + i] = s
            for i in range(q - 1, -1, -1):
                s = ws[od + i]
                for k in range(i + 1, q):
                    s -= ws[oR + i * nv + k] * ws[orr + k]
                ws[orr + i] = s / ws[oR + i * nv + i]
            t1, kd, t2 = _step_lengths(p, x, lb, ub, d, nv, q, dd, dd2, ws)
            t = t1 if t1 < t2 else t2
            if t == np.inf:
                # p cannot be satisfied with the active set's multipliers kept ≥ 0: infeasible
                for j in range(q):
                    lam[A[j]] = ws[ou + j]
                return 1, it
            for j in range(q):
                ws[ou + j] -= t * ws[orr + j]
            ws[ou + q] += t
            full = False
            if t2 < np.inf:
                for i in range(nv):
                    x[i] += t * ws[oz + i]
                full = t2 <= t1
            if full:
                _add_active(p, nv, q, A, inA, ws)
                q += 1
                break
            _drop_active(kd, nv, q, A, inA, ws)
            q -= 1
    for j in range(q):
        lam[A[j]] = ws[ou + j]
    return 0, it


@njit(cache=True)
def _objective(H: np.ndarray, g: np.ndarray, x: np.ndarray) -> float:  # pragma: no cover - compiled
    n = H.shape[0]
    f = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += H[i, j] * x[j]
        f += x[i] * (0.5 * s + g[i])
    return f


@njit(cache=True)
def _violation(
    lb: np.ndarray, ub: np.ndarray, C: np.ndarray, d: np.ndarray, x: np.ndarray
) -> float:  # pragma: no cover - compiled
    n = lb.shape[0]
    v = 0.0
    for i in range(n):
        if lb[i] - x[i] > v:
            v = lb[i] - x[i]
        if x[i] - ub[i] > v:
            v = x[i] - ub[i]
    for k in range(C.shape[0]):
        s = d[k]
        for i in range(n):
            s -= C[k, i] * x[i]
        if s > v:
            v = s
    return v


@njit(cache=True)
def qp_solve(
    H: np.ndarray,
    g: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    C: np.ndarray,
    d: np.ndarray,
    x: np.ndarray,
    lam: np.ndarray,
    info: np.ndarray,
    ws: np.ndarray,
    iws: np.ndarray,
    relax_weight: float,
    tol: float,
    maxit: int,
) -> int:  # pragma: no cover - compiled
    """Solve ``min ½xᵀHx + gᵀx  s.t.  lb ≤ x ≤ ub, C x ≥ d``; returns the status.

    H (n, n) symmetric positive definite (only its lower triangle is read); g, lb, ub (n,) (±inf
    bounds allowed); C (m, n), d (m,) (m may be 0); out: x (n,), lam (2n + m,) multipliers
    [lb | ub | rows], info (:data:`INFO_LEN`,) — see :data:`I_ITER` ...; ws, iws from
    :func:`qp_workspace` (n, m) or larger. ``relax_weight`` (1e6 recommended; 0: no relaxation) the
    weight W / max(1, max H_ii) of the slack; ``tol`` (1e-11) accepted violation of a constraint as a
    distance (residual / |row|); ``maxit`` (0: 4 (2n + m) + 20) cap on active-set changes. No
    defaults on purpose: numba's dispatch of omitted arguments from Python costs ~100 µs a call.

    Status :data:`SOLVED`; :data:`INFEASIBLE` (``relax_weight > 0``: ``x`` is the solution of the
    relaxation of the module docstring, bounds satisfied, ``info[I_SLACK]`` = t; otherwise the last
    dual iterate); :data:`MAXITER`; :data:`INVALID` (H not positive definite, a non-finite entry in
    H or g, NaN or lb > ub in the bounds, non-finite C or d: x is NaN).
    """
    n = H.shape[0]
    m = C.shape[0]
    if maxit <= 0:
        maxit = 4 * (2 * n + m) + 20
    info[I_ITER] = 0.0
    info[I_SLACK] = 0.0
    ok = True
    for i in range(n):
        if not (lb[i] <= ub[i]) or not math.isfinite(g[i]) or lb[i] == np.inf or ub[i] == -np.inf:
            ok = False
        for j in range(n):
            if not math.isfinite(H[i, j]):
                ok = False
    for k in range(m):
        if not math.isfinite(d[k]):
            ok = False
        for i in range(n):
            if not math.isfinite(C[k, i]):
                ok = False
    if ws.shape[0] < _ws_size(n, m) or iws.shape[0] < _iws_size(n, m):
        ok = False
    status = 3
    it = 0
    if ok:
        # a typed 0 / 1 (int of an int64), not a literal: numba compiles a callee once per literal value
        status, it = _gi(H, g, lb, ub, C, d, int(np.int64(0)), 0.0, x, lam, ws, iws, tol, maxit)
    if status == 1 and relax_weight > 0.0:
        hmax = 1.0
        for i in range(n):
            if H[i, i] > hmax:
                hmax = H[i, i]
        nv = n + 1
        o = _ws_core(nv)
        xr = ws[o : o + nv]
        lr = ws[o + nv : o + 3 * nv + m]
        status2, it2 = _gi(
            H, g, lb, ub, C, d, int(np.int64(1)), relax_weight * hmax, xr, lr, ws, iws, tol, maxit
        )
        it += it2
        if status2 == 0:
            for i in range(n):
                x[i] = xr[i]
                lam[i] = lr[i]
                lam[n + i] = lr[nv + i]
            for k in range(m):
                lam[2 * n + k] = lr[2 * nv + k]
            info[I_SLACK] = xr[n]
        else:
            status = 2 if status2 == 2 else 3
    info[I_ITER] = it
    if status == 3:
        for i in range(n):
            x[i] = np.nan
        info[I_OBJ] = np.nan
        info[I_VIOL] = np.nan
        return 3
    for i in range(n):  # the bounds are hard: remove rounding errors of an active bound
        if x[i] < lb[i]:
            x[i] = lb[i]
        elif x[i] > ub[i]:
            x[i] = ub[i]
    info[I_OBJ] = _objective(H, g, x)
    info[I_VIOL] = _violation(lb, ub, C, d, x)
    return status
