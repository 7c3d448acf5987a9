"""pipeline.runtime transports on loopback: the rmw_zenoh wire format seen by a raw zenoh session, the
node in a separate process over zenoh, a hand-declared Cyclone DDS driver process, round trips."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
import zenoh.ext as ze
from rosbags.typesys import Stores, get_typestore

from pipeline.controller.api import JointState
from pipeline.errors import ConfigError
from pipeline.runtime import messages as m
from pipeline.runtime.transport import MemoryTransport, free_port, measure_roundtrip, open_transport, qualify
from pipeline.runtime.zenoh_transport import decode_attachment, encode_attachment, liveliness_keyexpr

ROOT = Path(__file__).resolve().parents[1]
STOCK = get_typestore(Stores.ROS2_JAZZY)
NAMES = tuple(f"j{i}" for i in range(7))
JS_KEY_TYPE = "sensor_msgs::msg::dds_::JointState_"


def _raw_session(connect: str) -> zenoh.Session:
    """A plain zenoh peer (not our transport) on loopback."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(conf)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _wait_for(cond, timeout: float = 10.0, step: float = 0.005) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


# ------------------------------------------------------------------------------ names, bytes


def test_qualify_follows_ros2_names():
    assert qualify("joint_states") == "/joint_states"
    assert qualify("joint_states", "arm") == "/arm/joint_states"
    assert qualify("obstacles/box/pose", "/lab/arm/") == "/lab/arm/obstacles/box/pose"
    assert qualify("/clock", "arm") == "/clock"
    for bad in ("", "9lives", "a//b", "a/", "a-b", "~/private"):
        with pytest.raises(ConfigError):
            qualify(bad)
    with pytest.raises(ConfigError, match="unknown transport"):
        open_transport("carrier-pigeon")
    with pytest.raises(ConfigError, match="domain id"):
        open_transport("memory", domain=300)


def test_transport_config_from_toml(tmp_path):
    from pipeline.config import load_config
    from pipeline.runtime.node import NodeConfig
    from pipeline.runtime.transport import TransportConfig

    f = tmp_path / "serve.toml"
    f.write_text('[transport]\nkind = "dds"\ndomain = 42\nnamespace = "arm"\n[node]\nstop_timeout = 0.3\n')
    tc = load_config(TransportConfig, f, section="transport")
    assert (tc.kind, tc.domain, tc.namespace, tc.connect) == ("dds", 42, "arm", ("tcp/127.0.0.1:7447",))
    assert load_config(NodeConfig, f, section="node").stop_timeout == 0.3
    f.write_text("[transport]\ndomain = 400\n")
    with pytest.raises(ConfigError, match=r"transport.domain must be in \[0, 232\]"):
        load_config(TransportConfig, f, section="transport")
    f.write_text('[transport]\nkind = "carrier-pigeon"\n')
    with pytest.raises(ConfigError, match="is not one of"):
        load_config(TransportConfig, f, section="transport")
    with TransportConfig(kind="memory", namespace="x").open() as t:
        assert t.qualify("joint_states") == "/x/joint_states"


def test_attachment_is_zenoh_ext_serialization_of_rmw_zenohs_fields():
    gid = bytes(range(16))
    ours = encode_attachment(5, 1_700_000_000_123_456_789, gid)
    assert ours == ze.z_serialize((ze.Int64(5), ze.Int64(1_700_000_000_123_456_789), gid)).to_bytes()
    assert len(ours) == 33
    assert decode_attachment(ours) == (5, 1_700_000_000_123_456_789, gid)
    keyed = ze.z_serialize(
        ("sequence_number", ze.Int64(9), "source_timestamp", ze.Int64(11), "source_gid", gid)
    )
    assert decode_attachment(keyed.to_bytes()) == (9, 11, gid)  # rmw_zenoh 0.2.0's keyed layout
    for bad in (b"", ours[:20], b"\x05abcde" + ours):
        with pytest.raises(ValueError):
            decode_attachment(bad)


def test_dds_idl_types_serialize_exactly_like_rosbags():
    from pipeline.runtime import dds_transport as d

    js = m.encode_joint_state(JointState(3.25, np.arange(7.0), -np.arange(7.0)), NAMES, frame_id="base")
    assert d.JointState.deserialize(js).serialize() == js
    pose = m.encode_target(np.array([0.1, 0.2, 0.3]), 1.5, "base")
    assert d.PoseStamped.deserialize(pose).serialize() == pose
    status = m.encode_status(
        {"mode": "run", "x": 1.0}, level="WARN", message="m", hardware_id="/dodge", stamp=2.0
    )
    assert d.DiagnosticArray.deserialize(status).serialize() == status
    assert d.dds_topic("/ns/joint_states") == "rt/ns/joint_states"


def test_memory_transport_delivers_with_the_senders_type():
    a, b = MemoryTransport(domain=900), MemoryTransport(domain=900, namespace="ns")
    got = []
    b.subscribe("x", m.JOINT_STATE, got.append)
    a.publisher("/ns/x", m.POSE_STAMPED).publish(b"\x00\x01\x00\x00")
    a.publisher("x", m.JOINT_STATE).publish(b"nothing for /x")  # another topic
    assert len(got) == 1 and got[0].msgtype == m.POSE_STAMPED and got[0].sequence == 1
    msg = STOCK.deserialize_cdr(m.encode_target(np.ones(3), 1.0), m.POSE_STAMPED)
    a.publisher("/ns/x", m.POSE_STAMPED).publish(msg)  # a rosbags message object is serialized
    assert m.decode_target(got[-1].payload) == (1.0, pytest.approx(np.ones(3)))
    a.close()
    b.close()


# ------------------------------------------------------------------------------------ zenoh


def test_zenoh_wire_format_as_rmw_zenoh_writes_it():
    port = free_port()
    ours = open_transport("zenoh", domain=7, namespace="ns", listen=[f"tcp/127.0.0.1:{port}"])
    raw = _raw_session(f"tcp/127.0.0.1:{port}")
    try:
        samples: list = []
        raw.declare_subscriber(
            "7/**", lambda s: samples.append((str(s.key_expr), s.payload.to_bytes(), s.attachment))
        )
        received: list = []
        ours.subscribe("joint_states", m.JOINT_STATE, received.append)
        pub = ours.publisher("joint_command", m.JOINT_STATE)
        payload = m.encode_joint_state(JointState(1.5, np.ones(7), np.zeros(7)), NAMES)
        assert _wait_for(lambda: (pub.publish(payload), len(samples) > 0)[1], 10.0, 0.05)
        for _ in range(5):
            pub.publish(payload)
        time.sleep(0.2)
        key, data, att = samples[-1]
        assert key == f"7/ns/joint_command/{JS_KEY_TYPE}/{STOCK.hash_rihs01('sensor_msgs/msg/JointState')}"
        assert STOCK.deserialize_cdr(data, "sensor_msgs/msg/JointState").position.tolist() == [1.0] * 7
        seq, stamp, gid = ze.z_deserialize(tuple[ze.Int64, ze.Int64, bytes], att)
        assert len(att.to_bytes()) == 33 and len(gid) == 16
        seqs = [ze.z_deserialize(tuple[ze.Int64, ze.Int64, bytes], a)[0] for _, _, a in samples]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))) and seq == pub.sequence  # type: ignore[attr-defined]
        assert abs(stamp - time.time_ns()) < 10e9

        # liveliness tokens of the node and its endpoints, as rmw_zenoh declares them
        tokens = [str(r.ok.key_expr) for r in raw.liveliness().get("@ros2_lv/7/**", timeout=3.0) if r.ok]
        zid = str(ours.session.info.zid())  # type: ignore[attr-defined]
        h = m.type_hash(m.JOINT_STATE)
        assert f"@ros2_lv/7/{zid}/0/0/NN/%/%ns/dodge" in tokens
        assert any(
            t.endswith(f"/MP/%/%ns/dodge/%ns%joint_command/{JS_KEY_TYPE}/{h}/::,10:,:,:,,") for t in tokens
        )
        assert any(
            t.endswith(f"/MS/%/%ns/dodge/%ns%joint_states/{JS_KEY_TYPE}/{h}/::,10:,:,:,,") for t in tokens
        )
        assert liveliness_keyexpr(0, "z", 0, 0, "NN", "", "n") == "@ros2_lv/0/z/0/0/NN/%/%/n"

        # a raw publisher: with rmw_zenoh's attachment, without any, and one of another type
        base = f"7/ns/joint_states/{JS_KEY_TYPE}/{h}"
        att = ze.z_serialize((ze.Int64(42), ze.Int64(123), bytes(16)))
        raw.put(base, payload, attachment=att)
        raw.put(base, payload)
        pose_h = m.type_hash(m.POSE_STAMPED)
        raw.put(f"7/ns/joint_states/geometry_msgs::msg::dds_::PoseStamped_/{pose_h}", b"\x00\x01\x00\x00")
        raw.put("7/ns/joint_states/extra/sensor_msgs::msg::dds_::JointState_/x", payload)  # another topic
        assert _wait_for(lambda: len(received) >= 3)
        time.sleep(0.1)
        assert len(received) == 3
        assert (received[0].sequence, received[0].source_timestamp) == (42, 123)
        assert received[0].msgtype == m.JOINT_STATE and received[0].type_hash == h
        assert received[1].sequence is None and received[1].payload == payload
        assert received[2].msgtype == m.POSE_STAMPED
    finally:
        raw.close()
        ours.close()


def test_node_on_zenoh_drops_a_fuzzed_stream_from_a_raw_peer():
    from pipeline.runtime.node import JointLimits, Node

    port = free_port()
    transport = open_transport("zenoh", domain=9, listen=[f"tcp/127.0.0.1:{port}"])
    limits = JointLimits(np.full(7, -3.0), np.full(7, 3.0), np.full(7, 2.0), np.full(7, 10.0))
    node = Node(Creep(), transport, limits)
    raw = _raw_session(f"tcp/127.0.0.1:{port}")
    try:
        h = m.type_hash(m.JOINT_STATE)
        key = f"9/joint_states/{JS_KEY_TYPE}/{h}"
        block = zenoh.CongestionControl.BLOCK
        pub = raw.declare_publisher(key, congestion_control=block)
        wrong = raw.declare_publisher(
            f"9/joint_states/geometry_msgs::msg::dds_::PoseStamped_/{h}", congestion_control=block
        )
        commands: list = []
        raw.declare_subscriber(f"9/joint_command/{JS_KEY_TYPE}/{h}", lambda s: commands.append(s))
        t = 1.0

        def valid() -> bytes:
            return m.encode_joint_state(JointState(t, np.zeros(7), np.zeros(7)), NAMES)

        assert _wait_for(lambda: (pub.put(valid()), len(commands) > 0)[1], 10.0, 0.05)  # matched
        time.sleep(0.1)
        n_states0, drops0, n_commands0 = node.counts["states"], sum(node.drops.values()), len(commands)
        rng = np.random.default_rng(5)
        expected = {"truncated": 0, "malformed": 0, "wrong_type": 0, "valid": 0}
        for _ in range(1000):
            t += 0.001
            kind = ("truncated", "malformed", "wrong_type", "valid")[int(rng.integers(0, 4))]
            expected[kind] += 1
            if kind == "truncated":
                data = valid()
                pub.put(data[: int(rng.integers(0, len(data)))])
            elif kind == "malformed":
                pub.put(b"\xff\xfe" + rng.bytes(int(rng.integers(2, 200))))
            elif kind == "wrong_type":
                wrong.put(valid())
            else:
                pub.put(valid())
        n_valid = expected.pop("valid")
        assert _wait_for(
            lambda: node.counts["states"] - n_states0 + sum(node.drops.values()) - drops0 >= 1000, 20.0
        )
        assert node.counts["states"] - n_states0 == n_valid
        for reason, n in expected.items():
            assert node.drops[reason] == n, reason
        n_cmd = n_valid + n_commands0
        assert _wait_for(lambda: len(commands) >= n_cmd, 5.0), (len(commands), n_cmd, n_commands0, n_states0)
    finally:
        raw.close()
        node.close()
        transport.close()


NODE_PROCESS = textwrap.dedent(
    """
    import sys, threading
    import numpy as np
    from pipeline.controller.api import JointCommand
    from pipeline.runtime.node import JointLimits, Node, NodeConfig, install_signal_handlers
    from pipeline.runtime.transport import open_transport

    class Creep:
        joints = tuple(f"j{i}" for i in range(7))
        obstacles = ()
        def tracker_frame(self, frame): pass
        def set_target(self, position): pass
        def command(self, state):
            return JointCommand(state.stamp, state.position + 0.0003, np.full(7, 0.3))
        def status(self): return {"mode": "creep"}

    port, kind, domain = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    opts = {"listen": [f"tcp/127.0.0.1:{port}"]} if kind == "zenoh" else {}
    stop = threading.Event()
    install_signal_handlers(stop)
    transport = open_transport(kind, domain=domain, **opts)
    limits = JointLimits(np.full(7, -3.0), np.full(7, 3.0), np.full(7, 2.0), np.full(7, 10.0))
    node = Node(Creep(), transport, limits, NodeConfig(state_timeout=0.5, stop_deadline=5.0),
                ready=lambda line: print(line, flush=True))
    summary = node.run_until_stopped(stop)
    transport.close()
    print("summary", summary["counts"].get("commands", 0), summary["mode"], flush=True)
    """
)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_zenoh_node_in_another_process_answers_a_raw_driver_and_stops_on_a_signal(sig):
    port = free_port()
    child = subprocess.Popen(
        [sys.executable, "-c", NODE_PROCESS, str(port), "zenoh", "3"],
        cwd=ROOT,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    raw = None
    try:
        line = child.stdout.readline()  # type: ignore[union-attr]
        assert line.startswith("node ready: transport zenoh"), line + child.stderr.read()  # type: ignore[union-attr]
        raw = _raw_session(f"tcp/127.0.0.1:{port}")
        h = m.type_hash(m.JOINT_STATE)
        commands: list = []
        status: list = []
        got = threading.Event()

        def on_command(s):
            commands.append((time.perf_counter(), str(s.key_expr), s.payload.to_bytes(), s.attachment))
            got.set()

        raw.declare_subscriber(f"3/joint_command/{JS_KEY_TYPE}/{h}", on_command)
        raw.declare_subscriber("3/dodge/status/**", lambda s: status.append(s.payload.to_bytes()))
        pub = raw.declare_publisher(f"3/joint_states/{JS_KEY_TYPE}/{h}")
        gid = bytes(range(16))
        t, seq, q = 100.0, 0, np.zeros(7)

        def send() -> float:
            nonlocal t, seq
            t, seq = t + 0.001, seq + 1
            msg = STOCK.types["sensor_msgs/msg/JointState"](
                header=STOCK.types["std_msgs/msg/Header"](
                    stamp=STOCK.types["builtin_interfaces/msg/Time"](
                        sec=int(t), nanosec=round((t % 1) * 1e9)
                    ),
                    frame_id="",
                ),
                name=list(NAMES),
                position=q.copy(),
                velocity=np.zeros(7),
                effort=np.zeros(0),
            )
            got.clear()
            t0 = time.perf_counter()
            pub.put(
                bytes(STOCK.serialize_cdr(msg, "sensor_msgs/msg/JointState")),
                attachment=ze.z_serialize((ze.Int64(seq), ze.Int64(time.time_ns()), gid)),
            )
            return t0

        assert _wait_for(lambda: (send(), got.wait(0.05))[1], 15.0, 0.0)  # discovery
        rtt = []
        for _ in range(300):
            t0 = send()
            assert got.wait(2.0)
            rtt.append(commands[-1][0] - t0)
            q = STOCK.deserialize_cdr(commands[-1][2], "sensor_msgs/msg/JointState").position.copy()
        assert len({c[2] for c in commands}) == len(commands)  # one distinct command per state
        last = STOCK.deserialize_cdr(commands[-1][2], "sensor_msgs/msg/JointState")
        assert list(last.name) == list(NAMES)
        assert last.header.stamp.sec == int(t) and abs(last.header.stamp.nanosec - round((t % 1) * 1e9)) <= 1
        np.testing.assert_allclose(last.velocity, 0.3)
        seqs = [ze.z_deserialize(tuple[ze.Int64, ze.Int64, bytes], c[3])[0] for c in commands]
        assert seqs == list(range(1, len(commands) + 1))
        print(
            f"zenoh node round trip over processes: p50 {np.median(rtt) * 1e6:.0f} us, "
            f"p99 {np.percentile(rtt, 99) * 1e6:.0f} us"
        )
        assert np.median(rtt) < 0.02

        child.send_signal(sig)  # brakes to rest on our states, then exits 0
        n0 = len(commands)
        end = time.monotonic() + 10
        while child.poll() is None and time.monotonic() < end:
            send()
            got.wait(0.05)
        assert child.wait(10) == 0, child.stderr.read()  # type: ignore[union-attr]
        out = child.stdout.read()  # type: ignore[union-attr]
        assert "summary" in out and "stopped" in out
        v = np.array(
            [STOCK.deserialize_cdr(c[2], "sensor_msgs/msg/JointState").velocity for c in commands[n0:]]
        )
        assert len(v) >= 30 and np.all(v[-1] == 0.0)  # 0.3 rad/s at 10 rad/s²: 30 ms of braking
        assert np.all(np.abs(np.diff(v, axis=0)) <= 10.0 * 0.001 + 1e-9)
        assert status, "no dodge/status"
        st = STOCK.deserialize_cdr(status[-1], "diagnostic_msgs/msg/DiagnosticArray").status[0]
        assert {kv.key: kv.value for kv in st.values}["mode"] == "stopped"
    finally:
        if raw is not None:
            raw.close()
        if child.poll() is None:
            child.kill()
            child.wait(5)


# -------------------------------------------------------------------------------------- DDS

DDS_DRIVER = textwrap.dedent(
    """
    # A robot driver with its own, hand-written ROS 2 DDS declarations (nothing from pipeline).
    import json, sys, time, threading
    from dataclasses import dataclass, field
    import cyclonedds.idl.types as t
    from cyclonedds.core import Listener, Policy, Qos
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.idl import IdlStruct
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    @dataclass
    class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
        sec: t.int32
        nanosec: t.uint32

    @dataclass
    class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
        stamp: Time
        frame_id: str

    @dataclass
    class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
        header: Header
        name: t.sequence[str]
        position: t.sequence[t.float64]
        velocity: t.sequence[t.float64]
        effort: t.sequence[t.float64]

    domain = int(sys.argv[1])
    xml = ('<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/>'
           '</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery><Peers>'
           '<Peer address="127.0.0.1"/></Peers><ParticipantIndex>auto</ParticipantIndex>'
           '<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex></Discovery></Domain></CycloneDDS>')
    dom = Domain(domain, config=xml)
    dp = DomainParticipant(domain)
    qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(10),
              Policy.DataRepresentation(use_cdrv0_representation=True))
    got, commands = threading.Event(), []
    def on_data(reader):
        for s in reader.take(16):
            commands.append((time.perf_counter(), s))
            got.set()
    reader = DataReader(dp, Topic(dp, "rt/joint_command", JointState), qos, listener=Listener(on_data_available=on_data))
    writer = DataWriter(dp, Topic(dp, "rt/joint_states", JointState), qos)
    names = [f"j{i}" for i in range(7)]
    def send(k):
        got.clear()
        t0 = time.perf_counter()
        writer.write(JointState(Header(Time(50, k * 1000000), ""), names[::-1], [0.0] * 7, [0.0] * 7, []))
        return t0
    end = time.monotonic() + 20
    while not got.is_set() and time.monotonic() < end:  # discovery
        send(1); got.wait(0.05)
    rtt, stamps = [], []
    for k in range(2, 202):
        t0 = send(k)
        if not got.wait(2.0):
            break
        rtt.append(commands[-1][0] - t0)
        stamps.append([commands[-1][1].header.stamp.sec, commands[-1][1].header.stamp.nanosec])
    last = commands[-1][1] if commands else None
    print(json.dumps({"n": len(rtt), "stamps": stamps, "rtt": rtt,
                      "names": list(last.name) if last else [], "velocity": list(last.velocity) if last else []}))
    """
)


class Creep:
    """A ControllerLike test double: a constant 0.3 rad/s feed-forward."""

    joints = NAMES
    obstacles = ()

    def tracker_frame(self, frame):
        pass

    def set_target(self, position):
        pass

    def command(self, state):
        from pipeline.controller.api import JointCommand

        return JointCommand(state.stamp, state.position + 0.0003, np.full(7, 0.3))

    def status(self):
        return {"mode": "creep"}


def test_dds_node_answers_a_hand_declared_driver_process():
    from pipeline.runtime.node import JointLimits, Node, NodeConfig

    domain = int(np.random.default_rng().integers(100, 230))
    transport = open_transport("dds", domain=domain)
    limits = JointLimits(np.full(7, -3.0), np.full(7, 3.0), np.full(7, 2.0), np.full(7, 10.0))
    lines: list[str] = []
    node = Node(Creep(), transport, limits, NodeConfig(state_timeout=1.0), ready=lines.append)
    try:
        assert lines[0].startswith("node ready: transport dds")
        out = subprocess.run(
            [sys.executable, "-c", DDS_DRIVER, str(domain)],
            capture_output=True,
            text=True,
            timeout=60,
            env=_env(),
        )
        assert out.returncode == 0, out.stderr
        res = json.loads(out.stdout.strip().splitlines()[-1])
        assert res["n"] == 200  # every state answered, in turn
        assert res["stamps"] == [[50, k * 1_000_000] for k in range(2, 202)]
        assert res["names"] == list(NAMES)  # the driver's reversed order came back in the config's order
        assert res["velocity"] == pytest.approx([0.3] * 7)
        rtt = np.array(res["rtt"])
        print(
            f"dds node round trip over processes: p50 {np.median(rtt) * 1e6:.0f} us, p99 {np.percentile(rtt, 99) * 1e6:.0f} us"
        )
        assert np.median(rtt) < 0.02
        # discovery repeats stamp 50.001: a repeat comes out of order, or stale when a reader that
        # matched late got it from the writer's history
        assert node.counts["states"] == 201 and set(node.drops) <= {"out_of_order", "stale"}
    finally:
        node.close()
        transport.close()


def test_dds_graph_on_ros_discovery_info():
    from cyclonedds.core import Policy, Qos
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    from pipeline.runtime.dds_transport import ParticipantEntitiesInfo

    domain = int(np.random.default_rng().integers(100, 230))
    transport = open_transport("dds", domain=domain, namespace="arm", node_name="dodge_test")
    try:
        pub = transport.publisher("joint_command", m.JOINT_STATE)
        transport.subscribe("joint_states", m.JOINT_STATE, lambda rx: None)
        dp = DomainParticipant(domain)
        qos = Qos(
            Policy.Reliability.Reliable(duration(milliseconds=100)),
            Policy.Durability.TransientLocal,
            Policy.History.KeepLast(1),
        )
        reader = DataReader(dp, Topic(dp, "ros_discovery_info", ParticipantEntitiesInfo), qos)
        infos: list = []
        assert _wait_for(lambda: bool(infos.extend(reader.take(10)) or infos), 10.0, 0.02)  # transient local
        info = infos[-1]
        assert bytes(info.gid.data) == transport.participant.guid.bytes  # type: ignore[attr-defined]
        (node,) = info.node_entities_info_seq
        assert (node.node_namespace, node.node_name) == ("/arm", "dodge_test")
        assert [bytes(g.data) for g in node.writer_gid_seq] == [pub._writer.guid.bytes]  # type: ignore[attr-defined]
        assert len(node.reader_gid_seq) == 1
    finally:
        transport.close()


# ------------------------------------------------------------------------------ round trips


@pytest.mark.parametrize("processes", [1, 2])
@pytest.mark.parametrize("kind", ["zenoh", "dds"])
def test_measure_roundtrip(kind, processes):
    r = measure_roundtrip(kind, 300, processes=processes)
    print(f"{kind} echo round trip, {processes} process(es): {r}")
    assert r["lost"] == 0 and r["n"] == 300
    assert 0 < r["p50_us"] < 20_000


def test_measure_roundtrip_in_process():
    r = measure_roundtrip("memory", 200)
    assert r["n"] == 200 and r["p50_us"] < 1000
    with pytest.raises(ConfigError):
        measure_roundtrip("memory", 10, processes=2)
