"""Joint refinement of gating and dynamics that keeps the stability certificate by construction.

SEDS proper optimises the gating (priors, means, covariances) together with the ``A_k``
(Khansari-Zadeh & Billard 2011, Sec. IV) under nonlinear constraints. Here the constraint is
built into the parameterisation instead, so an unconstrained L-BFGS can be used:

    P A_k = B_k = S_k - N_k,   S_k = U_k - U_k^T (skew),   N_k = M_k M_k^T + (eps/2) I + (r/2) P,

so ``A_k^T P + P A_k = -2 N_k <= -eps I - r P`` for every parameter value (and every ``A_k``
satisfying the constraint has this form): ``V = x^T P x`` decays at least as ``exp(-r t)``. ``P = beta I + d (1 - beta) C / tr C``,
``C = Q Q^T`` (``tr P = d``, ``eig P >= beta``) may be refined too. The gating uses prior
logits, means and the Cholesky factor ``L_k`` of each precision ``S_k^-1 = L_k L_k^T``
(log-diagonal), so every iterate is a valid mixture.

Cost (in coordinates scaled by the rms position ``s_x`` and rms velocity ``s_v``):
``mean |f - xdot|^2 + w_cos mean (1 - cos(f, xdot)) + w_prior |gating - gating_EM|^2``,
with its exact gradient (hand-derived backward pass; checked against finite differences in
the tests).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy.optimize import minimize

from pipeline.seds.dynamics import P_MIN_EIG

_DELTA = 1e-3  # smoothing of |f| in the cosine term (scaled units)


@dataclass
class Layout:
    """Sizes and slices of the flat parameter vector."""

    K: int
    d: int
    refine_P: bool

    def __post_init__(self) -> None:
        K, d = self.K, self.d
        nt = d * (d + 1) // 2
        nu = d * (d - 1) // 2
        sizes = [("alpha", K), ("mu", K * d), ("ell", K * nt), ("U", K * nu), ("M", K * d * d)]
        if self.refine_P:
            sizes.append(("Q", nt))
        self.slices: dict[str, slice] = {}
        i = 0
        for name, n in sizes:
            self.slices[name] = slice(i, i + n)
            i += n
        self.size = i
        self.tril = np.tril_indices(d)
        self.nt, self.nu = nt, nu
        self.triu1 = np.triu_indices(d, 1)
        self.diag_in_tril = np.flatnonzero(self.tril[0] == self.tril[1])
        self.n_gating = self.slices["U"].start

    def component_indices(self, k: int) -> np.ndarray:
        """Indices of component ``k``'s parameters (prior logit, mean, precision factor, U, M)."""
        s, d, nt, nu = self.slices, self.d, self.nt, self.nu
        parts = [
            np.array([s["alpha"].start + k]),
            np.arange(s["mu"].start + k * d, s["mu"].start + (k + 1) * d),
            np.arange(s["ell"].start + k * nt, s["ell"].start + (k + 1) * nt),
            np.arange(s["U"].start + k * nu, s["U"].start + (k + 1) * nu),
            np.arange(s["M"].start + k * d * d, s["M"].start + (k + 1) * d * d),
        ]
        return np.concatenate(parts)


def _P_from_Q(
    Qv: np.ndarray, d: int, tril: tuple[np.ndarray, np.ndarray], min_eig: float
) -> tuple[np.ndarray, np.ndarray]:
    Q = np.zeros((d, d))
    Q[tril] = Qv
    C = Q @ Q.T
    return min_eig * np.eye(d) + d * (1 - min_eig) * C / np.trace(C), Q


class Objective:
    """The refinement cost and its gradient for scaled data ``X``, ``V`` (N, d)."""

    def __init__(
        self,
        X: np.ndarray,
        V: np.ndarray,
        layout: Layout,
        eps: float,
        cosine_weight: float,
        prior_weight: float,
        theta0: np.ndarray,
        P_fixed: np.ndarray | None,
        p_min_eig: float = P_MIN_EIG,
        weights: np.ndarray | None = None,
        n_real: int | None = None,
        frozen: np.ndarray | None = None,
        bounds: np.ndarray | None = None,
        hinge: np.ndarray | None = None,
        rate: float | np.ndarray = 0.0,
    ) -> None:
        self.rate = np.broadcast_to(np.asarray(rate, float), (layout.K,)).copy()  # per component
        self.p_min_eig = p_min_eig
        self.X, self.V, self.lay = X, V, layout
        self.eps = eps
        self.wc = cosine_weight
        self.wp = prior_weight
        self.theta0 = theta0
        self.P_fixed = P_fixed
        speed = np.linalg.norm(V, axis=1)
        self.vmask = speed > 1e-6 * max(float(speed.max()), 1e-300)
        self.n = X.shape[0]
        self.frozen = np.zeros(0, dtype=np.int64) if frozen is None else np.asarray(frozen, np.int64)
        # the first n_real samples are demonstrations; the rest (off-demo targets) get no cosine term
        self.n_real = self.n if n_real is None else n_real
        self.vmask[self.n_real :] = False
        self.vhat = np.divide(V, speed[:, None], out=np.zeros_like(V), where=self.vmask[:, None])
        w = np.full(self.n, 1.0 / self.n) if weights is None else np.asarray(weights, float)
        cw = np.where(self.vmask, cosine_weight / self.n_real, 0.0)
        bnd = np.ones(self.n) if bounds is None else np.asarray(bounds, float)
        wh = np.zeros(self.n) if hinge is None else np.asarray(hinge, float)
        #: (N, 4) per sample, as :func:`_sample_cost` reads them: the weights of the squared
        #: error and of the cosine term, the speed bound and the weight of its hinge
        self.terms = np.column_stack([w, cw, bnd, wh])

    def unpack(self, th: np.ndarray) -> dict[str, np.ndarray]:
        lay, K, d = self.lay, self.lay.K, self.lay.d
        s = lay.slices
        L = np.zeros((K, d, d))
        L[:, lay.tril[0], lay.tril[1]] = th[s["ell"]].reshape(K, -1)
        diag = np.arange(d)
        L[:, diag, diag] = np.exp(L[:, diag, diag])
        U = np.zeros((K, d, d))
        U[:, lay.triu1[0], lay.triu1[1]] = th[s["U"]].reshape(K, -1)
        M = th[s["M"]].reshape(K, d, d)
        if lay.refine_P:
            P, Q = _P_from_Q(th[s["Q"]], d, lay.tril, self.p_min_eig)
        else:
            assert self.P_fixed is not None
            P, Q = self.P_fixed, np.zeros((d, d))
        B = (
            U
            - np.transpose(U, (0, 2, 1))
            - M @ np.transpose(M, (0, 2, 1))
            - (self.eps / 2) * np.eye(d)
            - (self.rate[:, None, None] / 2) * P[None]
        )
        return {
            "alpha": th[s["alpha"]],
            "mu": th[s["mu"]].reshape(K, d),
            "L": L,
            "U": U,
            "M": M,
            "B": B,
            "P": P,
            "Q": Q,
        }

    def __call__(self, th: np.ndarray) -> tuple[float, np.ndarray]:
        lay, _K, d = self.lay, self.lay.K, self.lay.d
        p = self.unpack(th)
        X, V, _n = self.X, self.V, self.n
        L, B, P = p["L"], p["B"], p["P"]
        Pinv = np.linalg.inv(P)
        logdiag = np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
        loss, g_alpha, g_mu, dL, dB, dPinv = _kernel(
            X,
            V,
            self.vhat,
            self.terms,
            p["alpha"] + logdiag,
            p["mu"],
            L,
            B,
            Pinv,
            _DELTA,
        )
        grad = np.zeros_like(th)
        s = lay.slices
        grad[s["alpha"]] = g_alpha
        grad[s["mu"]] = g_mu.ravel()
        diag = np.arange(d)
        dL[:, diag, diag] += g_alpha[:, None] / L[:, diag, diag]
        dL[:, diag, diag] *= L[:, diag, diag]  # log-diagonal parameterisation
        dth = self.wp * 2.0 * (th[: lay.n_gating] - self.theta0[: lay.n_gating])
        loss += self.wp * float(np.sum((th[: lay.n_gating] - self.theta0[: lay.n_gating]) ** 2))
        grad[s["ell"]] = dL[:, lay.tril[0], lay.tril[1]].ravel()
        dU = dB - np.transpose(dB, (0, 2, 1))
        grad[s["U"]] = dU[:, lay.triu1[0], lay.triu1[1]].ravel()
        dBs = dB + np.transpose(dB, (0, 2, 1))
        grad[s["M"]] = (-dBs @ p["M"]).ravel()
        if lay.refine_P:
            # B_k depends on P through its rate term
            dP = -Pinv @ dPinv @ Pinv - np.einsum("k,kij->ij", self.rate / 2, dB)
            dP = 0.5 * (dP + dP.T)
            Q = p["Q"]
            C = Q @ Q.T
            t = np.trace(C)
            cst = d * (1 - self.p_min_eig)
            dC = (cst / t) * dP - (cst / t**2) * np.sum(dP * C) * np.eye(d)
            dQ = (dC + dC.T) @ Q
            grad[s["Q"]] = dQ[lay.tril]
        grad[: lay.n_gating] += dth
        grad[self.frozen] = 0.0  # L-BFGS then never moves these parameters
        return loss, grad


@njit(cache=True, fastmath=False, inline="always")
def _sample_cost(
    i: int,
    f: np.ndarray,
    fn2: float,
    V: np.ndarray,
    vhat: np.ndarray,
    terms: np.ndarray,
    delta: float,
    loss: float,
    g: np.ndarray,
) -> float:  # pragma: no cover - compiled
    """Sample ``i``'s cost terms at ``f = f(x_i)`` (``fn2 = |f|^2``) added to ``loss``, their
    gradient w.r.t. ``f`` written to ``g``: squared error, speed-bound hinge, cosine term
    (``terms[i]``: their weights ``w``, ``cw``, the speed bound ``bnd`` and the hinge's ``wh``)."""
    w, cw, bnd, wh = terms[i, 0], terms[i, 1], terms[i, 2], terms[i, 3]
    d = f.shape[0]
    for a in range(d):
        r = f[a] - V[i, a]
        loss += w * r * r
        g[a] = 2.0 * w * r
    if wh > 0.0:
        fn = np.sqrt(fn2)
        ex = fn / bnd - 1.0
        if ex > 0.0:
            loss += wh * ex * ex
            for a in range(d):
                g[a] += 2.0 * wh * ex * f[a] / (fn * bnd)
    if cw > 0.0:
        fn = np.sqrt(fn2 + delta * delta)
        c = 0.0
        for a in range(d):
            c += f[a] * vhat[i, a]
        c /= fn
        loss += cw * (1.0 - c)
        for a in range(d):
            g[a] -= cw * (vhat[i, a] / fn - c / (fn * fn) * f[a])
    return loss


@njit(cache=True, fastmath=False)
def _kernel(
    X: np.ndarray,
    V: np.ndarray,
    vhat: np.ndarray,
    terms: np.ndarray,
    logc: np.ndarray,
    mu: np.ndarray,
    L: np.ndarray,
    B: np.ndarray,
    Pinv: np.ndarray,
    delta: float,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    """Fused forward/backward pass over the samples (one loop, O(N K d^2)).

    ``terms`` (N, 4), per sample: ``w``, the weight of its squared error; ``cw``, the weight of its
    cosine term; ``bnd``, ``wh``: speed bound and weight of the hinge ``wh (|f| / bnd - 1)_+^2``
    (``wh = 0``: none).
    Returns the data cost and its gradients w.r.t. ``logc_k = alpha_k + log det L_k``, the
    means, the precision factors ``L_k`` (without the ``log det`` term), ``B_k`` and ``P^-1``.
    """
    n, d = X.shape
    K = mu.shape[0]
    g_alpha = np.zeros(K)
    g_mu = np.zeros((K, d))
    dL = np.zeros((K, d, d))
    dB = np.zeros((K, d, d))
    dPinv = np.zeros((d, d))
    diff = np.empty((K, d))
    z = np.empty((K, d))
    Bx = np.empty((K, d))
    lw = np.empty(K)
    h = np.empty(K)
    G = np.empty(d)
    f = np.empty(d)
    g = np.empty(d)
    rr = np.empty(d)
    cc = np.empty(K)
    loss = 0.0
    for i in range(n):
        mx = -np.inf
        for k in range(K):
            q = 0.0
            for a in range(d):
                diff[k, a] = X[i, a] - mu[k, a]
            for a in range(d):
                t = 0.0
                for b in range(a, d):  # L lower triangular: (L^T diff)_a = sum_{b>=a} L[b,a] diff_b
                    t += L[k, b, a] * diff[k, b]
                z[k, a] = t
                q += t * t
            lw[k] = logc[k] - 0.5 * q
            if lw[k] > mx:
                mx = lw[k]
        tot = 0.0
        for k in range(K):
            h[k] = np.exp(lw[k] - mx)
            tot += h[k]
        for a in range(d):
            G[a] = 0.0
        for k in range(K):
            h[k] /= tot
            for a in range(d):
                t = 0.0
                for b in range(d):
                    t += B[k, a, b] * X[i, b]
                Bx[k, a] = t
                G[a] += h[k] * t
        fn2 = 0.0
        for a in range(d):
            t = 0.0
            for b in range(d):
                t += Pinv[a, b] * G[b]
            f[a] = t
            fn2 += t * t
        loss = _sample_cost(i, f, fn2, V, vhat, terms, delta, loss, g)
        for a in range(d):
            t = 0.0
            for b in range(d):
                t += Pinv[a, b] * g[b]
                dPinv[a, b] += g[a] * G[b]
            rr[a] = t
        sc = 0.0
        for k in range(K):
            t = 0.0
            for a in range(d):
                t += rr[a] * Bx[k, a]
            cc[k] = t
            sc += h[k] * t
        for k in range(K):
            hk = h[k]
            for a in range(d):
                for b in range(d):
                    dB[k, a, b] += hk * rr[a] * X[i, b]
            e = hk * (cc[k] - sc)
            g_alpha[k] += e
            for a in range(d):
                t = 0.0
                for b in range(a + 1):  # (L z)_a = (Lambda_k (x - mu_k))_a, L lower triangular
                    t += L[k, a, b] * z[k, b]
                g_mu[k, a] += e * t
                for b in range(a + 1):
                    dL[k, a, b] -= e * diff[k, a] * z[k, b]
    return loss, g_alpha, g_mu, dL, dB, dPinv


class Mixture(NamedTuple):
    """A SEDS model's parameters (shifted frame): ``priors`` (K,), ``means`` (K, d),
    ``covariances`` (K, d, d), ``A`` (K, d, d) [1/s] and the Lyapunov matrix ``P`` (d, d)."""

    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    A: np.ndarray
    P: np.ndarray


class OffDemoTerms(NamedTuple):
    """The refinement's off-demo terms: positions ``X`` and target velocities ``V`` (M, d) whose
    mean squared error enters the cost with ``weight`` (relative to the demos' mean); with
    ``speed_bound`` (M,) [units/s] and ``hinge_weight > 0`` also the penalty
    ``hinge_weight mean_j (|f(X_j)| / speed_bound_j - 1)_+^2`` that keeps their speeds within bounds."""

    X: np.ndarray
    V: np.ndarray
    weight: float = 0.0
    speed_bound: np.ndarray | None = None
    hinge_weight: float = 0.0


@dataclass(frozen=True)
class Refined:
    """What :func:`refine` returns: the refined ``mixture`` and the cost before/after."""

    mixture: Mixture
    cost_before: float
    cost_after: float
    iterations: int


def pack(
    mix: Mixture,
    eps: float,
    lay: Layout,
    p_min_eig: float = P_MIN_EIG,
    rate: float | np.ndarray = 0.0,
) -> np.ndarray:
    """Parameter vector of a (scaled) model whose ``A_k`` satisfy the eps-constraint for ``P``."""
    priors, means, covs, A, P = mix
    _K, d = lay.K, lay.d
    th = np.zeros(lay.size)
    s = lay.slices
    th[s["alpha"]] = np.log(priors)
    th[s["mu"]] = means.ravel()
    prec = np.linalg.inv(covs)
    Lp = np.linalg.cholesky(0.5 * (prec + np.transpose(prec, (0, 2, 1))))
    diag = np.arange(d)
    Lp[:, diag, diag] = np.log(Lp[:, diag, diag])
    th[s["ell"]] = Lp[:, lay.tril[0], lay.tril[1]].ravel()
    B = P @ A
    S = 0.5 * (B - np.transpose(B, (0, 2, 1)))
    r = np.broadcast_to(np.asarray(rate, float), (lay.K,))
    N = -0.5 * (B + np.transpose(B, (0, 2, 1))) - (eps / 2) * np.eye(d) - (r[:, None, None] / 2) * P[None]
    w, Vec = np.linalg.eigh(N)
    M = Vec * np.sqrt(np.clip(w, 0.0, None))[:, None, :]
    th[s["U"]] = S[:, lay.triu1[0], lay.triu1[1]].ravel()
    th[s["M"]] = M.ravel()
    if lay.refine_P:
        C = (P - p_min_eig * np.eye(d)) / (d * (1 - p_min_eig))
        wc, Vc = np.linalg.eigh(0.5 * (C + C.T))
        C = (Vc * np.clip(wc, 1e-6 * max(wc.max(), 1e-12), None)) @ Vc.T
        th[s["Q"]] = np.linalg.cholesky(C)[lay.tril]
    return th


def refine(
    X: np.ndarray,
    V: np.ndarray,
    mix: Mixture,
    eps: float,
    *,
    max_iter: int = 300,
    cosine_weight: float = 1.0,
    prior_weight: float = 1e-3,
    refine_P: bool = True,
    p_min_eig: float = P_MIN_EIG,
    offdemo: OffDemoTerms | None = None,
    frozen_component: int | None = None,
    min_rate: float | np.ndarray = 0.0,
) -> Refined:
    """Refine a fitted model on shifted positions ``X`` and velocities ``V`` (N, d) [units].

    ``mix.A`` (K, d, d) must satisfy ``A_k^T P + P A_k <= -eps I - r_k P`` (``min_rate``: ``r``, a
    number or one per component); so does the result, for its own ``P``. ``offdemo``: the
    off-demo terms of the cost (:class:`OffDemoTerms`). ``frozen_component``: index of a component
    whose parameters stay fixed (the background). Returns the refined parameters in the input units.
    """
    priors, means, covs, A, P = mix
    K, d = means.shape
    n = X.shape[0]
    sx = float(np.sqrt(np.mean(np.sum(X**2, axis=1)))) or 1.0
    sv = float(np.sqrt(np.mean(np.sum(V**2, axis=1)))) or 1.0
    weights = bounds = hinge = None
    od = offdemo
    if od is not None and len(od.X) and (od.weight > 0 or od.hinge_weight > 0):
        m = len(od.X)
        weights = np.concatenate([np.full(n, 1.0 / n), np.full(m, od.weight / m)])
        if od.speed_bound is not None and od.hinge_weight > 0:
            bounds = np.concatenate([np.ones(n), np.asarray(od.speed_bound, float) / sv])
            hinge = np.concatenate([np.zeros(n), np.full(m, od.hinge_weight / m)])
        X, V = np.vstack([X, od.X]), np.vstack([V, od.V])
    Xs, Vs = X / sx, V / sv
    eps_s = eps * sx / sv
    rate_s = np.asarray(min_rate, float) * sx / sv
    lay = Layout(K, d, refine_P)
    if refine_P:
        # P must be representable: eig P >= p_min_eig (P-QLF guarantees it; P = I too)
        p_min_eig = min(p_min_eig, 0.999 * float(np.linalg.eigvalsh(P).min()))
    th0 = pack(Mixture(priors, means / sx, covs / sx**2, A * sx / sv, P), eps_s, lay, p_min_eig, rate_s)
    frozen = None if frozen_component is None else lay.component_indices(frozen_component)
    obj = Objective(
        Xs,
        Vs,
        lay,
        eps_s,
        cosine_weight,
        prior_weight,
        th0,
        None if refine_P else P,
        p_min_eig,
        weights,
        n,
        frozen,
        bounds,
        hinge,
        rate_s,
    )
    c0 = obj(th0)[0]
    res = minimize(obj, th0, jac=True, method="L-BFGS-B", options={"maxiter": max_iter})
    th = res.x if res.fun <= c0 else th0
    p = obj.unpack(th)
    pri = np.exp(p["alpha"] - p["alpha"].max())
    pri /= pri.sum()
    Lk = p["L"]
    prec = Lk @ np.transpose(Lk, (0, 2, 1))
    cov = np.linalg.inv(prec) * sx**2
    Pn = p["P"]
    A_new = np.linalg.solve(Pn[None], p["B"]) * sv / sx
    return Refined(
        Mixture(pri, p["mu"] * sx, 0.5 * (cov + np.transpose(cov, (0, 2, 1))), A_new, Pn),
        c0,
        float(min(res.fun, c0)),
        int(res.nit),
    )


def warm_up_kernel(d: int) -> None:
    """Call :func:`_kernel` once on one sample (loads numba's compiled code from its cache)."""
    one = np.zeros((1, d))
    _kernel(
        one + 1.0, one, one, np.array([[1.0, 0.0, 1.0, 0.0]]),
        np.zeros(1), one, np.eye(d)[None], -np.eye(d)[None], np.eye(d), _DELTA,
    )  # fmt: skip
