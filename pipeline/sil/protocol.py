"""The topics a software-in-the-loop campaign adds to the node's ROS 2 interface, and their codecs.

A lab's node never needs them; a SIL campaign does, to run many trials against one node process
and to write trial files with everything the in-process host records:

- ``sil/reset`` (``std_msgs/msg/String``, JSON ``{"trial": i, "obstacles": [names], "ball": bool}``): the plant
  starts a new trial; the node builds a fresh controller (filters, reference) for those obstacles
  and forgets its watchdog state, then answers ``sil/ready`` (same JSON) once it is ready;
- ``dodge/telemetry`` (``std_msgs/msg/Float64MultiArray``), one per command, published before
  it: what the controller computed in that tick (:data:`TELEMETRY` fields);
- ``sil/frame_ack`` (``std_msgs/msg/Float64MultiArray``, ``[obstacle index, capture stamp]``): the
  controller fused that tracker frame. A lockstep plant waits for it before its next message, so
  that the node sees frames and joint states in the plant's order (two topics of a transport are
  two streams: zenoh and DDS may deliver them in either order).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from pipeline.errors import DataError
from pipeline.packed import PackedLayout
from pipeline.runtime import messages

__all__ = [
    "STRING",
    "TELEMETRY",
    "TOPIC_FRAME_ACK",
    "TOPIC_READY",
    "TOPIC_RESET",
    "TOPIC_TELEMETRY",
    "decode_reset",
    "decode_telemetry",
    "encode_reset",
    "encode_telemetry",
]

TOPIC_RESET = "sil/reset"
TOPIC_READY = "sil/ready"
TOPIC_TELEMETRY = "dodge/telemetry"
TOPIC_FRAME_ACK = "sil/frame_ack"
STRING = "std_msgs/msg/String"
FLOAT_ARRAY = "std_msgs/msg/Float64MultiArray"

#: one telemetry sample: the tick's stamp [s], the commanded flange velocity ẋ [m/s], Γ of the
#: nearest box, whether the first box had been seen (1/0) and its estimate (position [m],
#: quaternion w x y z) at the control time, whether q̇ was scaled to the speed limits (1/0), and
#: the controller's counts of saturated and relaxed (QP slack) ticks
TELEMETRY = PackedLayout(
    [
        ("stamp", 1),
        ("xdot", 3),
        ("gamma_box", 1),
        ("seen", 1),
        ("est_p", 3),
        ("est_q", 4),
        ("saturated", 1),
        ("saturated_ticks", 1),
        ("relaxed_ticks", 1),
    ]
)


def encode_reset(trial: int, obstacles: tuple[str, ...], ball: bool = False) -> bytes:
    """A ``sil/reset`` (or ``sil/ready``) message: trial ``trial`` tracks ``obstacles``; ``ball``:
    the first is a thrown ball."""
    t = messages.typestore().types
    body = {"trial": trial, "obstacles": list(obstacles), "ball": bool(ball)}
    return messages.serialize(t[STRING](data=json.dumps(body)), STRING)


def decode_reset(data: bytes) -> tuple[int, tuple[str, ...], bool]:
    """``(trial, obstacles, ball)`` of a ``sil/reset`` or ``sil/ready`` message (``ball``: the first
    obstacle is a thrown ball)."""
    msg = messages.deserialize(data, STRING)
    try:
        obj: Any = json.loads(msg.data)
        trial, names = int(obj["trial"]), tuple(str(n) for n in obj["obstacles"])
        ball = bool(obj.get("ball", False))
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise DataError(f"{TOPIC_RESET}: not a reset message ({e})") from None
    return trial, names, ball


def encode_telemetry(values: np.ndarray) -> bytes:
    t = messages.typestore().types
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return messages.serialize(
        t[FLOAT_ARRAY](layout=layout, data=np.ascontiguousarray(values, float)), FLOAT_ARRAY
    )


def decode_telemetry(data: bytes, width: int = TELEMETRY.width) -> np.ndarray:
    """The values of a ``dodge/telemetry`` (or, ``width = 2``, ``sil/frame_ack``) message."""
    msg = messages.deserialize(data, FLOAT_ARRAY)
    v = np.asarray(msg.data, dtype=float)
    if v.shape != (width,):
        raise DataError(f"{TOPIC_TELEMETRY}: {v.shape[0]} values, expected {width}")
    return v
