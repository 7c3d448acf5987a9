"""What the report needs from the simulation, handed to it by its caller.

The report stage never imports :mod:`pipeline.sim` (the two are siblings in the module map of
docs/architecture.md): :mod:`pipeline.compose` builds a :class:`SimHooks` from the simulation and
passes it to :func:`pipeline.report.commands.run_report`, the recorder and the keyframe renderer.
Without hooks the report still works: keyframes and the robot in recordings are left out (with
the reason on the page) and the box envelope is placed by the report's own rules
(:mod:`pipeline.report.obstacle`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

__all__ = ["EnvelopeMapper", "MappedEnvelope", "SceneBuilder", "SceneLike", "SceneResolver", "SimHooks"]


class SceneLike(Protocol):
    """The parts of the simulation's compiled scene the report reads.

    ``model``: the ``mujoco.MjModel``; ``qadr`` (n,) qpos addresses of the arm's joints;
    ``site`` / ``site_name``: the end-effector site; ``box_qadr``: first qpos address of the box's
    free joint (position (3,) then quaternion w, x, y, z (4,)).
    """

    @property
    def model(self) -> Any: ...
    @property
    def qadr(self) -> np.ndarray: ...
    @property
    def site(self) -> int: ...
    @property
    def site_name(self) -> str: ...
    @property
    def box_qadr(self) -> int: ...


class SceneBuilder(Protocol):
    """Compiles robot + table + box: ``box_size`` (3,) full box dimensions [m]; ``robot_path`` an
    MJCF file or ``robot_xml`` an MJCF string (neither: the default arm)."""

    def __call__(
        self,
        *,
        box_size: tuple[float, float, float] = ...,
        robot_path: str | None = ...,
        robot_xml: str | None = ...,
    ) -> SceneLike: ...


@dataclass(frozen=True)
class MappedEnvelope:
    """The box's Γ envelope as the controller evaluates it, in the box's body frame.

    ``half_axes`` (3,) [m] and ``powers`` (3,) of the superquadric; ``offset`` (3,) [m] its
    reference point in the body frame; ``eta`` (3,) safety factor; ``half`` (3,) box half sizes
    [m]; ``by``: who mapped it (shown on the page).
    """

    half_axes: tuple[float, float, float]
    powers: tuple[int, int, int]
    offset: np.ndarray
    eta: np.ndarray
    half: np.ndarray
    by: str


class EnvelopeMapper(Protocol):
    """Maps an ``envelope/1`` shape object under a run's config (plain data, ``where``: the
    run.json it came from; ``source``: the shape's origin, for messages); returns None when the
    config is not one the simulation can read (the report then uses its own rules)."""

    def __call__(
        self, config: Mapping[str, Any], shape: Mapping[str, Any], where: str, source: str
    ) -> MappedEnvelope | None: ...


class SceneResolver(Protocol):
    """The ``scene`` section the simulation would write into the ``run.json`` ``run_info`` (plain
    data; ``where``: its path, for messages), for run folders written before the section existed;
    None when the simulation cannot read that header's config."""

    def __call__(self, run_info: Mapping[str, Any], where: str) -> Mapping[str, Any] | None: ...


@dataclass(frozen=True)
class SimHooks:
    """The simulation's scene builder and envelope mapping, and the command line of a child
    process that renders keyframes (``pipeline keyframes``: ``command TRIAL.npz -o DIR --count N
    --width W --height H`` writes ``DIR/NN.png`` and ``DIR/frames.json``), for the OSMesa retry.

    ``default_inputs``: the files a run uses when it is given none (``"model"``: the embedded SEDS
    model, ``"shape"``: the embedded box envelope), so that the report can show them.
    ``resolve_scene``: the scene of a ``run.json`` without a ``scene`` section
    (:mod:`pipeline.report.scene`)."""

    build_scene: SceneBuilder
    map_envelope: EnvelopeMapper
    keyframes_command: tuple[str, ...] = ()
    default_inputs: Mapping[str, str] = field(default_factory=dict)
    resolve_scene: SceneResolver | None = None
