"""The live view over a real WebSocket on 127.0.0.1: a client speaking the Foxglove WebSocket
protocol (advertise -> subscribe -> binary messageData) decodes what the view sends with the
schemas the server advertises (protobuf descriptor sets, JSON)."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from typing import Any

import mujoco
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.asyncio.client import connect

from pipeline.errors import ConfigError
from pipeline.robots import builtin_robot
from pipeline.runtime import live_scene as sc
from pipeline.runtime.live import CHANNELS, LiveSnapshot, LiveView, benchmark_offer
from pipeline.runtime.live_scene import ObstacleView, decimate_mesh, envelope_mesh, model_geoms

pytestmark = pytest.mark.timeout(60)

#: the protocol's old and new names; foxglove-sdk 0.30 accepts only the new one
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]

BOX = ObstacleView(
    "box", half_axes=(0.12, 0.1, 0.06), powers=(4, 4, 2), eta=(1.2, 1.1, 1.3), size=(0.2, 0.16, 0.1)
)
BALL = ObstacleView("ball", half_axes=(0.05, 0.05, 0.05))

#: an arm with every geom kind, a visual-only geom, a mesh and a table on the world body
KINDS_XML = """
<mujoco>
  <asset>
    <mesh name="tetra" vertex="0 0 0  0.1 0 0  0 0.1 0  0 0 0.1"/>
  </asset>
  <worldbody>
    <geom name="table" type="box" size="0.6 0.6 0.02" pos="0.3 0 -0.02"/>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -1"/>
    <body name="base" pos="0 0 0">
      <geom name="g_box" type="box" size="0.05 0.05 0.02"/>
      <body name="l1" pos="0 0 0.05">
        <joint name="j1" type="hinge" axis="0 0 1"/>
        <geom name="g_cyl" type="cylinder" size="0.04 0.1" pos="0 0 0.1"/>
        <geom name="g_visual" type="sphere" size="0.2" contype="0" conaffinity="0"/>
        <body name="l2" pos="0 0 0.2">
          <joint name="j2" type="hinge" axis="0 1 0"/>
          <geom name="g_caps" type="capsule" size="0.03 0.08" pos="0 0 0.1" euler="0 30 0"/>
          <geom name="g_sph" type="sphere" size="0.03" pos="0 0 0.2"/>
          <body name="l3" pos="0 0 0.25">
            <joint name="j3" type="slide" axis="1 0 0"/>
            <geom name="g_ell" type="ellipsoid" size="0.03 0.02 0.01"/>
            <geom name="g_mesh" type="mesh" mesh="tetra"/>
            <site name="tip" pos="0 0 0.05"/>
          </body>
        </body>
      </body>
    </body>
    <body name="thrown" pos="1 0 0.3"><freejoint/><geom name="thrown_geom" type="box" size="0.1 0.1 0.1"/></body>
  </worldbody>
</mujoco>
"""


class _Decoder:
    """Decodes messageData payloads with the schema a channel was advertised with."""

    def __init__(self, channels: list[dict[str, Any]]) -> None:
        self.by_id = {c["id"]: c for c in channels}
        self.classes: dict[int, Any] = {}
        for c in channels:
            if c["encoding"] == "protobuf":
                fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(c["schema"]))
                pool = descriptor_pool.DescriptorPool()
                for f in fds.file:
                    pool.Add(f)
                self.classes[c["id"]] = message_factory.GetMessageClass(
                    pool.FindMessageTypeByName(c["schemaName"])
                )

    def decode(self, cid: int, payload: bytes) -> Any:
        c = self.by_id[cid]
        if c["encoding"] == "json":
            return json.loads(payload)
        return self.classes[cid].FromString(payload)


async def _session(port: int, *, seconds: float, stall_after: float | None = None) -> dict[str, Any]:
    """Connect, subscribe to every advertised channel, collect decoded messages per topic for
    ``seconds`` (without reading after ``stall_after`` s, when given); byte counts too."""
    out: dict[str, Any] = {"messages": {}, "bytes": 0, "subprotocol": None, "channels": []}
    async with connect(
        f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None, close_timeout=0.5
    ) as ws:
        out["subprotocol"] = ws.subprotocol
        info = json.loads(await asyncio.wait_for(ws.recv(), 5))
        assert info["op"] == "serverInfo"
        channels: list[dict[str, Any]] = []
        t0 = time.monotonic()
        while len({c["topic"] for c in channels} & set(CHANNELS)) < len(CHANNELS):
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if msg["op"] == "advertise":
                channels += msg["channels"]
            assert time.monotonic() - t0 < 5, "not every channel advertised"
        out["channels"] = channels
        dec = _Decoder(channels)
        subs = {i + 1: c["id"] for i, c in enumerate(channels)}
        await ws.send(
            json.dumps(
                {"op": "subscribe", "subscriptions": [{"id": s, "channelId": c} for s, c in subs.items()]}
            )
        )
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            if stall_after is not None and time.monotonic() - t0 > stall_after:
                await asyncio.sleep(seconds - (time.monotonic() - t0))
                break
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.2)
            except TimeoutError:
                continue
            if isinstance(raw, str):
                continue
            op, sub, log_ns = struct.unpack_from("<BIQ", raw, 0)
            assert op == 1  # messageData
            cid = subs[sub]
            topic = dec.by_id[cid]["topic"]
            out["bytes"] += len(raw)
            out["messages"].setdefault(topic, []).append((log_ns, dec.decode(cid, raw[13:])))
    return out


def _parse(msg: Any) -> Any:
    """An SDK message (encode-only) decoded with the schema it carries (protobuf descriptor set)."""
    schema = msg.get_schema()
    dec = _Decoder(
        [
            {
                "id": 0,
                "encoding": "protobuf",
                "schemaName": schema.name,
                "schema": base64.b64encode(schema.data),
            }
        ]
    )
    return dec.decode(0, msg.encode())


def _feed(view: LiveView, model: mujoco.MjModel, seconds: float, q_of_t: Any) -> list[float]:
    """Offer 1 kHz snapshots for ``seconds``; the cost of each offer [µs]."""
    costs = []
    t0 = time.monotonic()
    i = 0
    while time.monotonic() - t0 < seconds:
        t = i * 1e-3
        snap = LiveSnapshot(
            stamp=t,
            q=q_of_t(t),
            obstacle_pos=np.array([[0.6 - 0.2 * t, 0.0, 0.3], [0.4, 0.3, 0.5]]),
            obstacle_quat=np.array([[1.0, 0.0, 0.0, 0.0], [np.cos(0.2), 0.0, 0.0, np.sin(0.2)]]),
            target=np.array([0.5, 0.0, 0.4]),
            v_command=np.array([0.1, 0.0, 0.0]),
            v_modulated=np.array([0.05, 0.08, 0.0]),
            clearance=np.linspace(0.1, 0.3, len(view.link_names)),
            gamma=np.array([3.0, 5.0]),
            latency_s=1.5e-4,
            period_error_s=2e-5,
        )
        c0 = time.perf_counter_ns()
        view.offer(snap)
        costs.append((time.perf_counter_ns() - c0) / 1e3)
        i += 1
        time.sleep(0.001)
    return costs


def _q(t: float) -> np.ndarray:
    return 0.3 * np.sin(np.arange(1, 8) * 0.7 + 2.0 * t)


@pytest.fixture(scope="module")
def lwr4() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(builtin_robot("lwr4").mjcf)


def test_view_over_websocket(lwr4: mujoco.MjModel) -> None:
    """Every channel decodes; the scene has one entity per collision geom, obstacle and envelope;
    the transforms hold every link at the forward kinematics of the last q offered."""
    view = LiveView(lwr4, port=0, site="ee", obstacles=[BOX, BALL], rate_hz=60)
    try:
        assert view.port and view.port > 0

        async def run() -> tuple[dict[str, Any], list[float]]:
            task = asyncio.create_task(_session(view.port or 0, seconds=1.5))
            await asyncio.sleep(0.3)
            costs = await asyncio.to_thread(_feed, view, lwr4, 0.8, _q)
            return await task, costs

        got, costs = asyncio.run(run())
    finally:
        view.close()
    assert got["subprotocol"] == "foxglove.sdk.v1"
    assert not view.errors, view.errors
    msgs = got["messages"]
    assert set(CHANNELS) <= set(msgs), f"no messages on {set(CHANNELS) - set(msgs)}"
    enc = {c["topic"]: (c["encoding"], c["schemaName"]) for c in got["channels"]}
    assert enc["live/scene"] == ("protobuf", "foxglove.SceneUpdate")
    assert enc["live/tf"] == ("protobuf", "foxglove.FrameTransforms")

    # the static scene: one entity per collision geom of the arm, per obstacle and per envelope
    scene = msgs["live/scene"][-1][1]
    ids = {e.id: e for e in scene.entities}
    geoms = [
        mujoco.mj_id2name(lwr4, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
        for g in range(lwr4.ngeom)
        if lwr4.geom_contype[g] or lwr4.geom_conaffinity[g]
    ]
    expected = {f"geom/{g}" for g in geoms} | {"obstacle/box", "envelope/box", "envelope/ball"}
    assert set(ids) == expected
    assert len(scene.entities) == len(expected)
    for g in range(lwr4.ngeom):
        e = ids[f"geom/{mujoco.mj_id2name(lwr4, mujoco.mjtObj.mjOBJ_GEOM, g)}"]
        assert e.frame_id == mujoco.mj_id2name(lwr4, mujoco.mjtObj.mjOBJ_BODY, int(lwr4.geom_bodyid[g]))
        assert e.frame_locked
        n_prims = len(e.cubes) + len(e.cylinders) + len(e.spheres) + len(e.triangles)
        assert n_prims >= 1
    # the envelope mesh lies on Γ = 1 of the η-scaled superquadric
    tri = ids["envelope/box"].triangles[0]
    P = np.array([[p.x, p.y, p.z] for p in tri.points])
    gamma = np.sum((P / (np.array(BOX.eta) * np.array(BOX.half_axes))) ** np.array(BOX.powers), axis=1)
    np.testing.assert_allclose(gamma, 1.0, atol=1e-9)
    assert len(tri.indices) % 3 == 0 and max(tri.indices) < len(P)
    assert ids["envelope/box"].frame_id == "obstacle/box"

    # the transforms: every link and obstacle frame, at the kinematics of the last snapshot sent
    tf_log, tf = msgs["live/tf"][-1]
    frames = {t.child_frame_id: t for t in tf.transforms}
    bodies = {mujoco.mj_id2name(lwr4, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, lwr4.nbody)}
    assert set(frames) == bodies | {"obstacle/box", "obstacle/ball"}
    assert {t.parent_frame_id for t in tf.transforms} == {"world"}
    timing = {ns: m for ns, m in msgs["live/timing"]}
    stamp = timing[tf_log]["stamp"]
    d = mujoco.MjData(lwr4)
    d.qpos[:] = _q(stamp)
    mujoco.mj_kinematics(lwr4, d)
    for b in range(1, lwr4.nbody):
        t = frames[mujoco.mj_id2name(lwr4, mujoco.mjtObj.mjOBJ_BODY, b)]
        np.testing.assert_allclose([t.translation.x, t.translation.y, t.translation.z], d.xpos[b], atol=1e-12)
        np.testing.assert_allclose(
            [t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z], d.xquat[b], atol=1e-12
        )
    # the motion: trail along the flange site, both arrows; plots with named fields
    motion = {e.id: e for e in msgs["live/motion"][-1][1].entities}
    assert {"trail", "target", "v_command", "v_modulated"} <= set(motion)
    last = motion["trail"].lines[0].points[-1]
    np.testing.assert_allclose([last.x, last.y, last.z], d.site_xpos[0], atol=1e-12)
    assert len(motion["v_modulated"].arrows) == 1
    assert set(msgs["live/clearance"][-1][1]) == set(view.link_names)
    assert msgs["live/gamma"][-1][1] == {"box": 3.0, "ball": 5.0}
    assert timing[tf_log]["watchdog"] == 0 and timing[tf_log]["latency_ms"] == pytest.approx(0.15)
    # decimated: about rate_hz snapshots a second of the ~1 kHz offered
    assert 10 <= view.accepted <= 0.8 * 60 + 5
    assert np.median(costs) < 50.0, f"offer p50 {np.median(costs):.1f} µs"


def test_stalled_viewer_stalls_nothing(lwr4: mujoco.MjModel) -> None:
    """A viewer that subscribes to everything and then stops reading: the encoder keeps its pace
    (the server drops the client's backlog) and offer() stays a matter of microseconds."""
    view = LiveView(lwr4, port=0, obstacles=[BOX, BALL], rate_hz=60, trail=4000)
    # a full trail from the start: every motion message is ~100 kB, 60 a second
    view._trail.extend(np.random.default_rng(0).normal(size=(4000, 3)))
    try:

        async def run() -> tuple[dict[str, Any], list[float], int]:
            task = asyncio.create_task(_session(view.port or 0, seconds=3.0, stall_after=0.3))
            await asyncio.sleep(0.5)
            sent0 = view.sent
            costs = await asyncio.to_thread(_feed, view, lwr4, 2.0, _q)
            return await task, costs, view.sent - sent0

        got, costs, sent = asyncio.run(run())
    finally:
        view.close()
    assert not view.errors, view.errors
    # ~120 frames in 2 s at 60 Hz, each with a 4000-point trail (~100 kB): far more than the client read
    assert sent >= 60, f"the encoder sent only {sent} frames in 2 s"
    assert view.dropped == 0
    # what the stalled client was sent exceeds any socket buffer (so the server had to drop)
    trail = np.array(view._trail)
    one = sc.motion_update(
        sc.timestamp(0), trail=trail, target=None, flange=None, v_command=None, v_modulated=None
    )
    assert sent * len(one.encode()) > 8e6
    assert got["bytes"] < 2e6
    c = np.array(costs)
    assert np.median(c) < 50.0, f"offer p50 {np.median(c):.1f} µs"
    assert c.max() < 50_000.0, f"offer max {c.max():.0f} µs"


def test_geom_kinds_and_table() -> None:
    """Every collision geom kind of any MJCF is drawn in its body's frame; visual-only geoms, planes
    and free bodies (thrown boxes) are not part of the arm; the world's box is the table."""
    m = mujoco.MjModel.from_xml_string(KINDS_XML)
    robot, world = model_geoms(m)
    assert [g.name for g in robot] == ["g_box", "g_cyl", "g_caps", "g_sph", "g_ell", "g_mesh"]
    assert [g.name for g in world] == ["table"]
    view = LiveView(m, port=None, site="tip", obstacles=[BOX])
    try:
        ents = {e.id: e for e in _parse(view.scene()).entities}
        assert view.joints == ("j1", "j2", "j3")
        assert view.body_names == ("base", "l1", "l2", "l3")
    finally:
        view.close()
    assert set(ents) == {f"geom/{g.name}" for g in robot} | {"world/table", "obstacle/box", "envelope/box"}
    assert len(ents["geom/g_caps"].cylinders) == 1 and len(ents["geom/g_caps"].spheres) == 2
    assert ents["geom/g_ell"].spheres[0].size.y == pytest.approx(0.04)
    mesh = ents["geom/g_mesh"].triangles[0]
    assert len(mesh.points) == 4 and len(mesh.indices) == 12  # the tetrahedron's 4 faces
    assert ents["geom/g_mesh"].frame_id == "l3"
    assert ents["world/table"].frame_id == "world"
    assert ents["geom/g_cyl"].cylinders[0].size.z == pytest.approx(0.2)


def test_decimate_and_envelope() -> None:
    V, F = envelope_mesh((0.2, 0.1, 0.05), (6, 4, 2), n_lat=60, n_lon=120)
    assert len(F) == 2 * 60 * 120
    V2, F2 = decimate_mesh(V, F, 1500)
    assert 0 < len(F2) <= 1500
    assert F2.max() < len(V2)
    assert np.all(np.abs(V2).max(axis=0) <= np.array([0.2, 0.1, 0.05]) + 1e-12)
    same_V, same_F = decimate_mesh(V, F, len(F))
    assert same_F is F or np.array_equal(same_F, F)


def test_errors(lwr4: mujoco.MjModel) -> None:
    with pytest.raises(ConfigError, match="rate"):
        LiveView(lwr4, port=None, rate_hz=1000)
    with pytest.raises(ConfigError, match="no site"):
        LiveView(lwr4, port=None, site="nope")
    view = LiveView(lwr4, port=0)
    try:
        with pytest.raises(ConfigError, match="cannot listen"):
            LiveView(lwr4, port=view.port)
    finally:
        view.close()


def test_offer_benchmark_runs(lwr4: mujoco.MjModel) -> None:
    """The benchmark function itself (numbers are reported, not asserted: the machine is shared)."""
    view = LiveView(lwr4, port=None, obstacles=[BOX, BALL], rate_hz=60)
    try:
        r = benchmark_offer(view, 2000, period_s=0.0)
    finally:
        view.close()
    assert r["n"] == 2000 and 1 <= r["kept"] <= 2000
    assert r["p50_us"] <= r["p99_us"] <= r["max_us"]


def test_envelope_is_the_avoidance_gamma() -> None:
    """The mesh of an obstacle's view lies on Γ = 1 of the avoidance package's own Γ (η-scaled),
    posed by the obstacle's Γ frame (centre, rotation) as the live view's transform poses it."""
    from pipeline.avoidance.obstacle import Obstacle
    from pipeline.geometry.superquadric import Superquadric

    q = np.array([np.cos(0.3), 0.2, -0.4, np.sin(0.3)])
    q /= np.linalg.norm(q)
    ob = Obstacle(
        shape=Superquadric(half_axes=(0.12, 0.08, 0.05), powers=(4, 6, 2)),
        position=(0.5, -0.1, 0.3),
        orientation=tuple(q),
        safety_factor=(1.2, 1.1, 1.3),
    )
    view = ObstacleView.from_obstacle("box", ob, size=(0.2, 0.1, 0.08))
    assert view.as_dict()["eta"] == pytest.approx([1.2, 1.1, 1.3])
    V, _ = envelope_mesh(view.half_axes, view.powers, view.eta)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    world = V @ R.reshape(3, 3).T + np.array([0.5, -0.1, 0.3])
    np.testing.assert_allclose(ob.gamma(world), 1.0, atol=1e-9)


def test_body_poses_from_mjdata_into_a_recording(tmp_path: Any) -> None:
    """A plant's snapshot (``MjData.xpos``/``xquat`` of a whole scene, boxes included) logged with
    no server into an MCAP writer on the view's context: the transforms are the arm's bodies only,
    at the data's poses, and the trail follows the flange site."""
    import foxglove
    from mcap.reader import make_reader

    m = mujoco.MjModel.from_xml_string(KINDS_XML)
    d = mujoco.MjData(m)
    ctx = foxglove.Context()
    path = tmp_path / "view.mcap"
    writer = foxglove.open_mcap(path, context=ctx)
    view = LiveView(m, port=None, context=ctx, site="tip", rate_hz=120)
    sent = []
    try:
        for i in range(40):
            d.qpos[:3] = [0.02 * i, -0.01 * i, 0.001 * i]
            mujoco.mj_kinematics(m, d)
            if view.offer(LiveSnapshot(i * 1e-2, xpos=d.xpos, xquat=d.xquat)):
                sent.append((np.array(d.xpos), np.array(d.xquat), np.array(d.site_xpos[0])))
            time.sleep(0.01)
    finally:
        view.close()
        writer.close()
    assert not view.errors, view.errors
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        rows = {}
        for schema, channel, message in reader.iter_messages(topics=["live/tf", "live/motion"]):
            dec = _Decoder(
                [
                    {
                        "id": 0,
                        "encoding": "protobuf",
                        "schemaName": schema.name,
                        "schema": base64.b64encode(schema.data),
                    }
                ]
            )
            rows.setdefault(channel.topic, []).append(dec.decode(0, message.data))
    assert len(rows["live/tf"]) == len(sent) >= 5
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(m.nbody)]
    for tf, (xpos, xquat, _) in zip(rows["live/tf"], sent, strict=True):
        frames = {t.child_frame_id: t for t in tf.transforms}
        assert set(frames) == {"base", "l1", "l2", "l3"}  # not "thrown", the free box
        for name, t in frames.items():
            b = names.index(name)
            np.testing.assert_allclose(
                [t.translation.x, t.translation.y, t.translation.z], xpos[b], atol=1e-12
            )
            np.testing.assert_allclose(
                [t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z], xquat[b], atol=1e-12
            )
    trail = {e.id: e for e in rows["live/motion"][-1].entities}["trail"].lines[0].points
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in trail], [s[2] for s in sent], atol=1e-12)
