"""The scene a run was simulated in, as its ``run.json`` records it (``scene``, docs/architecture.md).

The simulation writes the scene it resolved (the box's size, its Γ envelope in the box's body
frame with the safety factor, the table's Γ, the campaign's modes, the robot) into each run
folder's ``run.json``; the report draws from that section and never reads the simulation's
config. A run folder written before the section existed gets it from the simulation's hook
(:attr:`pipeline.report.hooks.SimHooks.resolve_scene`), which resolves the old ``run.json`` with
the same function; without hooks such a folder has no scene and the report falls back to its
own rules (:mod:`pipeline.report.obstacle`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import DataError
from pipeline.report.hooks import EnvelopeMapper, MappedEnvelope, SimHooks
from pipeline.robots import BUILTIN_ROBOTS, builtin_robot

__all__ = ["RunScene", "TableScene", "run_scene", "scene_mapper"]


def _floats(obj: Mapping[str, Any], key: str, n: int, where: str) -> tuple[float, ...]:
    v = obj.get(key)
    ok = isinstance(v, Sequence) and not isinstance(v, str) and len(v) == n
    ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)  # type: ignore[union-attr]
    if not ok or not np.all(np.isfinite(np.asarray(v, float))):
        raise DataError(f"{where}: scene field {key!r} must be {n} finite numbers, got {v!r}")
    return tuple(float(x) for x in v)  # type: ignore[union-attr]


def _section(obj: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    v = obj.get(key)
    if not isinstance(v, Mapping):
        raise DataError(f"{where}: scene field {key!r} must be an object, got {v!r}")
    return v


@dataclass(frozen=True)
class TableScene:
    """The table's Γ as the controller evaluates it: ``half_axes`` [m], ``powers``, safety factor
    ``eta``, reference point ``position`` [m] in the world; ``enabled``: whether it is avoided."""

    enabled: bool
    half_axes: tuple[float, float, float]
    powers: tuple[int, int, int]
    eta: float
    position: tuple[float, float, float]


@dataclass(frozen=True)
class RunScene:
    """A run's resolved scene (``run.json``'s ``scene``).

    ``box_size`` (3,) [m] full box dimensions; ``envelope``: the box's Γ in its body frame with its
    safety factor; ``reference``: where the envelope's reference point is (``base`` | ``centre``);
    ``table``; ``modes``: the campaign's avoidance mode labels; ``robot_builtin`` /
    ``robot_mjcf``: the built-in arm's name or the MJCF file (one of them, or neither: the
    default arm).
    """

    box_size: tuple[float, float, float]
    envelope: MappedEnvelope
    reference: str
    table: TableScene
    modes: tuple[str, ...]
    robot_builtin: str | None
    robot_mjcf: str | None

    def robot_args(self) -> dict[str, str]:
        """The robot arguments of the simulation's scene builder: the MJCF file when it exists
        here, else the built-in arm's MJCF, else none (the default arm)."""
        if self.robot_mjcf is not None and Path(self.robot_mjcf).is_file():
            return {"robot_path": self.robot_mjcf}
        if self.robot_builtin in BUILTIN_ROBOTS:
            return {"robot_xml": builtin_robot(self.robot_builtin).mjcf}
        return {}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str) -> RunScene:
        """Check the ``scene`` section ``obj``; :class:`DataError` naming ``where`` and the field."""
        size = _floats(_section(obj, "box", where), "size", 3, where)
        env = _section(obj, "envelope", where)
        powers = _floats(env, "powers", 3, where)
        reference = env.get("reference")
        if reference not in ("base", "centre"):
            raise DataError(
                f"{where}: scene envelope 'reference' must be 'base' or 'centre', got {reference!r}"
            )
        table = _section(obj, "table", where)
        robot = _section(obj, "robot", where)
        builtin, mjcf = robot.get("builtin"), robot.get("mjcf")
        modes = obj.get("modes")
        if not isinstance(modes, list) or not all(isinstance(m, str) for m in modes):
            raise DataError(f"{where}: scene field 'modes' must be a list of mode names, got {modes!r}")
        if not all(v is None or isinstance(v, str) for v in (builtin, mjcf)):
            raise DataError(f"{where}: scene robot 'builtin' and 'mjcf' must be names or null, got {robot!r}")
        a = _floats(env, "half_axes", 3, where)
        tp = _floats(table, "powers", 3, where)
        return cls(
            box_size=(size[0], size[1], size[2]),
            envelope=MappedEnvelope(
                half_axes=(a[0], a[1], a[2]),
                powers=(int(powers[0]), int(powers[1]), int(powers[2])),
                offset=np.asarray(_floats(env, "offset", 3, where)),
                eta=np.asarray(_floats(env, "eta", 3, where)),
                half=np.asarray(size) / 2,
                by=str(obj.get("resolved_by", "run.json")),
            ),
            reference=str(reference),
            table=TableScene(
                enabled=bool(table.get("enabled", True)),
                half_axes=_floats(table, "half_axes", 3, where),  # type: ignore[arg-type]
                powers=(int(tp[0]), int(tp[1]), int(tp[2])),
                eta=_floats({"eta": [table.get("eta")]}, "eta", 1, where)[0],
                position=_floats(table, "position", 3, where),  # type: ignore[arg-type]
            ),
            modes=tuple(modes),
            robot_builtin=builtin,
            robot_mjcf=mjcf,
        )


def run_scene(run_info: Mapping[str, Any], where: str, hooks: SimHooks | None) -> RunScene | None:
    """The scene of a run from its ``run.json`` ``run_info`` (``where``: its path, for messages):
    its ``scene`` section; for a folder written before it, the simulation's resolution of the old
    header (``hooks``); None when neither says."""
    obj = run_info.get("scene")
    if obj is None and hooks is not None and hooks.resolve_scene is not None:
        obj = hooks.resolve_scene(run_info, where)
    if obj is None:
        return None
    if not isinstance(obj, Mapping):
        raise DataError(f"{where}: 'scene' must be an object, got {type(obj).__name__}")
    return RunScene.from_json(obj, where)


def scene_mapper(run_info: Mapping[str, Any], where: str, hooks: SimHooks | None) -> EnvelopeMapper | None:
    """The envelope mapping of :func:`pipeline.report.obstacle.box_geometry` for a run: the
    envelope its scene records; None without a scene (the report's own rules then)."""
    scene = run_scene(run_info, where, hooks)
    if scene is None:
        return None
    env = scene.envelope

    def mapped(
        config: Mapping[str, Any], shape: Mapping[str, Any], where: str, source: str
    ) -> MappedEnvelope:
        return env

    return mapped
