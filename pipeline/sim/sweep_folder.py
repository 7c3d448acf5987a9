"""The sweep folder and its ``sweep/1`` document: cell folders, per-cell statistics, the envelope.

Sweep folder::

    SWEEP_DIR/sweep.json                      schema "sweep/1" (below)
    SWEEP_DIR/report.html                     success-rate heatmaps per mode (``pipeline sweep``)
    SWEEP_DIR/cells/<cell-id>/<mode>/         a run folder (:mod:`pipeline.runs`)

``<cell-id>`` is ``name=value`` per axis joined by ``,`` (``box_speed=0.6,box_spin_deg=40``).
``sweep.json``: ``{"schema": "sweep/1", "params": {grid, trials_per_cell, seed, modes, config,
model, shape}, "axes": [{"name", "path", "values"}], "modes", "envelope_threshold", "cells":
[{"id", "values": {name: v}, "overrides": {path: v}, "modes": {mode: {"trials", "successes",
"success_rate", "success_ci95": [lo, hi] (Wilson), "min_clearance_median", "verdict": "inside" |
"outside" | "uncertain", "dir"}}}], "envelope": {mode: {...}}}``. A cell is *inside* the envelope
of success when the lower end of its 95 % interval is at least the threshold (default 0.8, the
paper's 16 of 20), *outside* when the upper end is below it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.runs import Aggregate
from pipeline.sim.grid import Axis, Cell

__all__ = [
    "ENVELOPE_THRESHOLD",
    "SweepFolder",
    "cell_row",
    "cell_summary",
    "envelope_summary",
    "verdict",
]

#: Success rate that separates the envelope of success from the rest (the paper's 16 of 20).
#: A cell is only *inside* once its interval's lower end clears it: at 100 % success that takes
#: 16 trials for 0.8 (35 for 0.9).
ENVELOPE_THRESHOLD = 0.8


class SweepFolder:
    """Paths of a sweep folder."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.sweep_json = self.path / "sweep.json"
        self.page = self.path / "report.html"

    def run_dir(self, cell_id: str, mode: str) -> Path:
        """The run folder of one cell and mode."""
        return self.path / "cells" / cell_id / mode


def verdict(lo: float, hi: float, threshold: float) -> str:
    """``inside`` the envelope of success, ``outside`` it, or ``uncertain`` at this many trials."""
    if lo >= threshold:
        return "inside"
    if hi < threshold:
        return "outside"
    return "uncertain"


def cell_summary(agg: Aggregate, threshold: float, run_dir: str) -> dict[str, Any]:
    """One cell's entry for one mode in ``sweep.json`` (``cells[].modes[mode]``)."""
    lo, hi = agg.success_ci95
    return {
        "trials": agg.trials,
        "successes": agg.successes,
        "success_rate": agg.success_rate,
        "success_ci95": [lo, hi],
        "min_clearance_median": agg.min_clearance.median,
        "verdict": verdict(lo, hi, threshold) if agg.trials else "uncertain",
        "dir": run_dir,
    }


def cell_row(cell: Cell, axes: Sequence[Axis]) -> dict[str, Any]:
    """A cell's ``sweep.json`` row before its modes are filled in."""
    return {
        "id": cell.id,
        "values": cell.values,
        "overrides": {a.path: cell.values[a.name] for a in axes},
        "modes": {},
    }


def envelope_summary(axes: Sequence[Axis], cells: Sequence[Mapping[str, Any]], mode: str) -> dict[str, Any]:
    """Where the envelope of success ends, along the first axis.

    For every combination of the other axes' values: ``last_inside``, the largest value of the
    first axis up to which every cell is inside the envelope (None when the first is not), and
    ``first_outside``, the smallest value whose cell is outside it.
    """
    first = axes[0]
    lines: dict[str, dict[str, Any]] = {}
    for cell in cells:
        rest = {k: v for k, v in cell["values"].items() if k != first.name}
        key = json.dumps(rest, sort_keys=True)
        line = lines.setdefault(key, {"at": rest, "cells": []})
        line["cells"].append((cell["values"][first.name], cell["modes"][mode]["verdict"]))
    limits = []
    for line in lines.values():
        pts = sorted(line["cells"], key=lambda t: t[0])
        last_inside = None
        for v, ver in pts:
            if ver != "inside":
                break
            last_inside = v
        first_outside = next((v for v, ver in pts if ver == "outside"), None)
        limits.append({"at": line["at"], "last_inside": last_inside, "first_outside": first_outside})
    counts = {
        k: sum(1 for c in cells if c["modes"][mode]["verdict"] == k)
        for k in ("inside", "uncertain", "outside")
    }
    return {"axis": first.name, "cells": counts, "limits": limits}
