"""Zenoh transport speaking rmw_zenoh's wire conventions (eclipse-zenoh >= 1.0, peer to peer).

What goes on the wire, as rmw_zenoh_cpp writes it (checked against its ``docs/design.md``,
``liveliness_utils.cpp`` and ``attachment_helpers.cpp`` of the Jazzy/Rolling releases built on
zenoh 1.x, i.e. rmw_zenoh >= 0.2):

- **data key expression** ``<domain_id>/<fully qualified topic without the leading slash>/<dds
  type name>/<RIHS01 hash>``, e.g. ``0/ns/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13e…``
  (the hash from rosbags' ``hash_rihs01``, see :func:`pipeline.runtime.messages.type_hash`);
- **payload**: the CDR message with its 4-byte encapsulation header;
- **attachment** (33 bytes), zenoh's ext serializer of ``(int64 sequence_number, int64
  source_timestamp, std::array<uint8_t, 16> source_gid)``: 8 bytes little-endian sequence number
  (from 1), 8 bytes little-endian source timestamp [ns since the Unix epoch], one byte ``0x10``
  (the array's VLE length 16) and the 16 GID bytes. Decoding also accepts the older keyed layout of
  rmw_zenoh 0.2.0 (``"sequence_number"``, int64, ``"source_timestamp"``, int64, ``"source_gid"``,
  bytes, each string and byte sequence VLE-length-prefixed) and messages without any attachment;
- **liveliness tokens** (declared for the node and each publisher/subscription, so that ``ros2
  node list`` / ``ros2 topic list`` over rmw_zenoh show them):
  ``@ros2_lv/<domain>/<session zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/<node>``
  followed for endpoints by ``/<topic>/<dds type>/<hash>/<qos>``; names mangled with ``/`` -> ``%``
  (the empty namespace is ``%``), QoS written as rmw_zenoh does relative to its defaults (reliable,
  volatile, keep last 42): ``::,10:,:,:,,`` for reliable, volatile, keep last 10.

One difference from rmw_zenoh: its GID is the XXH3-128 hash of the entity's liveliness key; this
module uses the first 16 bytes of its BLAKE2b digest (no xxhash dependency). A GID only identifies
the publisher; no subscriber checks how it was made.

Sessions are zenoh peers with multicast scouting off: they talk over the ``listen`` /
``connect`` endpoints given (``tcp/127.0.0.1:<port>``), or a router (rmw_zenoh's ``rmw_zenohd``
listens on ``tcp/localhost:7447``). Publishers use reliable delivery and drop rather than block
under congestion, as rmw_zenoh does for keep-last publishers (a 1 kHz command stream must not
stall the loop). They keep zenoh's batching: with ``express`` (one batch per message) a burst of
1000 joint states on a loaded machine lost 7 % of the commands in the TX queue, without it none,
and a single message in flight is flushed at once either way (same round trip).
"""

from __future__ import annotations

import hashlib
import json
import logging
import struct
import threading
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from pipeline.errors import ConfigError
from pipeline.runtime import messages
from pipeline.runtime.transport import Callback, Publisher, Received, Subscription, Transport, safe_call

__all__ = [
    "ZenohTransport",
    "data_keyexpr",
    "decode_attachment",
    "encode_attachment",
    "liveliness_keyexpr",
    "qos_keyexpr",
    "ros_type_of",
]

log = logging.getLogger(__name__)

_ATTACHMENT = struct.Struct("<qqB16s")
_DEFAULT_DEPTH = 42  # rmw_zenoh's default history depth (its QoS defaults are left out of tokens)


def mangle(name: str) -> str:
    """rmw_zenoh's name mangling for liveliness tokens: every ``/`` -> ``%``."""
    return name.replace("/", "%")


def data_keyexpr(domain: int, topic: str, msgtype: str) -> str:
    """The data key of fully qualified ``topic`` (``/ns/joint_states``) and ROS type ``msgtype``."""
    return f"{domain}/{topic.strip('/')}/{messages.dds_type_name(msgtype)}/{messages.type_hash(msgtype)}"


def ros_type_of(dds_name: str) -> str | None:
    """``sensor_msgs::msg::dds_::JointState_`` -> ``sensor_msgs/msg/JointState`` (None if not of that form)."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or len(parts[3]) < 2:
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def qos_keyexpr(depth: int = 10, *, reliable: bool = True, transient_local: bool = False) -> str:
    """rmw_zenoh's QoS part of a liveliness token (each entry left empty where it equals its default)."""
    rel = "" if reliable else "2"  # RMW_QOS_POLICY_RELIABILITY_BEST_EFFORT = 2
    dur = "1" if transient_local else ""  # TRANSIENT_LOCAL = 1, default VOLATILE = 2
    dep = "" if depth == _DEFAULT_DEPTH else str(depth)
    return f"{rel}:{dur}:,{dep}:,:,:,,"


def liveliness_keyexpr(
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: str,
    namespace: str,
    node_name: str,
    topic: tuple[str, str, int] | None = None,
) -> str:
    """An rmw_zenoh liveliness token: ``kind`` ``NN`` (node), ``MP`` (publisher), ``MS``
    (subscription); ``topic`` = (fully qualified name, ROS type, depth) for endpoints."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    key = f"@ros2_lv/{domain}/{zid}/{node_id}/{entity_id}/{kind}/%/{mangle(ns)}/{mangle(node_name)}"
    if topic is not None:
        name, msgtype, depth = topic
        key += f"/{mangle(name)}/{messages.dds_type_name(msgtype)}/{messages.type_hash(msgtype)}/{qos_keyexpr(depth)}"
    return key


def encode_attachment(sequence: int, timestamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's 33-byte attachment: int64 sequence, int64 source timestamp [ns], VLE 16 + GID."""
    if len(gid) != 16:
        raise ValueError(f"a GID has 16 bytes, got {len(gid)}")
    return _ATTACHMENT.pack(sequence, timestamp_ns, 16, gid)


def _vle(data: bytes, pos: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if pos >= len(data) or shift > 63:
            raise ValueError("VLE length runs past the attachment")
        b = data[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, pos


def _chunk(data: bytes, pos: int) -> tuple[bytes, int]:
    n, pos = _vle(data, pos)
    if pos + n > len(data):
        raise ValueError("byte sequence runs past the attachment")
    return data[pos : pos + n], pos + n


def decode_attachment(data: bytes) -> tuple[int, int, bytes]:
    """``(sequence, source timestamp [ns], gid)`` of an rmw_zenoh attachment (either layout);
    ``ValueError`` for anything else."""
    if len(data) == _ATTACHMENT.size and data[16] == 16:
        seq, stamp, _, gid = _ATTACHMENT.unpack(data)
        return int(seq), int(stamp), bytes(gid)
    values: dict[bytes, bytes] = {}
    pos = 0
    for key, size in ((b"sequence_number", 8), (b"source_timestamp", 8), (b"source_gid", None)):
        name, pos = _chunk(data, pos)
        if name != key:
            raise ValueError(f"attachment field {name!r}, expected {key!r}")
        if size is None:
            values[key], pos = _chunk(data, pos)
        else:
            if pos + size > len(data):
                raise ValueError("attachment ends inside an int64")
            values[key], pos = data[pos : pos + size], pos + size
    if pos != len(data):
        raise ValueError(f"{len(data) - pos} trailing attachment bytes")
    seq = struct.unpack("<q", values[b"sequence_number"])[0]
    stamp = struct.unpack("<q", values[b"source_timestamp"])[0]
    return int(seq), int(stamp), values[b"source_gid"]


def _gid(token: str) -> bytes:
    return hashlib.blake2b(token.encode(), digest_size=16).digest()


class _ZenohPublisher(Publisher):
    def __init__(self, transport: ZenohTransport, topic: str, msgtype: str, depth: int) -> None:
        self.topic, self.msgtype = topic, msgtype
        self.key = data_keyexpr(transport.domain, topic, msgtype)
        self.token_key = transport._token("MP", (topic, msgtype, depth))
        self.gid = _gid(self.token_key)
        self._pub = transport.session.declare_publisher(
            self.key,
            congestion_control=zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE,
            express=False,
        )
        self._lock = threading.Lock()
        self.sequence = 0

    def publish(self, payload: bytes | bytearray | memoryview | object) -> None:
        data = self._bytes(payload)
        with self._lock:
            self.sequence += 1
            attachment = encode_attachment(self.sequence, time.time_ns(), self.gid)
            self._pub.put(data, attachment=attachment)

    def close(self) -> None:
        self._pub.undeclare()


class _ZenohSubscription(Subscription):
    def __init__(
        self, transport: ZenohTransport, topic: str, msgtype: str, callback: Callback, depth: int
    ) -> None:
        self.topic, self.msgtype = topic, msgtype
        self.token_key = transport._token("MS", (topic, msgtype, depth))
        self._callback = callback
        self._closed = False
        prefix = f"{transport.domain}/{topic.strip('/')}"
        # Any type on this topic (two more chunks: type, hash), so that wrong types are seen and counted.
        self._sub = transport.session.declare_subscriber(f"{prefix}/*/*", self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        arrival = time.monotonic()
        if self._closed:
            return
        key = str(sample.key_expr)
        chunks = key.rsplit("/", 2)
        msgtype = ros_type_of(chunks[1]) if len(chunks) == 3 else None
        type_hash = chunks[2] if len(chunks) == 3 else None
        seq = stamp = None
        att = sample.attachment
        if att is not None:
            try:
                seq, stamp, _ = decode_attachment(att.to_bytes())
            except ValueError as e:
                log.debug("%s: unreadable attachment (%s); message kept", key, e)
        rx = Received(sample.payload.to_bytes(), arrival, msgtype or chunks[-2], type_hash, stamp, seq)
        safe_call(self._callback, rx, self.topic)

    def close(self) -> None:
        self._closed = True
        self._sub.undeclare()


class ZenohTransport(Transport):
    """A zenoh peer session that reads and writes ROS 2 topics the way rmw_zenoh does."""

    kind = "zenoh"

    def __init__(
        self,
        *,
        domain: int = 0,
        namespace: str = "",
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        node_name: str = "dodge",
        config: str | None = None,
    ) -> None:
        self.domain, self.namespace, self.node_name = domain, namespace, node_name
        self.qualify("x")  # validates the namespace
        try:
            conf = zenoh.Config.from_file(config) if config else zenoh.Config()
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
            self.session = zenoh.open(conf)
        except zenoh.ZError as e:
            raise ConfigError(
                f"zenoh: cannot open a session (listen {list(listen)}, connect {list(connect)}): {e}"
            ) from None
        self.listen, self.connect = tuple(listen), tuple(connect)
        self.zid = str(self.session.info.zid())
        self._lock = threading.Lock()
        self._next_entity = 1
        self._tokens: list[Any] = []
        self._entities: list[_ZenohPublisher | _ZenohSubscription] = []
        self.tokens: list[str] = []  # the liveliness keys declared, in order
        self._declare(liveliness_keyexpr(domain, self.zid, 0, 0, "NN", namespace, node_name))
        self._closed = False

    def _declare(self, key: str) -> None:
        try:
            self._tokens.append(self.session.liveliness().declare_token(key))
            self.tokens.append(key)
        except zenoh.ZError as e:  # the graph is cosmetic: data flows without tokens
            log.warning("zenoh: liveliness token %s not declared: %s", key, e)

    def _token(self, kind: str, topic: tuple[str, str, int]) -> str:
        with self._lock:
            entity = self._next_entity
            self._next_entity += 1
        key = liveliness_keyexpr(
            self.domain, self.zid, 0, entity, kind, self.namespace, self.node_name, topic
        )
        self._declare(key)
        return key

    def publisher(self, topic: str, msgtype: str, *, depth: int = 10) -> Publisher:
        pub = _ZenohPublisher(self, self.qualify(topic), msgtype, depth)
        self._entities.append(pub)
        return pub

    def subscribe(self, topic: str, msgtype: str, callback: Callback, *, depth: int = 10) -> Subscription:
        sub = _ZenohSubscription(self, self.qualify(topic), msgtype, callback, depth)
        self._entities.append(sub)
        return sub

    def describe(self) -> str:
        ends = ", ".join([f"listen {e}" for e in self.listen] + [f"connect {e}" for e in self.connect])
        return f"zenoh (domain {self.domain}, namespace {self.namespace or '/'}, {ends or 'no endpoints'})"

    def close(self) -> None:
        if getattr(self, "_closed", True):
            return
        self._closed = True
        for e in self._entities:
            try:
                e.close()
            except zenoh.ZError:
                pass
        for t in self._tokens:
            try:
                t.undeclare()
            except zenoh.ZError:
                pass
        self.session.close()
