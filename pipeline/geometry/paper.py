"""The paper's box and the envelope-mapping defaults, defined once (Khansari-Zadeh & Billard 2012,
Sec. IV): the simulation's config defaults (:mod:`pipeline.sim.config`), the body-frame mapping
(:mod:`pipeline.geometry.body_frame`) and the report's fallbacks (:mod:`pipeline.report.obstacle`)
are these. Constants only (no imports), so that a config module can read them cheaply."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = [
    "ANCHORS",
    "DEFAULT_ANCHOR",
    "DEFAULT_MAX_POWER",
    "DEFAULT_REFERENCE",
    "PAPER_BOX_SIZE",
    "PAPER_ENVELOPE",
    "PAPER_ETA",
]

#: the paper's box, full dimensions [m] (footprint 0.11 x 0.33 m, 0.23 m tall)
PAPER_BOX_SIZE: tuple[float, float, float] = (0.11, 0.33, 0.23)
#: the paper's safety factor η of the box, per body axis
PAPER_ETA: tuple[float, float, float] = (3.5, 2.0, 1.5)
#: the paper's box envelope: ``a = (0.055, 0.165, 0.23)``, ``p = (2, 2, 4)``, reference on the table
PAPER_ENVELOPE: Mapping[str, Any] = {
    "half_axes": [0.055, 0.165, 0.23],
    "powers": [2, 2, 4],
    "reference": "base",
}
#: ``reference`` of an envelope file without one (what the simulation, and so every trial, did)
DEFAULT_REFERENCE = "centre"
#: the controller's default cap on the envelope's powers (docs/simulation.md: high powers react late)
DEFAULT_MAX_POWER = 2
#: how a centre-referenced superquadric is anchored by default (the paper's way: on the table)
DEFAULT_ANCHOR = "base"
#: the anchors the mapping knows
ANCHORS = ("base", "as-fitted")
