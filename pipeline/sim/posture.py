"""The home posture chosen by the controller: among many IK solutions for the target, the one whose
links keep farthest from the table and from the region the obstacles come through.

A 7-DoF arm reaches a 3D target x* with a 4-dimensional family of postures. :func:`choose_posture`
samples it: damped least-squares IK of the position task from ``n_seeds`` deterministic seeds spread
over the joint ranges (a scrambled Sobol sequence with a fixed seed; the optional hint ``q_seed``
first), each pulled weakly towards its own seed in the null space so that the solutions stay
distinct. Every solution that reaches x* (``tol``) is scored by the clearances of the links'
covering spheres (:func:`pipeline.controller.wholearm.arm_spheres`), per sphere::

    clearance_s = min(z_s − r_s − z_table,  dist(p_s, region) − r_s),   capped at ``cap``

with ``dist`` the signed distance to the region box (:class:`Region`: around the target's xy at
table level up to the target's height by default). The spheres of the last ``exclude_links`` links
(the flange, which must be at x*) are not scored. Solutions are compared *leximin* on the links'
smallest clearances: the largest smallest clearance wins; ties (within ``tie`` m) are broken by the
next smallest link, and so on, so that a
link whose clearance hardly depends on the posture (the base, the wrist next to x*) does not mask
the others. The comparison is per link (each link's smallest sphere clearance, sorted). Fully
deterministic for given inputs. Works on any MJCF with named hinge joints and a site.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.controller.wholearm import S_LINK, S_R, ArmSpheres, arm_spheres, point_jacobian, sphere_centres
from pipeline.errors import DataError

__all__ = ["PostureResult", "Region", "choose_posture", "posture_clearances"]


@dataclass(frozen=True)
class Region:
    """Axis-aligned box [m] the obstacles come through.

    ``half_xy``: half extents in x and y around ``center_xy`` (None: the target's x, y);
    z from ``z_low`` (None: the table height) to ``z_high`` (None: the target's height).
    """

    half_xy: tuple[float, float] = (0.3, 0.6)
    center_xy: tuple[float, float] | None = None
    z_low: float | None = None
    z_high: float | None = None

    def bounds(self, target: np.ndarray, table_z: float) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)) corners of the box for this target."""
        cx, cy = self.center_xy if self.center_xy is not None else (float(target[0]), float(target[1]))
        zl = table_z if self.z_low is None else self.z_low
        zh = float(target[2]) if self.z_high is None else self.z_high
        lo = np.array([cx - self.half_xy[0], cy - self.half_xy[1], zl])
        hi = np.array([cx + self.half_xy[0], cy + self.half_xy[1], max(zh, zl)])
        return lo, hi


@dataclass(frozen=True)
class PostureResult:
    """``q`` (n,) [rad] the chosen posture; ``residual`` [m] |x(q) − x*|; ``clearance`` [m] its
    smallest scored clearance; ``clearances`` (S,) per sphere [m] (NaN: not scored); ``index`` the
    chosen seed (0 is ``q_seed`` when given); ``n_solutions`` seeds that reached x*; ``seeds`` (N, n)."""

    q: np.ndarray
    residual: float
    clearance: float
    clearances: np.ndarray
    index: int
    n_solutions: int
    seeds: np.ndarray = field(repr=False)


def _box_sdist(P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Signed distance (N,) of points P (N, 3) to the box [lo, hi] (negative inside) [m]."""
    c = (lo + hi) / 2
    h = (hi - lo) / 2
    d = np.abs(P - c) - h
    out = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    return out + np.minimum(d.max(axis=1), 0.0)


def posture_clearances(
    centres: np.ndarray,
    spheres: np.ndarray,
    target: np.ndarray,
    *,
    table_z: float = 0.0,
    region: Region = Region(),
    exclude_links: int = 1,
    n_links: int = 7,
) -> np.ndarray:
    """Clearance (S,) [m] of each sphere (world centres (S, 3), table (S, 6) of :class:`ArmSpheres`)
    to the table plane and the region; NaN for the spheres of the last ``exclude_links`` links."""
    lo, hi = region.bounds(np.asarray(target, float), table_z)
    r = spheres[:, S_R]
    clr = np.minimum(centres[:, 2] - r - table_z, _box_sdist(centres, lo, hi) - r)
    clr[spheres[:, S_LINK] >= n_links - exclude_links] = np.nan
    return clr


def _link_minima(clr: np.ndarray, links: np.ndarray) -> np.ndarray:
    """Smallest scored clearance of each link with scored spheres (k,)."""
    out = [np.nanmin(clr[a:b]) for a, b in links if b > a and np.any(np.isfinite(clr[a:b]))]
    return np.asarray(out, float)


def _leximin_better(a: np.ndarray, b: np.ndarray, tie: float) -> bool:
    """True when sorted vector a beats sorted vector b: the first entry differing by > tie is larger."""
    for x, y in zip(a, b, strict=True):
        if x > y + tie:
            return True
        if x < y - tie:
            return False
    return False


def _ik_from_seed(
    model: Any,
    d: Any,
    q0: np.ndarray,
    qadr: np.ndarray,
    jid: np.ndarray,
    nj_site: int,
    sid: int,
    target: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    tol: float,
    max_iter: int,
    J: np.ndarray,
) -> tuple[np.ndarray, float]:
    """DLS IK of the site position from seed ``q0`` (weak null-space pull towards it), within
    [lo, hi]; returns (q, residual [m]); ``d`` holds the kinematics of q afterwards."""
    import mujoco

    q = q0.copy()
    err = math.inf
    best_err, best_it = math.inf, 0
    for it in range(max_iter):
        d.qpos[qadr] = q
        mujoco.mj_kinematics(model, d)
        e = target - d.site_xpos[sid]
        err = float(np.linalg.norm(e))
        if err < tol:
            break
        if err < 0.99 * best_err:
            best_err, best_it = err, it
        elif it - best_it > 30:  # stalled (at the limits or a singularity): give this seed up
            break
        point_jacobian(d.xanchor, d.xaxis, jid, nj_site, d.site_xpos[sid].copy(), J)
        A = J @ J.T
        lam2 = 1e-6 * np.trace(A) + (1e-4 if err < 0.05 else 1e-2)
        dq = J.T @ np.linalg.solve(A + lam2 * np.eye(3), e)
        # weak pull towards the seed in the null space keeps solutions apart
        z = 0.05 * (q0 - q)
        dq += z - J.T @ np.linalg.solve(A + 1e-9 * np.eye(3), J @ z)
        step = float(np.abs(dq).max())
        if step > 0.2:
            dq *= 0.2 / step
        q = np.clip(q + dq, lo, hi)
    return q, err


def choose_posture(
    model: Any,
    joints: tuple[str, ...] | list[str],
    site: str,
    target: np.ndarray,
    *,
    q_range: np.ndarray | None = None,
    q_seed: np.ndarray | None = None,
    n_seeds: int = 32,
    table_z: float = 0.0,
    region: Region = Region(),
    exclude_links: int = 1,
    cap: float = 0.3,
    tie: float = 0.005,
    limit_margin: float = 0.05,
    tol: float = 1e-6,
    max_iter: int = 300,
    seed: int = 0,
    spheres: ArmSpheres | None = None,
    where: str = "robot MJCF",
) -> PostureResult:
    """The IK solution for ``target`` (3,) [m] with the best link clearance (module docstring).

    ``model`` a compiled ``mujoco.MjModel``; ``joints`` the n hinge joints (names, base to tip);
    ``site`` the flange site; ``q_range`` (n, 2) [rad] (None: the MJCF's ranges, ±π when a joint is
    unlimited), narrowed by ``limit_margin`` on each side; ``q_seed`` (n,) optional hint, tried first;
    ``n_seeds`` more seeds (Sobol, ``seed``); ``tol`` [m] IK residual accepted. Raises
    :class:`DataError` when no seed reaches the target.
    """
    import mujoco
    from scipy.stats import qmc

    sp = spheres if spheres is not None else arm_spheres(model, joints, where=where)
    jid = sp.joints
    n = len(jid)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    if sid < 0:
        raise DataError(f"{where}: no site named {site!r}")
    # the site's link: the last joint among its body's ancestors
    anc = set()
    b = int(model.site_bodyid[sid])
    while b > 0:
        anc.add(b)
        b = int(model.body_parentid[b])
    moved = [i for i, j in enumerate(jid) if int(model.jnt_bodyid[j]) in anc]
    if not moved:
        raise DataError(f"{where}: site {site!r} is not moved by the joints")
    nj_site = max(moved) + 1
    if q_range is None:
        q_range = np.array(
            [model.jnt_range[j] if model.jnt_limited[j] else (-math.pi, math.pi) for j in jid], dtype=float
        )
    q_range = np.asarray(q_range, float).reshape(n, 2)
    lo = q_range[:, 0] + limit_margin
    hi = q_range[:, 1] - limit_margin
    if np.any(lo >= hi):
        raise DataError(f"{where}: a joint range is narrower than twice the limit margin {limit_margin} rad")
    target = np.asarray(target, float).reshape(3)
    qadr = np.array([model.jnt_qposadr[j] for j in jid])

    sob = qmc.Sobol(d=n, scramble=True, seed=seed).random(n_seeds)
    seeds = lo + (hi - lo) * (0.1 + 0.8 * sob)  # inside the ranges, away from the limits
    if q_seed is not None:
        seeds = np.vstack([np.clip(np.asarray(q_seed, float).reshape(1, n), lo, hi), seeds])

    d = mujoco.MjData(model)
    J = np.zeros((3, n))
    X = np.zeros((sp.spheres.shape[0], 3))
    best_q: np.ndarray | None = None
    best_key: np.ndarray | None = None
    best = (-1, math.inf, np.zeros(0))
    n_ok = 0
    for idx, q0 in enumerate(seeds):
        q, err = _ik_from_seed(model, d, q0, qadr, jid, nj_site, sid, target, lo, hi, tol, max_iter, J)
        if err >= tol:
            continue
        n_ok += 1
        sphere_centres(d.xpos, d.xmat, sp.spheres, X)
        clr = posture_clearances(
            X, sp.spheres, target, table_z=table_z, region=region, exclude_links=exclude_links, n_links=n
        )
        key = np.sort(np.minimum(_link_minima(clr, sp.links), cap))
        if best_key is None or _leximin_better(key, best_key, tie):
            best_key = key
            best_q = q.copy()
            best = (idx, err, clr)
    if best_q is None or best_key is None:
        raise DataError(
            f"{where}: the target {np.round(target, 4).tolist()} is out of reach of the robot "
            f"(no IK solution from {len(seeds)} seeds within {tol} m)"
        )
    idx, err, clr = best
    return PostureResult(
        q=best_q,
        residual=err,
        clearance=float(np.nanmin(clr)) if np.any(np.isfinite(clr)) else math.inf,
        clearances=clr,
        index=idx,
        n_solutions=n_ok,
        seeds=seeds,
    )
