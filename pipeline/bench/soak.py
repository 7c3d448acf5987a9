"""``pipeline bench soak [--seconds S] [--transport zenoh|dds]``: the dodge node at 1 kHz for a long run.

The deployment goal is a node that keeps a 1 kHz robot driver served for minutes on end. Here:

- **the node**: ``pipeline serve`` as it ships (:func:`pipeline.sil.host.serve_node`, default
  ``[node]`` watchdogs, no SIL topics, no recording) in its own spawned process;
- **a robot driver** in this process, a plain client of the documented topics: it publishes
  ``joint_states`` at 1 kHz on an absolute schedule (``t0 + k ms``, sleeping, then spinning for the
  last 0.2 ms; its stamps are the robot clock) and follows each ``joint_command`` as an ideal
  position servo (the next state is the command's position and velocity);
- **a motion-capture tracker** in the same loop: ``obstacles/box/pose`` at 240 Hz, a box sliding on
  the table back and forth through the arm's target at 0.8 m/s (one pass every 3 s, so the node
  dodges part of the time), each frame stamped 8 ms before it is sent (the capture time).

Figures, all over the whole run: measured by the driver, the joint state → command round trip
(publish to the command's arrival; p50/p99/max [µs]), answers later than 1 ms (the next state's
due time), lost states (never answered), its own send lateness; measured by the node
(:meth:`pipeline.runtime.node.Node.summary`), its compute per tick, arrival → publish, tracker
capture → command, period error (arrival intervals − 1 ms: the driver's and the transport's
jitter), missed deadlines, drops and limit clamps. The reference in the same run: the same
controller's ``command`` called in process on the same joint states (the ideal servo's, replayed
after the run). Goals (issue 19, on a dedicated core): state → command p99 ≤ 500 µs, period error
p99 ≤ 200 µs, ≤ 0.1 % later than 1 ms, compute p99 ≤ 50 µs, capture → command p99 ≤ 2 ms, 0 lost;
a shared 2-core box prints its load beside them.
"""

from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.artifacts import make_header, save_json
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.bench.common import Progress
from pipeline.controller.api import JointState, TrackerFrame
from pipeline.errors import ConfigError, DataError
from pipeline.runtime import messages
from pipeline.runtime.node import TOPIC_COMMAND, TOPIC_STATE, obstacle_topic
from pipeline.runtime.pacing import reset_scheduling, set_scheduling, wait_until
from pipeline.runtime.transport import Received, free_port, open_transport
from pipeline.sil.campaign import latency_summary, loopback_endpoints, node_process
from pipeline.sim.commands import load_inputs
from pipeline.sim.trial import build_controller, prepare

#: the run's length [s] (``--quick``: QUICK_SECONDS)
SECONDS = 600.0
QUICK_SECONDS = 20.0
PERIOD = 0.001  # [s] the driver's joint-state period
TRACKER_RATE = 240.0  # [Hz]
TRACKER_LATENCY = 0.008  # [s] capture -> send
BOX_SPEED = 0.8  # [m/s]
BOX_SWEEP = 1.2  # [m] the box slides between y_target ± this
#: ``--watch``: the node alone, then with a connected live viewer, then also recording
WATCHES = ("", "live", "live+record")
GOALS = {
    "state_to_command_us_p99": 500.0,
    "period_error_us_p99": 200.0,
    "late_fraction": 0.001,
    "compute_us_p99": 50.0,
    "capture_to_command_ms_p99": 2.0,
}


def box_position(t: float, centre: np.ndarray, z: float) -> np.ndarray:
    """The soak's box at time ``t`` [s]: sliding along y through ``centre`` (x, y) at
    :data:`BOX_SPEED`, back and forth between ``y ± BOX_SWEEP`` (a triangle wave), at height ``z``."""
    span = 2.0 * BOX_SWEEP
    s = (t * BOX_SPEED) % (2.0 * span)
    y = -BOX_SWEEP + (s if s <= span else 2.0 * span - s)
    return np.array([float(centre[0]), float(centre[1]) + y, z])


class _Frames:
    """The tracker's schedule: frame ``j`` captured at ``base + j / TRACKER_RATE`` (robot clock),
    sent with the first joint state due at least ``TRACKER_LATENCY`` later."""

    def __init__(self, base: float, target: np.ndarray, z: float) -> None:
        self.base, self.target, self.z = base, target, z
        self.j = 0

    def due(self, k: int) -> list[tuple[float, np.ndarray]]:
        """The frames to send with state ``k`` (at ``base + k PERIOD``): ``(capture stamp, position)``."""
        out = []
        t = k * PERIOD
        while self.j / TRACKER_RATE + TRACKER_LATENCY <= t + 1e-9:
            tc = self.base + self.j / TRACKER_RATE
            out.append((tc, box_position(tc, self.target, self.z)))
            self.j += 1
        return out


class _Driver:
    """The robot driver and the tracker of the soak (module docstring), on one transport."""

    def __init__(self, tr: Any, joints: tuple[str, ...], q0: np.ndarray, n: int) -> None:
        self.joints = joints
        self.q = q0.copy()
        self.v = np.zeros_like(q0)
        self.sent = np.full(n, np.nan)  # perf_counter of each state's publish
        self.answered = np.full(n, np.nan)  # ... of its command's arrival
        self.lateness = np.zeros(n)  # [s] how late each state's send woke (the driver's own jitter)
        self.states: list[np.ndarray] = []  # the positions sent (the in-process replay)
        self.lock = threading.Lock()
        self.bad = 0
        self.base = 0.0  # [s] the robot clock at state 0 of the run
        self.got = threading.Event()  # a command arrived (discovery)
        self.pub = tr.publisher(TOPIC_STATE, messages.JOINT_STATE)
        self.pose = tr.publisher(obstacle_topic("box"), messages.POSE_STAMPED)
        self.sub = tr.subscribe(TOPIC_COMMAND, messages.JOINT_STATE, self._on_command)

    def _on_command(self, rx: Received) -> None:
        now = time.perf_counter()
        try:
            cmd = messages.decode_command(rx.payload, self.joints)
        except DataError:
            self.bad += 1
            return
        self.got.set()
        k = round((cmd.stamp - self.base) / PERIOD)
        with self.lock:
            if 0 <= k < len(self.answered) and math.isnan(self.answered[k]):
                self.answered[k] = now
            self.q, self.v = cmd.position, cmd.velocity  # the ideal position servo

    def state(self, k: int, stamp: float) -> None:
        """Publish state ``k`` of the run (``k < 0``: discovery, not counted) stamped ``stamp`` [s]."""
        with self.lock:
            q, v = self.q.copy(), self.v.copy()
        payload = messages.encode_joint_state(JointState(stamp, q, v), self.joints)
        if k >= 0:
            self.states.append(q)
            self.sent[k] = time.perf_counter()
        self.pub.publish(payload)

    def frame(self, t_capture: float, position: np.ndarray) -> None:
        fr = TrackerFrame("box", t_capture, position, np.array([1.0, 0.0, 0.0, 0.0]))
        self.pose.publish(messages.encode_tracker_frame(fr))


def _drive(drv: _Driver, n: int, kind: str, target: np.ndarray, z_box: float, say: Progress | None) -> float:
    """Discovery, then ``n`` joint states at 1 kHz with the tracker's frames in between; returns the
    run's first stamp [s] (the robot clock)."""
    # discovery: states every 10 ms (with frames) until the node answers; the run's robot
    # clock goes on from there (no stamp jump for the node's clock watchdog)
    t_disc = time.monotonic() + 30.0
    warm = 0
    while not drv.got.is_set():
        stamp = 1.0 + warm * PERIOD  # the robot clock from 1 s: frames captured before stay positive
        drv.state(-1, stamp)  # a state first: a frame ahead of every joint state counts as future
        drv.frame(stamp - TRACKER_LATENCY, box_position(stamp - TRACKER_LATENCY, target, z_box))
        warm += 1
        drv.got.wait(0.01)
        if time.monotonic() > t_disc:
            raise DataError(f"bench soak: no command from the node over {kind} within 30 s")
    drv.base = base = 1.0 + (warm + 1) * PERIOD  # on at once: a pause would trip state_timeout
    frames = _Frames(base, target, z_box)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(5e-5)  # the spin below must not keep the command callback waiting
    try:
        t0 = time.perf_counter() + PERIOD
        next_say = 0
        for k in range(n):
            drv.lateness[k] = wait_until(t0 + k * PERIOD)
            for tc, pos in frames.due(k):
                drv.frame(tc, pos)
            drv.state(k, base + k * PERIOD)
            if say is not None and k >= next_say:
                say(k, n, f"{kind} soak")
                next_say += round(10.0 / PERIOD)
        time.sleep(0.2)  # the last answers
    finally:
        sys.setswitchinterval(switch)
    return base


def _viewer(port: int, stop: Any, result: Any) -> None:  # pragma: no cover - a spawned process
    """A Foxglove viewer in its own process: connect to the node's live view (retrying while it
    starts), subscribe to every channel it advertises and read everything until ``stop``; puts
    (messages, bytes, channels) into ``result``."""
    import asyncio
    import json

    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    async def session() -> tuple[int, int, int]:
        url = f"ws://127.0.0.1:{port}"
        deadline = time.monotonic() + 60.0
        while True:
            try:
                ws = await connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None, close_timeout=0.5)  # type: ignore[list-item]
                break
            except OSError:
                if time.monotonic() > deadline or stop.is_set():
                    return 0, 0, 0
                await asyncio.sleep(0.2)
        n = size = 0
        channels: set[int] = set()
        async with ws:
            while not stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                except ConnectionClosed:  # the node stopped (the end of its run)
                    break
                if isinstance(raw, str):
                    msg = json.loads(raw)
                    if msg.get("op") == "advertise":
                        new = [c["id"] for c in msg["channels"] if c["id"] not in channels]
                        subs = [{"id": cid, "channelId": cid} for cid in new]
                        channels.update(new)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    continue
                n += 1
                size += len(raw)
        return n, size, len(channels)

    result.put(asyncio.run(session()))


def soak(
    seconds: float,
    kind: str = "zenoh",
    say: Progress | None = None,
    priority: int | None = None,
    watch: str = "",
) -> dict[str, Any]:
    """Run the soak (module docstring) for ``seconds`` over ``kind``; returns its figures.
    ``priority``: the node process and the driver run at that ``SCHED_FIFO`` priority
    (:func:`pipeline.runtime.pacing.set_scheduling`; the driver one below the node's).
    ``watch``: "" the node alone; ``live``: with its live view (``pipeline serve --live``) and a
    viewer connected to it in another process that subscribes to every channel; ``live+record``:
    also recording the session (``--record``, to a temporary MCAP file)."""
    import multiprocessing as mp
    import tempfile

    if watch not in WATCHES:
        raise ConfigError(f"unknown watch {watch!r}; valid: {', '.join(repr(w) for w in WATCHES)}")
    spawn = mp.get_context("spawn")
    port = free_port() if watch else None
    stop_viewer, viewed = spawn.Event(), spawn.Queue()
    viewer = spawn.Process(target=_viewer, args=(port, stop_viewer, viewed), daemon=True) if port else None
    with tempfile.TemporaryDirectory(prefix="dodge_soak_") as tmp:
        record = str(Path(tmp) / "session.mcap") if "record" in watch else None
        try:
            fig = _soak(seconds, kind, say, priority, port, record, viewer)
        finally:
            stop_viewer.set()
            if viewer is not None and viewer.pid is not None:
                viewer.join(10.0)
        if record is not None:
            fig["record_bytes"] = Path(record).stat().st_size if Path(record).exists() else 0
    fig["watch"] = watch
    if viewer is not None:
        try:
            got = viewed.get(timeout=5.0)
        except queue.Empty:  # the viewer died before it could report
            got = (0, 0, 0)
        fig["viewer"] = {"messages": got[0], "bytes": got[1], "channels": got[2]}
    return fig


def _soak(
    seconds: float,
    kind: str,
    say: Progress | None,
    priority: int | None,
    live: int | None,
    record: str | None,
    viewer: Any,
) -> dict[str, Any]:
    ctx = load_inputs()
    prep = prepare(ctx)
    joints = tuple(prep.scene.joint_names)
    target = np.asarray(prep.target, dtype=float)
    z_box = 0.5 * float(prep.scene.box_size[2])
    n = round(seconds / PERIOD)
    domain = int(np.random.default_rng().integers(100, 230))
    node_opts, drv_opts = loopback_endpoints(kind, domain)
    node_summary: dict[str, Any] = {}
    with node_process(
        ctx,
        AvoidanceMode.DYNAMIC,
        node_opts,
        False,
        node_summary,
        record=record,
        live=live,
        priority=priority,
        sil=False,
    ):
        if viewer is not None:
            viewer.start()
        try:
            if priority is not None:
                set_scheduling(max(priority - 1, 1))
            with open_transport(**drv_opts) as tr:
                drv = _Driver(tr, joints, np.asarray(prep.q_home, dtype=float), n)
                base = _drive(drv, n, kind, target, z_box, say)
        finally:
            reset_scheduling()
    rt = drv.answered - drv.sent
    answered = np.isfinite(rt)
    late = ~answered | (rt > PERIOD)
    lat = node_summary.get("latency", {})
    ref = _replay(ctx, drv.states, base, target, z_box)
    return {
        "transport": kind,
        "seconds": seconds,
        "states": n,
        "answered": int(answered.sum()),
        "lost": int(n - answered.sum()),
        "late": int(late.sum()),
        "late_fraction": float(late.mean()) if n else math.nan,
        "state_to_command_us": latency_summary(rt[answered], 1e6),
        "driver_lateness_us": latency_summary(drv.lateness, 1e6),
        "node": {name: lat.get(name, {}) for name in lat},
        "node_counts": node_summary.get("counts", {}),
        "node_drops": node_summary.get("drops", {}),
        "node_violations": node_summary.get("violations", {}),
        "in_process_compute_us": latency_summary(ref, 1e6),
        "load_average": os.getloadavg()[0],
        "priority": priority,
    }


def _replay(ctx: Any, states: list[np.ndarray], base: float, target: np.ndarray, z_box: float) -> np.ndarray:
    """Seconds per in-process ``Controller.command`` on the joint states the driver sent, with the
    same box frames (the reference of the node's compute)."""
    ctrl = build_controller(ctx, AvoidanceMode.DYNAMIC)
    frames = _Frames(base, target, z_box)
    out = np.empty(len(states))
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    for k, q in enumerate(states):
        for tc, pos in frames.due(k):
            ctrl.tracker_frame(TrackerFrame("box", tc, pos, quat))
        st = JointState(base + k * PERIOD, q, np.zeros_like(q))
        t0 = time.perf_counter()
        ctrl.command(st)
        out[k] = time.perf_counter() - t0
    return out


def _goal(value: float, goal: float) -> str:
    return "meets" if value <= goal else "misses"


def lines_of(fig: dict[str, Any]) -> list[str]:
    """The printed figures of one :func:`soak` result."""
    kind, node = fig["transport"] + (f" + {fig['watch']}" if fig.get("watch") else ""), fig["node"]
    s2c, drv = fig["state_to_command_us"], fig["driver_lateness_us"]
    comp, ref = node.get("compute_us", {}), fig["in_process_compute_us"]
    per, c2c = node.get("period_error_us", {}), node.get("capture_to_command_ms", {})
    arr = node.get("state_to_command_us", {})
    nan = math.nan
    late_pct = 100.0 * fig["late_fraction"]
    return [
        f"{kind}: {fig['seconds']:.0f} s at 1 kHz, {fig['states']} joint states, {fig['answered']} answered, "
        f"{fig['lost']} lost, {fig['late']} later than 1 ms ({late_pct:.3f} %, goal <= "
        f"{100 * GOALS['late_fraction']:.1f} %: {_goal(fig['late_fraction'], GOALS['late_fraction'])})",
        f"{kind}: joint state -> command (driver: publish to arrival) {s2c.get('p50', nan):.0f} µs median, "
        f"p99 {s2c.get('p99', nan):.0f} µs, max {s2c.get('max', nan):.0f} µs (goal p99 <= "
        f"{GOALS['state_to_command_us_p99']:.0f}: {_goal(s2c.get('p99', nan), GOALS['state_to_command_us_p99'])}); "
        f"in the node (arrival to publish) {arr.get('p50', nan):.0f} / p99 {arr.get('p99', nan):.0f} µs",
        f"{kind}: node compute {comp.get('p50', nan):.0f} µs median, p99 {comp.get('p99', nan):.0f} µs "
        f"(goal p99 <= {GOALS['compute_us_p99']:.0f}: {_goal(comp.get('p99', nan), GOALS['compute_us_p99'])}); "
        f"in process on the same states {ref.get('p50', nan):.0f} / p99 {ref.get('p99', nan):.0f} µs",
        f"{kind}: period error at the node p99 {per.get('p99', nan):.0f} µs (goal <= "
        f"{GOALS['period_error_us_p99']:.0f}: {_goal(per.get('p99', nan), GOALS['period_error_us_p99'])}; the driver's "
        f"own send lateness p99 {drv.get('p99', nan):.0f} µs); tracker capture -> command p99 "
        f"{c2c.get('p99', nan):.2f} ms (goal <= {GOALS['capture_to_command_ms_p99']:.0f}: "
        f"{_goal(c2c.get('p99', nan), GOALS['capture_to_command_ms_p99'])}; includes the tracker's "
        f"{TRACKER_LATENCY * 1e3:.0f} ms)",
        f"{kind}: node drops {sum(fig['node_drops'].values())}, limit clamps {sum(fig['node_violations'].values())}; "
        f"load average {fig['load_average']:.1f} on {os.cpu_count()} CPUs; "
        + (f"SCHED_FIFO priority {fig['priority']}" if fig.get("priority") else "default scheduling"),
    ]


def watch_lines(figures: list[dict[str, Any]]) -> list[str]:
    """What a connected viewer and a recording cost the node, against the node alone (the first)."""
    ref = figures[0]
    nan = math.nan

    def arr(fig: dict[str, Any]) -> dict[str, float]:
        return dict(fig["node"].get("state_to_command_us", {}))

    out = []
    for fig in figures[1:]:
        a, r = arr(fig), arr(ref)
        v = fig.get("viewer", {})
        extra = f", the viewer got {v.get('messages', 0)} messages ({v.get('bytes', 0) / 1e6:.1f} MB) on {v.get('channels', 0)} channels"
        if "record_bytes" in fig:
            extra += f", the recording {fig['record_bytes'] / 1e6:.1f} MB"
        out.append(
            f"watch {fig['watch']}: arrival -> publish in the node {a.get('p50', nan):.0f} / p99 "
            f"{a.get('p99', nan):.0f} µs against {r.get('p50', nan):.0f} / {r.get('p99', nan):.0f} µs alone "
            f"({a.get('p50', nan) / r.get('p50', nan):.2f}x / {a.get('p99', nan) / r.get('p99', nan):.2f}x); "
            f"later than 1 ms {100 * fig['late_fraction']:.2f} % against {100 * ref['late_fraction']:.2f} %; "
            f"lost {fig['lost']}" + extra
        )
    return out


def run(
    out: Path | None,
    quick: bool,
    shapes: str | None,
    progress: Progress | None,
    seconds: float | None = None,
    priority: int | None = None,
    watch: bool = False,
) -> list[str]:
    """``pipeline bench soak``: zenoh for ``seconds`` (default :data:`SECONDS`; ``--quick``:
    :data:`QUICK_SECONDS` on zenoh and on DDS each). ``watch``: zenoh three times back to back —
    the node alone (the reference), with a connected live viewer, and also recording — and what
    watching costs against the reference."""
    if seconds is not None and not seconds > 0:
        raise ConfigError(f"--seconds must be positive, got {seconds}")
    secs = seconds if seconds is not None else (QUICK_SECONDS if quick else SECONDS)
    say = progress or (lambda done, total, label: None)
    if watch:
        figures = [soak(secs, "zenoh", say, priority, w) for w in WATCHES]
    else:
        figures = [soak(secs, kind, say, priority) for kind in (("zenoh", "dds") if quick else ("zenoh",))]
    lines = [line for fig in figures for line in lines_of(fig)]
    if watch:
        lines += watch_lines(figures)
    if out is not None:
        params = {"seconds": secs, "quick": quick, "priority": priority, "watch": watch}
        save_json(out, make_header("bench", params=params, runs=figures))
        lines.append(f"wrote {out}")
    return lines
