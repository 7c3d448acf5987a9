"""Settings of the report (``configs/report.toml`` mirrors these defaults)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import bounded, check_bounds


@dataclass(frozen=True)
class ReportConfig:
    """What the HTML report draws and how much data it embeds.

    viewer_trials_per_mode : trials per mode offered in the 3D trial viewer (failures first, then
        the successes with the smallest clearance); the trial table always lists every trial.
    path_points : samples per trajectory in the plots (trajectories are resampled in time).
    snapshots : box poses (frame, outline, Γ envelope) drawn along each trial in the 3D view.
    envelope_grid : (azimuth, elevation) samples of the drawn Γ = 1 surfaces.
    streamline_seeds : seeds per axis of the 2D streamline plot of the SEDS model.
    streamline_steps : integration steps per streamline.
    rollout_dt : Euler step of the 3D SEDS rollouts [s]; rollout_steps : their number of steps.
    cloud_points : largest number of point-cloud points drawn (a random subset beyond).
    keyframes : MuJoCo keyframes per rendered trial (0: none); keyframe_width/height in pixels.
    """

    viewer_trials_per_mode: int = bounded(4, ge=1, le=100)
    path_points: int = bounded(160, ge=10, le=5000)
    snapshots: int = bounded(3, ge=1, le=10)
    envelope_grid: tuple[int, int] = bounded((28, 14), ge=6, le=200)
    streamline_seeds: int = bounded(12, ge=2, le=60)
    streamline_steps: int = bounded(36, ge=2, le=1000)
    rollout_dt: float = bounded(0.01, gt=0, le=1.0, unit="s")
    rollout_steps: int = bounded(600, ge=1, le=100000)
    cloud_points: int = bounded(1500, ge=10, le=200000)
    keyframes: int = bounded(4, ge=0, le=12, note="(0: none)")
    keyframe_width: int = bounded(320, ge=32, le=1920, unit="px")
    keyframe_height: int = bounded(240, ge=32, le=1080, unit="px")

    def __post_init__(self) -> None:
        check_bounds(self)
