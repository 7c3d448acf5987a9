"""Regenerate the bundled capsule point cloud (deterministic): ``python data/make_capsule_cloud.py``.

A pole (a capsule of radius 0.03 m and half length 0.15 m of its axis segment, 0.36 m long in all)
lies on the table (z = 0) at (0.50, -0.30) m with its axis horizontal, yawed by 30 degrees, in the
robot base frame ``world``. Its surface is sampled uniformly by area (a merged multi-view scan),
without the strip within 6 mm of the table (hidden by the contact), with 1 mm isotropic Gaussian
noise. ``pipeline envelope data/capsule_cloud.ply -o caps.json --shape capsule`` fits it.

Written beside this script: ``capsule_cloud.ply`` — 3000 points, binary little-endian float32.
Another capsule: ``python data/make_capsule_cloud.py --radius 0.1 --half-length 0.15 -o log.ply`` (a
log as tall as the paper's box is high, 0.2 m; the 6 cm pole passes under the arm's links).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from pipeline.geometry.sampling import sample_capsule_surface, write_ply, yaw_matrix  # noqa: E402

RADIUS = 0.03  # m
HALF_LENGTH = 0.15  # m
YAW_DEG = 30.0
NOISE = 0.001  # m
HIDDEN = 0.006  # m above the table: not seen by the scan


def capsule_cloud(
    n: int, rng: np.random.Generator, radius: float = RADIUS, half_length: float = HALF_LENGTH
) -> np.ndarray:
    """n points (n, 3) on the visible surface of the posed pole (axis ``radius`` above the table at
    (0.50, -0.30) m, yawed by YAW_DEG), with noise."""
    local = np.empty((0, 3))
    while len(local) < n:
        p = sample_capsule_surface(radius, half_length, 2 * n, 0.0, rng)
        lying = np.stack([p[:, 2], p[:, 1], p[:, 0]], axis=1)  # the capsule's axis (z) along x
        local = np.vstack([local, lying[lying[:, 2] + radius > HIDDEN]])
    local = local[:n] + rng.normal(0.0, NOISE, size=(n, 3))
    return local @ yaw_matrix(np.deg2rad(YAW_DEG)).T + np.array([0.50, -0.30, radius])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=RADIUS, help="capsule radius [m]")
    ap.add_argument(
        "--half-length", type=float, default=HALF_LENGTH, help="half length of its axis segment [m]"
    )
    ap.add_argument("-o", "--out", type=Path, default=HERE / "capsule_cloud.ply")
    a = ap.parse_args()
    rng = np.random.default_rng(20120515)
    write_ply(a.out, capsule_cloud(3000, rng, a.radius, a.half_length))


if __name__ == "__main__":
    main()
