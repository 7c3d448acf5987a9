"""Teaching: kinesthetic demonstrations recorded from ``joint_states`` into a ROS 2 bag that
``pipeline ingest`` reads, and a scripted hand that moves the simulated arm as a person would.

**Recording** (:class:`Teacher`, ``pipeline teach -o BAG``). A person moves the arm in gravity
compensation while its driver publishes ``sensor_msgs/msg/JointState`` on ``joint_states``. Every
state goes through the forward kinematics of the configured arm (the dodge config's ``[robot]
joints`` and ``site``, a built-in arm or an MJCF file): the flange pose in the arm's base frame
(the MJCF world frame) [m]. Demonstrations are cut from the motion:

- a demo **starts** when the flange speed (position difference over ``window`` = 20 ms) exceeds
  ``threshold`` (1 cm/s); the ``preroll`` (0.2 s) of rest before it is kept;
- it **ends** once the flange has rested (speed below the threshold) for ``rest`` (0.8 s); what is
  written ends ``postroll`` (0.1 s) after the last moving sample;
- a motion shorter than ``min_duration`` (0.3 s) is a bump, not a demo (counted, not written);
- joint states that stop for longer than ``gap`` end the demo in progress (``stream_gaps``).

Optionally a ``teach/control`` topic (``std_msgs/msg/String``) arms the recording: once a
``start`` came, only motions between ``start`` and ``stop`` are demos (a person's button, so that
moving the arm back to the next start is not recorded); ``stop`` ends a demo in progress;
``discard`` drops the last demo (or the one in progress). Without any control message every
motion is a demo.

The bag (:meth:`Teacher.write`) is a ROS 2 bag folder with mcap storage (rosbags' ``Writer``):
``flange/pose`` (``geometry_msgs/msg/PoseStamped``, frame ``frame_id``, header stamp = the joint
state's stamp, one message per joint state of a demo; the log time is the stamp too),
``joint_states`` (the same states, ``sensor_msgs/msg/JointState``, for re-deriving another frame
later) and one ``teach/info`` ``std_msgs/msg/String`` (a JSON object: joints, site, settings, the
demos' spans). ``pipeline ingest BAG`` reads ``flange/pose`` (the only pose topic) and splits it
at stamp gaps longer than its ``--gap`` (0.5 s): demos are at least ``gap`` apart by
construction (the preroll of a demo is cut where it would come closer; ``rest`` must exceed
``gap + postroll``), so ingest finds exactly the demos recorded. The bag is written into a
temporary folder beside ``BAG`` and renamed at the end: a failed or empty session leaves nothing.

**The scripted hand** (:func:`teach_plant`, ``pipeline plant --teach``). The arm's flange is
dragged along hand paths (:func:`teaching_paths`: smooth human-like reaches; :func:`demo_paths`:
the demos of a recording read through ``pipeline.ingest``) by damped least-squares IK in the
arm's MuJoCo model, one solve per millisecond; between demos the hand brings the arm back to the
next start (a straight minimum-jerk move) and rests. It publishes the arm's ``joint_states`` at
1 kHz (on the wall clock, or as fast as possible) and ``start`` / ``stop`` on ``teach/control``
around each demo, as a person at a real arm would.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import json
import math
import os
import queue
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pipeline.controller.api import JointState
from pipeline.errors import ConfigError, DataError
from pipeline.runtime.kinematics import FlangeKinematics
from pipeline.runtime.messages import MessageError, decode_joint_state, encode_joint_state, stamp_to_time
from pipeline.runtime.pacing import wait_until
from pipeline.runtime.transport import Received, Subscription, Transport, open_transport

__all__ = [
    "CONTROL",
    "CONTROL_T",
    "FLANGE",
    "INFO",
    "JOINT_STATES",
    "FlangeKinematics",
    "HandPath",
    "TaughtDemo",
    "TeachPlan",
    "Teacher",
    "arm_kinematics",
    "demo_paths",
    "plan_teaching",
    "record_demos",
    "teach_plant",
    "teaching_paths",
]

JOINT_STATES = "joint_states"
FLANGE = "flange/pose"
CONTROL = "teach/control"
INFO = "teach/info"
JOINT_STATE_T = "sensor_msgs/msg/JointState"
POSE_T = "geometry_msgs/msg/PoseStamped"
CONTROL_T = "std_msgs/msg/String"
#: The commands ``teach/control`` understands.
COMMANDS = ("start", "stop", "discard")


# --------------------------------------------------------------------------- kinematics


def arm_kinematics(
    config: str | os.PathLike[str] | None = None, robot: str | os.PathLike[str] | None = None
) -> FlangeKinematics:
    """The flange kinematics of the configured arm: the dodge config ``config`` (None: the embedded
    defaults) with its ``[robot] joints`` and ``site``, on ``robot`` (None: the built-in LWR 4+, a
    built-in name or an MJCF file; the same resolution as ``pipeline simulate --robot``)."""
    from pipeline.config import load_config
    from pipeline.robots import builtin_robot
    from pipeline.sim.config import DodgeConfig
    from pipeline.sim.context import resolve_robot

    cfg, xml, path = resolve_robot(load_config(DodgeConfig, config), None if robot is None else str(robot))
    rc = cfg.robot
    assert rc.joints is not None and rc.site is not None
    if path is not None:
        model = mujoco.MjModel.from_xml_path(path)
        where = path
    else:
        model = mujoco.MjModel.from_xml_string(xml if xml is not None else builtin_robot("lwr4").mjcf)
        where = f"built-in robot {robot or 'lwr4'!r}"
    return FlangeKinematics(model, rc.joints, rc.site, where)


# ---------------------------------------------------------------------------- recording


@dataclass(eq=False)
class TaughtDemo:
    """One recorded demonstration: ``t`` (T,) joint-state stamps [s] (robot clock), ``q`` / ``qdot``
    (T, n) [rad, rad/s] as received, ``x`` (T, 3) flange positions [m] and ``quat`` (T, 4) w x y z
    (forward kinematics, base frame); ``onset`` [s] the stamp at which the motion was detected,
    ``last_move`` [s] the last stamp above the threshold; ``armed``: recorded after a ``start``."""

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    x: np.ndarray
    quat: np.ndarray
    onset: float
    last_move: float
    armed: bool = False

    @property
    def duration(self) -> float:
        """Written span [s]."""
        return float(self.t[-1] - self.t[0])

    def info(self) -> dict[str, Any]:
        """The demo's entry in ``teach/info``."""
        seg = np.linalg.norm(np.diff(self.x, axis=0), axis=1)
        return {
            "t_start": float(self.t[0]),
            "t_end": float(self.t[-1]),
            "samples": len(self.t),
            "start": self.x[0].tolist(),
            "end": self.x[-1].tolist(),
            "path_length": float(seg.sum()),
        }


@dataclass
class _Segment:
    rows: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    onset: float
    last_move: float
    armed: bool


class Teacher:
    """Cuts demonstrations out of a stream of joint states (module docstring) and writes them.

    Feed it :meth:`joint_state` records (and :meth:`control` commands) directly, or
    :meth:`attach` it to a transport (``joint_states`` and ``teach/control``). Thresholds:
    ``threshold`` [m/s] flange speed over ``window`` [s]; ``rest`` [s] below it ends a demo;
    ``preroll`` / ``postroll`` [s] of rest kept before / after the motion; ``min_duration`` [s] of
    motion for a demo; ``gap`` [s] the split gap of ``pipeline ingest`` the bag is made for
    (demos are written further apart than that; joint states missing for longer end a demo).
    ``frame_id``: the base frame's name in the poses' headers. Thread safe.
    """

    def __init__(
        self,
        kinematics: FlangeKinematics,
        *,
        threshold: float = 0.01,
        rest: float = 0.8,
        window: float = 0.02,
        preroll: float = 0.2,
        postroll: float = 0.1,
        min_duration: float = 0.3,
        gap: float = 0.5,
        frame_id: str = "world",
    ) -> None:
        for name, v in (("threshold", threshold), ("rest", rest), ("window", window), ("gap", gap)):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"teach: {name} must be > 0, got {v}")
        for name, v in (("preroll", preroll), ("postroll", postroll), ("min_duration", min_duration)):
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"teach: {name} must be >= 0, got {v}")
        if rest <= gap + postroll:
            raise ConfigError(
                f"teach: rest ({rest:g} s) must exceed gap + postroll ({gap:g} + {postroll:g} s), so that "
                f"pipeline ingest (--gap {gap:g}) splits the bag into the demos recorded"
            )
        self.fk = kinematics
        self.joints = kinematics.joints
        self.threshold, self.rest, self.window = float(threshold), float(rest), float(window)
        self.preroll, self.postroll, self.min_duration = float(preroll), float(postroll), float(min_duration)
        self.gap, self.frame_id = float(gap), frame_id
        self._lock = threading.Lock()
        self._hist: collections.deque[tuple[float, np.ndarray]] = collections.deque()
        self._pre: collections.deque[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = (
            collections.deque()
        )
        self._seg: _Segment | None = None
        self._last_t = -math.inf
        self.demos: list[TaughtDemo] = []
        self.controlled = False  # a teach/control message came: only armed motions are demos
        self.armed = False
        self.counts: collections.Counter[str] = collections.Counter()
        self._subs: list[Subscription] = []

    # ----------------------------------------------------------------- input

    def attach(self, transport: Transport) -> None:
        """Subscribe to ``joint_states`` and ``teach/control`` on ``transport``. A joint state may
        name more joints than the arm's (a gripper's) in any order and may lack velocities; the
        arm's joints are picked by name. Malformed messages are counted per reason in
        :attr:`counts` and dropped."""

        def on_state(rx: Received) -> None:
            state: JointState | None
            try:
                state = decode_joint_state(rx.payload, self.joints)
            except MessageError as e:
                state = None
                if e.reason in ("wrong_names", "wrong_length"):
                    state = self._subset(rx.payload)
                if state is None:
                    self.counts[f"dropped.{e.reason}"] += 1
                    return
            self.joint_state(state)

        def on_control(rx: Received) -> None:
            from pipeline.runtime.messages import deserialize

            try:
                text = str(deserialize(rx.payload, CONTROL_T).data)
            except MessageError as e:
                self.counts[f"dropped.control.{e.reason}"] += 1
                return
            self.control(text)

        self._subs.append(transport.subscribe(JOINT_STATES, JOINT_STATE_T, on_state, depth=1000))
        self._subs.append(transport.subscribe(CONTROL, CONTROL_T, on_control))

    def _subset(self, payload: bytes) -> JointState | None:
        """A driver's joint state that names more joints than the arm's (a gripper's fingers) or
        carries no velocities: the arm's joints picked by name (velocity zero when absent)."""
        from pipeline.runtime.messages import deserialize, time_to_stamp

        try:
            msg = deserialize(payload, JOINT_STATE_T)
            names = list(msg.name)
            pos = np.asarray(msg.position, dtype=float)
            vel = np.asarray(msg.velocity, dtype=float)
            if len(pos) != len(names) or len(set(names)) != len(names):
                return None
            idx = [names.index(j) for j in self.joints]
            v = vel[idx] if len(vel) == len(names) else np.zeros(len(idx))
            self.counts["states.subset"] += 1
            return JointState(
                time_to_stamp(int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)), pos[idx], v
            )
        except (MessageError, ValueError):
            return None

    def detach(self) -> None:
        """Close the subscriptions of :meth:`attach`."""
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.close()
        self._subs.clear()

    def control(self, command: str) -> None:
        """``start``, ``stop`` or ``discard`` (module docstring); anything else is counted
        (``control.unknown``) and ignored."""
        cmd = command.strip().lower()
        if cmd not in COMMANDS:
            self.counts["control.unknown"] += 1
            return
        with self._lock:
            self.counts[f"control.{cmd}"] += 1
            if not self.controlled:
                self.controlled = True
                self.demos = [d for d in self.demos if d.armed]  # motions before the first command
            if cmd == "start":
                if self._seg is not None and not self._seg.armed:
                    self._seg = None
                self.armed = True
            elif cmd == "stop":
                self._close(force=True)
                self.armed = False
            else:
                if self._seg is not None:
                    self._seg = None
                    self.counts["discarded"] += 1
                elif self.demos:
                    self.demos.pop()
                    self.counts["discarded"] += 1

    def joint_state(self, state: JointState) -> None:
        """One measured state (``position`` in :attr:`joints` order, ``stamp`` [s])."""
        t = float(state.stamp)
        q = np.asarray(state.position, dtype=float)
        if q.shape != (len(self.joints),) or not np.all(np.isfinite(q)):
            self.counts["dropped.malformed"] += 1
            return
        with self._lock:
            if t <= self._last_t:
                self.counts["dropped.out_of_order"] += 1
                return
            if t - self._last_t > self.gap and math.isfinite(self._last_t):
                self.counts["stream_gaps"] += 1
                self._close(force=True)
                self._hist.clear()
                self._pre.clear()
            self._last_t = t
            self.counts["states"] += 1
            x, quat = self.fk.pose(q)
            row = (t, q.copy(), np.asarray(state.velocity, dtype=float).copy(), x, quat)
            speed = self._speed(t, x)
            moving = speed > self.threshold
            seg = self._seg
            if seg is None:
                recording = self.armed or not self.controlled
                if moving and recording:
                    self._open(row)
                else:
                    self._keep_pre(row)
                return
            seg.rows.append(row)
            if moving:
                seg.last_move = t
            elif t - seg.last_move >= self.rest:
                self._close()

    def _speed(self, t: float, x: np.ndarray) -> float:
        h = self._hist
        h.append((t, x))
        while len(h) > 1 and h[1][0] <= t - self.window:
            h.popleft()
        t0, x0 = h[0]
        if t - t0 < 0.5 * self.window:
            return 0.0
        return float(np.linalg.norm(x - x0) / (t - t0))

    def _keep_pre(self, row: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> None:
        p = self._pre
        p.append(row)
        while p and p[0][0] < row[0] - self.preroll:
            p.popleft()

    def _open(self, row: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> None:
        t = row[0]
        earliest = self.demos[-1].t[-1] + self.gap if self.demos else -math.inf
        rows = [r for r in self._pre if r[0] >= t - self.preroll and r[0] > earliest + 1e-6]
        self._pre.clear()
        if t <= earliest + 1e-6:
            self.counts["too_close"] += 1  # cannot start within gap of the last demo: wait
            self._keep_pre(row)
            return
        self._seg = _Segment([*rows, row], onset=t, last_move=t, armed=self.armed)

    def _close(self, force: bool = False) -> None:
        """End the demo in progress (``force``: now, else after its rest)."""
        seg, self._seg = self._seg, None
        if seg is None:
            return
        end = seg.last_move + self.postroll
        keep = [r for r in seg.rows if r[0] <= end] if not force else seg.rows
        tail = [r for r in seg.rows if r[0] > end] if not force else []
        for r in tail:  # the rest after the demo: the next demo's preroll may reach into it
            self._keep_pre(r)
        if seg.last_move - seg.onset < self.min_duration or len(keep) < 2:
            self.counts["bumps"] += 1
            return
        t = np.array([r[0] for r in keep])
        self.demos.append(
            TaughtDemo(
                t=t,
                q=np.array([r[1] for r in keep]),
                qdot=np.array([r[2] for r in keep]),
                x=np.array([r[3] for r in keep]),
                quat=np.array([r[4] for r in keep]),
                onset=seg.onset,
                last_move=seg.last_move,
                armed=seg.armed,
            )
        )

    # ---------------------------------------------------------------- output

    @property
    def recording(self) -> bool:
        """A demo is in progress (the arm moves, or has not rested for ``rest`` yet)."""
        return self._seg is not None

    def finish(self) -> list[TaughtDemo]:
        """End the session: a demo in progress is closed as it is; returns the demos."""
        with self._lock:
            self._close(force=True)
            return list(self.demos)

    def write(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> dict[str, Any]:
        """:meth:`finish`, then write the demos as a ROS 2 bag folder (mcap storage) at ``path``,
        atomically; returns the session's summary (``demos``, ``samples``, counts, spans).

        Raises :class:`DataError` when no demonstration was recorded (nothing is written) or
        ``path`` exists (unless ``overwrite``)."""
        demos = self.finish()
        out = Path(path)
        if not demos:
            raise DataError(
                f"{out}: no demonstration recorded ({self.counts['states']} joint states, "
                f"{self.counts['bumps']} motions shorter than {self.min_duration:g} s"
                + ("; recording is armed by 'start' on teach/control" if self.controlled else "")
                + f"; a demo starts when the flange moves faster than {self.threshold * 100:g} cm/s)"
            )
        if out.exists() and not overwrite:
            raise DataError(f"{out}: exists; choose another output or remove it")
        for a, b in itertools.pairwise(demos):
            assert b.t[0] - a.t[-1] > self.gap, "demos closer than the ingest gap"
        summary = self.summary()
        write_bag(out, demos, self.joints, frame_id=self.frame_id, info=summary)
        return summary

    def summary(self) -> dict[str, Any]:
        """Joints, site, settings, counts and the demos' spans (what ``teach/info`` holds)."""
        return {
            "joints": list(self.joints),
            "site": self.fk.site_name,
            "frame_id": self.frame_id,
            "settings": {
                "threshold": self.threshold,
                "rest": self.rest,
                "window": self.window,
                "preroll": self.preroll,
                "postroll": self.postroll,
                "min_duration": self.min_duration,
                "gap": self.gap,
            },
            "controlled": self.controlled,
            "counts": dict(self.counts),
            "demos": [d.info() for d in self.demos],
            "samples": int(sum(len(d.t) for d in self.demos)),
        }


def write_bag(
    path: str | os.PathLike[str],
    demos: Sequence[TaughtDemo],
    joints: Sequence[str],
    *,
    frame_id: str = "world",
    info: dict[str, Any] | None = None,
) -> Path:
    """Write ``demos`` as a ROS 2 bag folder with mcap storage at ``path``: ``flange/pose``,
    ``joint_states`` and ``teach/info`` (module docstring); into a temporary folder beside it,
    renamed at the end (an existing ``path`` is replaced)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    bag = tmpdir / out.name
    try:
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            c_pose = w.add_connection(FLANGE, POSE_T, typestore=ts)
            c_js = w.add_connection(JOINT_STATES, JOINT_STATE_T, typestore=ts)
            c_info = w.add_connection(INFO, CONTROL_T, typestore=ts)
            first = 0
            for d in demos:
                for k in range(len(d.t)):
                    sec, nsec = stamp_to_time(float(d.t[k]))
                    ns = sec * 1_000_000_000 + nsec
                    first = first or ns
                    header = T["std_msgs/msg/Header"](
                        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
                    )
                    p, qw = d.x[k], d.quat[k]
                    pose = T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
                        orientation=T["geometry_msgs/msg/Quaternion"](
                            x=float(qw[1]), y=float(qw[2]), z=float(qw[3]), w=float(qw[0])
                        ),
                    )
                    w.write(c_pose, ns, bytes(ts.serialize_cdr(T[POSE_T](header=header, pose=pose), POSE_T)))
                    js = T[JOINT_STATE_T](
                        header=header,
                        name=list(joints),
                        position=np.ascontiguousarray(d.q[k], dtype=np.float64),
                        velocity=np.ascontiguousarray(d.qdot[k], dtype=np.float64),
                        effort=np.zeros(0, dtype=np.float64),
                    )
                    w.write(c_js, ns, bytes(ts.serialize_cdr(js, JOINT_STATE_T)))
            text = json.dumps(info or {})
            w.write(c_info, first, bytes(ts.serialize_cdr(T[CONTROL_T](data=text), CONTROL_T)))
        if out.exists():
            old = out.parent / f".{out.name}.old.{os.getpid()}"
            out.rename(old)
            bag.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            bag.rename(out)
    except Exception as e:
        if isinstance(e, DataError):
            raise
        raise DataError(f"{out}: cannot write the bag ({e})") from e
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return out


def record_demos(
    out: str | os.PathLike[str],
    transport: dict[str, Any],
    *,
    config: str | os.PathLike[str] | None = None,
    robot: str | os.PathLike[str] | None = None,
    demos: int | None = None,
    idle: float | None = None,
    timeout: float | None = None,
    overwrite: bool = False,
    say: Callable[[str], None] = print,
    stop: threading.Event | None = None,
    ready: Callable[[str], None] | None = None,
    kinematics: FlangeKinematics | None = None,
    **settings: Any,
) -> dict[str, Any]:
    """``pipeline teach -o OUT``: record demonstrations from ``joint_states`` on ``transport`` (the
    keyword arguments of :func:`~pipeline.runtime.transport.open_transport`) until ``stop`` is set
    (SIGINT), ``demos`` demos are recorded and the arm rests, ``idle`` [s] pass without a joint
    state after the first one, or ``timeout`` [s] pass; then write the bag (:meth:`Teacher.write`)
    and return its summary. ``settings``: :class:`Teacher`'s thresholds. ``ready(line)`` once
    subscribed; ``say`` a line per demo. ``kinematics``: the arm's (None: :func:`arm_kinematics` of
    ``config`` and ``robot``)."""
    if demos is not None and demos < 1:
        raise ConfigError(f"--demos must be >= 1, got {demos}")
    teacher = Teacher(kinematics or arm_kinematics(config, robot), **settings)
    stop = stop or threading.Event()
    tr = open_transport(**transport)
    try:
        teacher.attach(tr)
        line = f"teach ready: transport {tr.describe()}; recording {JOINT_STATES} -> {out}"
        (ready or say)(line)
        t_start = time.monotonic()
        seen, last_count, last_change = 0, 0, time.monotonic()
        while not stop.wait(0.05):
            now = time.monotonic()
            n = teacher.counts["states"]
            if n != last_count:
                last_count, last_change = n, now
            got = list(teacher.demos)
            for i, d in enumerate(got[seen:], start=seen + 1):
                say(
                    f"demo {i}: {d.duration:.2f} s, {len(d.t)} states, from "
                    f"{np.round(d.x[0], 3).tolist()} to {np.round(d.x[-1], 3).tolist()} m"
                )
            seen = len(got)
            if demos is not None and len(teacher.demos) >= demos and not teacher.recording:
                break
            if idle is not None and n > 0 and now - last_change > idle:
                break
            if timeout is not None and now - t_start > timeout:
                break
    finally:
        teacher.detach()
        tr.close()
    summary = teacher.write(out, overwrite=overwrite)
    say(
        f"wrote {out}: {len(summary['demos'])} demos, {summary['samples']} flange poses from "
        f"{teacher.counts['states']} joint states"
    )
    return summary


# -------------------------------------------------------------------------- the scripted hand


@dataclass(frozen=True)
class HandPath:
    """One path the hand drags the flange along: ``t`` (T,) [s] from its start, ``x`` (T, 3) [m]
    in the arm's base frame."""

    t: np.ndarray
    x: np.ndarray

    def __post_init__(self) -> None:
        t, x = np.asarray(self.t, float), np.asarray(self.x, float)
        if t.ndim != 1 or x.shape != (len(t), 3) or len(t) < 2:
            raise DataError(f"a hand path needs t (T,) and x (T, 3), T >= 2; got {t.shape}, {x.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.diff(t) > 0)):
            raise DataError("a hand path needs finite positions and increasing times")
        object.__setattr__(self, "t", t - t[0])
        object.__setattr__(self, "x", x)


def teaching_paths(
    starts: Sequence[Sequence[float]] | None = None,
    target: Sequence[float] | None = None,
    *,
    seed: int = 0,
    noise: float = 0.0,
    tremor: float = 0.0,
    hesitate: int | None = 2,
) -> list[HandPath]:
    """Human-like teaching reaches (:func:`pipeline.ingest.synth.teaching_demos`: curved, from above,
    minimum-jerk timing, 0.35-0.65 m/s peak) from each of ``starts`` (default: the bundled demos'
    six starts) to ``target`` (default (0.55, 0, 0.18) m), without tracking noise unless asked.
    One random stream over the starts in order (``seed``): a subset's paths are not the full set's
    (``teaching_paths()[2:4]`` are); a drawn bow may pass too near the shoulder for the arm, which
    :func:`plan_teaching` refuses, naming the path."""
    from pipeline.ingest import synth

    st = tuple(
        (float(s[0]), float(s[1]), float(s[2]))
        for s in (starts if starts is not None else synth.TEACH_STARTS)
    )
    g = target if target is not None else synth.DEFAULT_TARGET
    tg = (float(g[0]), float(g[1]), float(g[2]))
    reaches = synth.teaching_demos(
        st,
        tg,
        rate=1000.0,
        seed=seed,
        noise=noise,
        tremor=tremor,
        hold=0.0,
        hesitate=hesitate,  # type: ignore[arg-type]
    )
    return [HandPath(r.t, r.x) for r in reaches]


def demo_paths(
    source: str | os.PathLike[str], *, topic: str | None = None, gap: float = 0.5
) -> list[HandPath]:
    """The demos of a recording (a bag, MCAP, CSV, ... as ``pipeline ingest`` reads it, split at
    stamp gaps longer than ``gap`` [s]) as hand paths, in their recorded timing."""
    from pipeline.ingest.process import drop_nonincreasing, split_at_gaps
    from pipeline.ingest.sources import read_source

    out: list[HandPath] = []
    for s in read_source(str(source), topic, None):
        keep = drop_nonincreasing(s.t).keep
        t, x = s.t[keep], s.x[keep]
        if x.shape[1] != 3:
            raise DataError(f"{source}: hand paths need 3D positions, got {x.shape[1]}D")
        out.extend(HandPath(t[sl], x[sl]) for sl in split_at_gaps(t, gap) if sl.stop - sl.start >= 2)
    return out


@dataclass
class TeachPlan:
    """The scripted hand's joint trajectory: ``q`` / ``qdot`` (N, 7) [rad, rad/s] every ``dt`` [s]
    from t = 0; ``events`` ``(step, command)`` for ``teach/control``; ``demos`` ``(first, last)``
    step of each replayed path; ``residual`` (N,) [m] the IK's flange error against the hand."""

    dt: float
    q: np.ndarray
    qdot: np.ndarray
    hand: np.ndarray
    residual: np.ndarray
    events: list[tuple[int, str]] = field(default_factory=list)
    demos: list[tuple[int, int]] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return (len(self.q) - 1) * self.dt


def _ik_step(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    qadr: np.ndarray,
    dadr: np.ndarray,
    site: int,
    lo: np.ndarray,
    hi: np.ndarray,
    q: np.ndarray,
    x: np.ndarray,
    q_rest: np.ndarray,
    iters: int,
    damping: float,
) -> tuple[np.ndarray, float]:
    """Damped least-squares IK of the flange position ``x`` from ``q``, null space pulled to ``q_rest``."""
    J = np.zeros((3, m.nv))
    err = math.inf
    for _ in range(iters):
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        e = x - d.site_xpos[site]
        err = float(np.linalg.norm(e))
        if err < 1e-9:
            break
        mujoco.mj_jacSite(m, d, J, None, site)
        Jq = J[:, dadr]
        dq = Jq.T @ np.linalg.solve(Jq @ Jq.T + damping**2 * np.eye(3), e)
        dq += 0.02 * (np.eye(len(q)) - np.linalg.pinv(Jq) @ Jq) @ (q_rest - q)
        q = np.clip(q + dq, lo + 1e-3, hi - 1e-3)
    d.qpos[qadr] = q
    mujoco.mj_kinematics(m, d)
    return q, float(np.linalg.norm(x - d.site_xpos[site]))


def _min_jerk_line(a: np.ndarray, b: np.ndarray, dt: float, peak: float) -> np.ndarray:
    """Points from ``a`` to ``b`` (excluded ``a``) every ``dt`` on a minimum-jerk straight line of peak speed ``peak``."""
    dist = float(np.linalg.norm(b - a))
    T = max(0.5, 1.875 * dist / peak)
    s = np.arange(1, round(T / dt) + 1) * dt / T
    s = np.clip(s, 0.0, 1.0)
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    return a + h[:, None] * (b - a)


def plan_teaching(
    scene: Any,
    q_home: np.ndarray,
    paths: Sequence[HandPath],
    *,
    dt: float = 0.001,
    pause: float = 1.2,
    return_speed: float = 0.4,
    tolerance: float = 0.002,
    control: bool = True,
) -> TeachPlan:
    """The joint trajectory of the scripted hand over ``paths`` on ``scene`` (a
    :class:`~pipeline.sim.scene.Scene`: model, joint addresses, flange site, ranges): the arm starts
    at the first path's start (IK from ``q_home``), rests ``pause`` [s], follows the path
    (resampled every ``dt`` by linear interpolation), rests ``pause``; then the hand brings it back
    to the next start (straight minimum-jerk move, peak ``return_speed`` [m/s]) and so on. With
    ``control``: ``start`` half-way through the rest before each path, ``stop`` at the end of the
    rest after it. Raises :class:`DataError` when the IK leaves a path by more than ``tolerance``
    [m] (out of the arm's reach)."""
    if not paths:
        raise DataError("the scripted hand needs at least one path")
    if pause <= 0:
        raise ConfigError(f"pause must be > 0 s, got {pause}")
    m = scene.model
    d = mujoco.MjData(m)
    qadr, dadr, site = np.asarray(scene.qadr), np.asarray(scene.dadr), int(scene.site)
    lo, hi = scene.q_range[:, 0], scene.q_range[:, 1]
    q_rest = np.asarray(q_home, float)
    q, err = _ik_step(m, d, qadr, dadr, site, lo, hi, q_rest.copy(), paths[0].x[0], q_rest, 500, 1e-2)
    if err > tolerance:
        raise DataError(
            f"hand path 1 starts at {np.round(paths[0].x[0], 3).tolist()} m, out of the arm's reach "
            f"(IK residual {err:.3f} m)"
        )
    Q, H, R = [q.copy()], [paths[0].x[0].copy()], [err]
    events: list[tuple[int, str]] = []
    spans: list[tuple[int, int]] = []
    n_pause = round(pause / dt)

    def follow(points: np.ndarray, what: str) -> None:
        nonlocal q
        for x in points:
            q, e = _ik_step(m, d, qadr, dadr, site, lo, hi, q, x, q_rest, 8, 1e-3)
            if e > tolerance:
                raise DataError(
                    f"{what}: the arm cannot follow the hand at {np.round(x, 3).tolist()} m "
                    f"(IK residual {e * 1000:.1f} mm; out of reach or too fast)"
                )
            Q.append(q.copy())
            H.append(np.asarray(x, float).copy())
            R.append(e)

    def rest(n: int) -> None:
        follow(np.repeat(H[-1][None], n, axis=0), "rest")

    for i, p in enumerate(paths):
        if i > 0:
            follow(_min_jerk_line(H[-1], p.x[0], dt, return_speed), f"move to the start of path {i + 1}")
        rest(n_pause // 2)
        if control:
            events.append((len(Q) - 1, "start"))
        rest(n_pause - n_pause // 2)
        tt = np.arange(1, math.floor(p.t[-1] / dt) + 1) * dt
        pts = np.column_stack([np.interp(tt, p.t, p.x[:, k]) for k in range(3)])
        if not np.allclose(pts[-1], p.x[-1]):
            pts = np.vstack([pts, p.x[-1]])
        first = len(Q)
        follow(pts, f"hand path {i + 1}")
        spans.append((first, len(Q) - 1))
        rest(n_pause)
        if control:
            events.append((len(Q) - 1, "stop"))
    Qa = np.array(Q)
    qd = np.gradient(Qa, dt, axis=0)
    qd[0] = 0.0
    qd[-1] = 0.0
    return TeachPlan(dt, Qa, qd, np.array(H), np.array(R), events, spans)


def teach_plant(
    ctx: Any,
    transport: dict[str, Any] | Transport,
    paths: Sequence[HandPath] | None = None,
    *,
    realtime: bool = True,
    pause: float = 1.2,
    control: bool = True,
    stamp0: float | None = None,
    wait: float = 0.0,
    say: Callable[[str], None] = print,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """``pipeline plant --teach``: the scripted hand moves the arm of ``ctx`` (a
    :class:`~pipeline.sim.context.TrialContext`) along ``paths`` (None: :func:`teaching_paths`)
    and publishes its ``joint_states`` every physics step (1 kHz; ``realtime``: on the wall clock,
    else as fast as possible) with ``start`` / ``stop`` on ``teach/control`` (``control``) on
    ``transport`` (an open :class:`~pipeline.runtime.transport.Transport`, or the keyword arguments
    of :func:`~pipeline.runtime.transport.open_transport`). Stamps: ``stamp0`` [s] (None: the wall
    clock at the start) + k ms. ``wait`` [s] before the first state (subscribers to connect).
    Returns the plan's figures and what was sent: ``states``, ``stamps`` (N,) [s], ``q`` (N, 7)."""
    from pipeline.sim.context import prepare

    stop = stop or threading.Event()
    prep = prepare(ctx)
    sc = prep.scene
    dt = float(ctx.config.physics.timestep)
    plan = plan_teaching(
        sc, prep.q_home, teaching_paths() if paths is None else paths, dt=dt, pause=pause, control=control
    )
    joints = tuple(sc.joint_names)
    speeds = np.radians(np.asarray(ctx.config.robot.speed_limits_deg, float))
    peak = np.abs(plan.qdot).max(axis=0)
    say(
        f"teach plant: {len(plan.demos)} hand paths, {plan.duration:.1f} s of joint states at "
        f"{1 / dt:.0f} Hz; IK residual max {plan.residual.max() * 1000:.3f} mm; joint speed peak "
        f"{np.max(peak / speeds) * 100:.0f} % of the limit"
    )
    own = isinstance(transport, dict)
    tr = open_transport(**transport) if isinstance(transport, dict) else transport
    try:
        pub = tr.publisher(JOINT_STATES, JOINT_STATE_T, depth=1000)
        cpub = tr.publisher(CONTROL, CONTROL_T)
        from pipeline.runtime.messages import serialize, typestore

        String = typestore().types[CONTROL_T]
        say(f"teach plant ready: transport {tr.describe()}")
        if wait > 0:
            time.sleep(wait)
        s0 = time.time() if stamp0 is None else float(stamp0)
        events = dict(plan.events)
        n = len(plan.q)
        stamps = s0 + np.arange(n) * dt
        sent = 0
        t0 = time.perf_counter()
        late = 0
        for k in range(n):
            if k % 100 == 0 and stop.is_set():
                break
            if realtime and wait_until(t0 + k * dt) > dt:
                late += 1
            pub.publish(encode_joint_state(JointState(float(stamps[k]), plan.q[k], plan.qdot[k]), joints))
            sent += 1
            if k in events:
                cpub.publish(serialize(String(data=events[k]), CONTROL_T))
        # rest a little longer so that the recorder sees the last rest (the stop came already)
    finally:
        if own:
            tr.close()
    say(
        f"teach plant done: {sent} joint states, {len(plan.demos)} demos" + (f", {late} late" if late else "")
    )
    return {
        "states": sent,
        "demos": len(plan.demos),
        "stamps": stamps[:sent],
        "q": plan.q[:sent],
        "late": late,
        "ik_residual_max": float(plan.residual.max()),
        "joint_speed_peak_fraction": float(np.max(peak / speeds)),
        "spans": [(float(stamps[a]), float(stamps[b])) for a, b in plan.demos],
    }


# ------------------------------------------------------------------ teaching on this machine


def _plant_process(
    ctx: Any, transport: dict[str, Any], paths: list[HandPath] | None, options: dict[str, Any], result: Any
) -> None:
    try:
        out = teach_plant(ctx, transport, paths, say=lambda _line: None, **options)
        result.put({k: v for k, v in out.items() if k not in ("stamps", "q")} | {"ok": True})
    except Exception as e:  # reported to the parent
        result.put({"ok": False, "error": f"{type(e).__name__}: {e}"})


def teach_sil(
    ctx: Any,
    out: str | os.PathLike[str],
    paths: Sequence[HandPath] | None = None,
    *,
    transport: str = "zenoh",
    domain: int = 0,
    realtime: bool = True,
    overwrite: bool = False,
    say: Callable[[str], None] = print,
    **settings: Any,
) -> dict[str, Any]:
    """Teaching on this machine: the scripted hand (:func:`teach_plant`) in a spawned process
    publishes on ``transport`` (zenoh on loopback, or DDS), :func:`record_demos` here records the
    bag ``out``; returns the recorder's summary plus ``plant`` (the plant's figures). The arm is the
    context's (its config and robot); ``settings``: :class:`Teacher`'s thresholds."""
    import multiprocessing as mp

    from pipeline.sil.campaign import loopback_endpoints

    rec_opts, plant_opts = loopback_endpoints(transport, domain)
    n_paths = len(paths) if paths is not None else len(teaching_paths())
    spawn = mp.get_context("spawn")
    result = spawn.Queue()
    proc = None
    ready = threading.Event()
    stop = threading.Event()
    box: dict[str, Any] = {}

    def watch() -> None:
        ready.wait()
        nonlocal proc
        proc = spawn.Process(
            target=_plant_process,
            args=(
                ctx,
                plant_opts,
                None if paths is None else list(paths),
                {"realtime": realtime, "wait": 1.0},
                result,
            ),
            daemon=True,
        )
        proc.start()
        while True:
            try:
                box.update(result.get(timeout=0.5))
                break
            except queue.Empty:
                if not proc.is_alive():
                    box.update({"ok": False, "error": f"the teach plant exited with code {proc.exitcode}"})
                    break
        proc.join(timeout=10.0)

    def on_ready(line: str) -> None:
        say(line)
        ready.set()

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    from pipeline.sim.context import prepare

    sc = prepare(ctx).scene
    kin = FlangeKinematics(sc.model, sc.joint_names, sc.site_name, ctx.robot_path or "robot")
    try:
        summary = record_demos(
            out,
            rec_opts,
            kinematics=kin,
            demos=n_paths,
            idle=5.0,
            timeout=600.0,
            overwrite=overwrite,
            say=say,
            stop=stop,
            ready=on_ready,
            **settings,
        )
    finally:
        ready.set()
        th.join(timeout=60.0)
        if proc is not None and proc.is_alive():
            proc.terminate()
    if box and not box.get("ok", False):
        raise DataError(f"the teach plant failed: {box.get('error')}")
    summary["plant"] = box
    return summary
