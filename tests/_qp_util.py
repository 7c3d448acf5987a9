"""A library QP solver as the reference of the tests of pipeline.controller.qp / wholearm."""

from __future__ import annotations

import numpy as np


def reference_qp(H, g, lb, ub, C, d):
    """Minimiser from a library solver: daqp (tight tolerances) when installed, else Clarabel."""
    n, m = len(g), len(d)
    try:
        import daqp
    except ImportError:  # pragma: no cover - daqp is a dev dependency
        daqp = None
    if daqp is not None:
        big = 1e30
        bu = np.concatenate([np.where(np.isfinite(ub), ub, big), np.full(m, big)])
        bl = np.concatenate([np.where(np.isfinite(lb), lb, -big), d])
        x, f, flag, _ = daqp.solve(
            H, g, C if m else np.zeros((0, n)), bu, bl, np.zeros(n + m, dtype=np.intc), primal_tol=1e-12
        )
        assert flag == 1, flag
        return np.asarray(x)
    import clarabel
    from scipy import sparse

    rows, rhs = [], []
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1.0
        if np.isfinite(ub[i]):
            rows.append(e)
            rhs.append(ub[i])
        if np.isfinite(lb[i]):
            rows.append(-e)
            rhs.append(-lb[i])
    for k in range(m):
        rows.append(-C[k])
        rhs.append(-d[k])
    A = sparse.csc_matrix(np.array(rows).reshape(-1, n))
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-12
    sol = clarabel.DefaultSolver(
        sparse.csc_matrix(np.triu(H)), g, A, np.array(rhs), [clarabel.NonnegativeConeT(len(rhs))], s
    ).solve()
    return np.asarray(sol.x)
