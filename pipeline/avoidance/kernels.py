"""Fused numba kernels of the modulation (the fast path of :func:`pipeline.avoidance.modulate`).

The same arithmetic as :func:`pipeline.avoidance.modulation.modulate_numpy`, one point at a time in
scalar loops, so that a single point costs about a microsecond instead of the ~100 µs of numpy's
per-call overhead. ``fastmath`` stays off (no reassociation, NaN/inf semantics kept). Compiled on
first use and cached on disk (``cache=True``); :func:`warmup` compiles ahead of a control loop.

Obstacles come packed as rows of ``P`` (K, width), layout :func:`pipeline.avoidance.layout.obstacle_row`
(its offsets are frozen into the kernels as constants). Γ and its gradient are the shape model's
(:func:`pipeline.geometry.shapes.shape_term`, dispatching on the row's ``kind``); ``odd_power`` and
``gamma_term`` are re-exported from there for existing callers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pipeline.avoidance.layout import obstacle_row
from pipeline.avoidance.layout import scratch_size as _scratch_size
from pipeline.geometry.shapes import gamma_term, odd_power, shape_term

__all__ = ["DIMS", "gamma_term", "modulate_batch_kernel", "modulate_point_kernel", "odd_power", "warmup"]

_TANGENT_EPS = 1e-9


# ----------------------------------------------------------------------------- the steps of Algorithm 1
# Each step is an ``inline="always"`` helper: numba splices it into the fused kernel at compile
# time, so the kernel stays one function body (a real call with many array arguments would cost
# more in NRT reference counting than the whole modulation) while each step reads on its own.
# Inlining is not quite free: each inlined call copies its array arguments, and LLVM's refcount
# pruning removes the copies' incref/decref pairs only in some control-flow shapes. The split
# below (one helper per step, the M loop inside its helper, no helper calling a helper) keeps the
# single-point cost unchanged and the batch throughput within ~2 % (measured, see the bench).
# Scratch ``S`` (:func:`pipeline.avoidance.layout.scratch_size` floats), in order:
# Γ (K) | |∇Γ| (K) | w (K) | order (K) | n (K d) | v (K d) | ẋ_o, f_rel, y, r, t (5 d).


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _scratch(K: int, d: int) -> tuple[int, int, int, int, int, int, int, int, int, int, int]:
    sn = 4 * K
    sV = sn + K * d
    sxo = sV + K * d
    return 0, K, 2 * K, 3 * K, sn, sV, sxo, sxo + d, sxo + 2 * d, sxo + 3 * d, sxo + 4 * d


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _obstacle_geometry(P, X, p, k, d, o, S, s):  # type: ignore[no-untyped-def]
    """Γ_k, |∇Γ_k|, the unit outward normal n_k and the surface velocity v_k(x) (eq. 9) at ``X[p]``."""
    sG, sgn, sw, sord, sn, sV, sxo, sfr, sy, sr, st = s
    for i in range(d):
        S[sr + i] = X[p, i] - P[k, o.c + i]
    g = 0.0
    m = 0.0
    ss2 = 0.0
    kind = P[k, o.kind]
    hl = P[k, o.half_length]
    for j in range(d):
        xt = 0.0
        for i in range(d):
            xt += P[k, o.R + i * d + j] * S[sr + i]  # (Rᵀ r)_j
        gu, gj = shape_term(kind, j == d - 1, xt, P[k, o.scale + j], P[k, o.umax + j], int(P[k, o.p + j]), hl)
        g += gu
        S[st + j] = gj  # local gradient
        ss2 += gj * gj
        if abs(gj) > m:
            m = abs(gj)
    S[sG + k] = g
    if ss2 > 1e-280 and ss2 < 1e280:  # the common case: normalise directly
        ns = math.sqrt(ss2)
        S[sgn + k] = ns
        inv = 1.0 / ns
        for j in range(d):
            S[st + j] *= inv
    elif m > 0.0 and m < np.inf:  # tiny or huge gradient: scale by the largest entry first
        ss = 0.0
        for j in range(d):
            S[st + j] /= m
            ss += S[st + j] * S[st + j]
        ns = math.sqrt(ss)
        S[sgn + k] = m * ns
        for j in range(d):
            S[st + j] /= ns
    else:  # the centre (∇Γ = 0): exit along the shortest scaled axis
        S[sgn + k] = 0.0
        for j in range(d):
            S[st + j] = 0.0
        S[st + int(P[k, o.exit])] = 1.0
    for i in range(d):
        acc = 0.0
        vi = P[k, o.v + i]
        for j in range(d):
            acc += P[k, o.R + i * d + j] * S[st + j]
            vi += P[k, o.W + i * d + j] * S[sr + j]
        S[sn + k * d + i] = acc
        S[sV + k * d + i] = vi


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _weights(K, S, s):  # type: ignore[no-untyped-def]
    """Weights ``w_k`` of Algorithm 1 from the Γ_k in ``S`` (the limit 1/2 for 0/0)."""
    sG, sw = s[0], s[2]
    for k in range(K):
        gk = S[sG + k] - 1.0
        if gk < 0.0:
            gk = 0.0
        wk = 1.0
        for i in range(K):
            if i != k:
                gi = S[sG + i] - 1.0
                if gi < 0.0:
                    gi = 0.0
                den = gk + gi
                if den > 0.0:
                    wk *= gi / den
                else:
                    wk *= 0.5
        S[sw + k] = wk


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _obstacle_velocity(P, F, p, K, d, o, S, s):  # type: ignore[no-untyped-def]
    """ẋ_o (eqs. 10-11): decayed, weighted surface velocities (a receding one adds nothing when
    κ = 0); then ``f_rel = f − ẋ_o``, copied into ``y``."""
    sG, sgn, sw, sord, sn, sV, sxo, sfr, sy, sr, st = s
    for i in range(d):
        S[sxo + i] = 0.0
    for k in range(K):
        nv = 0.0
        for i in range(d):
            nv += S[sn + k * d + i] * S[sV + k * d + i]
        if P[k, o.tail] < 0.5 and nv < 0.0:
            continue
        gk = S[sG + k] - 1.0
        if gk < 0.0:
            gk = 0.0
        ck = S[sw + k] * math.exp(-gk / P[k, o.sigma])
        if ck > 0.0:
            for i in range(d):
                S[sxo + i] += ck * S[sV + k * d + i]
    for i in range(d):
        S[sfr + i] = F[p, i] - S[sxo + i]
        S[sy + i] = S[sfr + i]


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _apply_m(P, K, d, slide, o, S, s):  # type: ignore[no-untyped-def]
    """``y <- M_1 ... M_K y`` (``M_K`` acts first), ``M_k = λ_t I + (λ_1 − λ_t) n nᵀ``, with the
    tangential slide: an entering ``y`` whose tangential part is below ``slide · w_k/|Γ_k|^(1/ρ)``
    times its normal part gets it raised, along its own direction or, when that is zero, a fixed
    tangent (2D ``(−n_y, n_x)``; else the coordinate axis least aligned with n, made orthogonal).
    One loop body on purpose: a helper called per obstacle would add reference counting per call."""
    sG, sgn, sw, sord, sn, sV, sxo, sfr, sy, sr, st = s
    for k in range(K - 1, -1, -1):
        gk = S[sG + k]
        if gk < 1.0:
            gk = 1.0
        rho = P[k, o.rho]
        if rho == 1.0:
            sk = S[sw + k] / gk
        elif rho == 2.0:
            sk = S[sw + k] / math.sqrt(gk)
        else:
            sk = S[sw + k] / gk ** (1.0 / rho)
        a = 0.0
        yn = 0.0
        for i in range(d):
            a += S[sn + k * d + i] * S[sfr + i]
            yn += S[sn + k * d + i] * S[sy + i]
        lamt = 1.0 + sk
        lam1 = 1.0 - sk if (a < 0.0 or P[k, o.tail] > 0.5) else 1.0
        tn2 = 0.0
        yy = 0.0
        for i in range(d):
            S[sr + i] = S[sy + i] - yn * S[sn + k * d + i]  # tangential part
            tn2 += S[sr + i] * S[sr + i]
            yy += S[sy + i] * S[sy + i]
        if slide > 0.0 and yn < 0.0:
            deficit = slide * sk * (-yn) - math.sqrt(tn2)
            if deficit > 0.0:
                tn = math.sqrt(tn2)
                if tn > _TANGENT_EPS * math.sqrt(yy):
                    for i in range(d):
                        S[st + i] = S[sr + i] / tn
                elif d == 2:
                    S[st] = -S[sn + k * d + 1]
                    S[st + 1] = S[sn + k * d]
                else:
                    jm = 0
                    for i in range(1, d):
                        if abs(S[sn + k * d + i]) < abs(S[sn + k * d + jm]):
                            jm = i
                    nj = S[sn + k * d + jm]
                    ss = 0.0
                    for i in range(d):
                        S[st + i] = -nj * S[sn + k * d + i]
                    S[st + jm] += 1.0
                    for i in range(d):
                        ss += S[st + i] * S[st + i]
                    ns = math.sqrt(ss)
                    for i in range(d):
                        S[st + i] /= ns
                for i in range(d):
                    S[sr + i] += deficit * S[st + i]
        for i in range(d):
            S[sy + i] = lamt * S[sr + i] + lam1 * yn * S[sn + k * d + i]


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _push_out(P, OUT, p, K, d, o, S, s):  # type: ignore[no-untyped-def]
    """Inside an envelope: raise the normal velocity relative to the surface to ``depth/τ``,
    shallowest obstacle first (insertion sort by decreasing Γ, stable like numpy's)."""
    sG, sgn, sw, sord, sn, sV, sxo, sfr, sy, sr, st = s
    inside = 0
    for k in range(K):
        if S[sG + k] < 1.0:
            inside += 1
    if inside > 0:
        for k in range(K):
            S[sord + k] = k
        for a_ in range(1, K):
            key = int(S[sord + a_])
            b = a_ - 1
            while b >= 0 and S[sG + int(S[sord + b])] < S[sG + key]:
                S[sord + b + 1] = S[sord + b]
                b -= 1
            S[sord + b + 1] = key
        for j in range(K):
            k = int(S[sord + j])
            gk = S[sG + k]
            if gk >= 1.0:
                continue
            depth = P[k, o.scale]
            for i in range(1, d):
                if P[k, o.scale + i] < depth:
                    depth = P[k, o.scale + i]
            if S[sgn + k] > 0.0:
                dd = (1.0 - gk) / S[sgn + k]
                if dd < depth:
                    depth = dd
            target = depth / P[k, o.tau]
            q = 0.0
            for i in range(d):
                q += S[sn + k * d + i] * (OUT[p, i] - S[sV + k * d + i])
            if q < target:
                for i in range(d):
                    OUT[p, i] += (target - q) * S[sn + k * d + i]


def _make_run(D: int):  # type: ignore[no-untyped-def]
    """The fused kernel specialised for dimension ``D``.

    With ``d`` and the row offsets compile-time constants LLVM unrolls the d-loops and keeps values
    in registers: about 2.5x faster than a kernel generic in d.
    """
    o = obstacle_row(D).offsets  # frozen into the kernel

    # not cached itself: the closures share one name, so their cache entries would collide;
    # they are inlined into (and cached with) _run_dispatch
    @njit(cache=False, fastmath=False, error_model="numpy", inline="always")
    def _run(P, X, F, slide, OUT, S):  # type: ignore[no-untyped-def]
        """Modulate every row ``X[p]`` with velocity ``F[p]`` into ``OUT[p]``; ``S`` is scratch."""
        K = P.shape[0]
        d = D
        s = _scratch(K, d)
        sy, sxo = s[8], s[6]
        for p in range(X.shape[0]):
            for k in range(K):
                _obstacle_geometry(P, X, p, k, d, o, S, s)
            _weights(K, S, s)
            _obstacle_velocity(P, F, p, K, d, o, S, s)
            _apply_m(P, K, d, slide, o, S, s)  # y = M_1 ... M_K (f − ẋ_o)
            for i in range(d):
                OUT[p, i] = S[sy + i] + S[sxo + i]
            _push_out(P, OUT, p, K, d, o, S, s)

    return _run


_run2 = _make_run(2)
_run3 = _make_run(3)
#: dimensions the compiled kernels handle; :func:`pipeline.avoidance.modulate` takes the numpy path
#: for any other (a generic kernel would double the first compile for a rare case)
DIMS = (2, 3)


@njit(cache=True, fastmath=False, error_model="numpy")
def _run_dispatch(P, X, F, slide, OUT, S):  # type: ignore[no-untyped-def]
    """Pick the kernel specialised for ``X``'s dimension (the specialisations are compiled into and
    cached with this function; they are never called from Python directly)."""
    d = X.shape[1]
    if d == 3:
        _run3(P, X, F, slide, OUT, S)
    elif d == 2:
        _run2(P, X, F, slide, OUT, S)
    else:
        raise ValueError("the compiled modulation kernels handle d = 2 and d = 3 only")


#: :func:`pipeline.avoidance.layout.scratch_size`, compiled so that other kernels can call it.
scratch_size = njit(cache=True)(_scratch_size)


@njit(cache=True, fastmath=False, error_model="numpy")
def modulate_point_kernel(P, x, f, slide, out, S):  # type: ignore[no-untyped-def]
    """One point: ``P`` (K, m) packed obstacles; ``x``, ``f``, ``out`` (d,) float64; ``S`` scratch."""
    d = x.shape[0]
    _run_dispatch(P, x.reshape((1, d)), f.reshape((1, d)), slide, out.reshape((1, d)), S)


@njit(cache=True, fastmath=False, error_model="numpy")
def modulate_point3_kernel(P, x, f, slide, out, S):  # type: ignore[no-untyped-def]
    """:func:`modulate_point_kernel` for d = 3 only (the control tick's): the 3D specialisation
    alone, so that a caller that is always 3D does not compile the 2D one (half the compile)."""
    _run3(P, x.reshape((1, 3)), f.reshape((1, 3)), slide, out.reshape((1, 3)), S)


@njit(cache=True, fastmath=False, error_model="numpy")
def modulate_batch_kernel(P, X, F, slide, out):  # type: ignore[no-untyped-def]
    """(N, d) points ``X`` with velocities ``F`` into ``out`` (N, d)."""
    _run_dispatch(P, X, F, slide, out, np.empty(scratch_size(P.shape[0], X.shape[1])))


def warmup(d: int = 3) -> None:
    """Compile (or load from the cache) the kernels for float64 inputs before a control loop.

    The types must match the calls' (writable C-contiguous float64 arrays): a read-only array is
    another numba type and would compile again.
    """
    from pipeline.avoidance.obstacle import Obstacle
    from pipeline.geometry.superquadric import Superquadric

    P = np.array(Obstacle(Superquadric(half_axes=(1.0,) * d)).row(True)[None, :])  # writable, like Scene.P
    x = np.full(d, 2.0)
    out = np.empty(d)
    modulate_point_kernel(P, x, -x, 0.1, out, np.empty(scratch_size(1, d)))
    modulate_batch_kernel(P, x[None, :].copy(), -x[None, :].copy(), 0.1, out[None, :].copy())
