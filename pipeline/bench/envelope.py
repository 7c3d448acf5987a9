"""``pipeline bench envelope``: fit time and tightness of envelopes on 100k-point box clouds.

For each box (known size and yaw, five visible faces plus the bottom, 2 mm Gaussian noise) the
superquadric and the ellipsoid are fitted to the whole cloud and timed (warm: imports and first-call
costs are paid on a small cloud first, and reported apart). Figures: seconds, tightness
(volume / convex-hull volume), volume / true box volume, chosen powers, containment margin.

References run in the same process:

* the closed-form ratios for an exact box (MVEE 2.72, equal powers 8: 1.42, 16: 1.21);
* Khachiyan's algorithm alone (tol 1e-4) for the ellipsoid: time and volume ratio to ours;
* cvxpy + Clarabel on the same convex half-axes problem at the chosen powers and frame: volume
  ratio (optimality of our interior-point solver; 1.000 expected) and time per power choice.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from pipeline.bench.common import BenchRun, Measured, Progress
from pipeline.geometry.containment import convex_hull
from pipeline.geometry.envelope import EnvelopeFit, fit_envelope
from pipeline.geometry.half_axes import ALLOWED_POWERS, fit_half_axes, log_volume
from pipeline.geometry.mvee import khachiyan
from pipeline.geometry.sampling import ALL_FACES, sample_box_surface, yaw_matrix
from pipeline.geometry.superquadric import Superquadric

BOXES: dict[str, tuple[tuple[float, float, float], float]] = {
    "paper box 0.11x0.33x0.23": ((0.11, 0.33, 0.23), 30.0),
    "cube 0.2": ((0.2, 0.2, 0.2), 12.0),
    "plate 0.4x0.3x0.02": ((0.4, 0.3, 0.02), -50.0),
}


def _closed_form(p: int, d: int = 3) -> float:
    """Volume / box volume of the equal-power-p superquadric through an exact box's corners."""
    return 2**d * math.gamma(1 + 1 / p) ** d / math.gamma(1 + d / p) * d ** (d / p) / 2**d


def _cvxpy_half_axes(X: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Reference: the half-axes problem for fixed powers in cvxpy/Clarabel; (log volume, seconds)."""
    import cvxpy as cp

    t0 = time.perf_counter()
    A = np.abs(X)
    m = A.max(axis=0)
    B = (A / m) ** p
    s = cp.Variable(X.shape[1], pos=True)
    prob = cp.Problem(cp.Maximize(cp.sum(cp.multiply(1.0 / p, cp.log(s)))), [B @ s <= 1])
    prob.solve(solver=cp.CLARABEL)
    sig = np.asarray(s.value) / float(np.max(B @ s.value))
    a = m * sig ** (-1.0 / p)
    return log_volume(a, p), time.perf_counter() - t0


def _measure(quick: bool, shapes: str | None, say: Progress) -> Measured:
    """Fit the boxes of :data:`BOXES` (``quick``: the first) and time the references."""
    n = 20_000 if quick else 100_000
    boxes = dict(list(BOXES.items())[:1]) if quick else BOXES
    rng = np.random.default_rng(2012)

    t0 = time.perf_counter()
    warm = sample_box_surface((0.1, 0.2, 0.3), 500, 0.002, rng, faces=ALL_FACES)
    fit_envelope(warm)
    fit_envelope(warm, "ellipsoid")
    first_call = time.perf_counter() - t0

    lines = [
        f"envelope benchmark: {n} points per cloud, 2 mm noise, warm timings (imports + first call {first_call:.2f} s)",
        f"closed-form references on an exact box: MVEE/box {_closed_form(2):.3f}, "
        f"equal powers 8 {_closed_form(8):.3f}, 16 {_closed_form(16):.3f}",
    ]
    results: list[dict[str, Any]] = []
    for i, (name, (size, yaw)) in enumerate(boxes.items()):
        say(i, len(boxes), f"bench envelope: {name}")
        row, box_lines = _bench_box(name, size, yaw, n, rng)
        results.append(row)
        lines += box_lines
    say(len(boxes), len(boxes), "bench envelope: done")
    lines.append(f"(power choices per axis: {ALLOWED_POWERS}; exhaustive search over all combinations in 3D)")
    return Measured(
        lines,
        params={"name": "envelope", "points": n, "quick": quick},
        fields={"first_call_seconds": first_call, "results": results},
    )


run = BenchRun(_measure)


def _bench_box(
    name: str, size: tuple[float, float, float], yaw: float, n: int, rng: np.random.Generator
) -> tuple[dict[str, Any], list[str]]:
    """Fit both families to an ``n``-point cloud of one box (``yaw`` [deg]) and run the references.

    Returns the box's JSON row and its printed lines.
    """
    local = sample_box_surface(size, n, 0.002, rng, faces=ALL_FACES, base=False)
    P = local @ yaw_matrix(math.radians(yaw)).T + np.array([0.5, -0.2, 0.3])
    box_volume = float(np.prod(size))
    row: dict[str, Any] = {"box": name, "size": list(size), "yaw_deg": yaw, "points": n}
    fits: dict[str, EnvelopeFit] = {}
    for kind in ("superquadric", "ellipsoid"):
        t = time.perf_counter()
        fit = fits[kind] = fit_envelope(P, kind)
        assert isinstance(fit.shape, Superquadric)  # the benchmark's kinds are superquadrics
        dt = time.perf_counter() - t
        row[kind] = {
            "seconds": dt,
            "tightness": fit.stats["tightness"],
            "volume_over_box": fit.shape.volume() / box_volume,
            "powers": list(fit.shape.powers or ()),
            "half_axes": list(fit.shape.half_axes),
            "margin": fit.stats["margin"],
            "hull_vertices": fit.stats["hull_vertices"],
        }
    # reference 1: Khachiyan alone on the hull vertices
    V, hull_volume = convex_hull(P)
    t = time.perf_counter()
    _, E, iters = khachiyan(V, tol=1e-4)
    t_k = time.perf_counter() - t
    v_k = (4 / 3) * math.pi / math.sqrt(np.linalg.det(E))
    # reference 2: cvxpy on the half-axes problem at the chosen powers and pose
    sq = fits["superquadric"].shape
    assert isinstance(sq, Superquadric)
    Xl = sq.to_local(V)
    p = np.asarray(sq.powers, dtype=np.int64)
    lv_ref, t_ref = _cvxpy_half_axes(Xl, p)
    t = time.perf_counter()
    _, lv_ours = fit_half_axes(Xl, p[None, :])
    t_ours = time.perf_counter() - t
    row["khachiyan"] = {
        "seconds": t_k,
        "iterations": iters,
        "volume_ratio_to_ours": v_k / fits["ellipsoid"].shape.volume(),
    }
    row["cvxpy_half_axes"] = {
        "seconds_per_choice": t_ref,
        "ours_seconds_per_choice": t_ours,
        "volume_ratio_ours_to_cvxpy": math.exp(lv_ours[0] - lv_ref),
    }
    return row, _box_lines(row, hull_volume, p.tolist())


def _box_lines(row: dict[str, Any], hull_volume: float, powers: list[int]) -> list[str]:
    """The printed lines of one box's results (hull volume [m^3], powers of the cvxpy reference)."""
    s, e, k, c = row["superquadric"], row["ellipsoid"], row["khachiyan"], row["cvxpy_half_axes"]
    t_ref, t_ours = c["seconds_per_choice"], c["ours_seconds_per_choice"]
    return [
        f"{row['box']} (yaw {row['yaw_deg']:g} deg, hull {hull_volume * 1e3:.3f} L, {s['hull_vertices']} hull vertices):",
        f"  superquadric {s['seconds']:.3f} s  powers {tuple(s['powers'])}  volume/hull {s['tightness']:.3f}  "
        f"volume/box {s['volume_over_box']:.3f}  margin {s['margin']:.1e}",
        f"  ellipsoid    {e['seconds']:.3f} s  volume/hull {e['tightness']:.3f}  volume/box {e['volume_over_box']:.3f}  "
        f"superquadric/ellipsoid volume {s['volume_over_box'] / e['volume_over_box']:.3f}",
        f"  ref Khachiyan alone: {k['seconds']:.3f} s ({k['iterations']} it), volume {k['volume_ratio_to_ours']:.4f} x ours",
        f"  ref cvxpy/Clarabel half axes at powers {tuple(powers)}: {t_ref * 1e3:.1f} ms per choice vs ours "
        f"{t_ours * 1e3:.1f} ms ({t_ref / max(t_ours, 1e-9):.1f}x); our volume / cvxpy's "
        f"{c['volume_ratio_ours_to_cvxpy']:.6f}",
    ]
