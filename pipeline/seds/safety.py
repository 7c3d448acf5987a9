"""How a fitted DS behaves off its demonstrations: speed there, perturbed starts, path lengths.

A model that reproduces the demonstrated velocities can still extrapolate with fast, sideways
flows a short distance away from them; an arm that dodges an obstacle leaves the demonstrated
tube and meets exactly that field. Three measurements (docs/seds.md, "Off the demonstrations"):

- **off-demo speed ratio**: ``|f(x)|`` at points whose distance to the nearest demo sample is
  10-30 % of the data extent (bounding-box diagonal), divided by the fastest demonstrated speed;
  p99 and max over the points;
- **perturbed starts**: every demo start moved by up to 20 % of the extent (uniform in the ball),
  all rolled out together (vectorised forward Euler); the fraction that ends within
  ``converge_tol x extent`` of the attractor within ``horizon x`` the longest demo duration;
- **path-length ratio** of those rollouts: length of the rolled-out path over the straight-line
  distance from its start to the attractor; the worst (largest) one.

Everything is deterministic in ``seed`` and works in any dimension d >= 2 (the points are drawn
around demo samples, not in the bounding box, so 7D joint-space demos are covered too).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from pipeline.ingest.demos import Demos

#: Defaults of the measurement (fractions of the data extent; counts).
BAND: tuple[float, float] = (0.1, 0.3)
N_POINTS = 4000
PERTURB = 0.2
N_PER_START = 16
SEED = 12345
#: Share of the points at ``background_reach`` where the background outweighs the mixture.
BACKGROUND_QUANTILE = 0.9


def extent_of(x: np.ndarray) -> float:
    """Bounding-box diagonal of positions ``x`` (N, d) [units]."""
    return float(np.linalg.norm(x.max(axis=0) - x.min(axis=0)))


def unit_directions(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    """``n`` directions uniform on the unit sphere in ``d`` dimensions, (n, d)."""
    u = rng.standard_normal((n, d))
    return u / np.linalg.norm(u, axis=1, keepdims=True)  # type: ignore[no-any-return]


def band_points(
    x: np.ndarray,
    extent: float,
    band: tuple[float, float] = BAND,
    n: int = N_POINTS,
    seed: int = SEED,
) -> np.ndarray:
    """``n`` points whose distance to the nearest of the samples ``x`` (N, d) lies in
    ``band x extent`` [units]; returns (n, d).

    Each candidate is a random sample plus a uniformly random direction times a distance drawn
    uniformly in the band, so its nearest-sample distance is at most ``band[1] x extent``; those
    that come closer than ``band[0] x extent`` to another sample are rejected and redrawn.
    """
    rng = np.random.default_rng(seed)
    lo, hi = band[0] * extent, band[1] * extent
    edge = lo * (1.0 - 1e-9)  # the lower edge is inclusive up to rounding, so units do not matter
    tree = cKDTree(x)
    out: list[np.ndarray] = []
    have = 0
    for _ in range(50):
        m = 2 * (n - have) + 64
        base = x[rng.integers(0, len(x), m)]
        r = rng.uniform(lo, hi, m)[:, None]
        cand = base + r * unit_directions(rng, m, x.shape[1])
        dist, _ = tree.query(cand)
        good = cand[dist >= edge]
        out.append(good[: n - have])
        have += len(out[-1])
        if have >= n:
            break
    return np.concatenate(out)[:n]


def perturbed_starts(
    starts: np.ndarray, extent: float, radius: float = PERTURB, n_per: int = N_PER_START, seed: int = SEED
) -> np.ndarray:
    """Each start (S, d) moved by offsets uniform in the ball of radius ``radius x extent``;
    returns (S n_per, d), start by start."""
    rng = np.random.default_rng(seed + 1)
    S, d = starts.shape
    r = radius * extent * rng.uniform(0.0, 1.0, S * n_per) ** (1.0 / d)
    off = r[:, None] * unit_directions(rng, S * n_per, d)
    return np.repeat(starts, n_per, axis=0) + off  # type: ignore[no-any-return]


@dataclass(frozen=True)
class Rollouts:
    """Vectorised rollouts: final distance to the attractor [units], converged flags, path-length
    ratios (path length / straight-line distance), and the integration settings used."""

    end: np.ndarray
    converged: np.ndarray
    path_ratio: np.ndarray
    dt: float
    steps: int


def rollout_starts(
    model: Any,
    starts: np.ndarray,
    tol: float,
    horizon: float,
    dt: float,
) -> Rollouts:
    """Forward-Euler rollouts of ``model.f`` from all ``starts`` (M, d) at once for at most
    ``horizon`` [s] with step ``dt`` [s]; a rollout counts as converged once it comes within
    ``tol`` [units] of the attractor (it stops accumulating path length there)."""
    x = np.array(starts, float)
    xs = np.asarray(model.attractor, float)
    d0 = np.linalg.norm(x - xs, axis=1)
    length = np.zeros(len(x))
    active = d0 > tol
    n = min(math.ceil(horizon / dt), 200_000)
    steps = 0
    for steps in range(1, n + 1):  # noqa: B007 (steps reported)
        if not active.any():
            break
        idx = np.flatnonzero(active)
        v = model.f(x[idx])
        step = dt * v
        x[idx] += step
        length[idx] += np.linalg.norm(step, axis=1)
        dist = np.linalg.norm(x[idx] - xs, axis=1)
        bad = ~np.isfinite(dist)
        if bad.any():
            x[idx[bad]] = np.inf
        active[idx[(dist <= tol) | bad]] = False
    end = np.linalg.norm(x - xs, axis=1)
    end = np.where(np.isfinite(end), end, np.inf)
    ratio = np.divide(length, d0, out=np.ones_like(length), where=d0 > tol)
    return Rollouts(end, end <= tol, ratio, dt, steps)


def integration_step(model: Any, duration: float) -> float:
    """``dt = min(T / 200, 0.2 / max |eig A_k|)`` [s] (``T``: longest demo duration)."""
    rho = float(max(np.max(np.abs(np.linalg.eigvals(model.A))), 1e-12))
    return min(duration / 200.0, 0.2 / rho)


@dataclass(frozen=True)
class OffDemo:
    """The off-demo measurements of one model on its training demos (see the module docstring).

    ``speed_ratio_p99``/``speed_ratio_max``: over the band points; ``max_demo_speed`` [units/s];
    ``band`` and ``perturb`` are fractions of ``extent`` [units]; ``converged`` of ``n_starts``;
    ``path_ratio_max``, ``path_ratio_p95`` over the perturbed rollouts; ``end_max`` [units].
    """

    speed_ratio_p99: float
    speed_ratio_max: float
    max_demo_speed: float
    n_points: int
    band: tuple[float, float]
    converged_fraction: float
    converged: int
    n_starts: int
    path_ratio_max: float
    path_ratio_p95: float
    end_max: float
    perturb: float
    extent: float
    converge_tol: float
    horizon_s: float
    dt: float
    seed: int

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["band"] = list(self.band)
        return out


def demo_starts(demos: Demos) -> np.ndarray:
    """First sample of every demo, (D, d)."""
    return np.stack([x[0] for _, x, _ in demos.split()])


def demo_duration(demos: Demos) -> float:
    """Longest demo duration [s] (1 s when the time stamps say nothing)."""
    duration = max(float(t[-1] - t[0]) for t, _, _ in demos.split())
    return duration if np.isfinite(duration) and duration > 0 else 1.0


def measure(
    model: Any,
    demos: Demos,
    *,
    converge_tol: float = 0.01,
    horizon: float = 10.0,
    band: tuple[float, float] = BAND,
    n_points: int = N_POINTS,
    perturb: float = PERTURB,
    n_per_start: int = N_PER_START,
    seed: int = SEED,
) -> OffDemo:
    """All off-demo measurements of ``model`` (anything with ``f``, ``A``, ``attractor``) against
    ``demos``. ``converge_tol`` is a fraction of the extent, ``horizon`` a multiple of the longest
    demo duration (as the fit's own convergence check)."""
    extent = extent_of(demos.x)
    pts = band_points(demos.x, extent, band, n_points, seed)
    vmax = float(np.max(np.linalg.norm(demos.xdot, axis=1)))
    ratio = np.linalg.norm(model.f(pts), axis=1) / max(vmax, 1e-300)
    starts = perturbed_starts(demo_starts(demos), extent, perturb, n_per_start, seed)
    duration = demo_duration(demos)
    dt = integration_step(model, duration)
    ro = rollout_starts(model, starts, converge_tol * extent, horizon * duration, dt)
    return OffDemo(
        speed_ratio_p99=float(np.percentile(ratio, 99)),
        speed_ratio_max=float(ratio.max()),
        max_demo_speed=vmax,
        n_points=len(pts),
        band=band,
        converged_fraction=float(np.mean(ro.converged)),
        converged=int(ro.converged.sum()),
        n_starts=len(starts),
        path_ratio_max=float(ro.path_ratio.max()),
        path_ratio_p95=float(np.percentile(ro.path_ratio, 95)),
        end_max=float(ro.end.max()),
        perturb=perturb,
        extent=extent,
        converge_tol=converge_tol,
        horizon_s=horizon * duration,
        dt=dt,
        seed=seed,
    )


def offdemo_targets(
    X: np.ndarray,
    V: np.ndarray,
    extent: float,
    A0: np.ndarray,
    band: tuple[float, float],
    n: int,
    decay: float,
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Off-demo positions ``p`` (n, d) at ``band x extent`` from the demo samples ``X`` (N, d)
    (shifted frame, attractor at 0) and their target velocities (n, d):

        target(p) = A0 p + w (v_near - A0 x_near),   w = exp(-(dist / (decay extent))^2),

    the reference field plus the nearest demo sample's deviation from it, fading with the
    distance: close to the demos the flow continues theirs, further away it becomes ``A0``.
    """
    pts = band_points(X, extent, band, n, seed)
    dist, idx = cKDTree(X).query(pts)
    w = np.exp(-((dist / (decay * extent)) ** 2))[:, None]
    return pts, pts @ A0.T + w * (V[idx] - X[idx] @ A0.T)


def radial_rate(
    X: np.ndarray,
    V: np.ndarray,
    P: np.ndarray,
    eps: float,
    duration: float,
    min_rate: float = 0.0,
    pace: float = 1.0,
) -> float:
    """Rate ``alpha`` [1/s] of the reference DS ``-alpha (x - x*)``: the least-squares fit of the
    demos' velocities ``V`` by ``-alpha X`` (shifted positions), at least ``pace / duration``
    (``duration``: the median demo duration [s]; with pace 2 the reference closes 86 % of its start
    distance in one duration) and at least ``min_rate / 2 + eps / lambda_min(P)`` (so that
    ``-alpha I`` satisfies the certificate ``A^T P + P A <= -eps I - min_rate P`` with room to spare)."""
    alpha = -float(np.sum(X * V)) / max(float(np.sum(X * X)), 1e-300)
    floor = min_rate / 2 + eps / float(np.linalg.eigvalsh(P).min())
    return max(alpha, pace / duration, floor)


def log_gauss(X: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """``log N(x; mu_k, S_k)`` for ``X`` (N, d), ``means`` (K, d), ``covs`` (K, d, d); (N, K)."""
    d = X.shape[1]
    chol = np.linalg.cholesky(covs)
    z = np.einsum("kij,nkj->nki", np.linalg.inv(chol), X[:, None, :] - means[None])
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
    return -0.5 * (np.einsum("nki,nki->nk", z, z) + logdet[None] + d * np.log(2 * np.pi))  # type: ignore[no-any-return]


def background_prior(
    X: np.ndarray,
    extent: float,
    priors: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    mu0: np.ndarray,
    S0: np.ndarray,
    reach: float,
    seed: int,
) -> float:
    """Unnormalised prior ``pi_0`` of the background component ``N(mu0, S0)``: at 90 % of 512
    points ``reach x extent`` from the nearest demo sample its weighted density exceeds the
    mixture's, so that beyond about that distance the background's ``A_0`` takes over."""
    pts = band_points(X, extent, (reach, reach), 512, seed + 7)
    lw = np.log(priors)[None] + log_gauss(pts, means, covs)
    mx = lw.max(axis=1)
    log_mix = mx + np.log(np.exp(lw - mx[:, None]).sum(axis=1))
    log_bg = log_gauss(pts, mu0[None], S0[None])[:, 0]
    # clipped so that the prior stays a positive finite number (in 7D it can be ~1e-180)
    return float(np.exp(np.clip(np.quantile(log_mix - log_bg, BACKGROUND_QUANTILE), -690.0, 50.0)))
