"""The whole-arm tick's QP: our numba solver (pipeline.controller.qp) against library solvers. Not a test;
run by hand:

    .venv/bin/python benchmarks/qp_solvers.py [--quick] [-n 10000]

Problems: the QPs that :func:`pipeline.controller.wholearm.wholearm_qdot` builds on random LWR states with a
box (random pose, twist) next to the arm and the table (7 joint velocities, 14 bounds, up to 14
barrier rows), captured with :func:`pipeline.controller.wholearm.last_qp`. Per solver: the median wall time
of one call from Python (``perf_counter_ns`` around the call: what a Python control loop pays), the
solver's own reported solve time where it has one, and for ours the mean time per solve inside a
compiled loop (what a numba tick pays: a library cannot be called from inside the numba tick).
Libraries (whatever is installed): daqp (dual active set, C), proxsuite ProxQP dense, OSQP (ADMM,
updated in place, warm started), Clarabel (interior point), and qpsolvers' ``solve_qp`` wrapper
around daqp. Accuracy: the largest objective difference to daqp (relative) and the largest
constraint violation.

The whole control tick with whole-arm protection beside the EE-only tick: ``pipeline bench control``.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
from numba import njit

from pipeline.avoidance.layout import obstacle_row, pack_row
from pipeline.controller.qp import INFO_LEN, qp_solve, qp_workspace
from pipeline.controller.wholearm import (
    WI_LEN,
    WI_ROWS,
    WholeArmParams,
    arm_spheres,
    last_qp,
    pack_wholearm,
    point_jacobian,
    sphere_centres,
    wholearm_qdot,
    wholearm_workspace,
)
from pipeline.sim.robot import lwr4_mjcf

QDMAX = np.radians([110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0])
JOINTS = tuple(f"joint{i}" for i in range(1, 8))


def _rot(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def tick_problems(N: int, seed: int = 0) -> list[tuple[np.ndarray, ...]]:
    """N QPs of the whole-arm tick on random LWR states (box near a random link, table)."""
    m = mujoco.MjModel.from_xml_string(lwr4_mjcf())
    d = mujoco.MjData(m)
    A = arm_spheres(m, JOINTS)
    P = pack_wholearm(
        WholeArmParams(qdot_max=tuple(QDMAX), q_min=tuple(m.jnt_range[:, 0]), q_max=tuple(m.jnt_range[:, 1]))
    )
    ws, iws = wholearm_workspace(A, 2)
    rng = np.random.default_rng(seed)
    ROW = obstacle_row(3)
    table = pack_row((0.0, 0.0, 0.0), np.eye(3), (3.9, 3.9, 0.013), (6.0, 6.0, 4.0), 2.0, 30.0, False)
    S = len(A.spheres)
    X = np.zeros((S, 3))
    J = np.zeros((3, 7))
    qd = np.zeros(7)
    info = np.zeros(WI_LEN)
    lg = np.zeros((2, 7))
    out = []
    while len(out) < N:
        d.qpos[:] = rng.uniform(m.jnt_range[:, 0], m.jnt_range[:, 1]) * 0.8
        mujoco.mj_kinematics(m, d)
        sphere_centres(d.xpos, d.xmat, A.spheres, X)
        point_jacobian(d.xanchor, d.xaxis, A.joints, 7, d.site_xpos[0].copy(), J)
        centre = X[rng.integers(S)] + rng.normal(size=3) * 0.25
        box = pack_row(centre, _rot(rng), rng.uniform(0.1, 0.35, 3), (2.0, 2.0, 2.0), 2.0, 30.0, False)
        box[ROW.slice("v")] = rng.normal(size=3) * 0.8
        w = rng.normal(size=3) * 1.5
        box[ROW.slice("W")] = [0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0]
        rows = np.array([box, table])
        xd = rng.normal(size=3) * 0.3
        qpost = rng.normal(size=7) * 0.2
        wholearm_qdot(
            d.qpos, qpost, xd, J, d.xanchor, d.xaxis, A.joints, d.xpos, d.xmat, A.spheres, A.links,
            rows, P, qd, info, lg, ws, iws,
        )  # fmt: skip
        out.append(last_qp(ws, S, 2, 7, int(info[WI_ROWS])))
    return out


@njit(cache=True)
def _loop(Hs, gs, lbs, ubs, Cs, ds, ms, X, status):  # type: ignore[no-untyped-def]
    n = Hs.shape[1]
    ws, iws = np.zeros(600), np.zeros(200, dtype=np.int64)
    lam = np.zeros(2 * n + Cs.shape[1])
    info = np.zeros(INFO_LEN)
    for k in range(Hs.shape[0]):
        m = ms[k]
        status[k] = qp_solve(
            Hs[k],
            gs[k],
            lbs[k],
            ubs[k],
            Cs[k, :m],
            ds[k, :m],
            X[k],
            lam[: 2 * n + m],
            info,
            ws,
            iws,
            1e6,
            1e-11,
            0,
        )


def _feasible(probs: list[tuple[np.ndarray, ...]]) -> list[bool]:
    """Feasibility of each QP by an LP (scipy HiGHS), independent of the solvers timed."""
    from scipy.optimize import linprog

    out = []
    for _H, g, lb, ub, C, d in probs:
        n = len(g)
        if len(d) == 0:
            out.append(bool(np.all(lb <= ub)))
            continue
        r = linprog(np.zeros(n), A_ub=-C, b_ub=-d, bounds=list(zip(lb, ub, strict=True)), method="highs")
        out.append(r.status == 0)
    return out


def _median_us(ns: list[int]) -> float:
    return float(np.median(ns)) / 1000.0


def bench_ours(probs: list[tuple[np.ndarray, ...]]) -> dict[str, float]:
    N = len(probs)
    n = probs[0][0].shape[0]
    mmax = max(1, max(len(p[5]) for p in probs))
    Hs, gs, lbs, ubs = (np.array([p[i] for p in probs]) for i in range(4))
    Cs = np.zeros((N, mmax, n))
    ds = np.zeros((N, mmax))
    ms = np.array([len(p[5]) for p in probs], dtype=np.int64)
    for k, p in enumerate(probs):
        Cs[k, : ms[k]] = p[4]
        ds[k, : ms[k]] = p[5]
    X = np.zeros((N, n))
    st = np.zeros(N, dtype=np.int64)
    _loop(Hs[:2], gs[:2], lbs[:2], ubs[:2], Cs[:2], ds[:2], ms[:2], X[:2], st[:2])
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        _loop(Hs, gs, lbs, ubs, Cs, ds, ms, X, st)
        best = min(best, time.perf_counter() - t0)
    # one call at a time from Python
    ws, iws = qp_workspace(n, mmax)
    lam = np.zeros(2 * n + mmax)
    info = np.zeros(INFO_LEN)
    x = np.zeros(n)
    ns = []
    for p in probs:
        H, g, lb, ub, C, d = p
        t0 = time.perf_counter_ns()
        qp_solve(H, g, lb, ub, C, d, x, lam[: 2 * n + len(d)], info, ws, iws, 1e6, 1e-11, 0)
        ns.append(time.perf_counter_ns() - t0)
    return {
        "compiled_mean_us": best / N * 1e6,
        "python_call_median_us": _median_us(ns),
        "solved": float(np.mean(st == 0)),
        "infeasible": float(np.mean(st == 1)),
        "X": X,  # type: ignore[dict-item]
    }


def _timed(probs, solve, unit):  # type: ignore[no-untyped-def]
    """The figures of a library solver: ``solve(H, g, lb, ub, C, d)`` returns the wall time of its
    call [ns], the solution and the solver's own time (``unit``: that time's unit in µs)."""
    ns, X, internal = zip(*(solve(*p) for p in probs), strict=True)
    return {
        "python_call_median_us": _median_us(list(ns)),
        "internal_median_us": float(np.median(internal)) * unit,
        "X": np.array(X),
    }


def bench_daqp(probs):  # type: ignore[no-untyped-def]
    import daqp

    def solve(H, g, lb, ub, C, d):  # type: ignore[no-untyped-def]
        n, m = len(g), len(d)
        bu = np.concatenate([ub, np.full(m, 1e30)])
        bl = np.concatenate([lb, d])
        sense = np.zeros(n + m, dtype=np.intc)
        A = C if m else np.zeros((0, n))
        t0 = time.perf_counter_ns()
        x, _, flag, info = daqp.solve(H, g, A, bu, bl, sense)
        dt = time.perf_counter_ns() - t0
        return dt, (x if flag == 1 else np.full(n, np.nan)), info["solve_time"] + info["setup_time"]

    return _timed(probs, solve, 1e6)


def bench_proxqp(probs):  # type: ignore[no-untyped-def]
    import proxsuite

    def solve(H, g, lb, ub, C, d):  # type: ignore[no-untyped-def]
        n, m = len(g), len(d)
        t0 = time.perf_counter_ns()
        qp = proxsuite.proxqp.dense.QP(n, 0, m, True)
        qp.settings.eps_abs = 1e-9
        qp.settings.max_iter = 1000  # (infeasible problems are not benchmarked; a guard)
        qp.settings.compute_timings = True
        qp.init(H, g, None, None, C if m else None, d if m else None, np.full(m, 1e30) if m else None, lb, ub)
        qp.solve()
        dt = time.perf_counter_ns() - t0
        return dt, np.array(qp.results.x), qp.results.info.run_time  # µs

    return _timed(probs, solve, 1.0)


def bench_osqp(probs):  # type: ignore[no-untyped-def]
    import osqp
    from scipy import sparse

    n = len(probs[0][1])
    mmax = max(len(p[5]) for p in probs)
    # one solver, fixed dense sparsity (bounds + mmax rows), values updated per problem as a tick would
    P0 = sparse.csc_matrix(np.triu(np.ones((n, n))))
    A0 = sparse.csc_matrix(np.ones((n + mmax, n)))  # dense pattern: the identity's zeros are stored too
    solver = osqp.OSQP()
    solver.setup(
        P0,
        np.zeros(n),
        A0,
        -np.ones(n + mmax),
        np.ones(n + mmax),
        verbose=False,
        eps_abs=1e-7,
        eps_rel=1e-7,
        polishing=False,
    )

    def solve(H, g, lb, ub, C, d):  # type: ignore[no-untyped-def]
        m = len(d)
        Cf = np.zeros((mmax, n))
        Cf[:m] = C
        lo = np.concatenate([lb, d, np.full(mmax - m, -1e30)])
        hi = np.concatenate([ub, np.full(mmax, 1e30)])
        Px = np.concatenate([H[: j + 1, j] for j in range(n)])  # csc upper triangle, column by column
        Ax = np.vstack([np.eye(n), Cf]).T.reshape(-1)  # csc of the dense pattern: column major
        t0 = time.perf_counter_ns()
        solver.update(q=g, l=lo, u=hi, Px=Px, Ax=Ax)
        r = solver.solve()
        return time.perf_counter_ns() - t0, r.x, r.info.run_time

    return _timed(probs, solve, 1e6)


def bench_clarabel(probs):  # type: ignore[no-untyped-def]
    import clarabel
    from scipy import sparse

    s = clarabel.DefaultSettings()
    s.verbose = False

    def solve(H, g, lb, ub, C, d):  # type: ignore[no-untyped-def]
        n = len(g)
        A = sparse.csc_matrix(np.vstack([np.eye(n), -np.eye(n), -C]))
        b = np.concatenate([ub, -lb, -d])
        t0 = time.perf_counter_ns()
        sol = clarabel.DefaultSolver(
            sparse.csc_matrix(np.triu(H)), g, A, b, [clarabel.NonnegativeConeT(len(b))], s
        ).solve()
        return time.perf_counter_ns() - t0, np.array(sol.x), sol.solve_time

    return _timed(probs, solve, 1e6)


def bench_qpsolvers(probs):  # type: ignore[no-untyped-def]
    from qpsolvers import solve_qp

    ns, X = [], []
    for H, g, lb, ub, C, d in probs:
        t0 = time.perf_counter_ns()
        x = solve_qp(H, g, -C if len(d) else None, -d if len(d) else None, lb=lb, ub=ub, solver="daqp")
        ns.append(time.perf_counter_ns() - t0)
        X.append(x if x is not None else np.full(len(g), np.nan))
    return {"python_call_median_us": _median_us(ns), "X": np.array(X)}


def accuracy(probs, X, Xref):  # type: ignore[no-untyped-def]
    """Largest relative objective difference to the reference and largest constraint violation."""
    df, viol = 0.0, 0.0
    for (H, g, lb, ub, C, d), x, xr in zip(probs, X, Xref, strict=True):
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(xr))):
            continue
        f, fr = 0.5 * x @ H @ x + g @ x, 0.5 * xr @ H @ xr + g @ xr
        df = max(df, abs(f - fr) / max(1.0, abs(fr)))
        viol = max(viol, float(np.max(lb - x, initial=0)), float(np.max(x - ub, initial=0)))
        if len(d):
            viol = max(viol, float(np.max(d - C @ x, initial=0)))
    return df, viol


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1000 problems / 2000 ticks")
    ap.add_argument("-n", type=int, default=10000, help="number of QPs (default 10000)")
    args = ap.parse_args()
    N = 1000 if args.quick else args.n
    allp = tick_problems(int(N * 1.7) + 10)
    feas = _feasible(allp)
    probs = [p for p, f in zip(allp, feas, strict=True) if f][:N]
    infeas = [p for p, f in zip(allp, feas, strict=True) if not f]
    rows = np.array([len(p[5]) for p in probs])
    print(
        f"{len(probs)} feasible tick QPs: 7 variables, 14 bounds, barrier rows median {np.median(rows):.0f} "
        f"(max {rows.max()}); {len(infeas)} of {len(allp)} sampled were infeasible (timed separately, ours only)"
    )
    ours = bench_ours(probs)
    results = {"ours (numba GI)": ours}
    for name, fn in (
        ("daqp", bench_daqp),
        ("proxqp dense", bench_proxqp),
        ("osqp", bench_osqp),
        ("clarabel", bench_clarabel),
        ("qpsolvers(daqp)", bench_qpsolvers),
    ):
        try:
            results[name] = fn(probs)
        except ImportError as e:
            print(f"  {name}: not installed ({e})")
    ref = results.get("daqp", ours)["X"]
    print(
        f"{'solver':<18} {'python call':>12} {'own solve':>10} {'in numba':>9}  {'max rel dF':>10} {'max viol':>9}"
    )
    for name, r in results.items():
        df, viol = accuracy(probs, r["X"], ref)
        own = f"{r['internal_median_us']:.2f}" if "internal_median_us" in r else "-"
        comp = f"{r['compiled_mean_us']:.2f}" if "compiled_mean_us" in r else "-"
        print(
            f"{name:<18} {r['python_call_median_us']:>10.2f}µs {own:>10} {comp:>9}  {df:>10.1e} {viol:>9.1e}"
        )
    assert ours["solved"] == 1.0
    if infeas:
        oi = bench_ours(infeas)
        print(
            f"  ours on the {len(infeas)} infeasible QPs (detected, then the relaxation solved): "
            f"{oi['python_call_median_us']:.2f} µs per Python call, {oi['compiled_mean_us']:.2f} µs compiled; "
            f"{oi['infeasible']:.0%} reported infeasible"
        )
    print("the whole control tick with and without whole-arm protection: `pipeline bench control`")


if __name__ == "__main__":
    main()
