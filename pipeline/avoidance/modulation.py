"""Modulation of a dynamical system around multiple moving, rotating obstacles.

Algorithm 1 and eqs. 8–11 of Khansari-Zadeh & Billard (2012), in this form (docs/avoidance.md):

* per obstacle ``k``: ``Γ_k`` with safety factor η, outward normal ``n_k = ∇Γ_k``;
* weights (Algorithm 1) ``w_k = Π_{i≠k} (Γ_i − 1) / ((Γ_k − 1) + (Γ_i − 1))``, ``w = 1`` when K = 1;
* eigenvalues ``λ_1 = 1 − w_k/|Γ_k|^(1/ρ)`` (normal), ``λ_t = 1 + w_k/|Γ_k|^(1/ρ)`` (all tangents), so
  that ``M_k = E D E⁻¹ = λ_t I + (λ_1 − λ_t) n nᵀ/|n|²`` exactly (no tangent basis);
* obstacle velocity (eqs. 8–10) ``ẋ_o = Σ_k w_k exp(−(Γ_k − 1)/σ_k) (v_L + ω × (x − c))``;
* output (eq. 11) ``ẋ = M(x) (f(x) − ẋ_o) + ẋ_o`` with ``M = M_1 M_2 … M_K`` (``M_K`` acts first);
* tail effect off (κ = 0): ``λ_1 = 1`` when ``n_k · (f − ẋ_o) >= 0`` (relative velocity leaving), and
  obstacle ``k`` adds no velocity shift when its surface recedes, ``n_k · v_k(x) < 0`` (the outward
  normal, not the paper's centre direction, which misses rotation).

Additions that make it a total function (documented in docs/avoidance.md):

* ``Γ_k − 1`` enters the weights clamped at 0, with the limit 1/2 for the ``0/0`` factor of two
  obstacles both at ``Γ = 1``; the eigenvalues use ``max(Γ_k, 1)``. So on and inside the envelope
  the modulation is that of the boundary, never inf.
* Inside (``Γ_k < 1``) the normal velocity relative to the surface, ``n̂·(ẋ − v_k(x))``, is raised to
  at least ``depth_k/τ_k`` with ``depth = min((1 − Γ)/|∇Γ|, min_i η_i a_i)``: the point is pushed
  out along the normal (at the centre, where ∇Γ = 0, along the obstacle's shortest scaled axis).
  Obstacles are treated shallowest first, so the deepest one is left last and surely exited.
* Local equilibria on the boundary (the paper's footnote 2: ``f`` anti-parallel to ``n``): when the
  vector being modulated by ``M_k`` enters the obstacle with a tangential part smaller than
  ``slide · w_k/|Γ_k|^(1/ρ) · |normal part|``, the tangential part is raised to that size (along its
  own direction, or a fixed tangent when it is zero), so the point slides around the obstacle
  instead of stalling. ``slide = 0`` gives the paper's field.

Three implementations share this definition: :func:`modulate_numpy` (vectorised numpy, readable),
the fused numba kernels of :mod:`pipeline.avoidance.kernels` (the default and the 1 kHz entry point
:func:`modulate_point` on a prebuilt :class:`Scene`), and the per-point reference with an explicit
tangent basis in :mod:`pipeline.avoidance.reference`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import ModuleType

import numpy as np
import numpy.typing as npt

from pipeline.avoidance.layout import obstacle_row, scratch_size
from pipeline.avoidance.obstacle import Obstacle
from pipeline.errors import DataError
from pipeline.geometry.shapes import local_gamma_and_gradient

#: Default strength of the tangential slide that removes boundary equilibria (0 = off).
SLIDE = 0.1
#: Below this fraction of |y| the tangential part counts as zero and the fixed tangent is used.
_TANGENT_EPS = 1e-9


class Scene:
    """Obstacles packed once into one contiguous (K, m) float array for the kernels.

    Build it once per control tick (``Scene(obstacles, dynamic=...)``), then call
    :func:`modulate_point` / :func:`modulate_batch` as often as needed. ``dynamic=False`` zeroes the
    obstacle velocities (the quasi-static baseline).
    """

    __slots__ = ("K", "P", "S", "d", "dynamic", "obstacles", "slide")

    def __init__(self, obstacles: Sequence[Obstacle], dynamic: bool = True, slide: float = SLIDE) -> None:
        obstacles = tuple(obstacles)
        for o in obstacles:
            if not isinstance(o, Obstacle):
                raise DataError(f"obstacles must be Obstacle objects, got {type(o).__name__}")
        dims = {o.dim for o in obstacles}
        if len(dims) > 1:
            raise DataError(f"all obstacles must have the same dimension, got {sorted(dims)}")
        if not (math.isfinite(slide) and slide >= 0):
            raise DataError(f"slide must be a finite number >= 0, got {slide!r}")
        self.obstacles = obstacles
        self.d = dims.pop() if dims else 0
        self.K = len(obstacles)
        self.dynamic = bool(dynamic)
        self.slide = float(slide)
        if self.K:
            self.P = np.array([o.row(self.dynamic) for o in obstacles])
        else:
            self.P = np.zeros((0, 1))
        # scratch of the single-point kernel (so a call allocates nothing; not thread safe)
        self.S = np.empty(scratch_size(self.K, self.d))

    def __repr__(self) -> str:
        return f"Scene(K={self.K}, d={self.d}, dynamic={self.dynamic}, slide={self.slide})"

    def set_state(
        self,
        k: int,
        position: npt.ArrayLike | None = None,
        rotation: npt.ArrayLike | None = None,
        linear_velocity: npt.ArrayLike | None = None,
        angular_velocity: npt.ArrayLike | None = None,
    ) -> None:
        """Overwrite obstacle ``k``'s pose and/or twist in place (no re-validation; for control loops
        that track a moving obstacle without building a new :class:`Obstacle` each tick).

        ``position`` (d,) [m]; ``rotation`` a world-from-obstacle rotation matrix (d, d);
        ``linear_velocity`` (d,) [m/s]; ``angular_velocity`` scalar (2D) or (3,) [rad/s]. Velocities are
        ignored (kept zero) in a quasi-static scene.
        """
        d = self.d
        row = self.P[k]
        lay = obstacle_row(d)
        if position is not None:
            row[lay.slice("c")] = position
        if rotation is not None:
            row[lay.slice("R")] = np.asarray(rotation, dtype=float).reshape(d * d)
        if not self.dynamic:
            return
        if linear_velocity is not None:
            row[lay.slice("v")] = linear_velocity
        if angular_velocity is not None:
            if d == 3:
                wx, wy, wz = (float(a) for a in np.asarray(angular_velocity, dtype=float).reshape(3))
                row[lay.slice("W")] = (0.0, -wz, wy, wz, 0.0, -wx, -wy, wx, 0.0)
            elif d == 2:
                w = float(np.asarray(angular_velocity, dtype=float).reshape(()))
                row[lay.slice("W")] = (0.0, -w, w, 0.0)


# --------------------------------------------------------------------------- numpy path


def _unpack(P: np.ndarray, d: int) -> dict[str, np.ndarray]:
    """Every field of the packed rows ``P`` (K, width) as a (K, ...) view: ``R`` and ``W`` (K, d, d),
    ``tail`` as bool, ``exit`` as int."""
    lay = obstacle_row(d)
    out = {name: lay.view(P, name) for name in lay.names}
    out["R"] = lay.view(P, "R", (d, d))
    out["W"] = lay.view(P, "W", (d, d))
    out["tail"] = out["tail"] > 0.5
    out["exit"] = out["exit"].astype(np.int64)
    return out


def weights(gamma: np.ndarray) -> np.ndarray:
    """Weights ``w_k`` of Algorithm 1 from Γ of shape (K, N) -> (K, N).

    ``w_k = Π_{i≠k} g_i / (g_k + g_i)`` with ``g = max(Γ − 1, 0)``; a factor with ``g_k = g_i = 0``
    takes its symmetric limit 1/2. So ``w_k = 1`` on the boundary of ``k`` (and 0 for the others),
    ``Σ w_k = 1`` away from boundaries, and ``w = 1`` when K = 1.
    """
    g = np.maximum(np.asarray(gamma, dtype=float) - 1.0, 0.0)
    K = g.shape[0]
    w = np.ones_like(g)
    for k in range(K):
        for i in range(K):
            if i == k:
                continue
            den = g[k] + g[i]
            safe = np.where(den > 0, den, 1.0)
            w[k] *= np.where(den > 0, g[i] / safe, 0.5)
    return w


def _fallback_tangent(n: np.ndarray) -> np.ndarray:
    """A unit tangent (N, d) to unit normals (N, d): 2D ``(−n_y, n_x)``; else the coordinate axis
    least aligned with ``n``, made orthogonal to it."""
    if n.shape[1] == 2:
        return np.stack([-n[:, 1], n[:, 0]], axis=1)
    j = np.argmin(np.abs(n), axis=1)
    e = np.zeros_like(n)
    e[np.arange(n.shape[0]), j] = 1.0
    t = e - np.take_along_axis(n, j[:, None], axis=1) * n
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def modulate_numpy(scene: Scene, X: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Vectorised numpy form of :func:`modulate` for (N, d) points ``X`` [m] and velocities ``F`` [m/s].

    Loops over the K obstacles only; every step is an array expression over the N points.
    """
    X = np.asarray(X, dtype=float)
    F = np.asarray(F, dtype=float)
    if scene.K == 0:
        return F.copy()
    N, d = X.shape
    o = _unpack(scene.P, d)
    K = scene.K
    G = np.empty((K, N))
    n = np.empty((K, N, d))
    gnorm = np.empty((K, N))
    V = np.empty((K, N, d))
    for k in range(K):
        r = X - o["c"][k]
        # Γ and ∇Γ in the obstacle frame: the shape model's numpy twin (any kind)
        G[k], gl = local_gamma_and_gradient(
            int(o["kind"][k]),
            r @ o["R"][k],
            o["scale"][k],
            o["p"][k],
            float(o["half_length"][k]),
            o["umax"][k],
        )
        m = np.max(np.abs(gl), axis=1)
        ok = (m > 0) & np.isfinite(m)
        gs = gl / np.where(ok, m, 1.0)[:, None]
        ns = np.linalg.norm(gs, axis=1)
        gnorm[k] = np.where(ok, m * ns, 0.0)
        nl = gs / np.where(ok, ns, 1.0)[:, None]
        exit_dir = np.zeros(d)
        exit_dir[o["exit"][k]] = 1.0
        nl = np.where(ok[:, None], nl, exit_dir)
        n[k] = nl @ o["R"][k].T  # unit outward normal, world frame
        V[k] = o["v"][k] + r @ o["W"][k].T  # v_L + ω × (x − c), eq. 9
    w = weights(G)
    g = np.maximum(G - 1.0, 0.0)
    decay = np.exp(-g / o["sigma"][:, None])  # eq. 10
    normal_v = np.einsum("knd,knd->kn", n, V)
    recede = (~o["tail"][:, None]) & (normal_v < 0)
    c = np.where(recede, 0.0, w * decay)
    xo = np.einsum("kn,knd->nd", c, V)  # eqs. 10-11: weighted sum of decayed surface velocities
    frel = F - xo
    s = w / np.maximum(G, 1.0) ** (1.0 / o["rho"][:, None])  # w_k / |Γ_k|^(1/ρ)
    approach = np.einsum("knd,nd->kn", n, frel) < 0
    lam1 = np.where(approach | o["tail"][:, None], 1.0 - s, 1.0)
    lamt = 1.0 + s
    y = frel.copy()
    for k in range(K - 1, -1, -1):  # M = M_1 ... M_K: M_K acts first
        nk = n[k]
        yn = np.einsum("nd,nd->n", nk, y)
        yt = y - yn[:, None] * nk
        if scene.slide > 0:
            need = np.where(yn < 0, scene.slide * s[k] * -yn, 0.0)
            tn = np.linalg.norm(yt, axis=1)
            deficit = np.maximum(need - tn, 0.0)
            ynorm = np.linalg.norm(y, axis=1)
            own = tn > _TANGENT_EPS * ynorm
            that = np.where(own[:, None], yt / np.where(own, tn, 1.0)[:, None], _fallback_tangent(nk))
            yt = yt + deficit[:, None] * that
        y = lamt[k][:, None] * yt + (lam1[k] * yn)[:, None] * nk
    out = y + xo
    inside = G < 1.0
    if np.any(inside):
        depth = np.where(gnorm > 0, (1.0 - G) / np.where(gnorm > 0, gnorm, 1.0), np.inf)
        depth = np.minimum(depth, np.min(o["scale"], axis=1)[:, None])
        target = depth / o["tau"][:, None]
        order = np.argsort(-G, axis=0, kind="stable")  # shallowest (largest Γ) first
        idx = np.arange(N)
        for j in range(K):
            k = order[j]
            nk = n[k, idx]
            q = np.einsum("nd,nd->n", nk, out - V[k, idx])
            lift = np.where(inside[k, idx], np.maximum(target[k, idx] - q, 0.0), 0.0)
            out = out + lift[:, None] * nk
    return out


# --------------------------------------------------------------------------- public API


def _kernels() -> ModuleType:
    """The numba kernels, imported on first use (numba's import costs ~0.3 s)."""
    global _KERNELS
    if _KERNELS is None:
        from pipeline.avoidance import kernels

        _KERNELS = kernels
    return _KERNELS


_KERNELS: ModuleType | None = None


def _as_points(x: npt.ArrayLike, f_x: npt.ArrayLike, d: int) -> tuple[np.ndarray, np.ndarray, bool]:
    X = x if type(x) is np.ndarray and x.dtype == np.float64 else np.asarray(x, dtype=float)
    F = f_x if type(f_x) is np.ndarray and f_x.dtype == np.float64 else np.asarray(f_x, dtype=float)
    if X.shape != F.shape:
        raise DataError(f"x and f_x must have the same shape, got {X.shape} and {F.shape}")
    single = X.ndim == 1
    if X.ndim not in (1, 2) or X.shape[-1] != d:
        raise DataError(f"x must have shape ({d},) or (N, {d}) like the obstacles, got {X.shape}")
    if single:  # a few scalars: cheaper in plain Python than two ufunc reductions
        finite = all(map(math.isfinite, X.tolist())) and all(map(math.isfinite, F.tolist()))
    else:
        finite = bool(np.isfinite(X).all() and np.isfinite(F).all())
    if not finite:
        raise DataError("x and f_x must be finite (found NaN or inf)")
    return X, F, single


#: The last scene :func:`modulate` packed, reused while it is called with the same obstacle objects
#: (obstacles are immutable, so identity is enough).
_last_scene: list[Scene] = []


def _scene_for(obstacles: Sequence[Obstacle], dynamic: bool, slide: float) -> Scene:
    if _last_scene:
        sc = _last_scene[0]
        # Obstacle compares by identity (eq=False), so this tuple comparison is an identity check
        if sc.dynamic == dynamic and sc.slide == slide and sc.obstacles == tuple(obstacles):
            return sc
    sc = Scene(obstacles, dynamic=dynamic, slide=slide)
    _last_scene[:] = [sc]
    return sc


def modulate(
    x: npt.ArrayLike,
    f_x: npt.ArrayLike,
    obstacles: Sequence[Obstacle] | Scene,
    dynamic: bool = True,
    slide: float = SLIDE,
    backend: str = "numba",
) -> np.ndarray:
    """Modulated velocity ``ẋ = M(x)(f(x) − ẋ_o) + ẋ_o`` (Algorithm 1, eqs. 8–11).

    Parameters
    ----------
    x : (d,) or (N, d) positions [m].
    f_x : same shape, the original DS velocity ``f(x)`` [m/s].
    obstacles : a list of :class:`Obstacle` (any number, same dimension d >= 2) or a prebuilt
        :class:`Scene` (then ``dynamic``/``slide`` are the scene's).
    dynamic : False gives the quasi-static baseline (all obstacle velocities taken as zero).
    slide : strength of the tangential slide that removes boundary equilibria (0: the paper's field).
    backend : ``"numba"`` (fused compiled kernel, default; d = 2 and 3, other dimensions take the
        numpy path) or ``"numpy"`` (vectorised numpy).

    Returns
    -------
    The modulated velocity [m/s], same shape as ``x``; finite for every finite input.
    """
    if isinstance(obstacles, Scene):
        scene = obstacles
    else:
        scene = _scene_for(obstacles, dynamic, slide)
    if scene.K == 0:
        F = np.asarray(f_x, dtype=float)
        X = np.asarray(x, dtype=float)
        if X.shape != F.shape or not (np.isfinite(X).all() and np.isfinite(F).all()):
            raise DataError(f"x and f_x must be finite arrays of one shape, got {X.shape} and {F.shape}")
        return F.copy()
    X, F, single = _as_points(x, f_x, scene.d)
    if backend == "numpy" or (backend == "numba" and scene.d not in (2, 3)):
        out = modulate_numpy(scene, X.reshape(-1, scene.d), F.reshape(-1, scene.d))
        return out[0] if single else out
    if backend != "numba":
        raise DataError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    kernels = _kernels()

    if single:
        out1 = np.empty(scene.d)
        kernels.modulate_point_kernel(
            scene.P, np.ascontiguousarray(X), np.ascontiguousarray(F), scene.slide, out1, scene.S
        )
        return out1
    outN = np.empty_like(X)
    kernels.modulate_batch_kernel(
        scene.P, np.ascontiguousarray(X), np.ascontiguousarray(F), scene.slide, outN
    )
    return outN


def modulate_point(scene: Scene, x: np.ndarray, f: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Low-overhead single-point entry for control loops (d = 2 or 3): no checks, no conversions.

    ``x``, ``f``: contiguous float64 (d,) arrays; ``out`` an optional preallocated (d,) array that
    receives the result (returned). Use :func:`modulate` when inputs may be malformed.
    """
    if out is None:
        out = np.empty(scene.d)
    if scene.K == 0:
        out[:] = f
        return out
    _kernels().modulate_point_kernel(scene.P, x, f, scene.slide, out, scene.S)
    return out


def modulate_batch(scene: Scene, X: np.ndarray, F: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Low-overhead batched entry (d = 2 or 3): contiguous float64 (N, d) ``X``, ``F``; optional ``out``."""
    if out is None:
        out = np.empty_like(X)
    if scene.K == 0:
        out[:] = F
        return out
    _kernels().modulate_batch_kernel(scene.P, X, F, scene.slide, out)
    return out


__all__ = ["SLIDE", "Scene", "modulate", "modulate_batch", "modulate_numpy", "modulate_point", "weights"]
