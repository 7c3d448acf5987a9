"""The node's side of software in the loop: the real :class:`~pipeline.runtime.node.Node` with the
real controller, plus the SIL topics of :mod:`pipeline.sil.protocol` (trial resets, per-tick
telemetry). :func:`serve_node` is also what ``pipeline serve`` runs (without ``sil``)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.errors import DataError
from pipeline.runtime.node import JointLimits, Node, NodeConfig, install_signal_handlers
from pipeline.runtime.transport import Received, Transport, open_transport
from pipeline.sil import protocol
from pipeline.sil.protocol import TELEMETRY
from pipeline.sim.context import TrialContext
from pipeline.sim.control import O_AT
from pipeline.sim.controller import Controller
from pipeline.sim.trial import build_controller

__all__ = ["TelemetryController", "node_limits", "serve_node"]

_T = {name: TELEMETRY.slice(name) for name in TELEMETRY.names}


class TelemetryController:
    """A :class:`~pipeline.sim.controller.Controller` that publishes each tick's telemetry on
    ``dodge/telemetry`` before its command goes out (a :class:`~pipeline.controller.api.ControllerLike`)."""

    def __init__(
        self, controller: Controller, publish: Callable[[bytes], None], ack: Callable[[bytes], None]
    ) -> None:
        self.inner = controller
        self._publish = publish
        self._ack = ack
        self._v = TELEMETRY.zeros()
        self._index = {n: k for k, n in enumerate(controller.obstacles)}

    @property
    def joints(self) -> tuple[str, ...]:
        return self.inner.joints

    @property
    def obstacles(self) -> tuple[str, ...]:
        return self.inner.obstacles

    def tracker_frame(self, frame: TrackerFrame) -> None:
        self.inner.tracker_frame(frame)
        self._ack(protocol.encode_telemetry(np.array([self._index[frame.name], frame.stamp])))

    def set_target(self, position: np.ndarray) -> None:
        self.inner.set_target(position)

    def status(self) -> dict[str, float | int | str]:
        return self.inner.status()

    def resync(self, command: JointCommand) -> None:
        self.inner.resync(command)

    def command(self, state: JointState) -> JointCommand:
        return self.inner.command(state)

    def after_command(self, command: JointCommand) -> None:
        """Publish the telemetry of the tick that answered ``command`` (the node calls this once the
        command is out, so that it costs the command no latency)."""
        c = self.inner
        v, out = self._v, c.output
        v[_T["stamp"]] = command.stamp
        v[_T["xdot"]] = out[O_AT.xdot : O_AT.xdot + 3]
        v[_T["gamma_box"]] = out[O_AT.gamma_box]
        seen = c.has_estimate(0)
        v[_T["seen"]] = 1.0 if seen else 0.0
        v[_T["est_p"]] = c.estimates[0, 0:3]
        v[_T["est_q"]] = c.estimates[0, 3:7]
        v[_T["saturated"]] = 1.0 if c.saturated else 0.0
        v[_T["saturated_ticks"]] = c.saturated_ticks
        v[_T["relaxed_ticks"]] = c.relaxed_ticks
        self._publish(protocol.encode_telemetry(v))


def node_limits(ctx: TrialContext, acceleration: float) -> JointLimits:
    """The node's joint limits of ``ctx``'s arm: its MJCF ranges, the config's speed limits, and
    ``acceleration`` [rad/s²] for every joint."""
    from pipeline.sim.context import prepare

    sc = prepare(ctx).scene
    speeds = np.radians(np.asarray(ctx.config.robot.speed_limits_deg, dtype=float))
    return JointLimits(
        sc.q_range[:, 0].copy(), sc.q_range[:, 1].copy(), speeds, np.full(7, float(acceleration))
    )


def serve_node(
    ctx: TrialContext,
    mode: AvoidanceMode,
    transport: Transport | dict[str, Any],
    *,
    obstacles: tuple[str, ...] = ("box",),
    node_config: NodeConfig | None = None,
    acceleration: float = 1e4,
    sil: bool = False,
    ready: Callable[[str], None] | None = None,
    stop: threading.Event | None = None,
    signals: bool = True,
) -> dict[str, Any]:
    """Run the dodge node until stopped (SIGINT/SIGTERM or ``stop``); returns the node's summary.

    ``transport``: an open transport or the keyword arguments of
    :func:`~pipeline.runtime.transport.open_transport` (``kind`` and its options). ``sil``: also
    serve the SIL topics (resets build a fresh controller per trial; telemetry per tick)."""
    tr = open_transport(**transport) if isinstance(transport, dict) else transport
    stop = stop or threading.Event()
    try:
        tele = tr.publisher(protocol.TOPIC_TELEMETRY, protocol.FLOAT_ARRAY) if sil else None
        ack = tr.publisher(protocol.TOPIC_FRAME_ACK, protocol.FLOAT_ARRAY) if sil else None

        def make(names: tuple[str, ...]) -> Any:
            c = build_controller(ctx, mode, names)
            return TelemetryController(c, tele.publish, ack.publish) if tele is not None and ack else c

        node = Node(make(obstacles), tr, node_limits(ctx, acceleration), node_config, ready=None)
        subs = []
        if sil:
            ready_pub = tr.publisher(protocol.TOPIC_READY, protocol.STRING)

            def on_reset(rx: Received) -> None:
                try:
                    trial, names = protocol.decode_reset(rx.payload)
                    node.reset(make(names))
                except DataError as e:
                    node.counts[f"bad_reset: {e}"] += 1
                    return
                ready_pub.publish(protocol.encode_reset(trial, names))

            subs.append(tr.subscribe(protocol.TOPIC_RESET, protocol.STRING, on_reset))
        if signals:
            install_signal_handlers(stop)
        if ready is not None:
            ready(node.ready_line)
        summary = node.run_until_stopped(stop)
        for s in subs:
            s.close()
        return summary
    finally:
        if isinstance(transport, dict):
            tr.close()
