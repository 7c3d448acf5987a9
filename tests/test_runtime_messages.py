"""pipeline.runtime.messages: the records <-> ROS 2 CDR, checked with rosbags' own deserializer."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.errors import DataError
from pipeline.runtime import messages as m
from pipeline.runtime.messages import MessageError

NAMES = tuple(f"joint_a{i}" for i in range(1, 8))
STOCK = get_typestore(Stores.ROS2_JAZZY)  # an independent store: the stock definitions, not ours
T = STOCK.types

# RIHS01 hashes as ROS 2 Jazzy publishes them (rmw_zenoh key expressions in its docs and in the wild).
KNOWN_HASHES = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "sensor_msgs/msg/Imu": "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b",
}


def _state(stamp: float = 12.5) -> JointState:
    return JointState(stamp, np.linspace(-1.0, 1.0, 7), np.arange(7) * 0.1)


def _stock_joint_state(names, position, velocity, sec=3, nanosec=5) -> bytes:
    msg = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=""
        ),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.zeros(0),
    )
    return bytes(STOCK.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def _stock_pose(x, y, z, qx, qy, qz, qw, frame="base", sec=1, nanosec=0) -> bytes:
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )
    return bytes(STOCK.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


# ------------------------------------------------------------------------------ type names


@pytest.mark.parametrize("typename", sorted(KNOWN_HASHES))
def test_type_hash_matches_the_published_ros2_hashes(typename):
    assert m.type_hash(typename) == KNOWN_HASHES[typename]
    assert m.type_hash(typename) == STOCK.hash_rihs01(typename)


def test_dds_type_name_and_unknown_type():
    assert m.dds_type_name("sensor_msgs/msg/JointState") == "sensor_msgs::msg::dds_::JointState_"
    assert m.dds_type_name(m.DIAGNOSTIC_ARRAY) == "diagnostic_msgs::msg::dds_::DiagnosticArray_"
    with pytest.raises(DataError, match="pkg/msg/Name"):
        m.dds_type_name("JointState")
    with pytest.raises(DataError, match="unknown ROS 2 message type"):
        m.type_hash("nope_msgs/msg/Nothing")


# ------------------------------------------------------------------------------ joint states


def test_joint_state_and_command_decode_with_stock_rosbags():
    data = m.encode_joint_state(_state(), NAMES)
    msg = STOCK.deserialize_cdr(data, "sensor_msgs/msg/JointState")
    assert list(msg.name) == list(NAMES)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 500_000_000)
    np.testing.assert_array_equal(msg.position, _state().position)
    np.testing.assert_array_equal(msg.velocity, _state().velocity)
    assert len(msg.effort) == 0
    cmd = JointCommand(7.25, np.ones(7), -np.ones(7))
    msg = STOCK.deserialize_cdr(m.encode_command(cmd, NAMES), "sensor_msgs/msg/JointState")
    np.testing.assert_array_equal(msg.position, np.ones(7))
    np.testing.assert_array_equal(msg.velocity, -np.ones(7))
    back = m.decode_command(m.encode_command(cmd, NAMES), NAMES)
    assert back.stamp == 7.25 and np.array_equal(back.velocity, cmd.velocity)


def test_joint_state_from_a_stock_message_reordered_by_name():
    order = [6, 0, 5, 1, 4, 2, 3]
    pos, vel = np.arange(7.0), np.arange(7.0) + 10
    data = _stock_joint_state([NAMES[i] for i in order], pos[order], vel[order], sec=3, nanosec=5)
    state = m.decode_joint_state(data, NAMES)
    np.testing.assert_array_equal(state.position, pos)
    np.testing.assert_array_equal(state.velocity, vel)
    assert state.stamp == pytest.approx(3.000000005, abs=1e-12)


def test_joint_messages_are_the_stock_serializers_bytes():
    """The joint state / command encoder writes rosbags' fixed layout by offsets (no per-message
    rosbags call): its bytes must equal the stock serializer's for any names, frame, stamp and
    values, and the decoder's fast read must agree with the stock parser, falling back to it for
    any other layout (effort filled, another frame, names reordered, padding not zero)."""
    rng = np.random.default_rng(11)
    for k in range(300):
        n = int(rng.integers(1, 9))
        names = tuple(f"j{'x' * int(rng.integers(0, 6))}{i}" for i in range(n))
        frame = ["", "base", "base_link_ü", "abc"][k % 4]
        stamp = float(rng.uniform(-1e6, 2e9))
        pos, vel = rng.normal(size=n) * 3, rng.normal(size=n)
        ours = m.encode_command(JointCommand(stamp, pos, vel), names, frame)
        sec, nanosec = m.stamp_to_time(stamp)
        msg = T["sensor_msgs/msg/JointState"](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame
            ),
            name=list(names),
            position=pos,
            velocity=vel,
            effort=np.zeros(0),
        )
        assert ours == bytes(STOCK.serialize_cdr(msg, "sensor_msgs/msg/JointState")), k
        back = m.decode_joint_state(ours, names)
        np.testing.assert_array_equal(back.position, pos)
        np.testing.assert_array_equal(back.velocity, vel)
        assert back.stamp == m.time_to_stamp(sec, nanosec)
    # other layouts go through the stock parser and give the same values
    pos, vel = np.arange(7.0), np.arange(7.0) - 3
    with_effort = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=4, nanosec=7), frame_id=""
        ),
        name=list(NAMES),
        position=pos,
        velocity=vel,
        effort=np.ones(7),
    )
    data = bytes(STOCK.serialize_cdr(with_effort, "sensor_msgs/msg/JointState"))
    got = m.decode_joint_state(data, NAMES)
    np.testing.assert_array_equal(got.position, pos)
    np.testing.assert_array_equal(got.velocity, vel)
    plain = bytearray(m.encode_joint_state(JointState(4.0, pos, vel), NAMES))
    plain[17] = 0x55  # a padding byte after the empty frame id's NUL: legal CDR, not our layout
    assert m._joint_layout(NAMES, "").read(bytes(plain)) is None
    got = m.decode_joint_state(bytes(plain), NAMES)
    np.testing.assert_array_equal(got.position, pos)


@pytest.mark.parametrize(
    ("names", "position", "velocity", "reason"),
    [
        (NAMES[:6], np.zeros(6), np.zeros(6), "wrong_names"),
        ((*NAMES[:6], "elbow"), np.zeros(7), np.zeros(7), "wrong_names"),
        ((*NAMES[:6], NAMES[0]), np.zeros(7), np.zeros(7), "wrong_names"),
        (NAMES, np.zeros(6), np.zeros(7), "wrong_length"),
        (NAMES, np.zeros(7), np.zeros(0), "wrong_length"),
        (NAMES, np.r_[np.zeros(6), np.nan], np.zeros(7), "nonfinite"),
        (NAMES, np.zeros(7), np.r_[np.inf, np.zeros(6)], "nonfinite"),
    ],
)
def test_bad_joint_states_are_refused_with_their_reason(names, position, velocity, reason):
    with pytest.raises(MessageError) as e:
        m.decode_joint_state(_stock_joint_state(names, position, velocity), NAMES)
    assert e.value.reason == reason
    assert isinstance(e.value, DataError)


def test_every_truncation_and_garbage_is_refused():
    payloads = {
        m.JOINT_STATE: m.encode_joint_state(_state(), NAMES),
        m.POSE_STAMPED: m.encode_tracker_frame(
            TrackerFrame("box", 1.0, np.ones(3), np.array([1.0, 0, 0, 0])), "base"
        ),
        m.DIAGNOSTIC_ARRAY: m.encode_status(
            {"mode": "run", "x": 1.5}, message="running", hardware_id="/dodge"
        ),
    }
    for typename, data in payloads.items():
        for k in range(len(data)):
            with pytest.raises(MessageError) as e:
                m.deserialize(data[:k], typename)
            assert e.value.reason == "truncated", (typename, k)
        with pytest.raises(MessageError) as e:
            m.deserialize(data + b"\x00" * 8, typename)
        assert e.value.reason == "malformed"
        with pytest.raises(MessageError) as e:
            m.deserialize(b"\x07\x07\x00\x00" + data[4:], typename)
        assert e.value.reason == "malformed"
    with pytest.raises(MessageError) as e:
        m.deserialize("not bytes", m.JOINT_STATE)  # type: ignore[arg-type]
    assert e.value.reason == "malformed"


def test_random_bytes_never_escape_as_another_exception():
    rng = np.random.default_rng(7)
    base = m.encode_joint_state(_state(), NAMES)
    for i in range(3000):
        if i % 2:
            data = rng.bytes(int(rng.integers(0, 300)))
        else:
            data = bytearray(base)
            for _ in range(int(rng.integers(1, 4))):
                data[int(rng.integers(0, len(data)))] = int(rng.integers(0, 256))
            data = bytes(data)
        try:
            m.decode_joint_state(data, NAMES)
        except MessageError as e:
            assert e.reason in m.REASONS


def test_big_endian_cdr_is_read():
    msg = STOCK.deserialize_cdr(m.encode_joint_state(_state(), NAMES), "sensor_msgs/msg/JointState")
    data = bytes(STOCK.serialize_cdr(msg, "sensor_msgs/msg/JointState", little_endian=False))
    assert data[:2] == b"\x00\x00"
    np.testing.assert_array_equal(m.decode_joint_state(data, NAMES).position, _state().position)


# ------------------------------------------------------------------------------------ poses


def test_pose_quaternion_order_and_normalisation():
    data = _stock_pose(1.0, 2.0, 3.0, 0.0, 0.0, 2.0, 0.0, frame="base", sec=4, nanosec=250_000_000)
    frame = m.decode_tracker_frame(data, "box", "base")
    assert frame.name == "box" and frame.stamp == 4.25
    np.testing.assert_array_equal(frame.position, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(frame.orientation, [0.0, 0.0, 0.0, 1.0])  # w x y z, unit
    out = TrackerFrame("box", 4.25, np.array([1.0, 2, 3]), np.array([0.9, 0.1, 0.2, 0.3]))
    msg = STOCK.deserialize_cdr(m.encode_tracker_frame(out, "base"), "geometry_msgs/msg/PoseStamped")
    o = msg.pose.orientation
    assert (o.x, o.y, o.z, o.w) == (0.1, 0.2, 0.3, 0.9)
    assert msg.header.frame_id == "base"


@pytest.mark.parametrize(
    ("pose", "frame", "reason"),
    [
        ((0, 0, 0, 0, 0, 0, 0), "base", "bad_quaternion"),
        ((0, 0, 0, 1e-9, 0, 0, 0), "base", "bad_quaternion"),
        ((np.nan, 0, 0, 0, 0, 0, 1), "base", "nonfinite"),
        ((0, 0, 0, 0, np.inf, 0, 1), "base", "nonfinite"),
        ((0, 0, 0, 0, 0, 0, 1), "world", "wrong_frame"),
    ],
)
def test_bad_poses_are_refused(pose, frame, reason):
    with pytest.raises(MessageError) as e:
        m.decode_tracker_frame(_stock_pose(*pose, frame=frame), "box", "base")
    assert e.value.reason == reason


def test_target_round_trip_and_frame_not_checked_when_not_given():
    stamp, position = m.decode_target(_stock_pose(0.4, -0.1, 0.3, 0, 0, 0, 1, frame="anything", sec=2))
    assert stamp == 2.0
    np.testing.assert_array_equal(position, [0.4, -0.1, 0.3])
    msg = STOCK.deserialize_cdr(
        m.encode_target(np.array([1.0, 2.0, 3.0]), 1.5, "base"), "geometry_msgs/msg/PoseStamped"
    )
    assert msg.pose.position.z == 3.0 and msg.pose.orientation.w == 1.0


# ------------------------------------------------------------------------------ stamps, status


@pytest.mark.parametrize(
    ("stamp", "sec", "nanosec"),
    [(0.0, 0, 0), (1.5, 1, 500_000_000), (-0.5, -1, 500_000_000), (12.000000001, 12, 1), (1e-9, 0, 1)],
)
def test_stamps(stamp, sec, nanosec):
    assert m.stamp_to_time(stamp) == (sec, nanosec)
    assert m.time_to_stamp(sec, nanosec) == pytest.approx(stamp, abs=1e-12)


def test_bad_stamps():
    with pytest.raises(MessageError) as e:
        m.time_to_stamp(1, 1_000_000_000)
    assert e.value.reason == "bad_stamp"
    with pytest.raises(MessageError) as e:
        m.stamp_to_time(float("nan"))
    assert e.value.reason == "nonfinite"
    data = _stock_joint_state(NAMES, np.zeros(7), np.zeros(7), sec=1, nanosec=2_000_000_000)
    with pytest.raises(MessageError) as e:
        m.decode_joint_state(data, NAMES)
    assert e.value.reason == "bad_stamp"


def test_status_is_a_stock_diagnostic_array():
    data = m.encode_status(
        {"mode": "run", "latency_us": 123.456789, "drops": 3},
        level="WARN",
        message="m",
        hardware_id="/ns/dodge",
        stamp=2.5,
    )
    msg = STOCK.deserialize_cdr(data, "diagnostic_msgs/msg/DiagnosticArray")
    assert len(msg.status) == 1
    s = msg.status[0]
    assert s.level == T["diagnostic_msgs/msg/DiagnosticStatus"].WARN
    assert (s.name, s.message, s.hardware_id) == ("dodge", "m", "/ns/dodge")
    assert {kv.key: kv.value for kv in s.values} == {"mode": "run", "latency_us": "123.457", "drops": "3"}
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 500_000_000)
    back = m.decode_status(data)
    assert back["level"] == "WARN" and back["values"]["mode"] == "run"
    with pytest.raises(DataError, match="status level"):
        m.encode_status({}, level="FINE")


def test_encoders_refuse_bad_records():
    with pytest.raises(MessageError) as e:
        m.encode_command(JointCommand(0.0, np.zeros(6), np.zeros(7)), NAMES)
    assert e.value.reason == "wrong_length"
    with pytest.raises(MessageError) as e:
        m.encode_command(JointCommand(0.0, np.full(7, np.nan), np.zeros(7)), NAMES)
    assert e.value.reason == "nonfinite"
    with pytest.raises(ValueError, match="unknown message error reason"):
        MessageError("because", "x")
