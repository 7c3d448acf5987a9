"""The typed description of one trial: :class:`TrialSpec` (the sampled scenario and its mode) and
:class:`BoxLaunch` (how one box is launched), as ``trial/1`` params write them (docs/architecture.md)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.errors import DataError

__all__ = ["BOX_LAUNCH_FIELDS", "BoxLaunch", "TrialSpec"]


def _pair(v: Any) -> tuple[float, ...] | None:
    return None if v is None else tuple(float(x) for x in v)


@dataclass(frozen=True)
class BoxLaunch:
    """How one box is launched: ``box_speed`` [m/s] launch (peak) speed along ``heading_deg`` (the
    direction of travel in the table plane), ``box_spin_deg`` [deg/s] signed spin about the
    vertical, from ``launch_distance`` [m] before the aim point, which is ``aim`` (the table-plane
    point (x, y) [m]; None: the target's (x, y)) plus ``(aim_dx, aim_dy)`` [m]; ``yaw_deg`` the
    initial yaw; ``launch_time`` [s] after the trial's start (the box rests at its launch pose
    before). A thrown ball (:mod:`pipeline.sim.thrown`) also has ``launch_position`` (3,) [m] and
    ``launch_velocity`` (3,) [m/s], world frame, at ``launch_time`` (None: a sliding box)."""

    box_speed: float
    box_spin_deg: float
    heading_deg: float
    launch_distance: float
    aim: tuple[float, float] | None = None
    aim_dx: float = 0.0
    aim_dy: float = 0.0
    yaw_deg: float = 0.0
    launch_time: float = 0.0
    launch_position: tuple[float, float, float] | None = None
    launch_velocity: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "aim", _pair(self.aim))
        object.__setattr__(self, "launch_position", _pair(self.launch_position))
        object.__setattr__(self, "launch_velocity", _pair(self.launch_velocity))

    @classmethod
    def from_dict(cls, d: Any, where: str = "extra box") -> BoxLaunch:
        """A launch from its ``trial/1`` mapping (keys :data:`BOX_LAUNCH_FIELDS`)."""
        if isinstance(d, BoxLaunch):
            return d
        try:
            return cls(**{k: d[k] for k in BOX_LAUNCH_FIELDS if k in d})
        except (TypeError, KeyError) as e:
            raise DataError(f"{where}: not a box launch ({e})") from None


#: the fields of a :class:`BoxLaunch`, in ``trial/1`` order
BOX_LAUNCH_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(BoxLaunch))

#: fields that ``trial/1`` params carry only when set (thrown objects): a sliding-box trial's
#: params stay those written before them, so that its run folders still resume
_OPTIONAL = {
    "launch_position": None,
    "launch_velocity": None,
    "object": "box",
    "meet_point": None,
    "meet_link": None,
}


@dataclass(frozen=True)
class TrialSpec:
    """One sampled scenario (identical across avoidance modes) and the mode to run it with.

    The first box's launch is the spec's own fields (:meth:`boxes` gives it as a
    :class:`BoxLaunch`); ``duration`` [s] minimum trial time; ``max_duration`` [s] cap (None: the
    config's). Task and launch (the contract between the hold and reach tasks and the box presets):
    ``task`` ``"hold"`` (the arm holds the attractor; the paper's experiment) or ``"reach"`` (the
    arm starts at rest at ``start`` [m], the flange position, and follows the learned motion to the
    attractor); ``extra_boxes`` more boxes launched in the same trial. ``avoidance`` is parsed once
    here (a label or an :class:`~pipeline.avoidance.modes.AvoidanceMode`) and written as its label.
    """

    index: int
    seed: int
    avoidance: AvoidanceMode
    box_speed: float
    box_spin_deg: float
    heading_deg: float
    launch_distance: float
    aim_dx: float
    aim_dy: float
    yaw_deg: float
    duration: float
    max_duration: float | None = None
    preset: str = "paper"
    task: str = "hold"
    start: tuple[float, float, float] | None = None
    aim: tuple[float, float] | None = None
    launch_time: float = 0.0
    extra_boxes: tuple[BoxLaunch, ...] = ()
    launch_position: tuple[float, float, float] | None = None
    launch_velocity: tuple[float, float, float] | None = None
    object: str = "box"
    meet_point: tuple[float, float, float] | None = None
    meet_link: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "avoidance", AvoidanceMode.parse(self.avoidance))
        object.__setattr__(self, "start", _pair(self.start))
        object.__setattr__(self, "aim", _pair(self.aim))
        for k in ("launch_position", "launch_velocity", "meet_point"):
            object.__setattr__(self, k, _pair(getattr(self, k)))
        if self.object not in ("box", "ball"):
            raise DataError(f"trial {self.index}: object must be box or ball, got {self.object!r}")
        object.__setattr__(
            self,
            "extra_boxes",
            tuple(BoxLaunch.from_dict(b, f"extra box {k + 1}") for k, b in enumerate(self.extra_boxes)),
        )

    @property
    def first_box(self) -> BoxLaunch:
        """The first box's launch (the spec's own fields)."""
        return BoxLaunch(**{k: getattr(self, k) for k in BOX_LAUNCH_FIELDS})

    def boxes(self) -> tuple[BoxLaunch, ...]:
        """Every box's launch, the first then :attr:`extra_boxes`."""
        return (self.first_box, *self.extra_boxes)

    def to_dict(self) -> dict[str, Any]:
        """The ``trial/1`` params (``avoidance`` as its label)."""
        d = dataclasses.asdict(self)
        d["avoidance"] = self.avoidance.label
        for k, default in _OPTIONAL.items():
            if d[k] == default:
                del d[k]
        for b in d["extra_boxes"]:
            for k in ("launch_position", "launch_velocity"):
                if b[k] is None:
                    del b[k]
        return d

    @classmethod
    def from_dict(cls, d: Any) -> TrialSpec:
        """The spec of ``trial/1`` params (:meth:`to_dict`'s output)."""
        return cls(**d)

    def with_mode(self, avoidance: AvoidanceMode | str) -> TrialSpec:
        return dataclasses.replace(self, avoidance=AvoidanceMode.parse(avoidance))
