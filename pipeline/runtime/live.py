"""The live view: the arm, the obstacles with their Γ-envelopes, the target, the flange's trail, the
commanded and modulated velocities and a few plots, streamed to Foxglove (or Lichtblick) over the
Foxglove WebSocket protocol, opt-in (``--live [PORT]``).

Never in the control path. The host calls :meth:`LiveView.offer` with a :class:`LiveSnapshot` at
up to its control rate (1 kHz); ``offer`` keeps one snapshot per ``1/rate_hz`` (30–60 Hz; the
others cost a clock read and a compare), copies its arrays into a bounded queue (the oldest
dropped when full) and returns: a few microseconds (:func:`benchmark_offer`). A background thread
builds and logs the messages; the WebSocket server (Rust, its own threads) keeps a bounded backlog
per client and drops the oldest data for a slow one, so a slow or vanished viewer slows nothing.
The encoder yields the interpreter lock between messages; a host with a hard period should still
set ``sys.setswitchinterval(SWITCH_INTERVAL_S)`` (Python's default 5 ms is how long a busy thread
may keep the lock from another).

Channels (topics; Foxglove schemas, protobuf, except the JSON plots):

- ``live/scene`` (``foxglove.SceneUpdate``): one entity per collision geom of the robot bodies
  (``geom/<geom name>`` in its body's frame) and of the world body (the table), one per obstacle
  (``obstacle/<name>``, the box when its size is known) and per Γ-envelope (``envelope/<name>``,
  the η-scaled superquadric surface as a triangle mesh); sent when a viewer subscribes and once a
  second (for recordings that are opened in the middle);
- ``live/motion`` (``foxglove.SceneUpdate``): ``trail`` (the flange's path, a line strip),
  ``target``, ``v_command`` and ``v_modulated`` (arrows at the flange);
- ``live/tf`` (``foxglove.FrameTransforms``): ``world`` -> every robot body and every
  ``obstacle/<name>`` (the Γ frame);
- ``live/clearance`` (JSON ``{link: metres}``), ``live/gamma`` (JSON ``{obstacle: Γ}``),
  ``live/timing`` (JSON ``latency_ms``, ``period_error_ms``, ``watchdog`` (0 ok, 1 otherwise),
  ``watchdog_state``): for Plot panels (``/live/gamma.box``).

Every message's ``timestamp`` and log time is the wall-clock time [ns] at which ``offer`` took the
snapshot (the clock of a session recording's log times); the robot-clock ``stamp`` goes into the
timing plot as ``stamp``.

The SDK's server speaks the protocol's current name, subprotocol ``foxglove.sdk.v1`` (the same
messages as ``foxglove.websocket.v1``); a viewer that offers only the old name is refused at the
handshake (Lichtblick before its ``foxglove.sdk.v1`` support).
"""

from __future__ import annotations

import collections
import contextlib
import json
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import foxglove
import mujoco
import numpy as np
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import SceneUpdate
from foxglove.websocket import ServerListener

from pipeline.errors import ConfigError, DataError
from pipeline.runtime import live_scene as sc

__all__ = [
    "CHANNELS",
    "SWITCH_INTERVAL_S",
    "LiveSnapshot",
    "LiveView",
    "benchmark_offer",
    "describe",
]

#: the interpreter's switch interval [s] recommended to a host with a 1 ms period
SWITCH_INTERVAL_S = 2e-4
#: topics of the live view
CHANNELS: tuple[str, ...] = (
    "live/scene",
    "live/motion",
    "live/tf",
    "live/clearance",
    "live/gamma",
    "live/timing",
)
#: how often the static scene is sent again [s]
SCENE_REPEAT_S = 1.0


@dataclass(slots=True)
class LiveSnapshot:
    """What the host shows of one control tick (plain numpy, base frame, metres, seconds).

    Either ``q`` (joint positions [rad] in :attr:`LiveView.joints` order; the view runs the
    kinematics itself) or ``xpos`` (nbody, 3) [m] and ``xquat`` (nbody, 4) ``w x y z`` (``MjData``'s,
    of the model the view was built from). ``obstacle_pos`` (K, 3) [m] / ``obstacle_quat`` (K, 4):
    the Γ frames of the obstacles, in :attr:`LiveView.obstacle_names` order. ``target``, ``flange``
    (3,) [m] (``flange`` defaults to the site's position); ``v_command`` / ``v_modulated`` (3,)
    [m/s]: the velocity before and after the modulation at the flange; ``clearance`` (L,) [m] in
    :attr:`LiveView.link_names` order; ``gamma`` (K,); ``latency_s`` / ``period_error_s`` [s];
    ``watchdog``: ``"ok"`` or the watchdog's state."""

    stamp: float
    q: np.ndarray | None = None
    xpos: np.ndarray | None = None
    xquat: np.ndarray | None = None
    obstacle_pos: np.ndarray | None = None
    obstacle_quat: np.ndarray | None = None
    target: np.ndarray | None = None
    flange: np.ndarray | None = None
    v_command: np.ndarray | None = None
    v_modulated: np.ndarray | None = None
    clearance: np.ndarray | None = None
    gamma: np.ndarray | None = None
    latency_s: float | None = None
    period_error_s: float | None = None
    watchdog: str = "ok"


_ARRAYS = (
    "q",
    "xpos",
    "xquat",
    "obstacle_pos",
    "obstacle_quat",
    "target",
    "flange",
    "v_command",
    "v_modulated",
    "clearance",
    "gamma",
)


class _Listener(ServerListener):
    """Asks for the static scene again whenever a viewer subscribes to it."""

    def __init__(self, view: LiveView) -> None:
        self.view = view

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic == "live/scene":
            self.view._scene_due = True
            self.view._wake.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        pass


class LiveView:
    """The live view of one arm (``model``: the robot alone or the whole scene, compiled).

    ``port``: the WebSocket port on ``host`` (0: any free port, :attr:`port` says which; None: no
    server, e.g. only recording through ``context``). ``context``: the Foxglove context to log in
    (a :class:`~pipeline.runtime.session.SessionRecorder`'s, to record the view; default: a new
    one). ``joints``: names of the joints ``LiveSnapshot.q`` holds (default: the hinge and slide
    joints of the robot bodies, in model order); ``site``: the flange site (default: the model's
    last site on a robot body, if any); ``obstacles``: the tracked obstacles' envelopes;
    ``link_names``: names of the clearance values (default: the robot bodies with collision
    geoms). ``rate_hz``: snapshots kept per second (1–120); ``queue``: snapshots held at most;
    ``trail``: flange points kept in the trail."""

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        port: int | None = 8765,
        host: str = "127.0.0.1",
        context: foxglove.Context | None = None,
        joints: Sequence[str] | None = None,
        site: str | None = None,
        obstacles: Sequence[sc.ObstacleView] = (),
        link_names: Sequence[str] | None = None,
        rate_hz: float = 30.0,
        queue: int = 64,
        trail: int = 300,
        name: str = "dodge",
    ) -> None:
        if not 1.0 <= rate_hz <= 120.0:
            raise ConfigError(f"live view rate must be within 1..120 Hz, got {rate_hz}")
        if queue < 1 or trail < 2:
            raise ConfigError(f"live view queue >= 1 and trail >= 2 needed, got {queue}, {trail}")
        self.model = model
        self._data = mujoco.MjData(model)
        self._robot_geoms, self._world_geoms = sc.model_geoms(model)
        robot = sc.robot_bodies(model)
        self.bodies = np.flatnonzero(robot)
        self.body_names = tuple(
            sc._name(model, mujoco.mjtObj.mjOBJ_BODY, int(b), "body") for b in self.bodies
        )
        self.joints, self._qadr = self._joints(model, robot, joints)
        self._site = self._find_site(model, robot, site)
        self.obstacles = tuple(obstacles)
        self.obstacle_names = tuple(o.name for o in self.obstacles)
        if len(set(self.obstacle_names)) != len(self.obstacle_names):
            raise ConfigError(f"obstacle names must be unique, got {self.obstacle_names}")
        with_geom = {g.frame for g in self._robot_geoms}
        self.link_names = (
            tuple(link_names)
            if link_names is not None
            else tuple(n for n in self.body_names if n in with_geom)
        )
        self.rate_hz = float(rate_hz)
        self._period_ns = int(1e9 / rate_hz)
        self._next_ns = 0
        self._queue: collections.deque[tuple[int, LiveSnapshot]] = collections.deque(maxlen=queue)
        self._trail: collections.deque[np.ndarray] = collections.deque(maxlen=trail)
        self.offered = 0
        self.accepted = 0
        self.dropped = 0
        self.sent = 0
        self.errors: list[str] = []
        self._scene_due = True
        self._scene_sent_ns = 0
        self._wake = threading.Event()
        self._stop = threading.Event()

        self.context = context if context is not None else foxglove.Context()
        ctx = self.context
        # the static scene is encoded once (protobuf bytes) and sent as is
        self._ch_scene = foxglove.Channel(
            "live/scene", schema=SceneUpdate.get_schema(), message_encoding="protobuf", context=ctx
        )
        self._ch_motion = SceneUpdateChannel("live/motion", context=ctx)
        self._ch_tf = FrameTransformsChannel("live/tf", context=ctx)
        num = {"type": "number"}
        self._ch_clear = foxglove.Channel(
            "live/clearance",
            context=ctx,
            schema={
                "title": "dodge.Clearance",
                "type": "object",
                "properties": {n: num for n in self.link_names},
            },
        )
        self._ch_gamma = foxglove.Channel(
            "live/gamma",
            context=ctx,
            schema={
                "title": "dodge.Gamma",
                "type": "object",
                "properties": {n: num for n in self.obstacle_names},
            },
        )
        timing = ("stamp", "latency_ms", "period_error_ms", "watchdog")
        props: dict[str, Any] = {k: num for k in timing}
        props["watchdog_state"] = {"type": "string"}
        self._ch_timing = foxglove.Channel(
            "live/timing",
            context=ctx,
            schema={"title": "dodge.Timing", "type": "object", "properties": props},
        )
        # built and encoded here, before the host's loop runs (thousands of points: milliseconds)
        self._scene_bytes = self.scene(time.time_ns()).encode()
        self.server: Any = None
        if port is not None:
            try:
                self.server = foxglove.start_server(
                    name=name,
                    host=host,
                    port=int(port),
                    context=ctx,
                    server_listener=_Listener(self),
                    message_backlog_size=64,
                )
            except Exception as e:  # the SDK raises its own error types (address in use, ...)
                self._close_channels()
                raise ConfigError(f"live view: cannot listen on {host}:{port} ({e})") from None
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ set-up helpers

    @staticmethod
    def _joints(
        model: mujoco.MjModel, robot: np.ndarray, names: Sequence[str] | None
    ) -> tuple[tuple[str, ...], np.ndarray]:
        hinge = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        if names is None:
            ids = [
                j for j in range(model.njnt) if int(model.jnt_type[j]) in hinge and robot[model.jnt_bodyid[j]]
            ]
        else:
            ids = []
            for n in names:
                j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
                if j < 0:
                    raise ConfigError(f"live view: the model has no joint {n!r}")
                ids.append(j)
        out = tuple(sc._name(model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint") for j in ids)
        return out, np.array([int(model.jnt_qposadr[j]) for j in ids], dtype=np.int64)

    @staticmethod
    def _find_site(model: mujoco.MjModel, robot: np.ndarray, site: str | None) -> int:
        if site is None:
            cands = [s for s in range(model.nsite) if robot[model.site_bodyid[s]]]
            return cands[-1] if cands else -1
        s = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if s < 0:
            raise ConfigError(f"live view: the model has no site {site!r}")
        return int(s)

    @property
    def port(self) -> int | None:
        """The WebSocket port listened on (None without a server)."""
        return None if self.server is None else int(self.server.port)

    # ------------------------------------------------------------------ the host's side

    def due(self) -> bool:
        """Whether :meth:`offer` would keep a snapshot now (lets the host skip building one)."""
        return time.time_ns() >= self._next_ns

    def offer(self, snap: LiveSnapshot) -> bool:
        """Hand one snapshot to the view; True if kept. Never blocks: at most ``rate_hz`` snapshots
        a second are kept (their arrays copied, so the host may reuse its buffers), the oldest
        queued one dropped when the encoder lags."""
        self.offered += 1
        now = time.time_ns()
        if now < self._next_ns or self._stop.is_set():
            return False
        self._next_ns = now + self._period_ns
        own = LiveSnapshot(
            snap.stamp, latency_s=snap.latency_s, period_error_s=snap.period_error_s, watchdog=snap.watchdog
        )
        for k in _ARRAYS:
            v = getattr(snap, k)
            if v is not None:
                setattr(own, k, v.copy() if type(v) is np.ndarray else np.array(v, dtype=float))
        q = self._queue
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append((now, own))  # deque.append is atomic; the encoder wakes on its own clock
        self.accepted += 1
        return True

    # ------------------------------------------------------------------ the encoder thread

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._stop.is_set():
            self._wake.wait(period)
            self._wake.clear()
            try:
                self._step()
            except Exception as e:  # keep the view alive; the host never sees the encoder's errors
                if len(self.errors) < 20:
                    self.errors.append(f"{type(e).__name__}: {e}")
        with contextlib.suppress(Exception):
            self._step()

    def _step(self) -> None:
        now = time.time_ns()
        if self._scene_due or now - self._scene_sent_ns > SCENE_REPEAT_S * 1e9:
            self._scene_due = False
            self._scene_sent_ns = now
            self._send_scene(now)
        while self._queue:
            try:
                t_ns, snap = self._queue.popleft()
            except IndexError:
                break
            self._send(t_ns, snap)
            time.sleep(0)  # give the interpreter lock back to the host between frames

    def scene(self, ns: int = 0) -> SceneUpdate:
        """The static scene: every collision geom of the robot and the world, every obstacle and
        Γ-envelope, locked to their frames (stamped ``ns``)."""
        ts = sc.timestamp(ns)
        ents = [sc.geom_entity(g, ts) for g in self._robot_geoms]
        ents += [sc.geom_entity(g, ts, prefix="world") for g in self._world_geoms]
        ents += sc.obstacle_entities(self.obstacles, ts)
        return SceneUpdate(entities=ents)

    def _send_scene(self, ns: int) -> None:
        self._ch_scene.log(self._scene_bytes, log_time=ns)
        self.sent += 1

    def _kinematics(self, snap: LiveSnapshot) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Body positions (B, 3), quaternions (B, 4) of the robot bodies and the site position."""
        m, d = self.model, self._data
        if snap.q is not None:
            q = snap.q
            if q.shape != (len(self._qadr),):
                raise DataError(
                    f"live view: q has shape {q.shape}, expected ({len(self._qadr)},) for {self.joints}"
                )
            d.qpos[self._qadr] = q
            mujoco.mj_kinematics(m, d)
            xpos, xquat = d.xpos, d.xquat
            site = np.array(d.site_xpos[self._site]) if self._site >= 0 else None
        elif snap.xpos is not None and snap.xquat is not None:
            xpos, xquat = snap.xpos, snap.xquat
            if xpos.shape != (m.nbody, 3) or xquat.shape != (m.nbody, 4):
                raise DataError(f"live view: xpos/xquat must be ({m.nbody}, 3)/({m.nbody}, 4)")
            site = None
            if self._site >= 0:
                b = int(m.site_bodyid[self._site])
                R = np.zeros(9)
                mujoco.mju_quat2Mat(R, xquat[b])
                site = xpos[b] + R.reshape(3, 3) @ m.site_pos[self._site]
        else:
            raise DataError("live view: a snapshot needs q or xpos and xquat")
        return np.array(xpos[self.bodies]), np.array(xquat[self.bodies]), site

    def _send(self, ns: int, snap: LiveSnapshot) -> None:
        ts = sc.timestamp(ns)
        pos, quat, site = self._kinematics(snap)
        frames = list(self.body_names)
        if snap.obstacle_pos is not None and snap.obstacle_quat is not None and self.obstacles:
            pos = np.concatenate([pos, snap.obstacle_pos.reshape(-1, 3)])
            quat = np.concatenate([quat, snap.obstacle_quat.reshape(-1, 4)])
            frames += [sc.obstacle_frame(n) for n in self.obstacle_names]
        self._ch_tf.log(sc.frame_transforms(ts, frames, pos, quat), log_time=ns)
        time.sleep(0)
        flange = snap.flange if snap.flange is not None else site
        if flange is not None:
            self._trail.append(np.asarray(flange, dtype=float))
        trail = np.array(self._trail) if self._trail else np.zeros((0, 3))
        motion = sc.motion_update(
            ts,
            trail=trail,
            target=snap.target,
            flange=flange,
            v_command=snap.v_command,
            v_modulated=snap.v_modulated,
        )
        self._ch_motion.log(motion, log_time=ns)
        if snap.clearance is not None:
            self._ch_clear.log(_named(self.link_names, snap.clearance), log_time=ns)
        if snap.gamma is not None:
            self._ch_gamma.log(_named(self.obstacle_names, snap.gamma), log_time=ns)
        self._ch_timing.log(
            {
                "stamp": float(snap.stamp),
                "latency_ms": None if snap.latency_s is None else 1e3 * float(snap.latency_s),
                "period_error_ms": None if snap.period_error_s is None else 1e3 * float(snap.period_error_s),
                "watchdog": 0 if snap.watchdog == "ok" else 1,
                "watchdog_state": str(snap.watchdog),
            },
            log_time=ns,
        )
        self.sent += 1

    # ------------------------------------------------------------------ life cycle

    def _close_channels(self) -> None:
        for ch in (
            self._ch_scene,
            self._ch_motion,
            self._ch_tf,
            self._ch_clear,
            self._ch_gamma,
            self._ch_timing,
        ):
            with contextlib.suppress(Exception):
                ch.close()

    def close(self) -> None:
        """Send what is queued, stop the encoder and the server (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._wake.set()
        self._thread.join(5.0)
        if self.server is not None:
            with contextlib.suppress(Exception):
                self.server.stop()
        self._close_channels()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, int]:
        """Counters: snapshots offered, kept, dropped (queue full), message batches sent."""
        return {
            "offered": self.offered,
            "accepted": self.accepted,
            "dropped": self.dropped,
            "sent": self.sent,
        }


def _named(names: Sequence[str], values: np.ndarray) -> dict[str, float | None]:
    v = np.asarray(values, dtype=float).reshape(-1)
    if len(v) != len(names):
        raise DataError(f"live view: {len(v)} values for {len(names)} names {tuple(names)}")
    return {n: (float(x) if np.isfinite(x) else None) for n, x in zip(names, v.tolist(), strict=True)}


def benchmark_offer(view: LiveView, n: int = 20_000, *, period_s: float = 0.0) -> dict[str, float]:
    """Cost of :meth:`LiveView.offer` on this thread: ``n`` snapshots like a 7-joint host's (q,
    two obstacles, velocities, clearances), offered every ``period_s`` [s] (0: back to back).
    Returns p50, p99 and max [µs] of all calls and of the kept ones, and the kept count."""
    rng = np.random.default_rng(0)
    nq = len(view.joints)
    k = len(view.obstacle_names)
    all_us, kept_us = [], []
    for i in range(n):
        snap = LiveSnapshot(
            stamp=i * 1e-3,
            q=rng.normal(size=nq) * 0.1,
            obstacle_pos=np.tile([0.5, 0.0, 0.3], (k, 1)),
            obstacle_quat=np.tile([1.0, 0, 0, 0], (k, 1)),
            target=np.array([0.5, 0.0, 0.5]),
            v_command=np.array([0.1, 0.0, 0.0]),
            v_modulated=np.array([0.1, 0.05, 0.0]),
            clearance=np.full(len(view.link_names), 0.2),
            gamma=np.full(k, 2.0),
            latency_s=2e-4,
            period_error_s=1e-5,
        )
        t0 = time.perf_counter_ns()
        kept = view.offer(snap)
        dt = (time.perf_counter_ns() - t0) / 1e3
        all_us.append(dt)
        if kept:
            kept_us.append(dt)
        if period_s > 0:
            time.sleep(period_s)
    a = np.array(all_us)
    b = np.array(kept_us) if kept_us else np.zeros(1)
    return {
        "n": float(n),
        "kept": float(len(kept_us)),
        "p50_us": float(np.percentile(a, 50)),
        "p99_us": float(np.percentile(a, 99)),
        "max_us": float(a.max()),
        "kept_p50_us": float(np.percentile(b, 50)),
        "kept_p99_us": float(np.percentile(b, 99)),
        "kept_max_us": float(b.max()),
    }


def describe(view: LiveView) -> str:
    """One line for a log: where to point Foxglove and what is shown."""
    where = f"ws://127.0.0.1:{view.port}" if view.port is not None else "no server (recording only)"
    return json.dumps(
        {
            "live": where,
            "bodies": len(view.body_names),
            "geoms": len(view._robot_geoms),
            "obstacles": list(view.obstacle_names),
        }
    )
