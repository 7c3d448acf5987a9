"""The numba QP solver (pipeline.controller.qp) against a library solver on random problems."""

from __future__ import annotations

import numpy as np
import pytest
from _qp_util import reference_qp
from numba import njit
from scipy.optimize import linprog

from pipeline.controller.qp import (
    I_ITER,
    I_OBJ,
    I_SLACK,
    I_VIOL,
    INFEASIBLE,
    INFO_LEN,
    INVALID,
    SOLVED,
    qp_solve,
    qp_workspace,
)


def _random_problem(rng, kind):
    n = int(rng.integers(2, 11))
    m = int(rng.integers(0, 41))
    if kind == "tick":  # the whole-arm tick: rank-3 task + small posture weight, 7 joints
        n = 7
        Jt = rng.normal(size=(3, n)) * 0.4
        H = Jt.T @ Jt + 0.0025 * np.eye(n)
        g = -Jt.T @ rng.normal(size=3) * 0.3 - 0.0025 * rng.normal(size=n)
    else:
        A = rng.normal(size=(n, n))
        H = A @ A.T + 10.0 ** rng.uniform(-3, 1) * np.eye(n)
        g = rng.normal(size=n) * 10.0 ** rng.uniform(-1, 1)
    x0 = rng.normal(size=n)  # a feasible point
    lb = x0 - rng.uniform(0.0, 2.0, n)
    ub = x0 + rng.uniform(0.0, 2.0, n)
    lb[rng.random(n) < 0.2] = -np.inf
    ub[rng.random(n) < 0.2] = np.inf
    C = rng.normal(size=(m, n))
    d = C @ x0 - rng.exponential(0.3, m) * (rng.random(m) < 0.8)  # some rows active at x0
    if m >= 2 and rng.random() < 0.3:  # degenerate: a duplicated row
        C[1] = C[0]
        d[1] = d[0]
    return H, g, lb, ub, C, d


def _solve(H, g, lb, ub, C, d, relax_weight=1e6):
    n, m = len(g), len(d)
    ws, iws = qp_workspace(n, m)
    x = np.zeros(n)
    lam = np.zeros(2 * n + m)
    info = np.zeros(INFO_LEN)
    st = qp_solve(H, g, lb, ub, C.reshape(m, n), d, x, lam, info, ws, iws, relax_weight, 1e-11, 0)
    return st, x, lam, info


def _kkt(H, g, lb, ub, C, d, x, lam):
    """Stationarity, dual feasibility and complementarity residuals (scaled)."""
    n = len(g)
    lam_lb, lam_ub, lam_c = lam[:n], lam[n : 2 * n], lam[2 * n :]
    stat = H @ x + g - lam_lb + lam_ub - C.T @ lam_c
    scale = 1.0 + np.abs(g).max() + np.abs(H @ x).max()
    s_lb = np.where(np.isfinite(lb), x - lb, 0.0)
    s_ub = np.where(np.isfinite(ub), ub - x, 0.0)
    s_c = C @ x - d
    comp = max(
        np.abs(lam_lb * s_lb).max(initial=0),
        np.abs(lam_ub * s_ub).max(initial=0),
        np.abs(lam_c * s_c).max(initial=0),
    )
    return np.abs(stat).max() / scale, lam.min(initial=0.0), comp / scale


@pytest.mark.parametrize("kind", ["tick", "general"])
def test_qp_matches_library_on_random_feasible_problems(kind):
    rng = np.random.default_rng(12 if kind == "tick" else 13)
    for trial in range(300):
        H, g, lb, ub, C, d = _random_problem(rng, kind)
        st, x, lam, info = _solve(H, g, lb, ub, C, d)
        assert st == SOLVED, (trial, st)
        xr = reference_qp(H, g, lb, ub, C, d)
        f = 0.5 * x @ H @ x + g @ x
        fr = 0.5 * xr @ H @ xr + g @ xr
        assert abs(f - fr) <= 1e-6 * max(1.0, abs(fr)), (trial, f, fr)
        assert info[I_OBJ] == pytest.approx(f, rel=1e-12, abs=1e-12)
        # constraints within 1e-8
        assert np.all(x >= lb - 1e-8) and np.all(x <= ub + 1e-8), trial
        assert np.all(C @ x >= d - 1e-8), (trial, (C @ x - d).min())
        assert info[I_VIOL] <= 1e-8
        stat, lam_min, comp = _kkt(H, g, lb, ub, C, d, x, lam)
        assert stat < 1e-9 and lam_min >= 0.0 and comp < 1e-8, (trial, stat, lam_min, comp)
        # strictly convex: the minimiser is unique
        assert np.abs(x - xr).max() <= 1e-5 * (1.0 + np.abs(xr).max()), trial


def test_qp_unconstrained_and_bounds_only():
    rng = np.random.default_rng(3)
    for _ in range(50):
        n = int(rng.integers(1, 11))
        A = rng.normal(size=(n, n))
        H = A @ A.T + np.eye(n)
        g = rng.normal(size=n)
        inf = np.full(n, np.inf)
        st, x, lam, info = _solve(H, g, -inf, inf, np.zeros((0, n)), np.zeros(0))
        assert st == SOLVED and info[I_ITER] == 0
        np.testing.assert_allclose(x, np.linalg.solve(H, -g), rtol=1e-10, atol=1e-12)
        # diagonal H with box bounds: the solution is the clipped unconstrained minimum
        Hd = np.diag(rng.uniform(0.5, 2.0, n))
        lb, ub = -rng.uniform(0, 1, n), rng.uniform(0, 1, n)
        st, x, lam, info = _solve(Hd, g, lb, ub, np.zeros((0, n)), np.zeros(0))
        assert st == SOLVED
        np.testing.assert_allclose(x, np.clip(-g / np.diag(Hd), lb, ub), atol=1e-12)


def test_qp_equal_bounds_fix_the_variable():
    H = np.eye(3)
    g = np.array([1.0, -2.0, 0.5])
    lb = np.array([-1.0, 0.3, -1.0])
    ub = np.array([1.0, 0.3, 1.0])
    st, x, _, _ = _solve(H, g, lb, ub, np.zeros((0, 3)), np.zeros(0))
    assert st == SOLVED
    np.testing.assert_allclose(x, [-1.0, 0.3, -0.5], atol=1e-12)


def test_qp_infeasible_gives_the_smallest_common_violation():
    """Contradicting rows: status INFEASIBLE, bounds hold, and the slack t is the smallest t with
    C x + t ≥ d inside the bounds (an LP solved independently)."""
    rng = np.random.default_rng(5)
    for trial in range(100):
        n = int(rng.integers(2, 9))
        A = rng.normal(size=(n, n))
        H = A @ A.T + 0.1 * np.eye(n)
        g = rng.normal(size=n)
        lb, ub = -np.ones(n), np.ones(n)
        a = rng.normal(size=n)
        m_extra = int(rng.integers(0, 10))
        C = np.vstack([a, -a, rng.normal(size=(m_extra, n))])
        gap = rng.uniform(0.1, 1.0)
        d = np.concatenate(
            [[gap / 2, gap / 2], rng.normal(size=m_extra) - 3.0]
        )  # a x ≥ gap/2 and a x ≤ −gap/2
        st, x, lam, info = _solve(H, g, lb, ub, C, d)
        assert st == INFEASIBLE, trial
        assert np.all(x >= lb - 1e-9) and np.all(x <= ub + 1e-9)
        t = info[I_SLACK]
        # LP: min t  s.t.  C x + t ≥ d,  lb ≤ x ≤ ub,  t ≥ 0
        lp = linprog(
            np.r_[np.zeros(n), 1.0],
            A_ub=-np.hstack([C, np.ones((len(d), 1))]),
            b_ub=-d,
            bounds=[*zip(lb, ub, strict=True), (0, None)],
        )
        assert lp.status == 0
        assert t == pytest.approx(lp.fun, rel=1e-4, abs=1e-6), (trial, t, lp.fun)
        assert np.all(C @ x + t >= d - 1e-8)
        assert info[I_VIOL] == pytest.approx(t, rel=1e-6, abs=1e-9)
    # without the relaxation: reported infeasible, no solution promised
    st, *_ = _solve(H, g, lb, ub, C, d, relax_weight=0.0)
    assert st == INFEASIBLE


def test_qp_invalid_input():
    H = np.array([[1.0, 2.0], [2.0, 1.0]])  # indefinite
    st, x, _, _ = _solve(H, np.zeros(2), -np.ones(2), np.ones(2), np.zeros((0, 2)), np.zeros(0))
    assert st == INVALID and np.all(np.isnan(x))
    st, x, _, _ = _solve(np.eye(2), np.zeros(2), np.ones(2), -np.ones(2), np.zeros((0, 2)), np.zeros(0))
    assert st == INVALID
    st, x, _, _ = _solve(
        np.eye(2), np.array([np.nan, 0.0]), -np.ones(2), np.ones(2), np.zeros((0, 2)), np.zeros(0)
    )
    assert st == INVALID
    # a workspace too small is refused, not overrun
    ws, iws = qp_workspace(2, 0)
    x, lam, info = np.zeros(3), np.zeros(6 + 1), np.zeros(INFO_LEN)
    C = np.ones((1, 3))
    assert (
        qp_solve(
            np.eye(3),
            np.zeros(3),
            -np.ones(3),
            np.ones(3),
            C,
            np.zeros(1),
            x,
            lam,
            info,
            ws,
            iws,
            1e6,
            1e-11,
            0,
        )
        == INVALID
    )


@njit
def _solve_many(H, g, lb, ub, C, d, X, ws, iws, lam, info):
    for k in range(X.shape[0]):
        qp_solve(H[k], g[k], lb[k], ub[k], C[k], d[k], X[k], lam, info, ws, iws, 1e6, 1e-11, 0)


def test_qp_is_allocation_free_in_a_compiled_loop():
    """Calling the solver from compiled code allocates nothing per call (numba's NRT counters)."""
    from numba.core.runtime import _nrt_python, rtsys

    rng = np.random.default_rng(9)
    N, n, m = 50, 7, 14
    probs = [_random_problem(rng, "tick") for _ in range(N)]
    H, g, lb, ub = (np.array([p[i] for p in probs]) for i in range(4))
    Cs = np.zeros((N, m, n))
    ds = np.zeros((N, m))
    for k, p in enumerate(probs):
        mk = min(m, len(p[5]))
        Cs[k, :mk] = p[4][:mk]
        ds[k, :mk] = p[5][:mk]
        ds[k, mk:] = -1.0  # 0 ≥ −1: inactive padding rows
    ws, iws = qp_workspace(n, m)
    X = np.zeros((N, n))
    lam = np.zeros(2 * n + m)
    info = np.zeros(INFO_LEN)
    _solve_many(H, g, lb, ub, Cs, ds, X, ws, iws, lam, info)  # compile
    was_on = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    counts = []
    try:
        for k in (1, N):  # the call itself boxes its arguments: count the difference of 1 and N solves
            before = rtsys.get_allocation_stats().alloc
            _solve_many(H[:k], g[:k], lb[:k], ub[:k], Cs[:k], ds[:k], X[:k], ws, iws, lam, info)
            counts.append(rtsys.get_allocation_stats().alloc - before)
    finally:
        if not was_on:
            _nrt_python.memsys_disable_stats()
    assert counts[0] == counts[1], counts
    for k in range(N):
        assert np.all(Cs[k] @ X[k] >= ds[k] - 1e-8)
