"""The node's ROS 2 messages: the controller's records <-> CDR bytes with rosbags' stock definitions.

Every payload here is a complete ROS 2 CDR message as ``rmw`` implementations put it on the wire:
the 4-byte encapsulation header (``00 01 00 00``: CDR little endian, or ``00 00 ..`` big endian on
input) followed by the XCDR1 body, serialized and parsed by rosbags' generated code for the stock
ROS 2 Jazzy definitions (``rosbags.typesys.get_typestore(Stores.ROS2_JAZZY)``; the three types used
here have the same definition, hence the same RIHS01 hash, in Humble, Jazzy and Kilted).

=====================================  ======================================  ==========================
message                                record (``pipeline.controller.api``)    notes
=====================================  ======================================  ==========================
``sensor_msgs/msg/JointState`` in      :class:`JointState`                     names checked, reordered
``sensor_msgs/msg/JointState`` out     :class:`JointCommand`                   position = reference [rad],
                                                                               velocity = feed-forward
``geometry_msgs/msg/PoseStamped``      :class:`TrackerFrame`                   quaternion x y z w (ROS)
                                                                               <-> w x y z (ours)
``geometry_msgs/msg/PoseStamped``      target position (3,) [m]                orientation ignored
``diagnostic_msgs/msg/DiagnosticArray`` status mapping                         one DiagnosticStatus
=====================================  ======================================  ==========================

Times: ``builtin_interfaces/msg/Time`` (``sec`` int32, ``nanosec`` uint32 < 1e9) <-> seconds as a
float on the robot's clock (rounded to the nanosecond; a float64 holds an epoch time of ~1.7e9 s to
about 0.24 µs). Units: metres, radians, seconds, in the arm's base frame.

Every malformed input raises :class:`MessageError` (a :class:`~pipeline.errors.DataError`) whose
:attr:`~MessageError.reason` is one of :data:`REASONS`, so that the node can count and drop it.
"""

from __future__ import annotations

import functools
import math
import re
import struct
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.errors import DataError

__all__ = [
    "DIAGNOSTIC_ARRAY",
    "JOINT_STATE",
    "LEVELS",
    "POSE_STAMPED",
    "REASONS",
    "MessageError",
    "dds_type_name",
    "decode_command",
    "decode_joint_state",
    "decode_status",
    "decode_target",
    "decode_tracker_frame",
    "deserialize",
    "encode_command",
    "encode_joint_state",
    "encode_status",
    "encode_target",
    "encode_tracker_frame",
    "serialize",
    "stamp_to_time",
    "time_to_stamp",
    "type_hash",
    "typestore",
]

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

#: Why a message was refused (the node counts drops per reason).
REASONS: tuple[str, ...] = (
    "truncated",  # a field runs past the end of the payload (a cut message, or a garbage length)
    "malformed",  # bad encapsulation header, invalid string, trailing bytes, undecodable
    "wrong_type",  # sent as another message type (transport-level type name or hash differs)
    "wrong_names",  # joint names differ from the configured ones (or are repeated)
    "wrong_length",  # a joint vector with another length than the names
    "nonfinite",  # NaN or inf in a position, velocity, orientation or target
    "bad_quaternion",  # zero (or numerically zero) quaternion
    "bad_stamp",  # nanosec >= 1e9
    "wrong_frame",  # header.frame_id is not the expected frame
    "out_of_order",  # stamp not newer than the last accepted one on that topic (node)
    "stamp_jump",  # a joint state stamped far ahead of the last one (node; accepted once confirmed)
    "future_stamp",  # a tracker frame stamped ahead of the newest joint state (node: another clock?)
)

#: ``diagnostic_msgs/msg/DiagnosticStatus`` levels by name.
LEVELS: Mapping[str, int] = {"OK": 0, "WARN": 1, "ERROR": 2, "STALE": 3}

_NS = 1_000_000_000
_HEADERS = (b"\x00\x00", b"\x00\x01")  # CDR_BE, CDR_LE (the options bytes that follow are ignored)


class MessageError(DataError):
    """A message that cannot be used: :attr:`reason` (one of :data:`REASONS`) and a message."""

    def __init__(self, reason: str, message: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown message error reason {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason = reason


@functools.cache
def typestore() -> Any:
    """rosbags' stock ROS 2 Jazzy type store (cached; the serializer and the definitions)."""
    return get_typestore(Stores.ROS2_JAZZY)


@functools.cache
def type_hash(typename: str) -> str:
    """The RIHS01 type hash of ``typename`` (``RIHS01_<64 hex>``, REP-2011) from rosbags' definitions."""
    try:
        return str(typestore().hash_rihs01(typename))
    except KeyError:
        raise DataError(f"unknown ROS 2 message type {typename!r}") from None


def dds_type_name(typename: str) -> str:
    """The DDS / rmw_zenoh type name: ``sensor_msgs/msg/JointState`` -> ``sensor_msgs::msg::dds_::JointState_``."""
    parts = typename.split("/")
    if len(parts) != 3 or not all(parts):
        raise DataError(f"message type {typename!r} is not of the form pkg/msg/Name")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


# ---------------------------------------------------------------------------------------- CDR


def serialize(message: object, typename: str) -> bytes:
    """CDR bytes (little endian, with the encapsulation header) of a rosbags message object."""
    return bytes(typestore().serialize_cdr(message, typename, little_endian=True))


def deserialize(data: bytes | bytearray | memoryview, typename: str) -> Any:
    """Parse CDR ``data`` (with the encapsulation header) as ``typename`` with rosbags' generated code.

    Stricter than ``typestore.deserialize_cdr``: a payload that ends inside a field is
    ``truncated`` (rosbags silently shortens a string cut at the end), more than 3 bytes of
    padding after the message is ``malformed``.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError("malformed", f"{typename}: payload is a {type(data).__name__}, not bytes")
    view = memoryview(data)
    if len(view) < 4:
        raise MessageError("truncated", f"{typename}: {len(view)} bytes, shorter than the CDR header")
    head = bytes(view[:2])
    if head not in _HEADERS:
        raise MessageError("malformed", f"{typename}: unsupported CDR encapsulation {bytes(view[:4]).hex()}")
    ts = typestore()
    msgdef = ts.get_msgdef(typename)
    func = msgdef.deserialize_cdr_le if head == b"\x00\x01" else msgdef.deserialize_cdr_be
    body = view[4:]
    try:
        message, pos = func(body, 0, msgdef.cls, ts)
    except (struct.error, IndexError) as e:
        raise MessageError("truncated", f"{typename}: payload ends inside a field ({e})") from None
    except SerdeError as e:  # rosbags' own length checks
        raise MessageError(_serde_reason(str(e), len(body)), f"{typename}: {e}") from None
    except UnicodeDecodeError:
        raise MessageError("malformed", f"{typename}: a string is not valid UTF-8") from None
    except ValueError as e:
        reason = (
            "truncated"
            if ("smaller than requested" in str(e) or "no greater than buffer" in str(e))
            else "malformed"
        )
        raise MessageError(reason, f"{typename}: {e}") from None
    except (TypeError, OverflowError, MemoryError) as e:  # garbage lengths in nested structures
        raise MessageError("malformed", f"{typename}: {e}") from None
    if pos > len(body):
        raise MessageError(
            "truncated", f"{typename}: payload ends inside a field ({len(body)} < {pos} bytes)"
        )
    if len(body) - pos > 3:
        raise MessageError("malformed", f"{typename}: {len(body) - pos} trailing bytes after the message")
    return message


_STRING_LENGTH = re.compile(r"Invalid string length (-?\d+) at offset (-?\d+)")


def _serde_reason(text: str, size: int) -> str:
    """``truncated`` when rosbags refused a length that runs past the end of the payload."""
    if text.startswith("Invalid sequence length"):
        return "truncated"
    m = _STRING_LENGTH.match(text)
    if m and int(m.group(1)) >= 1 and int(m.group(2)) + 4 + int(m.group(1)) > size:
        return "truncated"
    return "malformed"


# -------------------------------------------------------------------------------------- times


def time_to_stamp(sec: int, nanosec: int) -> float:
    """``builtin_interfaces/Time`` -> seconds [s]; ``bad_stamp`` if ``nanosec`` is not in [0, 1e9)."""
    if not 0 <= nanosec < _NS:
        raise MessageError("bad_stamp", f"nanosec {nanosec} not in [0, 1e9)")
    return sec + nanosec * 1e-9


def stamp_to_time(stamp: float) -> tuple[int, int]:
    """Seconds [s] -> ``(sec, nanosec)`` rounded to the nanosecond (``sec`` floors: -0.5 s -> (-1, 5e8))."""
    if not math.isfinite(stamp):
        raise MessageError("nonfinite", f"stamp {stamp} is not finite")
    total = round(stamp * _NS)
    sec, nanosec = divmod(total, _NS)
    if not -(2**31) <= sec < 2**31:
        raise MessageError("bad_stamp", f"stamp {stamp} s does not fit an int32 second count")
    return int(sec), int(nanosec)


def _header(stamp: float, frame_id: str) -> Any:
    t = typestore().types
    sec, nanosec = stamp_to_time(stamp)
    return t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def _stamp_of(header: Any) -> float:
    return time_to_stamp(int(header.stamp.sec), int(header.stamp.nanosec))


# ------------------------------------------------------------------------------ joint states


def _joint_msg(
    stamp: float, names: Sequence[str], position: np.ndarray, velocity: np.ndarray, frame_id: str
) -> bytes:
    layout = _joint_layout(tuple(names), frame_id)
    sec, nanosec = stamp_to_time(stamp)
    out = bytearray(layout.template)
    struct.pack_into("<iI", out, 4, sec, nanosec)
    n = len(names)
    out[layout.position : layout.position + 8 * n] = np.ascontiguousarray(position, dtype="<f8").tobytes()
    out[layout.velocity : layout.velocity + 8 * n] = np.ascontiguousarray(velocity, dtype="<f8").tobytes()
    return bytes(out)


def _joint_msg_rosbags(
    stamp: float, names: Sequence[str], position: np.ndarray, velocity: np.ndarray, frame_id: str
) -> bytes:
    """The same message built and serialized by rosbags (the layouts' reference; the tests')."""
    t = typestore().types
    msg = t[JOINT_STATE](
        header=_header(stamp, frame_id),
        name=list(names),
        position=np.ascontiguousarray(position, dtype=np.float64),
        velocity=np.ascontiguousarray(velocity, dtype=np.float64),
        effort=np.zeros(0, dtype=np.float64),
    )
    return serialize(msg, JOINT_STATE)


class _JointLayout:
    """Where a ``JointState`` of fixed names and frame (effort empty) keeps its numbers: the
    bytes rosbags serializes for it with zero stamp and values (``template``), the byte offsets of
    the position and velocity arrays; every other byte (header, frame, names, the sequence
    lengths and their padding) is the same in every such message. Found from rosbags' own output
    (sentinel values located in it), so the layout is rosbags', not a second CDR writer."""

    def __init__(self, names: tuple[str, ...], frame_id: str) -> None:
        n = len(names)
        pos = np.arange(1, n + 1, dtype=np.float64) * np.pi * 1e-3 + 1e3
        vel = -pos
        probe = _joint_msg_rosbags(0.0, names, pos, vel, frame_id)
        self.position = probe.find(pos.astype("<f8").tobytes())
        self.velocity = probe.find(vel.astype("<f8").tobytes())
        if self.position < 12 or self.velocity < self.position + 8 * n:
            raise AssertionError("JointState layout: the arrays were not found where CDR puts them")
        self.n = n
        self.template = _joint_msg_rosbags(0.0, names, np.zeros(n), np.zeros(n), frame_id)
        self.size = len(self.template)
        t = self.template
        # the fixed parts a message must repeat byte for byte to be read at these offsets
        self.fixed = (
            (0, 4, t[:4]),
            (12, self.position, t[12 : self.position]),
            (self.position + 8 * n, self.velocity, t[self.position + 8 * n : self.velocity]),
            (self.velocity + 8 * n, self.size, t[self.velocity + 8 * n :]),
        )

    def read(self, data: bytes | bytearray | memoryview) -> tuple[int, int, np.ndarray, np.ndarray] | None:
        """(sec, nanosec, position, velocity) of ``data`` when it has exactly this layout, else None."""
        if len(data) != self.size:
            return None
        view = memoryview(data)
        for a, b, want in self.fixed:
            if view[a:b] != want:
                return None
        sec, nanosec = struct.unpack_from("<iI", view, 4)
        n = self.n
        pos = np.frombuffer(view, dtype="<f8", count=n, offset=self.position).astype(np.float64)
        vel = np.frombuffer(view, dtype="<f8", count=n, offset=self.velocity).astype(np.float64)
        return sec, nanosec, pos, vel


@functools.lru_cache(maxsize=64)
def _joint_layout(names: tuple[str, ...], frame_id: str) -> _JointLayout:
    return _JointLayout(names, frame_id)


def encode_joint_state(state: JointState, names: Sequence[str], frame_id: str = "") -> bytes:
    """``sensor_msgs/msg/JointState`` of a measured state (what a robot driver publishes)."""
    _check_vectors(names, state.position, state.velocity, "joint state")
    return _joint_msg(state.stamp, names, state.position, state.velocity, frame_id)


def encode_command(command: JointCommand, names: Sequence[str], frame_id: str = "") -> bytes:
    """``sensor_msgs/msg/JointState`` of a command: ``position`` = reference [rad], ``velocity`` =
    feed-forward [rad/s], ``effort`` empty, stamped with the state it answers."""
    _check_vectors(names, command.position, command.velocity, "joint command")
    return _joint_msg(command.stamp, names, command.position, command.velocity, frame_id)


def _check_vectors(names: Sequence[str], position: np.ndarray, velocity: np.ndarray, what: str) -> None:
    n = len(names)
    if np.shape(position) != (n,) or np.shape(velocity) != (n,):
        raise MessageError(
            "wrong_length",
            f"{what}: position {np.shape(position)} / velocity {np.shape(velocity)} for {n} joints",
        )
    if not (np.isfinite(position).all() and np.isfinite(velocity).all()):
        raise MessageError("nonfinite", f"{what}: NaN or inf in position or velocity")


def _decode_joints(data: bytes | memoryview, names: Sequence[str]) -> tuple[float, np.ndarray, np.ndarray]:
    # the common case first: the layout this node (and a driver like it) writes for these names,
    # frame "" and no effort, read at its fixed offsets; anything else goes through rosbags
    fast = (
        _joint_layout(tuple(names), "").read(data)
        if isinstance(data, bytes | bytearray | memoryview)
        else None
    )
    if fast is not None:
        sec, nanosec, pos, vel = fast
        stamp = time_to_stamp(sec, nanosec)
    else:
        stamp, pos, vel = _stock_joints(data, names)
    if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
        raise MessageError("nonfinite", "NaN or inf in the joint position or velocity")
    return stamp, pos, vel


def _stock_joints(data: bytes | memoryview, names: Sequence[str]) -> tuple[float, np.ndarray, np.ndarray]:
    """Stamp, position and velocity (new arrays, in the order of ``names``) of any ``JointState``
    through rosbags' parser: names checked and reordered, both vectors of their length."""
    msg = deserialize(data, JOINT_STATE)
    stamp = _stamp_of(msg.header)
    got = list(msg.name)
    n = len(names)
    if len(got) != n or set(got) != set(names) or len(set(got)) != n:
        raise MessageError("wrong_names", f"joint names {got} are not the expected {list(names)}")
    pos = np.asarray(msg.position, dtype=np.float64)
    vel = np.asarray(msg.velocity, dtype=np.float64)
    if pos.shape != (n,) or vel.shape != (n,):
        raise MessageError(
            "wrong_length",
            f"{n} names but {pos.shape[0]} positions and {vel.shape[0]} velocities (both needed)",
        )
    if got != list(names):  # the driver's order: reorder by name
        index = {name: i for i, name in enumerate(got)}
        order = np.array([index[name] for name in names])
        return stamp, pos[order], vel[order]
    return stamp, pos.copy(), vel.copy()


def decode_joint_state(data: bytes | memoryview, names: Sequence[str]) -> JointState:
    """``sensor_msgs/msg/JointState`` -> :class:`JointState` in the order of ``names``.

    Refused (:class:`MessageError`): bytes that do not parse, names other than ``names`` (any
    order is accepted and reordered), positions or velocities missing or of another length, NaN/inf.
    """
    stamp, pos, vel = _decode_joints(data, names)
    return JointState(stamp=stamp, position=pos, velocity=vel)


def decode_command(data: bytes | memoryview, names: Sequence[str]) -> JointCommand:
    """A ``joint_command`` ``sensor_msgs/msg/JointState`` -> :class:`JointCommand` (same checks)."""
    stamp, pos, vel = _decode_joints(data, names)
    return JointCommand(stamp=stamp, position=pos, velocity=vel)


# ------------------------------------------------------------------------------------- poses


def _pose_msg(stamp: float, frame_id: str, position: np.ndarray, wxyz: np.ndarray) -> bytes:
    t = typestore().types
    p = np.asarray(position, dtype=np.float64)
    q = np.asarray(wxyz, dtype=np.float64)
    if p.shape != (3,) or q.shape != (4,):
        raise MessageError(
            "wrong_length", f"pose: position {p.shape} / orientation {q.shape}, expected (3,) / (4,)"
        )
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise MessageError("nonfinite", "pose: NaN or inf in position or orientation")
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=t["geometry_msgs/msg/Quaternion"](
            x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])
        ),
    )
    return serialize(t[POSE_STAMPED](header=_header(stamp, frame_id), pose=pose), POSE_STAMPED)


def encode_tracker_frame(frame: TrackerFrame, frame_id: str = "") -> bytes:
    """``geometry_msgs/msg/PoseStamped`` of a tracker sample: ``header.stamp`` = capture time,
    ``header.frame_id`` = the base frame, orientation written x y z w (ROS order)."""
    return _pose_msg(frame.stamp, frame_id, frame.position, frame.orientation)


def _check_frame(frame_id: str, expected: str | None, what: str) -> None:
    if expected is not None and frame_id != expected:
        raise MessageError("wrong_frame", f"{what}: frame_id {frame_id!r}, expected {expected!r}")


def decode_tracker_frame(data: bytes | memoryview, name: str, frame_id: str | None = None) -> TrackerFrame:
    """``geometry_msgs/msg/PoseStamped`` -> :class:`TrackerFrame` of obstacle ``name``.

    The quaternion comes in x y z w and goes out w x y z, normalised; NaN/inf anywhere is
    ``nonfinite``, a quaternion of norm below 1e-6 ``bad_quaternion``; with ``frame_id`` given, any
    other ``header.frame_id`` is ``wrong_frame``.
    """
    msg = deserialize(data, POSE_STAMPED)
    stamp = _stamp_of(msg.header)
    _check_frame(str(msg.header.frame_id), frame_id, f"obstacle {name!r}")
    p, o = msg.pose.position, msg.pose.orientation
    position = np.array([p.x, p.y, p.z], dtype=np.float64)
    q = np.array([o.w, o.x, o.y, o.z], dtype=np.float64)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(q))):
        raise MessageError("nonfinite", f"obstacle {name!r}: NaN or inf in the pose")
    norm = float(np.linalg.norm(q))
    if not norm > 1e-6:
        raise MessageError("bad_quaternion", f"obstacle {name!r}: quaternion of norm {norm:g}")
    return TrackerFrame(name=name, stamp=stamp, position=position, orientation=q / norm)


def encode_target(position: np.ndarray, stamp: float = 0.0, frame_id: str = "") -> bytes:
    """``geometry_msgs/msg/PoseStamped`` of a target position (3,) [m] (identity orientation)."""
    return _pose_msg(stamp, frame_id, position, np.array([1.0, 0.0, 0.0, 0.0]))


def decode_target(data: bytes | memoryview, frame_id: str | None = None) -> tuple[float, np.ndarray]:
    """``geometry_msgs/msg/PoseStamped`` on ``target`` -> ``(stamp [s], position (3,) [m])``; the
    orientation is not used (the attractor is a point)."""
    msg = deserialize(data, POSE_STAMPED)
    stamp = _stamp_of(msg.header)
    _check_frame(str(msg.header.frame_id), frame_id, "target")
    p = msg.pose.position
    position = np.array([p.x, p.y, p.z], dtype=np.float64)
    if not np.all(np.isfinite(position)):
        raise MessageError("nonfinite", "target: NaN or inf in the position")
    return stamp, position


# ------------------------------------------------------------------------------------ status


def _text(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def encode_status(
    values: Mapping[str, object],
    *,
    level: str = "OK",
    name: str = "dodge",
    message: str = "",
    hardware_id: str = "",
    stamp: float = 0.0,
) -> bytes:
    """``diagnostic_msgs/msg/DiagnosticArray`` with one ``DiagnosticStatus`` (``level`` one of
    :data:`LEVELS`) whose KeyValue pairs are ``values`` (floats written with 6 significant digits)."""
    if level not in LEVELS:
        raise DataError(f"status level {level!r} is not one of {', '.join(LEVELS)}")
    t = typestore().types
    kv = [t["diagnostic_msgs/msg/KeyValue"](key=str(k), value=_text(v)) for k, v in values.items()]
    status = t["diagnostic_msgs/msg/DiagnosticStatus"](
        level=LEVELS[level], name=name, message=message, hardware_id=hardware_id, values=kv
    )
    msg = t[DIAGNOSTIC_ARRAY](header=_header(stamp, ""), status=[status])
    return serialize(msg, DIAGNOSTIC_ARRAY)


def decode_status(data: bytes | memoryview) -> dict[str, Any]:
    """``diagnostic_msgs/msg/DiagnosticArray`` -> ``{"stamp", "level", "name", "message",
    "hardware_id", "values": {key: text}}`` of its first status (``malformed`` if it has none)."""
    msg = deserialize(data, DIAGNOSTIC_ARRAY)
    if not msg.status:
        raise MessageError("malformed", "DiagnosticArray without a status")
    s = msg.status[0]
    levels = {v: k for k, v in LEVELS.items()}
    return {
        "stamp": _stamp_of(msg.header),
        "level": levels.get(int(s.level), str(int(s.level))),
        "name": s.name,
        "message": s.message,
        "hardware_id": s.hardware_id,
        "values": {kv.key: kv.value for kv in s.values},
    }
