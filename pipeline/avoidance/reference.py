"""Straightforward per-point reference of Algorithm 1 with an explicit tangent basis.

For each point and obstacle it builds ``E = [n, e_1 … e_{d−1}]`` with the paper's tangents
``e_j = −n_{j+1} ê_1 + n_1 ê_{j+1}`` (orthogonal to ``n``, singular where ``n_1 = 0``), the
diagonal ``D = diag(λ_1, λ_t, …, λ_t)`` and ``M_k = E D E⁻¹`` by a linear solve, exactly as printed
in the paper — the fast paths use the basis-free identity instead. It uses the envelope's own
Γ and gradient (:meth:`pipeline.geometry.Superquadric.gamma_and_gradient`,
:meth:`pipeline.geometry.Capsule.gamma_and_gradient`: the numpy twins of the shape model,
:mod:`pipeline.geometry.shapes`), so it checks the packed kernels independently. Slow (a Python loop over points): for tests and the benchmark's ratio.

``receding_test="centre"`` switches the κ = 0 test for an obstacle's own motion to the paper's
``v_k · (x − c) < 0``, to show that it lets a spinning elongated obstacle penetrate.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from pipeline.avoidance.modulation import SLIDE
from pipeline.avoidance.obstacle import Obstacle


def tangent_basis(n: np.ndarray) -> np.ndarray:
    """``E = [n, e_1, …, e_{d−1}]`` (d, d) with the paper's tangents ``e_j = −n_{j+1} ê_1 + n_1 ê_{j+1}``."""
    d = n.size
    E = np.zeros((d, d))
    E[:, 0] = n
    for j in range(1, d):
        E[0, j] = -n[j]
        E[j, j] = n[0]
    return E


def _fallback_tangent(n: np.ndarray) -> np.ndarray:
    if n.size == 2:
        return np.array([-n[1], n[0]])
    j = int(np.argmin(np.abs(n)))
    t = -n[j] * n
    t[j] += 1.0
    return t / np.linalg.norm(t)


def modulate_reference(
    x: npt.ArrayLike,
    f_x: npt.ArrayLike,
    obstacles: Sequence[Obstacle],
    dynamic: bool = True,
    slide: float = SLIDE,
    receding_test: str = "normal",
) -> np.ndarray:
    """Per-point Algorithm 1 (eqs. 8–11); same definition and shapes as :func:`pipeline.avoidance.modulate`."""
    X = np.asarray(x, dtype=float)
    F = np.asarray(f_x, dtype=float)
    single = X.ndim == 1
    X2, F2 = X.reshape(-1, X.shape[-1]), F.reshape(-1, X.shape[-1])
    out = np.array(
        [_one(xp, fp, obstacles, dynamic, slide, receding_test) for xp, fp in zip(X2, F2, strict=True)]
    )
    return out[0] if single else out


def _one(
    x: np.ndarray,
    f: np.ndarray,
    obstacles: Sequence[Obstacle],
    dynamic: bool,
    slide: float,
    receding_test: str,
) -> np.ndarray:
    K = len(obstacles)
    d = x.size
    if K == 0:
        return f.copy()
    gam = np.empty(K)
    grads, normals, vels = [], [], []
    for k, ob in enumerate(obstacles):
        g, grad = ob.gamma_and_gradient(x)
        gam[k] = g
        norm = np.linalg.norm(grad)
        if norm > 0:
            nk = grad / norm
        else:  # the centre: exit along the shortest scaled axis
            nk = ob.rotation[:, ob.exit_axis]
        grads.append(norm)
        normals.append(nk)
        vels.append(ob.point_velocity(x) if dynamic else np.zeros(d))
    # weights of Algorithm 1
    gm1 = np.maximum(gam - 1.0, 0.0)
    w = np.ones(K)
    for k in range(K):
        for i in range(K):
            if i != k:
                den = gm1[k] + gm1[i]
                w[k] *= gm1[i] / den if den > 0 else 0.5
    # obstacle velocity, eqs. 8-10
    xo = np.zeros(d)
    for k, ob in enumerate(obstacles):
        if receding_test == "normal":
            recede = normals[k] @ vels[k] < 0
        elif receding_test == "centre":
            recede = vels[k] @ (x - ob.center) < 0
        else:
            raise ValueError(f"receding_test must be 'normal' or 'centre', got {receding_test!r}")
        if ob.tail_effect or not recede:
            xo += w[k] * np.exp(-gm1[k] / ob.sigma) * vels[k]
    frel = f - xo
    y = frel.copy()
    for k in range(K - 1, -1, -1):
        ob = obstacles[k]
        nk = normals[k]
        s = w[k] / max(gam[k], 1.0) ** (1.0 / ob.reactivity)
        leaving = nk @ frel >= 0
        lam1 = 1.0 if (leaving and not ob.tail_effect) else 1.0 - s
        lamt = 1.0 + s
        E = tangent_basis(nk)
        coef = np.linalg.solve(E, y)  # y in the basis [n, e_1, ...]
        y_t = E[:, 1:] @ coef[1:]
        y_n = coef[0]
        if slide > 0 and y_n < 0:
            tn = np.linalg.norm(y_t)
            deficit = slide * s * (-y_n) - tn
            if deficit > 0:
                t_hat = y_t / tn if tn > 1e-9 * np.linalg.norm(y) else _fallback_tangent(nk)
                y_t = y_t + deficit * t_hat
                coef = np.linalg.solve(E, y_n * nk + y_t)
        D = np.diag(np.concatenate([[lam1], np.full(d - 1, lamt)]))
        y = E @ D @ coef  # M_k y = E D E^-1 y
    out = y + xo
    # inside: push out along the normal, shallowest first
    order = sorted(range(K), key=lambda k: -gam[k])
    for k in order:
        if gam[k] < 1.0:
            ob = obstacles[k]
            depth = float(np.min(ob.scale))
            if grads[k] > 0:
                depth = min(depth, (1.0 - gam[k]) / grads[k])
            q = normals[k] @ (out - vels[k])
            if q < depth / ob.extraction_time:
                out = out + (depth / ob.extraction_time - q) * normals[k]
    return out
