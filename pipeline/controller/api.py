"""The controller's interface: what goes in, what comes out, in the robot's own units and clock.

One :class:`Controller` (``pipeline.controller.controller``) serves two hosts through exactly these
records: the in-process simulation (``pipeline.sim``: the MuJoCo plant calls it every control
period) and the ROS 2 node (``pipeline.runtime``: every ``sensor_msgs/JointState`` it receives
becomes one :class:`JointState`, every ``geometry_msgs/PoseStamped`` of a tracked obstacle one
:class:`TrackerFrame`, every returned :class:`JointCommand` one ``joint_command`` message).

Conventions (the same on both hosts):

- time: seconds on one clock, the robot's (``JointState.stamp``); a tracker frame's ``stamp`` is
  its *capture* time on the same clock, so that the controller can compensate the tracker's lag;
- positions in metres in the arm's base frame (the MJCF world frame); orientations as unit
  quaternions ``w x y z``; joint values in radians, in the order of :attr:`Controller.joints`;
- a command holds the joint position reference and the velocity feed-forward of one tick
  (ros2_control's topic-based hardware interface convention: ``position`` = reference,
  ``velocity`` = feed-forward).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["ControllerLike", "JointCommand", "JointState", "TrackerFrame"]


@dataclass(frozen=True, slots=True)
class JointState:
    """The arm's measured state at ``stamp`` [s]: ``position`` [rad] and ``velocity`` [rad/s],
    shape (n_joints,), in :attr:`ControllerLike.joints` order."""

    stamp: float
    position: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True, slots=True)
class TrackerFrame:
    """One tracker sample of obstacle ``name``: captured at ``stamp`` [s] (robot clock), its
    ``position`` (3,) [m] and ``orientation`` (4,) ``w x y z`` in the arm's base frame.

    ``linear_velocity`` (3,) [m/s] and ``angular_velocity`` (3,) [rad/s] (world frame), when a
    tracker measures the twist too (a simulator's ground truth, ``[sensing] oracle``): the
    controller then takes the frame as the obstacle's state instead of filtering it. A motion
    capture system gives poses only (both None)."""

    name: str
    stamp: float
    position: np.ndarray
    orientation: np.ndarray
    linear_velocity: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class JointCommand:
    """The controller's answer to one :class:`JointState`: the joint ``position`` reference [rad]
    and ``velocity`` feed-forward [rad/s], shape (n_joints,), for ``stamp`` [s] (the state's)."""

    stamp: float
    position: np.ndarray
    velocity: np.ndarray


class ControllerLike(Protocol):
    """What a host needs of a controller (the real one is ``pipeline.controller.Controller``)."""

    @property
    def joints(self) -> tuple[str, ...]:
        """The joint names, in the order of every joint vector in and out."""
        ...

    @property
    def obstacles(self) -> tuple[str, ...]:
        """The names of the tracked obstacles (``obstacles/<name>/pose`` on the node)."""
        ...

    def tracker_frame(self, frame: TrackerFrame) -> None:
        """Feed one tracker sample (the controller's filter takes it; out-of-order is ignored)."""
        ...

    def set_target(self, position: np.ndarray) -> None:
        """Move the attractor (a new target (3,) [m] in the base frame)."""
        ...

    def command(self, state: JointState) -> JointCommand:
        """One control tick: the command answering ``state``."""
        ...

    def status(self) -> dict[str, float | int | str]:
        """Figures for ``dodge/status``: mode, ticks, saturated ticks, newest tracker age [s], …"""
        ...

    def resync(self, command: JointCommand) -> None:
        """The host sent ``command`` instead of the controller's (a brake, a limit clamp): integrate
        the reference on from it, so that the controller's reference never drifts from the arm's."""
        ...
