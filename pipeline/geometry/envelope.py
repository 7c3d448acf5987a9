"""Convex Γ-envelopes fitted to obstacle point clouds, with a containment guarantee.

Three families (Khansari-Zadeh & Billard 2012, Sec. II, the Γ of eq. (2) with η = 1, and the
capsule of :mod:`pipeline.geometry.shapes`):

* **ellipsoid** — the minimum-volume enclosing ellipsoid (:mod:`pipeline.geometry.mvee`);
* **superquadric** — a frame among candidates (:mod:`pipeline.geometry.frames`), even powers
  ``p_i`` in 2..``max_power`` per axis and, for each choice, the half axes of least volume with
  **every point inside** (:mod:`pipeline.geometry.half_axes`). The tightest candidate wins (the
  MVEE itself is one candidate);
* **capsule** — a capped cylinder along the cloud's principal axis, the tightest radius and half
  length with every point inside (:mod:`pipeline.geometry.capsule_fit`).

:func:`fit_envelope` runs the steps of docs/geometry.md ("How the envelopes are fitted") in order:
checks and optional trimming, convex hull, MVEE, superquadric search, containment verification
(:mod:`pipeline.geometry.containment`). Only hull vertices can be active (the sublevel sets are
convex), so the solvers see a few hundred points even for 100k-point clouds. Tightness =
volume(envelope) / volume(convex hull).

The names of the step modules used by callers and tests are re-exported here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.errors import DataError, FitError
from pipeline.geometry.capsule import Capsule
from pipeline.geometry.containment import check_points, convex_hull, trim_outliers, verify_containment
from pipeline.geometry.frames import candidate_frames, local_coordinates, proper_rotation
from pipeline.geometry.half_axes import (
    ALLOWED_POWERS,
    EXHAUSTIVE_BUDGET,
    fit_half_axes,
    log_volumes,
    nondominated,
    search_powers,
)
from pipeline.geometry.mvee import CLARABEL_OPTIONS, MAX_CVXPY_VERTICES, khachiyan, mvee
from pipeline.geometry.superquadric import Superquadric, log_volume, orientation_from_matrix

__all__ = [
    "ALLOWED_POWERS",
    "CLARABEL_OPTIONS",
    "EXHAUSTIVE_BUDGET",
    "MAX_CVXPY_VERTICES",
    "REFERENCES",
    "EnvelopeFit",
    "Progress",
    "candidate_frames",
    "check_points",
    "convex_hull",
    "fit_envelope",
    "fit_half_axes",
    "khachiyan",
    "log_volume",
    "log_volumes",
    "mvee",
    "nondominated",
    "search_powers",
    "trim_outliers",
    "verify_containment",
]

SHAPES = ("superquadric", "ellipsoid", "capsule")
REFERENCES = ("centre", "base")

#: ``progress(done, total, label)``, called between the steps of a fit.
Progress = Callable[[int, int, str], None]


@dataclass(frozen=True)
class EnvelopeFit:
    """A fitted envelope and its statistics (JSON-able ``stats``)."""

    shape: Superquadric | Capsule
    stats: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class _Candidate:
    """One envelope candidate: its log volume (the ranking), the shape, how it was found."""

    log_volume: float
    shape: Superquadric
    how: dict[str, Any]


def fit_envelope(
    points: npt.ArrayLike,
    shape: str = "superquadric",
    *,
    max_power: int = 16,
    powers: Sequence[int] | None = None,
    reference: str = "centre",
    up: npt.ArrayLike | None = None,
    trim: float | None = None,
    frame: str = "world",
    where: str = "cloud",
    progress: Progress | None = None,
) -> EnvelopeFit:
    """Fit a convex Γ-envelope containing every point of a cloud.

    Parameters
    ----------
    points : (N, d) [m], d >= 2, finite; N >= d + 1 and not all on a hyperplane.
    shape : ``"superquadric"`` (default; powers per axis from 2..max_power), ``"ellipsoid"`` or
        ``"capsule"`` (:func:`pipeline.geometry.capsule_fit.fit_capsule`; reference ``"centre"``, no
        ``powers``).
    max_power : largest even power tried (2..16).
    powers : (d,) fixed even powers (e.g. the paper's box ``(2, 2, 4)``): only the half axes (and the
        frame) are fitted; ``max_power`` is then ignored.
    reference : ``"centre"`` (reference point = centre of the envelope) or ``"base"`` (the paper's
        box convention: reference point on the bottom face centre, last local axis along ``up``, so
        the upper half of the symmetric Γ covers the object; the lower half is below the support).
    up : (d,) up direction for ``reference="base"`` (default: the last axis, +z in 3D).
    trim : fraction in [0, 0.5) of outliers to drop first (robust mode); the kept points are
        guaranteed inside.
    frame : frame id written into the shape.

    Returns an :class:`EnvelopeFit` whose ``stats`` hold the tightness (volume / hull volume), the
    containment margin ``1 - max Γ``, the chosen powers, timing and method details.
    """
    t0 = time.perf_counter()
    _check_choices(shape, reference, max_power)
    if shape == "capsule":
        if reference != "centre":
            raise DataError(
                "a capsule's reference point is its centre; --reference base is for superquadrics"
            )
        if powers is not None:
            raise DataError("--powers does not apply to a capsule")
        from pipeline.geometry.capsule_fit import fit_capsule

        capsule, cstats = fit_capsule(points, trim=trim, frame=frame, where=where)
        return EnvelopeFit(capsule, cstats)
    P = check_points(points, where)
    n_in, d = P.shape
    fixed = _fixed_powers(powers, d, shape)
    P, n_trim = _trimmed(P, trim, where)
    upv = _up_direction(up, d) if reference == "base" else None
    report = progress or (lambda done, total, label: None)
    report(0, 3, "envelope: hull")
    V, hull_volume = convex_hull(P, where)
    report(1, 3, "envelope: ellipsoid")
    allowed = [p for p in ALLOWED_POWERS if p <= (2 if shape == "ellipsoid" else max_power)]
    E, info, candidates = _mvee_candidates(V, reference, fixed, frame)
    report(2, 3, "envelope: superquadric")
    n_eval = 0
    if shape == "superquadric" or reference == "base" or d > 3 or fixed is not None:
        cand, n_eval = _superquadric_candidate(V, P, E, reference, upv, fixed, allowed, frame)
        candidates.append(cand)
    best = _tightest(candidates, shape, where)
    fitted, gmax, inflations = verify_containment(best.shape, P)
    report(3, 3, "envelope: verified")
    volume = fitted.volume()
    enclosed = 0.5 * volume if reference == "base" else volume
    stats: dict[str, Any] = {
        "points_in": int(n_in),
        "points_used": int(P.shape[0]),
        "trimmed": int(n_trim),
        "trim_fraction": trim,
        "hull_vertices": int(V.shape[0]),
        "hull_volume": hull_volume,
        "volume": volume,
        "volume_above_base": 0.5 * volume if reference == "base" else None,
        "tightness": enclosed / hull_volume,
        "gamma_max": gmax,
        "margin": 1.0 - gmax,
        "inflations": inflations,
        "reference": reference,
        "up": None if upv is None else upv.tolist(),
        "max_power": int(max_power),
        "fixed_powers": None if fixed is None else fixed.tolist(),
        "power_choices_evaluated": int(n_eval),
        "ellipsoid": info,
        "fit_seconds": time.perf_counter() - t0,
        **best.how,
    }
    return EnvelopeFit(fitted, stats)


# --------------------------------------------------------------------------- option checks


def _check_choices(shape: str, reference: str, max_power: Any) -> None:
    """Refuse (DataError) an unknown ``shape`` or ``reference`` and a ``max_power`` outside 2..16 or odd."""
    if shape not in SHAPES:
        raise DataError(f"unknown shape {shape!r}; use 'superquadric', 'ellipsoid' or 'capsule'")
    if reference not in REFERENCES:
        raise DataError(f"unknown reference {reference!r}; use one of {', '.join(REFERENCES)}")
    if not (isinstance(max_power, int | np.integer) and 2 <= max_power <= 16 and max_power % 2 == 0):
        raise DataError(f"--max-power must be an even integer in 2..16, got {max_power!r}")


def _fixed_powers(powers: Sequence[int] | None, d: int, shape: str) -> np.ndarray | None:
    """``powers`` as (d,) int64 even integers >= 2 (all 2 for an ellipsoid), or None when not given."""
    if powers is None:
        return None
    fixed = np.asarray(powers).reshape(-1)
    if (
        fixed.size != d
        or not np.all(np.isfinite(fixed.astype(float)))
        or np.any(fixed != np.round(fixed))
        or np.any(fixed < 2)
        or np.any(fixed % 2)
    ):
        raise DataError(f"--powers must be {d} even integers >= 2, got {list(np.asarray(powers).tolist())}")
    fixed = fixed.astype(np.int64)
    if shape == "ellipsoid" and np.any(fixed != 2):
        raise DataError(f"an ellipsoid has all powers 2, got --powers {fixed.tolist()}")
    return fixed


def _trimmed(P: np.ndarray, trim: float | None, where: str) -> tuple[np.ndarray, int]:
    """The points kept by the robust mode (all of them without ``trim``) and the number dropped."""
    if trim is None:
        return P, 0
    if not (0.0 <= trim < 0.5):
        raise DataError(f"--trim must be a fraction in [0, 0.5), got {trim!r}")
    P, n_trim = trim_outliers(P, trim)
    return check_points(P, f"{where} (after trimming {n_trim})"), n_trim


def _up_direction(up: npt.ArrayLike | None, d: int) -> np.ndarray:
    """Unit (d,) up direction of ``reference="base"`` (default: the last axis)."""
    upv = np.eye(d)[-1] if up is None else np.asarray(up, dtype=float).reshape(-1)
    if upv.shape != (d,) or not np.all(np.isfinite(upv)) or np.linalg.norm(upv) == 0:
        raise DataError(f"up must be {d} finite numbers, not all zero, got {up!r}")
    return upv / np.linalg.norm(upv)


# --------------------------------------------------------------------------- candidates


def _mvee_candidates(
    V: np.ndarray, reference: str, fixed: np.ndarray | None, frame: str
) -> tuple[np.ndarray | None, dict[str, Any], list[_Candidate]]:
    """The MVEE of the hull vertices V (M, d) (d <= 3, ``centre`` only): ``(E, info, [candidate])``.

    ``E`` (its axes seed the candidate frames) is None where the MVEE is not computed; the MVEE is
    itself a candidate unless fixed powers other than all 2 are asked for.
    """
    d = V.shape[1]
    if d > 3 or reference != "centre":
        return None, {}, []
    c, E, info = mvee(V)
    if fixed is not None and not np.all(fixed == 2):
        return E, info, []
    R = proper_rotation(np.linalg.eigh(E)[1])
    a = 1.0 / np.sqrt(np.diag(R.T @ E @ R))
    sq = Superquadric(tuple(a.tolist()), (2,) * d, tuple(c.tolist()), orientation_from_matrix(R), frame)
    how = {"orientation_from": "mvee", "centre_from": "mvee"}
    return E, info, [_Candidate(math.log(sq.volume()), sq, how)]


def _superquadric_candidate(
    V: np.ndarray,
    P: np.ndarray,
    E: np.ndarray | None,
    reference: str,
    up: np.ndarray | None,
    fixed: np.ndarray | None,
    allowed: list[int],
    frame: str,
) -> tuple[_Candidate, int]:
    """The best superquadric over the candidate frames: ``(candidate, power choices evaluated)``.

    Every frame is screened with equal powers 2, 4, 8, 16 (or the fixed powers); the best frame gets
    the full power search (:func:`search_powers`) or the half axes for the fixed powers.
    """
    d = V.shape[1]
    screen_powers = (
        fixed[None, :]
        if fixed is not None
        else np.array([[p] * d for p in allowed if p in (2, 4, 8, 16)], dtype=np.int64)
    )
    screen: list[tuple[float, str, np.ndarray, np.ndarray, np.ndarray]] = []
    for name, R in candidate_frames(V, P, E, reference, up):
        cw, L = local_coordinates(V, R, reference)
        if L.shape[0] <= 400:  # O(M^2) filter; beyond that the working set alone copes
            L = L[nondominated(L)]
        _, lv_eq = fit_half_axes(L, screen_powers)
        screen.append((float(lv_eq.min()), name, R, cw, L))
    n_eval = len(screen) * len(screen_powers)
    screen.sort(key=lambda s: s[0])
    _, name, R, cw, L = screen[0]
    if fixed is not None:
        a_f, lv_f = fit_half_axes(L, fixed[None, :])
        pw, a, lv_best, n = fixed, a_f[0], float(lv_f[0]), 1
    else:
        pw, a, lv_best, n = search_powers(L, allowed)
    sq = Superquadric(
        tuple(a.tolist()),
        tuple(int(v) for v in pw),
        tuple(cw.tolist()),
        orientation_from_matrix(R) if d <= 3 else None,
        frame,
    )
    how = {
        "orientation_from": name,
        "centre_from": "bottom face" if reference == "base" else "bounding-box midpoint",
        "active_points": int(L.shape[0]),
    }
    return _Candidate(lv_best, sq, how), n_eval + n


def _tightest(candidates: list[_Candidate], shape: str, where: str) -> _Candidate:
    """The candidate of least volume (ellipsoids only for ``shape="ellipsoid"``)."""
    if shape == "ellipsoid":
        candidates = [c for c in candidates if c.shape.kind == "ellipsoid"]
    if not candidates:  # pragma: no cover - every branch adds one
        raise FitError(f"{where}: no envelope candidate")
    return min(candidates, key=lambda c: c.log_volume)
