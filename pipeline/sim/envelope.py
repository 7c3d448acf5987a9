"""The box's Γ-envelope in the box's body frame, as the controller uses it.

The mapping itself is :func:`pipeline.geometry.body_frame.envelope_in_body_frame` (shared with the
report, so that the page draws the envelope where the trial put it); this module applies it under
a :class:`~pipeline.sim.config.DodgeConfig`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pipeline.geometry.body_frame import BoxEnvelope, envelope_in_body_frame
from pipeline.sim.config import DodgeConfig

__all__ = ["BoxEnvelope", "box_envelope"]


def box_envelope(shape: Mapping[str, Any], config: DodgeConfig, where: str = "shape") -> BoxEnvelope:
    """Box Γ in the box's body frame from an ``envelope/1`` JSON (or a bare shape dict), under the
    config's box size, ``[avoidance] max_power`` and ``anchor`` (the rules of
    :mod:`pipeline.geometry.body_frame`: axes matched to the box's, the power cap, ``reference``
    base/centre (a file without one: centre), the paper's re-anchoring; a capsule lies along the
    body's y axis). Raises :class:`DataError` naming ``where`` for a shape that does not parse, is
    not 3D or has an unknown reference."""
    av = config.avoidance
    return envelope_in_body_frame(shape, config.box.size, av.max_power, av.anchor, where)
