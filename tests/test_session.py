"""Sessions recorded: a synthetic session of the built-in LWR 4+ (a few hundred joint states,
commands, two tracked boxes, statuses, raw CDR), read back with the ``mcap`` reader and every
message decoded with the schema its channel carries; the flange path read back by ``pipeline
ingest``; the session page in headless Chromium."""

from __future__ import annotations

import json
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore

from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.errors import ConfigError, DataError
from pipeline.ingest.sources import read_source
from pipeline.report.browser import find_chromium, load_page
from pipeline.report.session import read_session, session_report
from pipeline.robots import builtin_robot
from pipeline.runtime.live import LiveSnapshot, LiveView
from pipeline.runtime.live_scene import ObstacleView
from pipeline.runtime.session import FLANGE, JOINT_STATES, SessionRecorder

pytestmark = pytest.mark.timeout(60)

N = 400  # joint states at 1 kHz
T_START = 12.5  # robot clock at the first state [s]
LOG0 = 1_766_000_000_000_000_000  # host clock at the first state [ns]
ENV = {
    "box": {"half_axes": [0.1, 0.08, 0.05], "powers": [4, 4, 2], "eta": [1.2, 1.2, 1.3]},
    "box1": {"half_axes": [0.06, 0.06, 0.06], "powers": [2, 2, 2], "eta": [1.1, 1.1, 1.1]},
}


def _q(i: int) -> np.ndarray:
    return 0.4 * np.sin(0.9 * np.arange(1, 8) + 6.0 * i * 1e-3)


def _fk(model: mujoco.MjModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, d.site_xmat[0])
    return np.array(d.site_xpos[0]), quat


@pytest.fixture(scope="module")
def arm() -> tuple[mujoco.MjModel, tuple[str, ...]]:
    spec = builtin_robot("lwr4")
    return mujoco.MjModel.from_xml_string(spec.mjcf), spec.joints


def record(path: Path, model: mujoco.MjModel, joints: tuple[str, ...], *, live: bool) -> SessionRecorder:
    """A synthetic session: states every 1 ms (one 3 ms gap), a command 150–210 µs after each,
    two boxes at 250 Hz, a status every 10 ms (dodging 100–200 ms, a watchdog trip 250–280 ms)
    and, when ``live``, the live view logging into the same file."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    rec = SessionRecorder(
        path,
        joints=joints,
        model=model,
        site="ee",
        obstacles=ENV,
        metadata={"robot": "lwr4", "period_s": "0.001"},
    )
    view = None
    if live:
        obstacles = [
            ObstacleView(n, tuple(e["half_axes"]), tuple(e["powers"]), tuple(e["eta"]))
            for n, e in ENV.items()
        ]
        view = LiveView(model, port=None, context=rec.context, site="ee", obstacles=obstacles, rate_hz=60)
    assert not path.exists(), "the file appears only when the recorder closes"
    k = 0
    for i in range(N):
        k += 3 if i == 200 else 1  # one late state: a 3 ms period
        stamp = T_START + k * 1e-3
        log = LOG0 + k * 1_000_000
        q = _q(i)
        rec.joint_state(JointState(stamp, q, np.full(7, 0.1)), log_ns=log)
        rec.joint_command(JointCommand(stamp, q + 1e-3, np.zeros(7)), log_ns=log + 150_000 + (i % 7) * 10_000)
        if i % 4 == 0:
            for j, name in enumerate(ENV):
                p = np.array([0.9 - 0.5 * i * 1e-3, 0.2 * j, 0.6])
                rec.tracker_frame(TrackerFrame(name, stamp - 0.004, p, np.array([1.0, 0, 0, 0])), log_ns=log)
        if i % 10 == 0:
            status = {"mode": "dynamic", "ticks": i, "dodging": int(100 <= i < 200), "watchdog": "ok"}
            if 250 <= i < 280:
                status["watchdog"] = "tracker_stale"
            rec.status(status, log_ns=log)
        if i == 5:  # one message as it came off the wire
            T = ts.types
            msg = T["std_msgs/msg/String"](data="hello")
            rec.raw(
                "chatter",
                "std_msgs/msg/String",
                bytes(ts.serialize_cdr(msg, "std_msgs/msg/String")),
                log_ns=log,
            )
        if view is not None:
            view.offer(
                LiveSnapshot(
                    stamp,
                    q=q,
                    obstacle_pos=np.array([[0.9, 0, 0.6], [0.9, 0.2, 0.6]]),
                    obstacle_quat=np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]),
                    clearance=np.full(len(view.link_names), 0.3),
                    gamma=np.array([4.0, 6.0]),
                )
            )
            if i % 20 == 0:
                time.sleep(0.02)  # let the 60 Hz view take a few snapshots
    if view is not None:
        view.close()
        assert not view.errors, view.errors
    rec.close()
    assert not rec.errors, rec.errors
    return rec


def _decoders(schema: object) -> object:
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)  # type: ignore[attr-defined]
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))  # type: ignore[attr-defined]


def test_session_decodes_with_its_schemas(
    tmp_path: Path, arm: tuple[mujoco.MjModel, tuple[str, ...]]
) -> None:
    model, joints = arm
    path = tmp_path / "session.mcap"
    rec = record(path, model, joints, live=True)
    assert path.is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["session.mcap"], "a temporary file was left behind"
    ros2 = DecoderFactory()
    counts: dict[str, int] = {}
    flange, states = [], []
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["session"]
        classes: dict[int, object] = {}
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.message_encoding == "cdr":
                assert schema is not None and schema.encoding == "ros2msg"
                dec = ros2.decoder_for("cdr", schema)
                assert dec is not None
                m = dec(message.data)
                if channel.topic == FLANGE:
                    p, q = m.pose.position, m.pose.orientation
                    flange.append((message.log_time, [p.x, p.y, p.z], [q.w, q.x, q.y, q.z]))
                elif channel.topic == JOINT_STATES:
                    assert list(m.name) == list(joints)
                    states.append((message.log_time, np.array(m.position)))
                elif channel.topic == "dodge/status":  # the node's type: a DiagnosticArray
                    assert {kv.key: kv.value for kv in m.status[0].values}["mode"] == "dynamic"
            elif channel.message_encoding == "protobuf":
                assert schema is not None and schema.encoding == "protobuf"
                cls = classes.setdefault(schema.id, _decoders(schema))
                pb = cls.FromString(message.data)  # type: ignore[attr-defined]
                if channel.topic == "live/scene":
                    ids = {e.id for e in pb.entities}
                    assert {"envelope/box", "envelope/box1"} <= ids
                    assert sum(i.startswith("geom/") for i in ids) == model.ngeom
            else:
                assert channel.message_encoding == "json"
                json.loads(message.data)
    expected = {k: v for k, v in rec.written.items()}
    assert {k: counts[k] for k in expected} == expected
    assert counts["joint_states"] == counts["joint_command"] == counts[FLANGE] == N
    assert counts["obstacles/box/pose"] == counts["obstacles/box1/pose"] == N // 4
    assert counts["chatter"] == 1
    assert {"live/scene", "live/tf", "live/motion", "live/gamma", "live/clearance"} <= set(counts)
    assert json.loads(meta["joints"]) == list(joints) and meta["dropped"] == "0"
    assert json.loads(meta["obstacles"]) == ENV
    # the flange stream is the forward kinematics of each recorded state, same log time
    assert [f[0] for f in flange] == [s[0] for s in states]
    for (_, p, q), (_, qpos) in zip(flange, states, strict=True):
        p_ref, q_ref = _fk(model, qpos)
        np.testing.assert_allclose(p, p_ref, atol=1e-12)
        np.testing.assert_allclose(np.abs(np.dot(q, q_ref)), 1.0, atol=1e-12)


def test_ingest_reads_the_flange_path(tmp_path: Path, arm: tuple[mujoco.MjModel, tuple[str, ...]]) -> None:
    """``pipeline ingest SESSION.mcap --topic flange/pose`` on a session of ROS 2 topics."""
    from pipeline.cli import main

    model, joints = arm
    path = tmp_path / "session.mcap"
    record(path, model, joints, live=False)
    (stream,) = read_source(str(path), "flange/pose", None)
    ref = np.array([_fk(model, _q(i))[0] for i in range(N)])
    assert stream.stamps == "header" and stream.msgtype == "geometry_msgs/msg/PoseStamped"
    np.testing.assert_allclose(stream.x, ref, atol=1e-9, rtol=0)
    assert stream.t[-1] == pytest.approx((N + 2 - 1) * 1e-3, abs=1e-9)  # robot clock, the 3 ms gap
    assert main(["ingest", str(path), "--topic", "flange/pose", "-o", str(tmp_path / "demos.npz")]) in (
        0,
        None,
    )
    assert (tmp_path / "demos.npz").is_file()


def test_ingest_reads_the_flange_path_beside_the_live_view(
    tmp_path: Path, arm: tuple[mujoco.MjModel, tuple[str, ...]]
) -> None:
    model, joints = arm
    path = tmp_path / "session.mcap"
    record(path, model, joints, live=True)
    (stream,) = read_source(str(path), "flange/pose", None)
    ref = np.array([_fk(model, _q(i))[0] for i in range(N)])
    np.testing.assert_allclose(stream.x, ref, atol=1e-9, rtol=0)


def test_the_report_reader_reads_the_flange_path_beside_the_live_view(
    tmp_path: Path, arm: tuple[mujoco.MjModel, tuple[str, ...]]
) -> None:
    model, joints = arm
    path = tmp_path / "session.mcap"
    record(path, model, joints, live=True)
    s = read_session(path)
    ref = np.array([_fk(model, _q(i))[0] for i in range(N)])
    np.testing.assert_allclose(s.flange, ref, atol=1e-9, rtol=0)
    assert set(s.obstacles) == set(ENV)


def test_queue_full_drops_the_oldest_and_counts(
    tmp_path: Path, arm: tuple[mujoco.MjModel, tuple[str, ...]]
) -> None:
    model, joints = arm
    rec = SessionRecorder(tmp_path / "s.mcap", joints=joints, queue=8)
    for i in range(500):
        rec.joint_state(JointState(1.0 + i * 1e-3, _q(i), np.zeros(7)))
    rec.close()
    assert rec.dropped + rec.written["joint_states"] == 500
    assert rec.dropped > 0
    with open(tmp_path / "s.mcap", "rb") as fh:
        reader = make_reader(fh)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["session"]
        n = sum(1 for _ in reader.iter_messages(topics=["joint_states"]))
    assert int(meta["dropped"]) == rec.dropped and n == rec.written["joint_states"]
    with pytest.raises(DataError, match="closed"):
        rec.joint_state(JointState(9.0, _q(0), np.zeros(7)))


def test_recorder_errors(tmp_path: Path, arm: tuple[mujoco.MjModel, tuple[str, ...]]) -> None:
    model, joints = arm
    with pytest.raises(ConfigError, match="site"):
        SessionRecorder(tmp_path / "a.mcap", joints=joints, model=model)
    with pytest.raises(ConfigError, match="no joint"):
        SessionRecorder(tmp_path / "a.mcap", joints=("nope",), model=model, site="ee")
    rec = SessionRecorder(tmp_path / "a.mcap", joints=joints)
    rec.raw("x", "no_pkg/msg/Nothing", b"\x00\x01\x00\x00")
    rec.joint_state(JointState(1.0, np.zeros(3), np.zeros(3)))  # wrong length: refused, not fatal
    rec.joint_state(JointState(1.0, np.zeros(7), np.zeros(7)))
    rec.close()
    assert len(rec.errors) == 2 and "no_pkg/msg/Nothing" in rec.errors[0] and "7 joints" in rec.errors[1]
    assert rec.written["joint_states"] == 1
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())


@pytest.mark.skipif(find_chromium() is None, reason="chromium is not installed (apt-get install chromium)")
def test_session_page_in_chromium(tmp_path: Path, arm: tuple[mujoco.MjModel, tuple[str, ...]]) -> None:
    model, joints = arm
    path = tmp_path / "session.mcap"
    record(path, model, joints, live=True)
    out = tmp_path / "session.html"
    m = session_report(path, out)
    # the figures the synthetic session was built with
    assert m["joint_states"] == N and m["commands"] == N and m["latency"]["matched"] == N
    assert m["latency"]["p50_ms"] == pytest.approx(0.18, abs=1e-6)
    assert m["latency"]["max_ms"] == pytest.approx(0.21, abs=1e-6)
    assert m["period_error"]["max_ms"] == pytest.approx(2.0, abs=1e-6)  # the one 3 ms period
    assert m["period_error"]["p50_ms"] == pytest.approx(0.0, abs=1e-6)
    assert m["dodges"] == 1 and m["dodge_s"] == pytest.approx(
        0.102, abs=1e-9
    )  # 100 <= i < 200; the gap at i = 200
    assert m["watchdog_events"] == 2
    assert m["obstacles"]["box"]["samples"] == N // 4 and m["obstacles"]["box"]["min_gamma"] > 1
    assert set(m["min_clearance_m"]) and all(v == pytest.approx(0.3) for v in m["min_clearance_m"].values())
    shapes = "JSON.stringify(document.getElementById('fig-timeline').layout.shapes.map(s => s.type))"
    res = load_page(out, timeout=60, script=shapes)
    assert res.ready == "1", res.errors
    # the dodge shaded, the watchdog's trip and its return marked
    assert json.loads(res.script_result) == ["rect", "line", "line"]
    assert res.errors == [] and res.requests == []
    drawn = {t["id"]: t["n"] for t in res.dom["traces"]}
    assert set(drawn) == {f"fig-{k}" for k in ("timeline", "gamma", "clearance", "top", "latency", "period")}
    assert drawn["fig-timeline"] == 3 + 3 * len(ENV)
    assert all(n >= 1 for n in drawn.values())


def test_report_refuses_what_is_not_a_session(tmp_path: Path) -> None:
    bad = tmp_path / "junk.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(DataError, match="junk.mcap"):
        session_report(bad, tmp_path / "junk.html")
    empty = tmp_path / "empty.mcap"
    SessionRecorder(empty, joints=("a",)).close()
    with pytest.raises(DataError, match="no joint_states"):
        session_report(empty, tmp_path / "empty.html")
    assert not (tmp_path / "junk.html").exists() and not (tmp_path / "empty.html").exists()
