"""Ingest settings (``configs/ingest.toml``, section-less): a frozen, validated dataclass."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pipeline.config import bounded, check_bounds, require


@dataclass(frozen=True)
class IngestConfig:
    """How recordings become demonstrations. Units: seconds and metres.

    - ``gap`` [s]: split a recording where consecutive stamps are further apart than this;
      ``0`` keeps one demo per recording. ``pipeline ingest --gap`` overrides it.
    - ``dt`` [s]: uniform resampling step (linear interpolation of positions).
    - ``savgol_window`` [samples, odd] and ``savgol_order``: the Savitzky-Golay differentiator
      (least-squares polynomial of that order over the window) that gives the velocities; a
      demo needs at least ``savgol_window`` samples, before and after resampling.
    - ``still_fraction``: leading/trailing samples slower than this fraction of the demo's peak
      speed are trimmed (one still sample is kept at each end).
    - ``end_tolerance`` [m]: the largest allowed distance of a demo's end point from the
      attractor (the mean end point); ingest fails beyond it.
    - ``lasa_velocity``: ``"dataset"`` keeps LASA demos as published (uniform samples, the data
      set's own ``vel``, no trimming: the velocities the LASA benchmark scores against);
      ``"savgol"`` processes them like any recording.
    """

    gap: float = bounded(0.5, ge=0.0, unit="s")
    dt: float = bounded(0.01, gt=0.0, le=1.0, unit="s")
    savgol_window: int = 15
    savgol_order: int = bounded(3, ge=1)
    still_fraction: float = bounded(0.05, ge=0.0, lt=1.0)
    end_tolerance: float = bounded(0.02, gt=0.0, unit="m")
    lasa_velocity: Literal["dataset", "savgol"] = "dataset"

    def __post_init__(self) -> None:
        check_bounds(self)
        require(
            self.savgol_window >= 3 and self.savgol_window % 2 == 1,
            f"savgol_window must be an odd number >= 3, got {self.savgol_window}",
        )
        require(
            self.savgol_order < self.savgol_window,
            f"savgol_order must be < savgol_window ({self.savgol_window}), got {self.savgol_order}",
        )
