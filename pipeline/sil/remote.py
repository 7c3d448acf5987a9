"""The plant's side of software in the loop: the controller is a node in another process.

:class:`RemoteController` has what the in-process host (:func:`pipeline.sim.trial.run_in_process`)
needs of a controller, and does it over the transport as a robot driver and a tracker would:
:meth:`~RemoteController.tracker_frame` publishes ``obstacles/<name>/pose``,
:meth:`~RemoteController.command` publishes ``joint_states`` and waits for the ``joint_command``
that answers it (lockstep); the per-tick telemetry of :mod:`pipeline.sil.protocol` fills what
the trial files record (ẋ, Γ, the box estimate, saturation). So one trial loop serves both hosts.

Real time (:class:`RealtimeClock`): the plant keeps the wall clock (one physics step per period,
sleeping the rest), waits for the answer only until ``deadline`` after publishing the state, and
otherwise keeps the servos on the last command (a missed deadline, counted).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.controller.layout import B_LEN, O_AT, O_LEN
from pipeline.errors import DataError
from pipeline.runtime import messages
from pipeline.runtime.node import TOPIC_COMMAND, TOPIC_STATE, obstacle_topic
from pipeline.runtime.transport import Received, Transport
from pipeline.sil import protocol
from pipeline.sil.protocol import TELEMETRY

__all__ = ["RemoteController", "RemoteTimeout"]

_T = {name: TELEMETRY.slice(name) for name in TELEMETRY.names}


class RemoteTimeout(DataError):
    """The node did not answer in time (lockstep) or at all."""


def _key(stamp: float) -> tuple[int, int]:
    return messages.stamp_to_time(stamp)


class RemoteController:
    """A controller in another process, reached over ``transport`` (module docstring).

    ``joints`` / ``obstacles``: the names on the wire; ``lockstep``: wait for every answer (up to
    ``timeout`` [s]); otherwise wait at most ``deadline`` [s] and keep the last command.
    """

    def __init__(
        self,
        transport: Transport,
        joints: tuple[str, ...],
        obstacles: tuple[str, ...],
        *,
        lockstep: bool = True,
        timeout: float = 5.0,
        deadline: float = 0.0008,
    ) -> None:
        self._tr = transport
        self._joints = tuple(joints)
        self._names = tuple(obstacles)
        self.lockstep = lockstep
        self.timeout = timeout
        self.deadline = deadline
        self._cond = threading.Condition()
        self._commands: dict[tuple[int, int], tuple[JointCommand, float]] = {}
        self._telemetry: dict[tuple[int, int], np.ndarray] = {}
        self._ready: set[int] = set()
        self._acks: set[tuple[int, tuple[int, int]]] = set()
        self._waiting: set[tuple[int, int]] = set()  # stamps of the states sent and not yet answered
        self._state_pub = transport.publisher(TOPIC_STATE, messages.JOINT_STATE)
        self._pose_pubs: dict[str, Any] = {}
        self._reset_pub = transport.publisher(protocol.TOPIC_RESET, protocol.STRING)
        self._subs = [
            transport.subscribe(TOPIC_COMMAND, messages.JOINT_STATE, self._on_command),
            transport.subscribe(protocol.TOPIC_TELEMETRY, protocol.FLOAT_ARRAY, self._on_telemetry),
            transport.subscribe(protocol.TOPIC_READY, protocol.STRING, self._on_ready),
            transport.subscribe(protocol.TOPIC_FRAME_ACK, protocol.FLOAT_ARRAY, self._on_ack),
        ]
        self._last: JointCommand | None = None
        self._new_trial()

    def _new_trial(self) -> None:
        self.estimates = np.zeros((max(len(self._names), 1), B_LEN))
        self.estimates[:, 3] = 1.0
        self.output = np.zeros(O_LEN)
        self._seen = False
        self.saturated = False
        self.saturated_ticks = 0
        self.relaxed_ticks = 0
        self.ticks = 0
        self.missed = 0
        self.state_to_command: list[float] = []
        self.capture_to_command: list[float] = []
        self._newest_capture = -math.inf
        self._last = None
        for n in self._names:
            if n not in self._pose_pubs:
                self._pose_pubs[n] = self._tr.publisher(obstacle_topic(n), messages.POSE_STAMPED)

    # ------------------------------------------------------------------ transport callbacks
    def _on_command(self, rx: Received) -> None:
        try:
            cmd = messages.decode_command(rx.payload, self._joints)
        except DataError:
            return
        key = _key(cmd.stamp)
        with self._cond:
            if key not in self._waiting:  # a late answer to a state given up on (or of an earlier trial)
                return
            self._commands[key] = (cmd, rx.arrival)
            self._cond.notify_all()

    def _on_telemetry(self, rx: Received) -> None:
        try:
            v = protocol.decode_telemetry(rx.payload)
        except DataError:
            return
        key = _key(float(v[_T["stamp"]][0]))
        with self._cond:
            if key not in self._waiting:
                return
            self._telemetry[key] = v
            self._cond.notify_all()

    def _on_ack(self, rx: Received) -> None:
        try:
            k, stamp = protocol.decode_telemetry(rx.payload, 2)
        except DataError:
            return
        with self._cond:
            self._acks.add((int(k), _key(float(stamp))))
            self._cond.notify_all()

    def _on_ready(self, rx: Received) -> None:
        try:
            trial, _, _ = protocol.decode_reset(rx.payload)
        except DataError:
            return
        with self._cond:
            self._ready.add(trial)
            self._cond.notify_all()

    # ------------------------------------------------------------------ the controller's face
    @property
    def joints(self) -> tuple[str, ...]:
        return self._joints

    @property
    def obstacles(self) -> tuple[str, ...]:
        return self._names

    def reset(self, trial: int, obstacles: tuple[str, ...], ball: bool = False) -> None:
        """Start trial ``trial`` tracking ``obstacles``: the node builds a fresh controller; returns
        once it says it is ready (:class:`RemoteTimeout` after ``timeout``)."""
        self._names = tuple(obstacles)
        self._new_trial()
        deadline = time.monotonic() + self.timeout
        with self._cond:
            self._commands.clear()
            self._telemetry.clear()
            self._acks.clear()
            self._waiting.clear()
        while True:  # the reset is repeated until answered: a late subscriber may miss the first
            self._reset_pub.publish(protocol.encode_reset(trial, self._names, ball))
            with self._cond:
                if self._cond.wait_for(lambda: trial in self._ready, timeout=0.05):
                    return
            if time.monotonic() > deadline:
                raise RemoteTimeout(
                    f"the dodge node did not acknowledge the reset of trial {trial} in {self.timeout} s"
                )

    def tracker_frame(self, frame: TrackerFrame) -> None:
        """Publish the frame; in lockstep, wait until the node's controller fused it."""
        self._pose_pubs[frame.name].publish(messages.encode_tracker_frame(frame))
        self._newest_capture = max(self._newest_capture, frame.stamp)
        if self.lockstep:
            key = (self._names.index(frame.name), _key(frame.stamp))
            with self._cond:
                if not self._cond.wait_for(lambda: key in self._acks, timeout=self.timeout):
                    raise RemoteTimeout(
                        f"the dodge node did not take the {frame.name} frame of t = {frame.stamp:.3f} s in {self.timeout} s"
                    )
                self._acks.discard(key)

    def has_estimate(self, k: int) -> bool:
        return self._seen if k == 0 else False

    def command(self, state: JointState) -> JointCommand:
        key = _key(state.stamp)
        with self._cond:
            self._waiting.add(key)
        t_sent = time.monotonic()
        self._state_pub.publish(messages.encode_joint_state(state, self._joints))
        limit = self.timeout if self.lockstep else self.deadline
        with self._cond:
            got = self._cond.wait_for(lambda: key in self._commands and key in self._telemetry, timeout=limit)
            self._waiting.discard(key)
            if not got:
                if self.lockstep:
                    raise RemoteTimeout(
                        f"the dodge node did not answer the joint state at t = {state.stamp:.3f} s in {limit} s"
                    )
                self.missed += 1
                self._commands.pop(key, None)
                self._telemetry.pop(key, None)
                return self._hold(state)
            cmd, arrival = self._commands.pop(key)
            v = self._telemetry.pop(key)
        self.state_to_command.append(arrival - t_sent)
        if math.isfinite(self._newest_capture):
            self.capture_to_command.append(state.stamp - self._newest_capture)
        out = self.output
        out[O_AT.xdot : O_AT.xdot + 3] = v[_T["xdot"]]
        out[O_AT.gamma_box] = v[_T["gamma_box"]][0]
        self._seen = bool(v[_T["seen"]][0])
        self.estimates[0, 0:3] = v[_T["est_p"]]
        self.estimates[0, 3:7] = v[_T["est_q"]]
        self.saturated = bool(v[_T["saturated"]][0])
        self.saturated_ticks = int(v[_T["saturated_ticks"]][0])
        self.relaxed_ticks = int(v[_T["relaxed_ticks"]][0])
        self.ticks += 1
        self._last = cmd
        return cmd

    def _hold(self, state: JointState) -> JointCommand:
        """No answer in time: keep the servos where the last command put them (zero velocity)."""
        self.saturated = False
        if self._last is None:
            return JointCommand(state.stamp, state.position.copy(), np.zeros_like(state.position))
        return JointCommand(state.stamp, self._last.position, self._last.velocity)

    def close(self) -> None:
        for s in self._subs:
            s.close()
        self._subs.clear()
