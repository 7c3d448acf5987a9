"""One small publish/subscribe interface over three transports, and the round-trip measurement.

A :class:`Transport` moves complete ROS 2 CDR payloads (encapsulation header included, see
:mod:`pipeline.runtime.messages`) between ROS 2 topics:

- ``"zenoh"`` (:mod:`pipeline.runtime.zenoh_transport`): eclipse-zenoh, key expressions,
  attachments and liveliness tokens as rmw_zenoh writes them, so that a ROS 2 process running
  ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` talks to it;
- ``"dds"`` (:mod:`pipeline.runtime.dds_transport`): Eclipse Cyclone DDS with ROS 2's DDS names
  (topic ``rt/<topic>``, type ``pkg::msg::dds_::Type_``), for ``rmw_cyclonedds_cpp``;
- ``"memory"`` (:class:`MemoryTransport`): an in-process bus with synchronous delivery, for tests.

Topic names follow ROS 2: a relative name (``joint_states``) is put under the namespace
(``/ns/joint_states``), an absolute one (``/clock``) is not. A subscriber's callback receives a
:class:`Received`: the payload bytes, the arrival time on ``time.monotonic()`` and what the
transport knows of the sender (its declared type and type hash, source timestamp, sequence
number). Callbacks run on the transport's own threads and must not raise (an exception is logged
and the message dropped).
"""

from __future__ import annotations

import abc
import logging
import multiprocessing as mp
import re
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from pipeline.config import bounded, check_bounds
from pipeline.errors import ConfigError
from pipeline.runtime import messages

__all__ = [
    "ZENOH_ROUTER",
    "MemoryTransport",
    "Publisher",
    "Received",
    "Subscription",
    "Transport",
    "TransportConfig",
    "free_port",
    "measure_roundtrip",
    "open_transport",
    "qualify",
]

log = logging.getLogger(__name__)

TransportKind = Literal["zenoh", "dds", "memory"]
_NAME = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")


@dataclass(frozen=True, slots=True)
class Received:
    """One message as a transport delivered it.

    ``payload``: the CDR bytes; ``arrival`` [s] on ``time.monotonic()`` when the transport handed it
    over; ``msgtype`` / ``type_hash``: the ROS 2 type name (``pkg/msg/Name``) and RIHS01 hash the
    sender declared, ``None`` where the transport matched types itself (DDS); ``source_timestamp``
    [ns since the Unix epoch] and ``sequence`` from the sender, ``None`` if it sent none.
    """

    payload: bytes
    arrival: float
    msgtype: str | None = None
    type_hash: str | None = None
    source_timestamp: int | None = None
    sequence: int | None = None


Callback = Callable[[Received], None]


def qualify(topic: str, namespace: str = "") -> str:
    """The fully qualified ROS 2 name of ``topic`` under ``namespace`` (``/ns/topic``).

    :class:`ConfigError` for names ROS 2 refuses (empty tokens, characters other than
    ``[A-Za-z0-9_]``, a token starting with a digit, a trailing slash).
    """
    namespace = namespace.rstrip("/")  # "/lab/arm/" is taken as "/lab/arm"
    for what, name in (("topic", topic), ("namespace", namespace)):
        if name and name != "/" and not _NAME.match(name):
            raise ConfigError(f"{what} name {name!r} is not a valid ROS 2 name")
    if not topic:
        raise ConfigError("empty topic name")
    if topic.startswith("/"):
        return topic
    ns = namespace.strip("/")
    return f"/{ns}/{topic}" if ns else f"/{topic}"


class Publisher(abc.ABC):
    """Publishes payloads of one ``msgtype`` on one topic."""

    topic: str  # fully qualified
    msgtype: str

    @abc.abstractmethod
    def publish(self, payload: bytes | bytearray | memoryview | object) -> None:
        """Send CDR bytes, or a rosbags message object of :attr:`msgtype` (serialized here)."""

    def _bytes(self, payload: bytes | bytearray | memoryview | object) -> bytes:
        if isinstance(payload, bytes):
            return payload
        if isinstance(payload, bytearray | memoryview):
            return bytes(payload)
        return messages.serialize(payload, self.msgtype)


class Subscription(abc.ABC):
    """A live subscription; :meth:`close` stops its callbacks."""

    topic: str
    msgtype: str

    @abc.abstractmethod
    def close(self) -> None:
        """Undeclare the subscription."""


class Transport(abc.ABC):
    """A ROS 2 middleware endpoint: publishers and subscriptions on one domain and namespace."""

    kind: str
    domain: int
    namespace: str

    @abc.abstractmethod
    def publisher(self, topic: str, msgtype: str, *, depth: int = 10) -> Publisher:
        """A publisher of ``msgtype`` (``pkg/msg/Name``) on ``topic`` (relative to the namespace)."""

    @abc.abstractmethod
    def subscribe(self, topic: str, msgtype: str, callback: Callback, *, depth: int = 10) -> Subscription:
        """Call ``callback`` with every :class:`Received` message on ``topic``."""

    @abc.abstractmethod
    def close(self) -> None:
        """Undeclare everything and leave the network (idempotent)."""

    def qualify(self, topic: str) -> str:
        """``topic``'s fully qualified name under this transport's namespace."""
        return qualify(topic, self.namespace)

    def describe(self) -> str:
        """One line: kind, domain, namespace (for the node's ready line)."""
        return f"{self.kind} (domain {self.domain}, namespace {self.namespace or '/'})"

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def safe_call(callback: Callback, received: Received, topic: str) -> None:
    """Run a subscriber callback; log (never propagate) what it raises."""
    try:
        callback(received)
    except Exception:  # a callback bug must not kill the transport's thread
        log.exception("callback of %s raised; message dropped", topic)


# ------------------------------------------------------------------------------- memory bus


class _MemoryBus:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.subs: dict[tuple[int, str], list[_MemorySubscription]] = {}


_BUS = _MemoryBus()


class _MemoryPublisher(Publisher):
    def __init__(self, transport: MemoryTransport, topic: str, msgtype: str) -> None:
        self.transport, self.topic, self.msgtype = transport, topic, msgtype
        self.type_hash = messages.type_hash(msgtype)
        self.sequence = 0

    def publish(self, payload: bytes | bytearray | memoryview | object) -> None:
        data = self._bytes(payload)
        self.sequence += 1
        with _BUS.lock:
            subs = list(_BUS.subs.get((self.transport.domain, self.topic), ()))
        stamp = time.time_ns()
        for sub in subs:
            if sub.open:
                rx = Received(data, time.monotonic(), self.msgtype, self.type_hash, stamp, self.sequence)
                safe_call(sub.callback, rx, self.topic)


class _MemorySubscription(Subscription):
    def __init__(self, domain: int, topic: str, msgtype: str, callback: Callback) -> None:
        self.domain, self.topic, self.msgtype, self.callback = domain, topic, msgtype, callback
        self.open = True

    def close(self) -> None:
        self.open = False
        with _BUS.lock:
            subs = _BUS.subs.get((self.domain, self.topic), [])
            if self in subs:
                subs.remove(self)


class MemoryTransport(Transport):
    """In-process bus: every publish calls the matching subscribers synchronously, in the
    publisher's thread, with the sender's declared type (so wrong types reach the subscriber)."""

    kind = "memory"

    def __init__(self, domain: int = 0, namespace: str = "") -> None:
        self.domain, self.namespace = domain, namespace
        qualify("x", namespace)
        self._subs: list[_MemorySubscription] = []

    def publisher(self, topic: str, msgtype: str, *, depth: int = 10) -> Publisher:
        return _MemoryPublisher(self, self.qualify(topic), msgtype)

    def subscribe(self, topic: str, msgtype: str, callback: Callback, *, depth: int = 10) -> Subscription:
        sub = _MemorySubscription(self.domain, self.qualify(topic), msgtype, callback)
        with _BUS.lock:
            _BUS.subs.setdefault((self.domain, sub.topic), []).append(sub)
        self._subs.append(sub)
        return sub

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
        self._subs.clear()


# ---------------------------------------------------------------------------------- factory

#: Where rmw_zenoh's router (``ros2 run rmw_zenoh_cpp rmw_zenohd``) listens by default.
ZENOH_ROUTER = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class TransportConfig:
    """The transport's settings (TOML table ``[transport]``), see :func:`open_transport`."""

    kind: Literal["zenoh", "dds", "memory"] = "zenoh"
    domain: int = bounded(0, ge=0, le=232, note="(ROS_DOMAIN_ID)")
    namespace: str = ""
    node_name: str = "dodge"
    listen: tuple[str, ...] = ()  # zenoh endpoints to listen on
    connect: tuple[str, ...] = (ZENOH_ROUTER,)  # zenoh endpoints to connect to
    interface: str = "127.0.0.1"  # DDS network interface address
    peers: tuple[str, ...] = ("127.0.0.1",)  # DDS unicast discovery peers
    config: str | None = None  # a zenoh JSON5 / Cyclone DDS XML file (DDS: the XML text or file)

    def __post_init__(self) -> None:
        check_bounds(self, "transport")
        qualify("x", self.namespace)

    def open(self) -> Transport:
        """:func:`open_transport` with these settings."""
        return open_transport(
            self.kind,
            domain=self.domain,
            namespace=self.namespace,
            listen=self.listen,
            connect=self.connect,
            interface=self.interface,
            peers=self.peers,
            node_name=self.node_name,
            config=self.config,
        )


def open_transport(
    kind: str,
    *,
    domain: int = 0,
    namespace: str = "",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    interface: str = "127.0.0.1",
    peers: Sequence[str] = ("127.0.0.1",),
    node_name: str = "dodge",
    config: str | None = None,
) -> Transport:
    """Open a transport of ``kind`` (``"zenoh"``, ``"dds"`` or ``"memory"``) on ROS domain ``domain``.

    Zenoh: a peer with multicast scouting off, listening on ``listen`` and connecting to
    ``connect`` (zenoh endpoints, e.g. ``tcp/127.0.0.1:7447``, the rmw_zenoh router's default);
    ``config``: a zenoh JSON5 config file read first. DDS: Cyclone DDS on the network
    ``interface`` with unicast discovery of ``peers``; ``config``: a Cyclone DDS XML config used
    instead. ``node_name`` names the node in the ROS graph (zenoh liveliness tokens, DDS
    ``ros_discovery_info``).
    """
    if not 0 <= domain <= 232:
        raise ConfigError(f"ROS domain id must be in [0, 232], got {domain}")
    if kind == "zenoh":
        from pipeline.runtime.zenoh_transport import ZenohTransport

        return ZenohTransport(
            domain=domain,
            namespace=namespace,
            listen=listen,
            connect=connect,
            node_name=node_name,
            config=config,
        )
    if kind == "dds":
        from pipeline.runtime.dds_transport import DdsTransport

        return DdsTransport(
            domain=domain,
            namespace=namespace,
            interface=interface,
            peers=peers,
            config=config,
            node_name=node_name,
        )
    if kind == "memory":
        return MemoryTransport(domain=domain, namespace=namespace)
    raise ConfigError(f"unknown transport {kind!r}; valid: zenoh, dds, memory")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for loopback zenoh endpoints)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ------------------------------------------------------------------------- round-trip bench

_PING, _PONG = "dodge_bench/ping", "dodge_bench/pong"


def _echo(transport: Transport) -> Subscription:
    pub = transport.publisher(_PONG, messages.JOINT_STATE)
    return transport.subscribe(_PING, messages.JOINT_STATE, lambda rx: pub.publish(rx.payload))


def _echo_process(kind: str, options: dict[str, Any], ready: Any, stop: Any) -> None:
    transport = open_transport(kind, **options)
    try:
        _echo(transport)
        ready.set()
        stop.wait(120.0)
    finally:
        transport.close()


def measure_roundtrip(
    kind: str,
    n: int = 1000,
    *,
    processes: int = 1,
    domain: int | None = None,
    warmup: int = 50,
    timeout: float = 2.0,
) -> dict[str, float]:
    """Publish/echo round trip of a 7-joint ``sensor_msgs/JointState`` over ``kind`` on loopback.

    One message in flight at a time: publish on ``dodge_bench/ping``, the echo side republishes
    the payload on ``dodge_bench/pong``, the time from publish to the echo's arrival is one sample.
    ``processes=1``: both ends in this process (two zenoh sessions / two DDS participants);
    ``processes=2``: the echo runs in a spawned process. Returns ``n``, ``lost``, and
    ``mean_us``, ``p50_us``, ``p90_us``, ``p99_us``, ``max_us`` [µs].
    """
    if processes not in (1, 2):
        raise ConfigError(f"processes must be 1 or 2, got {processes}")
    dom = int(np.random.default_rng().integers(100, 230)) if domain is None else domain
    a_opts: dict[str, Any] = {"domain": dom}
    b_opts: dict[str, Any] = {"domain": dom}
    if kind == "zenoh":
        port = free_port()
        a_opts["listen"] = [f"tcp/127.0.0.1:{port}"]
        b_opts["connect"] = [f"tcp/127.0.0.1:{port}"]
    if kind == "memory" and processes == 2:
        raise ConfigError("the memory transport does not cross processes")
    a = open_transport(kind, **a_opts)
    child = b = None
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    try:
        if processes == 2:
            ready = ctx.Event()
            child = ctx.Process(target=_echo_process, args=(kind, b_opts, ready, stop), daemon=True)
            child.start()
            t_end = time.monotonic() + 30.0
            while not ready.wait(0.05):
                if child.exitcode is not None or time.monotonic() > t_end:
                    raise RuntimeError(f"{kind} echo process did not start (exit code {child.exitcode})")
        else:
            b = open_transport(kind, **b_opts)
            _echo(b)
        got = threading.Event()
        arrival = [0.0]

        def on_pong(rx: Received) -> None:
            arrival[0] = time.perf_counter()
            got.set()

        a.subscribe(_PONG, messages.JOINT_STATE, on_pong)
        pub = a.publisher(_PING, messages.JOINT_STATE)
        from pipeline.controller.api import JointState

        names = [f"joint_{i}" for i in range(7)]
        payload = messages.encode_joint_state(JointState(0.0, np.zeros(7), np.zeros(7)), names)
        deadline = time.monotonic() + 30.0  # discovery
        while True:
            got.clear()
            pub.publish(payload)
            if got.wait(0.1):
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"{kind}: no echo within 30 s")
        samples: list[float] = []
        lost = 0
        for i in range(warmup + n):
            got.clear()
            t0 = time.perf_counter()
            pub.publish(payload)
            if not got.wait(timeout):
                lost += 1
                continue
            if i >= warmup:
                samples.append((arrival[0] - t0) * 1e6)
        us = np.array(samples) if samples else np.array([np.nan])
        return {
            "n": float(len(samples)),
            "lost": float(lost),
            "mean_us": float(np.mean(us)),
            "p50_us": float(np.percentile(us, 50)),
            "p90_us": float(np.percentile(us, 90)),
            "p99_us": float(np.percentile(us, 99)),
            "max_us": float(np.max(us)),
        }
    finally:
        stop.set()
        if child is not None:
            child.join(10.0)
            if child.is_alive():
                child.terminate()
        if b is not None:
            b.close()
        a.close()
