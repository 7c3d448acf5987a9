"""The node's side of software in the loop: the real :class:`~pipeline.runtime.node.Node` with the
real controller, plus the SIL topics of :mod:`pipeline.sil.protocol` (trial resets, per-tick
telemetry). :func:`serve_node` is also what ``pipeline serve`` runs (without ``sil``)."""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from pipeline import so3
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.controller.controller import Controller
from pipeline.controller.layout import O_AT, ROW
from pipeline.errors import DataError
from pipeline.runtime.node import JointLimits, Node, NodeConfig, install_signal_handlers
from pipeline.runtime.transport import Received, Transport, open_transport
from pipeline.sil import protocol
from pipeline.sil.protocol import TELEMETRY
from pipeline.sim.context import TrialContext
from pipeline.sim.trial import build_controller

__all__ = ["HostedController", "live_snapshot", "node_limits", "serve_node"]

_T = {name: TELEMETRY.slice(name) for name in TELEMETRY.names}


class HostedController:
    """A :class:`~pipeline.controller.controller.Controller` as the node runs it, with what its host adds
    after each command went out (the node calls :meth:`after_command`, off the command's latency):
    the SIL telemetry (``publish``) and frame acknowledgements (``ack``), and the live view (a
    decimated snapshot). A :class:`~pipeline.controller.api.ControllerLike`."""

    def __init__(
        self,
        controller: Controller,
        publish: Callable[[bytes], None] | None = None,
        ack: Callable[[bytes], None] | None = None,
        live: Any = None,
    ) -> None:
        self.inner = controller
        self._publish = publish
        self._ack = ack
        self._live = live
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
        if self._ack is not None:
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
        """The telemetry of the tick that answered ``command``, and the live view's snapshot."""
        c = self.inner
        out = c.output
        if self._publish is not None:
            v = self._v
            v[_T["stamp"]] = command.stamp
            v[_T["xdot"]] = out[O_AT.xdot : O_AT.xdot + 3]
            v[_T["gamma_box"]] = out[O_AT.gamma_box]
            v[_T["seen"]] = 1.0 if c.has_estimate(0) else 0.0
            v[_T["est_p"]] = c.estimates[0, 0:3]
            v[_T["est_q"]] = c.estimates[0, 3:7]
            v[_T["saturated"]] = 1.0 if c.saturated else 0.0
            v[_T["saturated_ticks"]] = c.saturated_ticks
            v[_T["relaxed_ticks"]] = c.relaxed_ticks
            self._publish(protocol.encode_telemetry(v))
        if self._live is not None and self._live.due():
            self._live.offer(live_snapshot(c, command.stamp))


def live_snapshot(c: Controller, stamp: float) -> Any:
    """The live view's snapshot of controller ``c``'s last tick: its kinematics, each box's Γ frame
    as the tick placed it, the target, the commanded flange velocity and Γ of the nearest box."""
    from pipeline.runtime.live import LiveSnapshot

    nb = len(c.obstacles)
    rows = c.obstacle_rows[:nb]
    centres = rows[:, ROW.c : ROW.c + 3].copy()
    quats = np.array([so3.matrix_to_quat(r[ROW.R : ROW.R + 9].reshape(3, 3)) for r in rows]).reshape(nb, 4)
    d = c.data
    return LiveSnapshot(
        stamp,
        xpos=d.xpos,
        xquat=d.xquat,
        obstacle_pos=centres,
        obstacle_quat=quats,
        target=c.target,
        v_command=c.output[O_AT.xdot : O_AT.xdot + 3],
        gamma=np.full(nb, float(c.output[O_AT.gamma_box])),
    )


def node_limits(ctx: TrialContext, acceleration: float) -> JointLimits:
    """The node's joint limits of ``ctx``'s arm: its MJCF ranges, the config's speed limits, and
    ``acceleration`` [rad/s²] for every joint."""
    from pipeline.sim.context import prepare

    sc = prepare(ctx).scene
    speeds = np.radians(np.asarray(ctx.config.robot.speed_limits_deg, dtype=float))
    return JointLimits(
        sc.q_range[:, 0].copy(), sc.q_range[:, 1].copy(), speeds, np.full(7, float(acceleration))
    )


def obstacle_views(ctx: TrialContext, names: tuple[str, ...]) -> list[Any]:
    """The live view's and the recording's envelope of each tracked box (η-scaled, the Γ frame)."""
    from pipeline.runtime.live_scene import ObstacleView

    env, av = ctx.envelope, ctx.config.avoidance
    a = (float(env.half_axes[0]), float(env.half_axes[1]), float(env.half_axes[2]))
    p = (int(env.powers[0]), int(env.powers[1]), int(env.powers[2]))
    eta = (float(av.eta[0]), float(av.eta[1]), float(av.eta[2]))
    size = (float(ctx.config.box.size[0]), float(ctx.config.box.size[1]), float(ctx.config.box.size[2]))
    return [ObstacleView(n, a, p, eta, size) for n in names]


def attach_recorder(tr: Transport, rec: Any, obstacles: tuple[str, ...]) -> list[Any]:
    """Record what the node's topics carry, as it came off the wire (the transport's threads; the
    recorder writes from its own thread): ``joint_states``, ``joint_command``, ``dodge/status``,
    ``target`` and each obstacle's pose. Returns the subscriptions."""
    from pipeline.runtime import messages
    from pipeline.runtime.node import TOPIC_COMMAND, TOPIC_STATE, TOPIC_STATUS, TOPIC_TARGET, obstacle_topic

    topics = [
        (TOPIC_STATE, messages.JOINT_STATE),
        (TOPIC_COMMAND, messages.JOINT_STATE),
        (TOPIC_STATUS, messages.DIAGNOSTIC_ARRAY),
        (TOPIC_TARGET, messages.POSE_STAMPED),
        *[(obstacle_topic(n), messages.POSE_STAMPED) for n in obstacles],
    ]

    def sink(topic: str, msgtype: str) -> Callable[[Received], None]:
        return lambda rx: rec.raw(topic, msgtype, rx.payload)

    return [tr.subscribe(t, m, sink(t, m)) for t, m in topics]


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
    record: str | None = None,
    live: int | None = None,
) -> dict[str, Any]:
    """Run the dodge node until stopped (SIGINT/SIGTERM or ``stop``); returns the node's summary.

    ``transport``: an open transport or the keyword arguments of
    :func:`~pipeline.runtime.transport.open_transport` (``kind`` and its options). ``sil``: also
    serve the SIL topics (resets build a fresh controller per trial; telemetry per tick).
    ``record``: an MCAP file the session is recorded to (the node's topics as CDR, the flange pose
    from forward kinematics, the live view's channels; written when the node stops). ``live``: the
    port of a Foxglove live view (0: any free one; it is named in the ready line)."""
    tr = open_transport(**transport) if isinstance(transport, dict) else transport
    stop = stop or threading.Event()
    rec = view = None
    subs: list[Any] = []
    try:
        tele = tr.publisher(protocol.TOPIC_TELEMETRY, protocol.FLOAT_ARRAY) if sil else None
        ack = tr.publisher(protocol.TOPIC_FRAME_ACK, protocol.FLOAT_ARRAY) if sil else None
        first = build_controller(ctx, mode, obstacles)
        if record is not None or live is not None:
            from pipeline.runtime.live import SWITCH_INTERVAL_S, LiveView
            from pipeline.runtime.session import SessionRecorder

            views = obstacle_views(ctx, obstacles)
            if record is not None:
                rec = SessionRecorder(
                    record,
                    joints=first.joints,
                    model=first.model,
                    site=first.site_name,
                    obstacles={v.name: v.as_dict() for v in views},
                    metadata={"mode": AvoidanceMode(mode).label, "period_s": f"{first.period:g}"},
                )
                subs += attach_recorder(tr, rec, obstacles)
            if live is not None:  # (recording alone keeps the ROS 2 topics: the view costs the node CPU)
                view = LiveView(
                    first.model,
                    port=live,
                    site=first.site_name,
                    joints=first.joints,
                    obstacles=views,
                    context=rec.context if rec is not None else None,
                )
                sys.setswitchinterval(SWITCH_INTERVAL_S)

        def make(names: tuple[str, ...], c: Controller | None = None, ball: bool = False) -> Any:
            c = c if c is not None else build_controller(ctx, mode, names, ball=ball)
            if tele is None and ack is None and view is None:
                return c
            return HostedController(c, tele.publish if tele else None, ack.publish if ack else None, view)

        node = Node(make(obstacles, first), tr, node_limits(ctx, acceleration), node_config, ready=None)
        if sil:
            ready_pub = tr.publisher(protocol.TOPIC_READY, protocol.STRING)

            def on_reset(rx: Received) -> None:
                try:
                    trial, names, ball = protocol.decode_reset(rx.payload)
                    node.reset(make(names, ball=ball))
                except DataError as e:
                    node.counts[f"bad_reset: {e}"] += 1
                    return
                ready_pub.publish(protocol.encode_reset(trial, names, ball))

            subs.append(tr.subscribe(protocol.TOPIC_RESET, protocol.STRING, on_reset))
        if signals:
            install_signal_handlers(stop)
        if ready is not None:
            extra = [f"live view on ws://127.0.0.1:{view.port}" if view is not None and view.port else ""]
            extra.append(f"recording to {record}" if record is not None else "")
            ready("; ".join([node.ready_line, *[e for e in extra if e]]))
        return node.run_until_stopped(stop)
    finally:
        for sub in subs:
            with contextlib.suppress(Exception):
                sub.close()
        if view is not None:
            view.close()
        if rec is not None:
            rec.close()
        if isinstance(transport, dict):
            tr.close()
