"""The 1 kHz Cartesian controller of the dodge trials.

* :mod:`~pipeline.sim.control.layout`: the packed vectors the tick reads and writes (parameters,
  box state, output; their offsets records ``P_AT``, ``B_AT``, ``O_AT`` and lengths);
* :mod:`~pipeline.sim.control.params`: :class:`ControlParams` (with an :class:`ObstacleParams` per obstacle) and their packing
  (:func:`pack_params`, :func:`pack_rows`);
* :mod:`~pipeline.sim.control.tick`: the fused, compiled :func:`control_tick` (SEDS ``f`` →
  modulation or CBF → DLS IK → joint speed scaling);
* :mod:`~pipeline.sim.control.reference`: :func:`reference_tick`, the same maths in plain numpy.

The SEDS model enters packed by :meth:`pipeline.seds.model.SedsModel.packed`.
"""

from __future__ import annotations

from pipeline.sim.control.layout import (
    B_LEN,
    BOX,
    O_AT,
    O_LEN,
    OUT,
    PARAMS,
)
from pipeline.sim.control.params import ControlParams, ObstacleParams, pack_params, pack_rows
from pipeline.sim.control.reference import reference_tick
from pipeline.sim.control.tick import control_tick

__all__ = [
    "BOX",
    "B_LEN",
    "OUT",
    "O_AT",
    "O_LEN",
    "PARAMS",
    "ControlParams",
    "ObstacleParams",
    "control_tick",
    "pack_params",
    "pack_rows",
    "reference_tick",
]
