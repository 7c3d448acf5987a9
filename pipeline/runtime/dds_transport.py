# mypy: disable-error-code="type-arg, assignment, arg-type"
# (cyclonedds annotations are runtime IDL markers: ``sequence[float64]`` is not a typing generic.)
"""DDS transport with ROS 2's names (Eclipse Cyclone DDS, the python binding ``cyclonedds``).

What a ROS 2 process on ``rmw_cyclonedds_cpp`` (or any DDS rmw) expects, and what this module does:

- topic ``rt/<fully qualified topic without the leading slash>`` (``rt/ns/joint_states``);
- type name ``<pkg>::msg::dds_::<Type>_`` with the ROS message's fields in order, final
  extensibility, XCDR1 data representation (``cyclonedds.idl.IdlStruct`` declarations below:
  Time, Header, JointState, Point, Quaternion, Pose, PoseStamped, KeyValue, DiagnosticStatus,
  DiagnosticArray; their serialized bytes are identical to rosbags' CDR, header included, which a
  test checks);
- QoS reliable, volatile, keep last ``depth`` (ROS 2's default profile), and the endpoint's user
  data ``typehash=<RIHS01 hash>;`` as rmw_dds_common writes it since Iron;
- the ROS graph: ``rmw_dds_common/msg/ParticipantEntitiesInfo`` on ``ros_discovery_info``
  (reliable, transient local, keep last 1) naming the node and the GUIDs of its readers and
  writers (Jazzy's 16-byte ``Gid``), republished when an endpoint is added.

Payloads cross this module as CDR bytes, like the other transports: a published payload is parsed
into the IDL sample (``Type.deserialize``) and written; a received sample is serialized back to
bytes for the subscriber (a few tens of µs each way for a 7-joint state).

The domain is created with a Cyclone DDS XML configuration: by default only the network
``interface`` (``127.0.0.1`` for tests and a single machine), multicast off, unicast discovery of
``peers``; ``config`` replaces it with a user's XML.
"""

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import cyclonedds.idl.types as t
from cyclonedds.core import DDSException, Listener, Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from pipeline.errors import ConfigError
from pipeline.runtime import messages
from pipeline.runtime.transport import Callback, Publisher, Received, Subscription, Transport, safe_call

__all__ = ["IDL_TYPES", "DdsTransport", "ParticipantEntitiesInfo", "dds_config", "dds_topic"]

log = logging.getLogger(__name__)


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: t.sequence[str] = field(default_factory=list)
    position: t.sequence[t.float64] = field(default_factory=list)
    velocity: t.sequence[t.float64] = field(default_factory=list)
    effort: t.sequence[t.float64] = field(default_factory=list)


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: t.byte = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: t.sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: t.sequence[DiagnosticStatus] = field(default_factory=list)


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: t.uint32 = 0
    stride: t.uint32 = 0


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: t.sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: t.uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: t.sequence[t.float64] = field(default_factory=list)


@dataclass
class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    data: t.array[t.uint8, 16] = field(default_factory=lambda: [0] * 16)  # type: ignore[valid-type]


@dataclass
class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: str = "/"
    node_name: str = ""
    reader_gid_seq: t.sequence[Gid] = field(default_factory=list)
    writer_gid_seq: t.sequence[Gid] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    gid: Gid = field(default_factory=Gid)
    node_entities_info_seq: t.sequence[NodeEntitiesInfo] = field(default_factory=list)


#: ROS 2 type name -> its IDL struct.
IDL_TYPES: dict[str, type[IdlStruct]] = {
    messages.JOINT_STATE: JointState,
    messages.POSE_STAMPED: PoseStamped,
    messages.DIAGNOSTIC_ARRAY: DiagnosticArray,
    "std_msgs/msg/String": String,  # the SIL topics (pipeline.sil.protocol)
    "std_msgs/msg/Float64MultiArray": Float64MultiArray,
}


def dds_topic(topic: str) -> str:
    """ROS 2's DDS topic name of fully qualified ``topic``: ``/ns/joint_states`` -> ``rt/ns/joint_states``."""
    return "rt/" + topic.strip("/")


def dds_config(
    interface: str = "127.0.0.1", peers: Sequence[str] = ("127.0.0.1",), max_participants: int = 32
) -> str:
    """A Cyclone DDS XML configuration: one network interface, no multicast, unicast discovery of
    ``peers`` (participant indices found automatically, up to ``max_participants`` per machine)."""
    peer_xml = "".join(f"<Peer address={quoteattr(p)}/>" for p in peers)
    return (
        '<CycloneDDS><Domain Id="any"><General><Interfaces>'
        f"<NetworkInterface address={quoteattr(interface)}/></Interfaces>"
        "<AllowMulticast>false</AllowMulticast></General>"
        f"<Discovery><Peers>{peer_xml}</Peers><ParticipantIndex>auto</ParticipantIndex>"
        f"<MaxAutoParticipantIndex>{max_participants}</MaxAutoParticipantIndex></Discovery>"
        "</Domain></CycloneDDS>"
    )


def _qos(msgtype: str, depth: int) -> Qos:
    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),
        Policy.Userdata(f"typehash={messages.type_hash(msgtype)};".encode()),
    )


class _DdsPublisher(Publisher):
    def __init__(self, transport: "DdsTransport", topic: str, msgtype: str, depth: int) -> None:
        self.topic, self.msgtype = topic, msgtype
        self.cls = transport._idl(msgtype)
        self._writer = DataWriter(
            transport.participant, transport._topic(topic, msgtype), _qos(msgtype, depth)
        )
        self._lock = threading.Lock()

    def publish(self, payload: bytes | bytearray | memoryview | object) -> None:
        data = self._bytes(payload)
        try:
            sample = self.cls.deserialize(data)
        except Exception as e:  # the IDL parser raises assorted errors on bytes that are not the type
            raise messages.MessageError(
                "malformed", f"{self.topic}: payload is not a {self.msgtype}: {e}"
            ) from None
        with self._lock:
            self._writer.write(sample)


class _DdsSubscription(Subscription):
    def __init__(
        self, transport: "DdsTransport", topic: str, msgtype: str, callback: Callback, depth: int
    ) -> None:
        self.topic, self.msgtype = topic, msgtype
        self._callback = callback
        self._closed = False
        self._reader = DataReader(
            transport.participant,
            transport._topic(topic, msgtype),
            _qos(msgtype, depth),
            listener=Listener(on_data_available=self._on_data),
        )

    def _on_data(self, reader: DataReader) -> None:
        arrival = time.monotonic()
        if self._closed:
            return
        try:
            samples = reader.take(64)
        except DDSException as e:
            log.warning("%s: take failed: %s", self.topic, e)
            return
        for s in samples:
            info = getattr(s, "sample_info", None)
            if info is not None and not info.valid_data:
                continue
            stamp = int(info.source_timestamp) if info is not None else None
            safe_call(self._callback, Received(s.serialize(), arrival, None, None, stamp, None), self.topic)

    def close(self) -> None:
        self._closed = True
        self._reader.set_listener(None)


def _xml(config: str) -> str:
    """The XML text of ``config``: the text itself, or the file it names."""
    if config.lstrip().startswith("<"):
        return config
    try:
        return Path(config).read_text()
    except OSError as e:
        raise ConfigError(f"{config}: cannot read the Cyclone DDS config ({e.strerror})") from None


_DOMAINS: dict[int, tuple[Domain, str]] = {}
_DOMAINS_LOCK = threading.Lock()


def _domain(domain: int, xml: str) -> Domain:
    """The process's one Cyclone DDS domain object of id ``domain`` (a domain is configured once
    per process; a second transport on it must ask for the same configuration)."""
    with _DOMAINS_LOCK:
        if domain in _DOMAINS:
            dom, known = _DOMAINS[domain]
            if known != xml:
                raise ConfigError(
                    f"cyclonedds: domain {domain} is already configured differently in this process"
                )
            return dom
        dom = Domain(domain, config=xml)
        _DOMAINS[domain] = (dom, xml)
        return dom


class DdsTransport(Transport):
    """A Cyclone DDS participant that reads and writes ROS 2 topics under ROS 2's DDS names."""

    kind = "dds"

    def __init__(
        self,
        *,
        domain: int = 0,
        namespace: str = "",
        interface: str = "127.0.0.1",
        peers: Sequence[str] = ("127.0.0.1",),
        config: str | None = None,
        node_name: str = "dodge",
    ) -> None:
        self.domain, self.namespace, self.node_name = domain, namespace, node_name
        self.qualify("x")
        xml = _xml(config) if config is not None else dds_config(interface, peers)
        try:
            self._domain = _domain(domain, xml)
            self.participant = DomainParticipant(domain)
        except DDSException as e:
            raise ConfigError(f"cyclonedds: cannot join domain {domain} on {interface}: {e}") from None
        self.interface = interface
        self._topics: dict[str, Topic] = {}
        self._subs: list[_DdsSubscription] = []
        self._readers: list[bytes] = []
        self._writers: list[bytes] = []
        self._closed = False
        # ROS 2's graph over DDS: the participant's nodes and their endpoints on ros_discovery_info
        # (reliable, transient local, keep last 1), so that `ros2 node list` shows this node.
        info_qos = Qos(
            Policy.Reliability.Reliable(duration(milliseconds=100)),
            Policy.Durability.TransientLocal,
            Policy.History.KeepLast(1),
            Policy.DataRepresentation(use_cdrv0_representation=True),
        )
        self._info_topic = Topic(self.participant, "ros_discovery_info", ParticipantEntitiesInfo)
        self._info_writer = DataWriter(self.participant, self._info_topic, info_qos)
        self._publish_graph()

    def _publish_graph(self) -> None:
        ns = "/" + self.namespace.strip("/")
        node = NodeEntitiesInfo(
            node_namespace=ns,
            node_name=self.node_name,
            reader_gid_seq=[Gid(list(g)) for g in self._readers],
            writer_gid_seq=[Gid(list(g)) for g in self._writers],
        )
        self._info_writer.write(
            ParticipantEntitiesInfo(gid=Gid(list(self.participant.guid.bytes)), node_entities_info_seq=[node])
        )

    def _idl(self, msgtype: str) -> type[IdlStruct]:
        try:
            return IDL_TYPES[msgtype]
        except KeyError:
            raise ConfigError(
                f"dds transport: no IDL declaration of {msgtype!r}; known: {', '.join(IDL_TYPES)}"
            ) from None

    def _topic(self, topic: str, msgtype: str) -> Topic:
        name = dds_topic(topic)
        if name not in self._topics:
            self._topics[name] = Topic(self.participant, name, self._idl(msgtype))
        return self._topics[name]

    def publisher(self, topic: str, msgtype: str, *, depth: int = 10) -> Publisher:
        pub = _DdsPublisher(self, self.qualify(topic), msgtype, depth)
        self._writers.append(pub._writer.guid.bytes)
        self._publish_graph()
        return pub

    def subscribe(self, topic: str, msgtype: str, callback: Callback, *, depth: int = 10) -> Subscription:
        sub = _DdsSubscription(self, self.qualify(topic), msgtype, callback, depth)
        self._subs.append(sub)
        self._readers.append(sub._reader.guid.bytes)
        self._publish_graph()
        return sub

    def describe(self) -> str:
        return f"dds (cyclonedds, domain {self.domain}, namespace {self.namespace or '/'}, interface {self.interface})"

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for s in self._subs:
            s.close()
        self._subs.clear()
        self._topics.clear()
        # Deleting the participant deletes its readers, writers and topics (the domain object stays
        # for the process's other transports on the same id).
        try:
            self.participant._delete(self.participant._ref)
        except DDSException:
            pass
