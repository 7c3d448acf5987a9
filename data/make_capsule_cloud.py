"""Regenerate the bundled capsule point cloud (deterministic): ``python data/make_capsule_cloud.py``.

A pole (a capsule of radius 0.03 m and half length 0.15 m of its axis segment, 0.36 m long in all)
lies on the table (z = 0) at (0.50, -0.30) m with its axis horizontal, yawed by 30 degrees, in the
robot base frame ``world``. Its surface is sampled uniformly by area (a merged multi-view scan),
without the strip within 6 mm of the table (hidden by the contact), with 1 mm isotropic Gaussian
noise. ``pipeline envelope data/capsule_cloud.ply -o caps.json --shape capsule`` fits it.

Written beside this script: ``capsule_cloud.ply`` — 3000 points, binary little-endian float32.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from pipeline.geometry.sampling import sample_capsule_surface, write_ply, yaw_matrix  # noqa: E402

RADIUS = 0.03  # m
HALF_LENGTH = 0.15  # m
CENTRE = np.array([0.50, -0.30, RADIUS])  # the axis lies RADIUS above the table [m]
YAW_DEG = 30.0
NOISE = 0.001  # m
HIDDEN = 0.006  # m above the table: not seen by the scan


def capsule_cloud(n: int, rng: np.random.Generator) -> np.ndarray:
    """n points (n, 3) on the visible surface of the posed pole, with noise."""
    local = np.empty((0, 3))
    while len(local) < n:
        p = sample_capsule_surface(RADIUS, HALF_LENGTH, 2 * n, 0.0, rng)
        lying = np.stack([p[:, 2], p[:, 1], p[:, 0]], axis=1)
        local = np.vstack([local, lying[lying[:, 2] + RADIUS > HIDDEN]])
    local = local[:n] + rng.normal(0.0, NOISE, size=(n, 3))
    return local @ yaw_matrix(np.deg2rad(YAW_DEG)).T + CENTRE


def main() -> None:
    rng = np.random.default_rng(20120515)
    write_ply(HERE / "capsule_cloud.ply", capsule_cloud(3000, rng))


if __name__ == "__main__":
    main()
