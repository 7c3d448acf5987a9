"""The avoidance modes of the dodge controller, one enum for the CLI, the config and the kernels.

The integer values are the codes the compiled control tick reads from its packed parameters
(:mod:`pipeline.controller`); numba compares against the members directly.
"""

from __future__ import annotations

from enum import IntEnum

from pipeline.errors import ConfigError

__all__ = ["AvoidanceMode", "sees_obstacle_velocity"]


class AvoidanceMode(IntEnum):
    """How the controller avoids the box.

    ``DYNAMIC``: modulation with the obstacles' velocities (Khansari-Zadeh & Billard 2012, eqs.
    8–11) · ``QUASI_STATIC``: the same with the velocities taken as zero (the paper's baseline) ·
    ``NONE``: the original DS, no avoidance · ``CBF``: a control-barrier-function QP safety filter
    instead of the modulation (:mod:`pipeline.avoidance.cbf`). Iteration order is the CLI's.
    """

    DYNAMIC = 2
    QUASI_STATIC = 1
    NONE = 0
    CBF = 3

    @property
    def label(self) -> str:
        """The name used on the command line, in configs and in run folders (``"quasi-static"``)."""
        return self.name.lower().replace("_", "-")

    @property
    def sees_velocity(self) -> bool:
        """:func:`sees_obstacle_velocity` of this mode."""
        return sees_obstacle_velocity(self)

    @classmethod
    def labels(cls) -> tuple[str, ...]:
        """Every mode's :attr:`label`, in iteration order."""
        return tuple(m.label for m in cls)

    @classmethod
    def parse(cls, text: str | AvoidanceMode) -> AvoidanceMode:
        """The mode named ``text`` (its :attr:`label`; an :class:`AvoidanceMode` is returned as is).

        Raises :class:`~pipeline.errors.ConfigError` listing the valid names otherwise.
        """
        if isinstance(text, cls):
            return text
        for m in cls:
            if m.label == text:
                return m
        raise ConfigError(f"unknown avoidance mode {text!r}; valid: {', '.join(cls.labels())}")


def sees_obstacle_velocity(mode: int) -> bool:
    """Whether the controller in ``mode`` (an :class:`AvoidanceMode` or its integer code) uses the
    obstacles' velocities: every mode but the quasi-static baseline (``NONE`` does not avoid, so
    the answer does not change its command). The one rule for the compiled tick (which compiles
    this very function, :mod:`pipeline.controller.tick`) and its numpy reference."""
    return mode != AvoidanceMode.QUASI_STATIC
