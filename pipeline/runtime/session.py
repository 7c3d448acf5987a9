"""Sessions recorded: one MCAP file per run of the node or the plant, replayable in Foxglove or
Lichtblick, readable by ``pipeline ingest`` (ROS 2 topics) and by ``pipeline.report.session``.

What goes in (ROS 2 topics as CDR, each channel with its ``ros2msg`` schema, the message
definitions of rosbags' ROS 2 Humble type store; profile ``ros2``):

============================ =============================== ===============================
topic                        type                            from
============================ =============================== ===============================
``joint_states``             ``sensor_msgs/msg/JointState``  :meth:`SessionRecorder.joint_state`
``joint_command``            ``sensor_msgs/msg/JointState``  :meth:`SessionRecorder.joint_command`
                             (position = reference, velocity = feed-forward, ros2_control's
                             topic-based convention; header stamp = the state's)
``obstacles/<name>/pose``    ``geometry_msgs/msg/PoseStamped`` :meth:`SessionRecorder.tracker_frame`
``dodge/status``             ``diagnostic_msgs/msg/DiagnosticArray`` the node's status (:meth:`SessionRecorder.status`: a mapping, as KeyValues)
``flange/pose``              ``geometry_msgs/msg/PoseStamped`` forward kinematics of every joint
                             state (the recorder's own ``MjData``), header stamp = the state's
any other                    any type rosbags knows          :meth:`SessionRecorder.raw` (CDR bytes)
============================ =============================== ===============================

plus, when a :class:`~pipeline.runtime.live.LiveView` logs into :attr:`SessionRecorder.context`,
its channels (``live/*``: Foxglove schemas, protobuf and JSON), so the file replays the 3D view.
A metadata record ``session`` holds the joints, the site, the obstacles' envelopes (JSON) and, at
the end, the counts of messages written and dropped.

Times: a message's log time is the wall-clock time [ns] at which the host handed it over (or the
``log_ns`` it passes); header stamps are the robot clock (``JointState.stamp`` [s]).

Never in the control path: every call from the host copies its arrays into a bounded queue
(oldest dropped when full, counted) and returns; a background thread serialises (rosbags' CDR),
runs the kinematics and writes (foxglove-sdk's MCAP writer, LZ4 chunks of 256 KiB so that no
single write holds the interpreter lock long). The file is written beside its destination under a
temporary name (``.<name>.<random>.tmp.mcap``, the project's atomic-write pattern) and renamed on
:meth:`SessionRecorder.close`.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import foxglove
import mujoco
import numpy as np
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.errors import ConfigError, DataError
from pipeline.runtime.kinematics import FlangeKinematics
from pipeline.runtime.messages import DIAGNOSTIC_ARRAY, encode_status

__all__ = [
    "FLANGE",
    "JOINT_COMMAND",
    "JOINT_STATES",
    "STATUS",
    "SessionRecorder",
    "obstacle_topic",
]

JOINT_STATES = "joint_states"
JOINT_COMMAND = "joint_command"
FLANGE = "flange/pose"
STATUS = "dodge/status"
#: the node's status type (pipeline.runtime.node)
STATUS_T = DIAGNOSTIC_ARRAY

JOINT_STATE_T = "sensor_msgs/msg/JointState"
POSE_T = "geometry_msgs/msg/PoseStamped"
STRING_T = "std_msgs/msg/String"

#: host-side calls held at most before the oldest is dropped
QUEUE = 200_000
#: work done between two yields of the interpreter lock [s]
_SLICE_S = 2e-4


def obstacle_topic(name: str) -> str:
    """Topic of obstacle ``name``'s tracker poses."""
    return f"obstacles/{name}/pose"


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def stamp_parts(stamp: float) -> tuple[int, int]:
    """(sec, nanosec) of a time [s] (nanosec in 0..999_999_999)."""
    ns = round(float(stamp) * 1e9)
    return ns // 1_000_000_000, ns % 1_000_000_000


class SessionRecorder:
    """Record one session to ``path`` (an ``.mcap`` file; replaced atomically on :meth:`close`).

    ``joints``: the joint names, in the order of every joint vector (``JointState.position``);
    ``model`` and ``site``: the arm's compiled MJCF and its flange site, for the ``flange/pose``
    stream (no flange stream without them); ``frame_id``: the base frame's name in the headers;
    ``obstacles``: ``{name: {"half_axes": …, "powers": …, "eta": …}}`` (any JSON) for the
    metadata; ``metadata``: more ``key: value`` strings; ``queue``: calls held at most.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        joints: Sequence[str],
        model: mujoco.MjModel | None = None,
        site: str | None = None,
        frame_id: str = "world",
        obstacles: Mapping[str, Any] | None = None,
        metadata: Mapping[str, str] | None = None,
        queue: int = QUEUE,
    ) -> None:
        if not joints:
            raise ConfigError("session recorder: no joint names given")
        if queue < 1:
            raise ConfigError(f"session recorder: queue must be >= 1, got {queue}")
        self.path = Path(path)
        self.joints = tuple(joints)
        self.frame_id = frame_id
        self._ts = _typestore()
        self._fk: FlangeKinematics | None = None
        if model is not None:
            if site is None:
                raise ConfigError("session recorder: a model needs its flange site for flange/pose")
            self._fk = FlangeKinematics(model, self.joints, site, "session recorder")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp.mcap", dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        self.context = foxglove.Context()
        try:
            self._writer = foxglove.open_mcap(
                self._tmp,
                allow_overwrite=True,
                context=self.context,
                writer_options=MCAPWriteOptions(
                    profile="ros2", compression=MCAPCompression.Lz4, chunk_size=256 * 1024
                ),
            )
        except Exception as e:
            self._tmp.unlink(missing_ok=True)
            raise DataError(f"{self.path}: cannot open for recording ({e})") from None
        self._channels: dict[str, foxglove.Channel] = {}
        self._types: dict[str, str] = {}
        self._meta = {
            "joints": json.dumps(list(self.joints)),
            "site": site or "",
            "frame_id": frame_id,
            "obstacles": json.dumps(dict(obstacles or {})),
            "started_ns": str(time.time_ns()),
            **{str(k): str(v) for k, v in (metadata or {}).items()},
        }
        self._queue: collections.deque[tuple[Any, ...]] = collections.deque(maxlen=queue)
        self.dropped = 0
        self.written: collections.Counter[str] = collections.Counter()
        self.errors: list[str] = []
        self._closed = False
        self._stop = threading.Event()
        for topic, typ in ((JOINT_STATES, JOINT_STATE_T), (JOINT_COMMAND, JOINT_STATE_T), (STATUS, STATUS_T)):
            self._channel(topic, typ)
        if self._fk is not None:
            self._channel(FLANGE, POSE_T)
        self._thread = threading.Thread(target=self._run, name="session-recorder", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ the host's side

    def _put(self, item: tuple[Any, ...]) -> None:
        if self._closed:
            raise DataError(f"{self.path}: the session recorder is closed")
        q = self._queue
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append(item)

    def joint_state(self, state: JointState, log_ns: int | None = None) -> None:
        """Record one measured state (and its flange pose); ``log_ns``: receive time [ns]."""
        ns = time.time_ns() if log_ns is None else int(log_ns)
        self._put(
            ("js", ns, float(state.stamp), np.array(state.position, float), np.array(state.velocity, float))
        )

    def joint_command(self, cmd: JointCommand, log_ns: int | None = None) -> None:
        """Record one command; ``log_ns``: the time it was sent [ns]."""
        ns = time.time_ns() if log_ns is None else int(log_ns)
        self._put(("cmd", ns, float(cmd.stamp), np.array(cmd.position, float), np.array(cmd.velocity, float)))

    def tracker_frame(self, frame: TrackerFrame, log_ns: int | None = None) -> None:
        """Record one tracker sample of an obstacle (``obstacles/<name>/pose``)."""
        ns = time.time_ns() if log_ns is None else int(log_ns)
        self._put(
            (
                "obs",
                ns,
                frame.name,
                float(frame.stamp),
                np.array(frame.position, float),
                np.array(frame.orientation, float),
            )
        )

    def status(self, status: Mapping[str, Any], log_ns: int | None = None) -> None:
        """Record one ``dodge/status`` (any JSON object: mode, ticks, watchdog, dodging, …)."""
        ns = time.time_ns() if log_ns is None else int(log_ns)
        self._put(("status", ns, dict(status)))

    def raw(self, topic: str, msgtype: str, cdr: bytes, log_ns: int | None = None) -> None:
        """Record one message as it came off the wire: CDR ``cdr`` of ROS 2 type ``msgtype``
        (``sensor_msgs/msg/JointState``, …; any type rosbags' Humble store knows) on ``topic``.
        Joint states on ``joint_states`` feed the flange stream as the records do."""
        ns = time.time_ns() if log_ns is None else int(log_ns)
        self._put(("raw", ns, topic, msgtype, bytes(cdr)))

    # ------------------------------------------------------------------ the writer thread

    def _channel(self, topic: str, msgtype: str) -> foxglove.Channel:
        ch = self._channels.get(topic)
        if ch is not None:
            if self._types[topic] != msgtype:
                raise DataError(f"topic {topic} is {self._types[topic]}, got a {msgtype}")
            return ch
        try:
            text, _ = self._ts.generate_msgdef(msgtype, ros_version=2)
        except Exception:
            raise DataError(
                f"unknown ROS 2 message type {msgtype!r} (not in rosbags' Humble store)"
            ) from None
        schema = foxglove.Schema(name=msgtype, encoding="ros2msg", data=text.encode())
        ch = foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=self.context)
        self._channels[topic] = ch
        self._types[topic] = msgtype
        return ch

    def _write(self, topic: str, msgtype: str, msg: Any, ns: int) -> None:
        self._channel(topic, msgtype).log(bytes(self._ts.serialize_cdr(msg, msgtype)), log_time=ns)
        self.written[topic] += 1

    def _header(self, stamp: float) -> Any:
        T = self._ts.types
        sec, nsec = stamp_parts(stamp)
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=self.frame_id
        )

    def _joint_msg(self, stamp: float, pos: np.ndarray, vel: np.ndarray) -> Any:
        if pos.shape != (len(self.joints),) or vel.shape != (len(self.joints),):
            raise DataError(f"joint vectors of shape {pos.shape}/{vel.shape} for {len(self.joints)} joints")
        return self._ts.types[JOINT_STATE_T](
            header=self._header(stamp),
            name=list(self.joints),
            position=pos,
            velocity=vel,
            effort=np.zeros(0),
        )

    def _pose_msg(self, stamp: float, p: np.ndarray, q_wxyz: np.ndarray) -> Any:
        T = self._ts.types
        return T[POSE_T](
            header=self._header(stamp),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=T["geometry_msgs/msg/Quaternion"](
                    x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])
                ),
            ),
        )

    def flange_pose(self, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: the flange site's position (3,) [m] and quaternion ``w x y z`` at the
        joint positions ``position`` [rad] (the writer thread's; not thread-safe)."""
        if self._fk is None:
            raise ConfigError("session recorder: no model and site given, no flange pose")
        return self._fk.pose(position)

    def _flange(self, ns: int, stamp: float, pos: np.ndarray) -> None:
        if self._fk is not None:
            p, q = self.flange_pose(pos)
            self._write(FLANGE, POSE_T, self._pose_msg(stamp, p, q), ns)

    def _handle(self, item: tuple[Any, ...]) -> None:
        kind, ns = item[0], item[1]
        if kind == "js":
            _, _, stamp, pos, vel = item
            self._write(JOINT_STATES, JOINT_STATE_T, self._joint_msg(stamp, pos, vel), ns)
            self._flange(ns, stamp, pos)
        elif kind == "cmd":
            _, _, stamp, pos, vel = item
            self._write(JOINT_COMMAND, JOINT_STATE_T, self._joint_msg(stamp, pos, vel), ns)
        elif kind == "obs":
            _, _, name, stamp, p, q = item
            self._write(obstacle_topic(name), POSE_T, self._pose_msg(stamp, p, q), ns)
        elif kind == "status":  # the node's own type: one DiagnosticStatus, its values as KeyValues
            values = {
                k: json.dumps(v, default=_json_value) if isinstance(v, dict | list) else v
                for k, v in item[2].items()
            }
            self._channel(STATUS, STATUS_T).log(encode_status(values), log_time=ns)
            self.written[STATUS] += 1
        elif kind == "raw":
            _, _, topic, msgtype, cdr = item
            self._channel(topic, msgtype).log(cdr, log_time=ns)
            self.written[topic] += 1
            if topic == JOINT_STATES and msgtype == JOINT_STATE_T and self._fk is not None:
                msg = self._ts.deserialize_cdr(cdr, msgtype)
                stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                pos = np.asarray(msg.position, dtype=float)
                if list(msg.name) != list(self.joints):
                    order = {n: i for i, n in enumerate(msg.name)}
                    pos = pos[[order[n] for n in self.joints]]
                self._flange(ns, stamp, pos)

    def _run(self) -> None:
        last_yield = time.perf_counter()
        while True:
            try:
                item = self._queue.popleft()
            except IndexError:
                if self._stop.is_set():
                    return
                time.sleep(0.002)
                continue
            try:
                self._handle(item)
            except Exception as e:  # a bad record must not end the recording
                if len(self.errors) < 20:
                    self.errors.append(f"{item[0]}: {type(e).__name__}: {e}")
            now = time.perf_counter()
            if now - last_yield > _SLICE_S:
                time.sleep(0)
                last_yield = time.perf_counter()

    # ------------------------------------------------------------------ life cycle

    def close(self) -> Path:
        """Write what is queued, finish the file and rename it onto :attr:`path` (idempotent)."""
        if self._closed:
            return self.path
        self._closed = True
        self._stop.set()
        self._thread.join()
        try:
            self._meta.update(
                stopped_ns=str(time.time_ns()),
                dropped=str(self.dropped),
                written=json.dumps(dict(self.written)),
                errors=json.dumps(self.errors),
            )
            self._writer.write_metadata("session", self._meta)
            self._writer.close()
            for ch in self._channels.values():
                with contextlib.suppress(Exception):
                    ch.close()
            os.chmod(self._tmp, 0o666 & ~_UMASK)
            os.replace(self._tmp, self.path)
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise
        return self.path

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def pending(self) -> int:
        """Calls queued and not yet written."""
        return len(self._queue)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


#: the process's umask, read once at import (reading it sets it, which is not thread-safe later)
_UMASK = _umask()


def _json_value(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON")
