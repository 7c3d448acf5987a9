"""Fit a capsule (capped cylinder) containing every point of a cloud (``pipeline envelope --shape capsule``).

Steps (docs/geometry.md, "Capsules"):

1. the checks (and optional trimming) of every envelope fit (:mod:`pipeline.geometry.containment`);
2. the axis direction ``e``: the principal axis of the points (PCA, the largest eigenvalue of their
   covariance); the sign is fixed so that the largest component of ``e`` is positive;
3. the radius: the smallest circle (3D; an interval in 2D) containing the points projected on the
   plane orthogonal to ``e`` — a second-order cone problem ``min r s.t. |q_j − c| <= r`` on the
   projections' 2D hull vertices, solved by cvxpy/Clarabel — its centre places the axis line;
4. the half length: with axial coordinates ``t_j`` and radial distances ``ρ_j``, a point is inside
   the capsule of centre ``t0`` and half length ``h`` iff ``|t_j − t0| <= h + √(r² − ρ_j²)``; the
   tightest is ``t0 = (U + L)/2``, ``h = max((U − L)/2, 0)`` with ``U = max_j (t_j − s_j)``,
   ``L = min_j (t_j + s_j)``, ``s_j = √(r² − ρ_j²)``;
5. the containment guarantee: Γ of the final :class:`~pipeline.geometry.capsule.Capsule` on every
   used point; if rounding leaves max Γ > 1 the radius is inflated minimally (``r ← r √Γmax``, a
   few ulps more) and checked again.

Tightness = volume(capsule) / volume(convex hull), as for the other families.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.errors import DataError, FitError
from pipeline.geometry.capsule import Capsule
from pipeline.geometry.containment import check_points, convex_hull
from pipeline.geometry.envelope import _trimmed
from pipeline.geometry.mvee import CLARABEL_OPTIONS
from pipeline.geometry.superquadric import orientation_from_matrix

__all__ = ["capsule_frame", "enclosing_circle", "fit_capsule", "verify_capsule"]


def capsule_frame(P: np.ndarray) -> np.ndarray:
    """World-from-local rotation (d, d), proper, whose last column is the points' principal axis
    (the largest-variance direction, sign: largest component positive)."""
    X = P - P.mean(axis=0)
    w, V = np.linalg.eigh(X.T @ X / len(P))
    order = np.argsort(w)  # ascending: the principal axis last
    R = V[:, order]
    e = R[:, -1]
    if e[int(np.argmax(np.abs(e)))] < 0:
        R[:, -1] = -e
    if np.linalg.det(R) < 0:
        R[:, 0] = -R[:, 0]
    return R  # type: ignore[no-any-return]


def enclosing_circle(Q: np.ndarray) -> tuple[np.ndarray, float]:
    """The smallest circle containing 2D points ``Q`` (M, 2): centre (2,) and radius, by the SOCP
    ``min r s.t. |q_j − c| <= r`` (cvxpy/Clarabel) on the points' convex hull vertices."""
    import cvxpy as cp
    from scipy.spatial import ConvexHull, QhullError

    try:
        H = Q[ConvexHull(Q).vertices]
    except (QhullError, ValueError):  # collinear projections: all points are candidates
        H = Q
    c = cp.Variable(2)
    r = cp.Variable()
    prob = cp.Problem(cp.Minimize(r), [cp.norm(H - c[None, :], 2, axis=1) <= r])
    try:
        with warnings.catch_warnings():  # "optimal_inaccurate" is accepted: containment is verified
            warnings.simplefilter("ignore")
            prob.solve(solver=cp.CLARABEL, **CLARABEL_OPTIONS)
        solved = True
    except cp.error.SolverError:
        solved = False
    if not solved or c.value is None:  # fall back to the bounding-box centre
        centre = 0.5 * (H.min(axis=0) + H.max(axis=0))
        return centre, float(np.max(np.linalg.norm(H - centre, axis=1)))
    centre = np.asarray(c.value, float)
    return centre, float(np.max(np.linalg.norm(Q - centre, axis=1)))


def verify_capsule(shape: Capsule, points: np.ndarray) -> tuple[Capsule, float, int]:
    """Ensure Γ <= 1 on every point with the capsule's own evaluation, inflating the radius minimally.

    Returns ``(capsule, max Γ, inflation steps)``; :class:`FitError` when it cannot be met."""
    g = math.inf
    for steps in range(20):
        g = float(np.max(shape.gamma(points)))
        if g <= 1.0:
            return shape, g, steps
        fac = math.sqrt(g) * (1.0 + 4 * np.finfo(float).eps * (1 + steps) ** 2)
        shape = Capsule(
            shape.radius * fac,
            shape.half_length,
            position=shape.position,
            orientation=shape.orientation,
            frame=shape.frame,
            dim=shape.dim,
        )
    raise FitError(f"capsule containment could not be verified (max Γ {g!r} after 20 inflations)")


def fit_capsule(
    points: npt.ArrayLike, *, trim: float | None = None, frame: str = "world", where: str = "cloud"
) -> tuple[Capsule, dict[str, Any]]:
    """The tightest capsule along the cloud's principal axis that contains every point (module
    docstring): ``(capsule, stats)``. ``points`` (N, d) [m], d = 2 or 3. Raises :class:`DataError`
    naming ``where`` on bad points (the checks of :func:`pipeline.geometry.envelope.fit_envelope`)."""
    t0 = time.perf_counter()
    P = check_points(points, where)
    n_in, d = P.shape
    if d not in (2, 3):
        raise DataError(f"{where}: a capsule is fitted to 2D or 3D points, got dimension {d}")
    P, n_trim = _trimmed(P, trim, where)
    V, hull_volume = convex_hull(P, where)
    R = capsule_frame(V)
    L = V @ R  # hull vertices in the capsule frame (only they can bind: the capsule is convex)
    if d == 3:
        c2, _ = enclosing_circle(L[:, :2])
    else:
        c2 = np.array([0.5 * (L[:, 0].min() + L[:, 0].max())])
    rho = np.linalg.norm(L[:, :-1] - c2, axis=1)
    r = float(rho.max())
    if not r > 0:
        raise DataError(f"{where}: the points lie on a line; no capsule of positive radius")
    t = L[:, -1]
    s = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
    upper, lower = float(np.max(t - s)), float(np.min(t + s))
    tc = 0.5 * (upper + lower)
    h = max(0.5 * (upper - lower), 0.0)
    centre = R @ np.concatenate([c2, [tc]])
    shape = Capsule(
        r, h, position=tuple(centre.tolist()), orientation=orientation_from_matrix(R), frame=frame, dim=d
    )
    fitted, gmax, inflations = verify_capsule(shape, P)
    volume = fitted.volume()
    stats: dict[str, Any] = {
        "points_in": int(n_in),
        "points_used": int(P.shape[0]),
        "trimmed": int(n_trim),
        "trim_fraction": trim,
        "hull_vertices": int(V.shape[0]),
        "hull_volume": hull_volume,
        "volume": volume,
        "volume_above_base": None,
        "tightness": volume / hull_volume,
        "gamma_max": gmax,
        "margin": 1.0 - gmax,
        "inflations": inflations,
        "reference": "centre",
        "axis": (R[:, -1]).tolist(),
        "orientation_from": "pca-axis",
        "fit_seconds": time.perf_counter() - t0,
    }
    return fitted, stats
