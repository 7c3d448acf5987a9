"""Fit a SEDS model to a demos artifact: checks, gating, P, SDP, refinement, certificate, rollouts.

Steps (the method: docs/architecture.md; the fit: docs/seds.md):

1. check the demos (dimension >= 2, shared attractor within tolerance, enough samples);
2. decimate every demo by one integer stride to at most ``max_points`` samples and shift
   the attractor to the origin;
3. Lyapunov matrix ``P`` by P-QLF (or ``I``);
4. gating by EM (K fixed or BIC), see :mod:`pipeline.seds.gating`;
5. the ``A_k`` by the SDP of :mod:`pipeline.seds.dynamics`, ``b_k = -A_k x*``;
6. joint refinement that keeps the certificate (:mod:`pipeline.seds.refine`);
7. certificate check and a rollout from every demo start, which must converge.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from pipeline.errors import DataError, FitError
from pipeline.ingest.demos import Demos
from pipeline.seds.config import SedsConfig
from pipeline.seds.gating import max_components, params_per_component
from pipeline.seds.model import SedsModel

ProgressFn = Callable[[int, int, str], None]


@dataclass(frozen=True)
class FitReport:
    """What the fit did: K, BIC table, timings [s], costs, rollout end distances [units]."""

    K: int
    n_samples: int
    stride: int
    bic: dict[int, float]
    timings: dict[str, float]
    refine_cost: tuple[float, float] | None
    rollout_end: list[float]
    extent: float
    extra: dict[str, Any] = field(default_factory=dict)


def check_demos(demos: Demos, cfg: SedsConfig, where: str = "demos") -> float:
    """Validate ``demos`` for fitting; return the data extent (bounding-box diagonal) [units]."""
    d = demos.dim
    if d < 2:
        raise DataError(f"{where}: SEDS needs positions of dimension d >= 2, got d = {d}")
    if demos.x.shape[0] == 0:
        raise DataError(f"{where}: no samples")
    counts = demos.counts()
    if any(c < 2 for c in counts):
        i = next(i for i, c in enumerate(counts) if c < 2)
        raise DataError(f"{where}: demo {i + 1} has {counts[i]} sample(s); every demo needs at least 2")
    extent = float(np.linalg.norm(demos.x.max(axis=0) - demos.x.min(axis=0)))
    if extent <= 0:
        raise DataError(f"{where}: all positions are identical; nothing to fit")
    tol = cfg.check.attractor_tol * extent
    for i, (_, x, _) in enumerate(demos.split()):
        gap = float(np.linalg.norm(x[-1] - demos.attractor))
        if gap > tol:
            raise DataError(
                f"{where}: the demos do not share an attractor: demo {i + 1} ends {gap:.4g} {demos.units} "
                f"from the attractor {np.round(demos.attractor, 6).tolist()} "
                f"(tolerance {tol:.4g} {demos.units} = check.attractor_tol x data extent)"
            )
    if not np.any(np.abs(demos.xdot) > 0):
        raise DataError(f"{where}: all velocities are zero; nothing to fit")
    return extent


def decimate(demos: Demos, max_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Every ``stride``-th sample of each demo (from its first), ``stride`` the smallest integer
    with at most ``max_points`` samples in all; returns ``x`` (n, d), ``xdot`` (n, d), ``demo`` (n,), stride."""
    n = demos.x.shape[0]
    stride = max(1, math.ceil(n / max_points))
    keep = np.zeros(n, dtype=bool)
    for i in range(demos.n_demos):
        idx = np.flatnonzero(demos.demo == i)
        keep[idx[::stride]] = True
    return demos.x[keep], demos.xdot[keep], demos.demo[keep], stride


def fit_seds(
    demos: Demos,
    cfg: SedsConfig | None = None,
    where: str = "demos",
    progress: ProgressFn | None = None,
) -> tuple[SedsModel, FitReport]:
    """Fit a certified SEDS model to ``demos``; raises DataError/FitError on failure.

    BLAS runs single-threaded here: the problems are small, and multi-threaded BLAS on a
    loaded machine is 10-20 times slower (spinning threads).
    """
    with threadpool_limits(1):
        return _fit_seds(demos, cfg, where, progress)


def _check_sample_count(n: int, d: int, stride: int, cfg: SedsConfig, where: str) -> None:
    """Refuse a fixed K (or k_min) that ``n`` samples in ``d`` dimensions cannot support."""
    k_need = cfg.gating.n_components or cfg.gating.k_min
    if max_components(n, d) < k_need:
        raise FitError(
            f"{where}: {n} samples (after decimation by {stride}) are too few for K={k_need} "
            f"components in {d}D: need at least {k_need * params_per_component(d)} (one per free parameter)"
        )


def _fit_seds(
    demos: Demos,
    cfg: SedsConfig | None,
    where: str,
    progress: ProgressFn | None,
) -> tuple[SedsModel, FitReport]:
    cfg = cfg or SedsConfig()
    timings: dict[str, float] = {}
    steps = 5
    tick = time.perf_counter()

    def step(i: int, label: str) -> None:
        nonlocal tick
        now = time.perf_counter()
        timings[label] = now - tick
        tick = now
        if progress is not None:
            progress(i, steps, label)

    extent = check_demos(demos, cfg, where)
    x, v, _, stride = decimate(demos, cfg.max_points)
    d = demos.dim
    xstar = np.asarray(demos.attractor, float)
    X = x - xstar
    _check_sample_count(X.shape[0], d, stride, cfg, where)
    # cvxpy, scikit-learn and numba load slowly: only once the input is known to be good.
    from pipeline.seds.dynamics import learn_lyapunov
    from pipeline.seds.gating import fit_gating
    from pipeline.seds.refine import Mixture, OffDemoTerms, refine

    if cfg.gating.max_iter > 0:
        import sklearn.mixture  # noqa: F401  (timed here, not inside the gating step)
    warm_up(d)  # one-off loading costs (numba's cached kernel, cvxpy's first problem) timed here too
    now = time.perf_counter()
    timings["imports"] = now - tick
    tick = now
    cpu0 = time.process_time()
    dyn = cfg.dynamics
    P = learn_lyapunov(X, v, dyn.pqlf_weight, dyn.p_min_eig) if dyn.lyapunov == "learned" else np.eye(d)
    step(1, "lyapunov")
    try:
        gate = fit_gating(X, v, cfg.gating)
    except FitError as e:
        raise FitError(f"{where}: {e}") from None
    step(2, "gating")
    T_max = max(float(t[-1] - t[0]) for t, _, _ in demos.split())
    min_rate = dyn.min_rate / T_max if np.isfinite(T_max) and T_max > 0 else 0.0
    ref = offdemo_setup(demos, X, v, extent, P, gate, cfg, min_rate)
    priors, means, covs, bg, off = ref.priors, ref.means, ref.covariances, ref.background, ref.points
    # the rate holds for the components that act at the attractor (the final approach)
    from pipeline.seds.gating import responsibilities

    at_goal = responsibilities(np.zeros((1, d)), priors, means, covs)[0] >= 0.01
    rates = np.where(at_goal, min_rate, 0.0)
    try:
        A = solve_dynamics(X, v, priors, means, covs, P, ref, dyn, rates)
    except FitError as e:
        raise FitError(f"{where}: {e}") from None
    step(3, "sdp")
    rc = cfg.refine
    refine_cost = None
    if rc.max_iter > 0:
        r = refine(
            X,
            v,
            Mixture(priors, means, covs, A, P),
            dyn.eps,
            max_iter=rc.max_iter,
            cosine_weight=rc.cosine_weight,
            prior_weight=rc.prior_weight,
            refine_P=rc.refine_P and dyn.lyapunov == "learned",
            p_min_eig=dyn.p_min_eig,
            offdemo=None
            if off is None
            else OffDemoTerms(off[0], off[1], cfg.offdemo.weight, ref.bounds, cfg.offdemo.hinge_weight),
            frozen_component=bg,
            min_rate=rates,
        )
        priors, means, covs, A, P = r.mixture
        refine_cost = (r.cost_before, r.cost_after)
    step(4, "refine")
    b = -np.einsum("kij,j->ki", A, xstar)
    try:
        starts = np.stack([x[0] for _, x, _ in demos.split()])
        model = SedsModel(priors, means + xstar, covs, A, b, xstar, P, demos.units, demo_starts=starts)
    except DataError as e:
        raise FitError(f"{where}: fitted parameters are invalid ({e})") from None
    model.check_certificate(where)
    ends = check_convergence(model, demos, extent, cfg, where)
    step(5, "check")
    report = FitReport(
        model.n_components,
        int(X.shape[0]),
        stride,
        gate.bic,
        timings,
        refine_cost,
        ends,
        extent,
        {
            "background_component": bg,
            "reference_rate": ref.rate,
            "max_demo_speed": ref.vmax,
            "offdemo_points": 0 if off is None else len(off[0]),
            "min_rate": min_rate,
            "rate_components": np.flatnonzero(at_goal).tolist(),
            "cpu_s": time.process_time() - cpu0,
        },
    )
    return model, report


def check_convergence(
    model: SedsModel, demos: Demos, extent: float, cfg: SedsConfig, where: str
) -> list[float]:
    """Roll out from every demo start; each must come within ``converge_tol x extent`` of ``x*``.

    Forward Euler with ``dt = min(T / 200, 0.2 / max |eig A_k|)`` (``T``: longest demo) for at
    most ``check.horizon x T``; stops early once every rollout is within the tolerance.
    Returns the final distances [units].
    """
    starts = np.stack([x[0] for _, x, _ in demos.split()])
    duration = max(float(t[-1] - t[0]) for t, _, _ in demos.split())
    if not np.isfinite(duration) or duration <= 0:
        duration = 1.0
    rho = float(max(np.max(np.abs(np.linalg.eigvals(model.A))), 1e-12))
    horizon = cfg.check.horizon * duration
    dt = min(duration / 200.0, 0.2 / rho)
    n = min(math.ceil(horizon / dt), 100_000)
    tol = cfg.check.converge_tol * extent
    x = starts.copy()
    ends = np.linalg.norm(x - model.attractor, axis=1)
    for i in range(n):
        x = x + dt * model.f(x)
        if i % 20 == 19 or i == n - 1:
            ends = np.linalg.norm(x - model.attractor, axis=1)
            if not np.all(np.isfinite(ends)) or np.all(ends <= tol):
                break
    if not np.all(np.isfinite(ends)) or np.any(ends > tol):
        j = int(np.nanargmax(np.where(np.isfinite(ends), ends, np.inf)))
        raise FitError(
            f"{where}: rollout from the start of demo {j + 1} ends {ends[j]:.4g} {model.units} from the "
            f"attractor after {horizon:.3g} s (tolerance {tol:.4g}); refusing to write the model"
        )
    return ends.tolist()


@dataclass(frozen=True)
class OffDemoSetup:
    """The off-demo parts of a fit (docs/seds.md, "Off the demonstrations"), shifted frame.

    ``priors``, ``means``, ``covariances``: the EM gating plus, when ``background`` is not None,
    the background component at that index; ``rate`` [1/s]: of the reference DS
    ``A_0 x = -rate x`` (the background's dynamics); ``points``: off-demo positions (M, d) and
    their target velocities (M, d), or None; ``bounds`` (M,) [units/s]: their speed bounds, or
    None; ``vmax`` [units/s]: the fastest (decimated) demo speed; ``weight``: of the targets.
    """

    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    background: int | None
    rate: float
    points: tuple[np.ndarray, np.ndarray] | None
    bounds: np.ndarray | None
    vmax: float
    weight: float

    @property
    def A0(self) -> np.ndarray:
        return -self.rate * np.eye(self.means.shape[1])


def offdemo_setup(
    demos: Demos,
    X: np.ndarray,
    v: np.ndarray,
    extent: float,
    P: np.ndarray,
    gate: Any,
    cfg: SedsConfig,
    min_rate: float = 0.0,
) -> OffDemoSetup:
    """Reference DS, background component, off-demo points, targets and speed bounds."""
    from pipeline.seds.safety import background_prior, offdemo_targets, radial_rate

    od, d = cfg.offdemo, X.shape[1]
    durations = [float(t[-1] - t[0]) for t, _, _ in demos.split()]
    T_med = float(np.median(durations))
    if not np.isfinite(T_med) or T_med <= 0:
        T_med = 1.0
    rate = radial_rate(X, v, P, cfg.dynamics.eps, T_med, min_rate, od.pace)
    A0 = -rate * np.eye(d)
    priors, means, covs = gate.priors, gate.means, gate.covariances
    bg = None
    if od.background > 0:
        # broad isotropic Gaussian around the data, flat over it; its dynamics stay A0
        s2 = max((od.background * extent) ** 2, 1.01 * float(np.linalg.eigvalsh(covs).max()))
        mu0, S0 = X.mean(axis=0), s2 * np.eye(d)
        pi0 = background_prior(X, extent, priors, means, covs, mu0, S0, od.background_reach, od.seed)
        bg = len(priors)
        priors = np.append(priors, pi0) / (1.0 + pi0)
        means = np.vstack([means, mu0])
        covs = np.concatenate([covs, S0[None]])
    vmax = float(np.max(np.linalg.norm(v, axis=1)))
    off = bounds = None
    if od.weight > 0 or od.speed_bound > 0:
        off = offdemo_targets(X, v, extent, A0, od.band, od.n_points, od.decay, od.seed)
        if od.speed_bound > 0:
            # the reference field itself satisfies every bound, so the SDP stays feasible
            bounds = np.maximum(od.speed_bound * vmax, 1.05 * rate * np.linalg.norm(off[0], axis=1))
    return OffDemoSetup(priors, means, covs, bg, rate, off, bounds, vmax, od.weight)


def solve_dynamics(
    X: np.ndarray,
    v: np.ndarray,
    priors: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    P: np.ndarray,
    ref: OffDemoSetup,
    dyn: Any,
    rates: np.ndarray | None = None,
) -> np.ndarray:
    """The ``A_k`` (K, d, d) by the SDP for a fixed gating and ``P`` (shifted frame).

    The background component (``ref.background``) keeps ``A_0``; the off-demo targets enter the
    least squares with weight ``offdemo.weight``; the speed bounds ``|f(p_j)| <= bound_j`` are
    hard second-order cones, added by an active set (the points that come within 80 % of their
    bound, re-solved until none exceeds it; at most 6 rounds).
    """
    from pipeline.seds.dynamics import SpeedBound, build_regressor, solve_A
    from pipeline.seds.gating import responsibilities

    K = len(priors)
    bg = ref.background
    keep = [k for k in range(K) if k != bg]
    H = responsibilities(X, priors, means, covs)
    Xr, Vr, Hr = X, v, H
    w = None
    sv = float(np.sqrt(np.mean(v**2))) or 1.0
    speed = None
    if ref.points is not None:
        Xo, Vo = ref.points
        Ho = responsibilities(Xo, priors, means, covs)
        if ref.weight > 0:
            n, m = X.shape[0], Xo.shape[0]
            w = np.concatenate([np.full(n, 1.0 / n), np.full(m, ref.weight / m)])
            Xr, Vr, Hr = np.vstack([X, Xo]), np.vstack([v, Vo]), np.vstack([H, Ho])
        if ref.bounds is not None:
            fixed = np.zeros_like(Xo) if bg is None else Ho[:, bg : bg + 1] * (Xo @ ref.A0.T)
            Phi = (Ho[:, keep, None] * Xo[:, None, :]).reshape(len(Xo), -1)
            speed = SpeedBound(Phi, fixed, ref.bounds)
    if bg is not None:
        Vr = Vr - Hr[:, bg : bg + 1] * (Xr @ ref.A0.T)  # the background's share is fixed
        Hr = Hr[:, keep]
    reg = build_regressor(Xr, Vr, Hr, w, sv)
    r = np.zeros(K) if rates is None else np.asarray(rates, float)
    A = solve_A(reg, P, dyn.eps, dyn.ridge, None, r[keep])
    if speed is not None:
        active = np.zeros(len(speed.bound), dtype=bool)
        # points where the free components have (almost) no weight are fixed and within their
        # bound; their near-empty cones would only upset the interior-point solver
        movable = np.abs(speed.Phi).max(axis=1) > 1e-3 * np.abs(speed.Phi).max()
        for _ in range(6):
            theta = np.transpose(A, (0, 2, 1)).reshape(-1, A.shape[1])
            ratio = np.linalg.norm(speed.Phi @ theta + speed.offset, axis=1) / speed.bound
            if ratio[movable].max(initial=0.0) <= 1.0 + 1e-6:
                break
            active |= (ratio > 0.8) & movable
            sub = SpeedBound(speed.Phi[active], speed.offset[active], speed.bound[active])
            A = solve_A(reg, P, dyn.eps, dyn.ridge, sub, r[keep])
    if bg is not None:
        A = np.insert(A, bg, ref.A0, axis=0)
    return A


_WARM: set[int] = set()


def warm_up(d: int) -> None:
    """Load numba's cached refinement kernel and run cvxpy/Clarabel once on a 1-component
    problem, so that these one-off costs (~0.3-1 s in a fresh process) are timed as loading,
    not as fitting. Once per process and dimension."""
    if d in _WARM:
        return
    from pipeline.seds.dynamics import SpeedBound, build_regressor, solve_A
    from pipeline.seds.refine import warm_up_kernel

    warm_up_kernel(d)
    rng = np.random.default_rng(0)
    X = rng.standard_normal((4 * d, d))
    reg = build_regressor(X, -X, np.ones((len(X), 1)))
    speed = SpeedBound(X[:2], np.zeros((2, d)), np.full(2, 10.0))
    try:
        solve_A(reg, np.eye(d), 0.1, 0.0, speed)
    except FitError:  # pragma: no cover - a warm-up only
        pass
    _WARM.add(d)
