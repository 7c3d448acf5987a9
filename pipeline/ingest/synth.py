"""Synthetic human-like reaching demonstrations (for the bundled samples, tests and benchmarks).

A reach from ``x0`` to the target ``x*`` follows the minimum-jerk profile (Flash & Hogan 1985)
``x(tau) = x0 + (x* - x0) s(tau)``, ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``, ``tau = t / T``, whose
speed ``|x*-x0| 30 tau^2 (1-tau)^2 / T`` is the bell-shaped profile of human point-to-point
motions. A small sideways bow ``b sin(pi s) n`` (``n`` perpendicular to the reach) keeps the
paths from being straight lines, and Gaussian noise models the tracker. Each demo is preceded
and followed by a short still hold, and demos are separated by time gaps without samples, so
one recording holds several demos that ingest splits at the gaps.

Also: :func:`encode_pose_stamped_ros1`, a bulk numpy encoder of ROS 1 ``PoseStamped`` messages
(the benchmark writes a million of them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.bags import BagMessage, write_ros1_bag

#: The KUKA arm's default target in the robot base frame [m] (sim contract).
DEFAULT_TARGET: tuple[float, float, float] = (0.55, 0.0, 0.18)


@dataclass(frozen=True)
class Reach:
    """One sampled reach: ``t`` (T,) [s] from the recording start, ``x`` (T, 3) [m]."""

    t: np.ndarray
    x: np.ndarray


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk phase ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` for ``tau`` in [0, 1], clipped."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def reach_start(rng: np.random.Generator, target: np.ndarray) -> np.ndarray:
    """A start point 0.3-0.5 m from ``target`` at a height of 0.15-0.6 m, in front of the robot."""
    for _ in range(1000):
        dist = rng.uniform(0.3, 0.5)
        z = rng.uniform(0.15, 0.6)
        dz = z - target[2]
        if abs(dz) >= dist:
            continue
        r = np.sqrt(dist**2 - dz**2)
        phi = rng.uniform(-0.6 * np.pi, 0.6 * np.pi)  # around the +x-facing side of the target
        start = np.array([target[0] + r * np.cos(phi), target[1] + r * np.sin(phi), z])
        if start[0] > 0.2:  # keep clear of the robot's base
            return start
    raise RuntimeError("could not sample a start point")  # pragma: no cover


def reaching_demos(
    n_demos: int = 4,
    rate: float = 200.0,
    seed: int = 0,
    target: tuple[float, float, float] = DEFAULT_TARGET,
    noise: float = 0.0005,
    duration: tuple[float, float] = (1.0, 2.0),
    hold: float = 0.25,
    gap: float = 1.5,
    jitter: float = 0.0,
) -> list[Reach]:
    """Sample ``n_demos`` reaches at ``rate`` [Hz] with ``noise`` [m] std, separated by ``gap`` [s].

    Each reach lasts ``duration`` (uniform range) [s] plus a still ``hold`` [s] before and after.
    ``jitter`` (fraction of a sample period) perturbs the sample times like a real driver.
    Deterministic in ``seed``.
    """
    rng = np.random.default_rng(seed)
    goal = np.asarray(target, float)
    out: list[Reach] = []
    t0 = 0.0
    for _ in range(n_demos):
        start = reach_start(rng, goal)
        T = rng.uniform(*duration)
        n = round((T + 2 * hold) * rate) + 1
        t = np.arange(n) / rate
        if jitter:
            t = t + rng.uniform(-jitter, jitter, n) / rate
            t[0], t[-1] = 0.0, (n - 1) / rate
        s = min_jerk((t - hold) / T)[:, None]
        d = goal - start
        side = np.cross(d, [0.0, 0.0, 1.0])
        side = side / (np.linalg.norm(side) + 1e-12)
        bow = rng.uniform(-0.15, 0.15) * np.linalg.norm(d)
        x = start + s * d + bow * np.sin(np.pi * s) * side
        x = x + rng.normal(0.0, noise, x.shape)
        out.append(Reach(t0 + t, x))
        t0 += t[-1] + gap
    return out


# --------------------------------------------------------------------------- teaching data
# Curved 3D reaches as a person teaches them by guiding the hand: from above and around to the
# target near the table, several starts, varying speed, one hesitation, tracking noise.

#: Start points of the bundled teaching demonstrations [m] (robot base frame, table z = 0), all
#: inside the KUKA LWR 4+'s comfortable workspace (0.4-0.7 m from the shoulder at z = 0.31 m).
TEACH_STARTS: tuple[tuple[float, float, float], ...] = (
    (0.30, -0.38, 0.46),
    (0.32, 0.36, 0.52),
    (0.62, -0.30, 0.56),
    (0.68, 0.28, 0.42),
    (0.42, 0.02, 0.66),
    (0.74, -0.04, 0.52),
)


def smooth_path(points: np.ndarray, end_dir: np.ndarray, n: int = 2000) -> np.ndarray:
    """A C2 curve through ``points`` (P, 3) (cubic spline in the chord-length parameter, natural
    at the start, tangent ``end_dir`` at the end), resampled at ``n`` points equally spaced in
    arc length; returns (n, 3)."""
    from scipy.interpolate import CubicSpline

    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    tangent = end_dir / np.linalg.norm(end_dir) * chord[-1]
    spline = CubicSpline(chord / chord[-1], points, bc_type=((2, np.zeros(3)), (1, tangent)))
    u = np.linspace(0.0, 1.0, 20 * n)
    dense = spline(u)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    return np.stack([np.interp(np.linspace(0.0, arc[-1], n), arc, dense[:, j]) for j in range(3)], axis=1)


def arc_length(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length of ``path`` (n, d) [m], starting at 0; (n,)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def follow(path: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Positions at arc lengths ``s`` (T,) along ``path`` (n, d), by linear interpolation; (T, d)."""
    arc = arc_length(path)
    return np.stack([np.interp(s, arc, path[:, j]) for j in range(path.shape[1])], axis=1)


def time_law(
    length: float, peak_speed: float, rate: float, hold: float, pause: tuple[float, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Sample times ``t`` (T,) [s] and arc lengths ``s`` (T,) [m] of a minimum-jerk traversal of
    ``length`` with the given peak speed [m/s], still ``hold`` [s] at both ends.

    ``pause = (at, seconds)``: a hesitation: minimum-jerk up to ``at x length``, a near-stop of
    ``seconds`` (it creeps 1 % of the length on), then minimum-jerk to the end.
    """
    segments: list[tuple[float, float]] = []  # (length, duration) of minimum-jerk pieces
    if pause is None:
        segments.append((length, 1.875 * length / peak_speed))
    else:
        at, wait = pause
        a, c = at * length, 0.01 * length
        segments += [
            (a, 1.875 * a / peak_speed),
            (c, wait),
            (length - a - c, 1.875 * (length - a - c) / peak_speed),
        ]
    total = sum(T for _, T in segments) + 2 * hold
    n = round(total * rate) + 1
    t = np.arange(n) / rate
    s = np.zeros(n)
    t0, base = hold, 0.0
    for seg_len, T in segments:
        s += seg_len * min_jerk((t - t0) / T)
        t0 += T
        base += seg_len
    return t, s


def teaching_demos(
    starts: tuple[tuple[float, float, float], ...] = TEACH_STARTS,
    target: tuple[float, float, float] = DEFAULT_TARGET,
    rate: float = 100.0,
    seed: int = 0,
    noise: float = 0.0006,
    tremor: float = 0.0004,
    hold: float = 0.25,
    gap: float = 1.5,
    hesitate: int | None = 2,
) -> list[Reach]:
    """Human-like teaching demonstrations: one curved reach from each of ``starts`` to ``target``.

    Each path passes sideways of the straight line (a bow of 6-14 cm, lifted 2-7 cm: "around"),
    through a point 10-16 cm above the target and comes down onto it (end tangent straight down,
    "from above"); a C2 spline through these points, traversed with a minimum-jerk profile of peak
    speed 0.35-0.65 m/s (1.7-3.7 s for the bundled ones). Demo ``hesitate`` (0-based; None: none) stops almost
    completely for 0.4 s above the target before going down. Tracking noise: white ``noise`` [m]
    std plus a ``tremor`` [m] amplitude 7-11 Hz sway, sampled at ``rate`` [Hz] with 1.5 % timing
    jitter. Deterministic in ``seed``; demos separated by ``gap`` [s] without samples.
    """
    rng = np.random.default_rng(seed)
    goal = np.asarray(target, float)
    out: list[Reach] = []
    t0 = 0.0
    for i, start in enumerate(starts):
        S = np.asarray(start, float)
        above = goal + np.array(
            [rng.uniform(-0.015, 0.015), rng.uniform(-0.015, 0.015), rng.uniform(0.10, 0.16)]
        )
        d = above - S
        side = np.cross(d, [0.0, 0.0, 1.0])
        side /= np.linalg.norm(side) + 1e-12
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        mid = (
            S
            + 0.5 * d
            + sign * rng.uniform(0.06, 0.14) * side
            + np.array([0.0, 0.0, rng.uniform(0.02, 0.07)])
        )
        low = goal + np.array([0.0, 0.0, 0.04])
        path = smooth_path(np.stack([S, mid, above, low, goal]), np.array([0.0, 0.0, -1.0]))
        length = float(arc_length(path)[-1])
        at = float(arc_length(path)[np.argmin(np.linalg.norm(path - above, axis=1))]) / length
        pause = (at, 0.4) if hesitate is not None and i == hesitate else None
        t, s = time_law(length, rng.uniform(0.35, 0.65), rate, hold, pause)
        t = t + rng.uniform(-0.015, 0.015, len(t)) / rate
        t[0] = 0.0
        x = follow(path, s)
        f = rng.uniform(7.0, 11.0, 3)
        ph = rng.uniform(0.0, 2 * np.pi, 3)
        x = x + tremor * np.sin(2 * np.pi * f * t[:, None] + ph) + rng.normal(0.0, noise, x.shape)
        out.append(Reach(t0 + t, x))
        t0 += t[-1] + gap
    return out


def lasa_reaches(
    shape: str,
    target: tuple[float, float, float] = DEFAULT_TARGET,
    size: float = 0.35,
    demos: tuple[int, ...] = (0, 1, 2, 3),
    tilt_deg: float = 60.0,
    yaw_deg: float = 0.0,
    lift: float = 0.08,
    rate: float = 100.0,
    seed: int = 0,
    noise: float = 0.0005,
    hold: float = 0.25,
    gap: float = 1.5,
) -> list[Reach]:
    """LASA handwriting demos lifted into the arm's workspace as 3D reaches ending at ``target``.

    The 2D shape (attractor at its origin) is scaled so that its larger bounding-box side is
    ``size`` [m], turned so that its mean start lies straight up the plane, and drawn in a plane through ``target`` that is tilted ``tilt_deg`` up from the
    table (going up the plane also goes towards the robot base, which keeps the starts within
    reach) and turned ``yaw_deg`` about z; a bump of ``lift x sin(pi s)^2`` [m] (``s``: progress along each demo, 0..1) lifts it off the
    plane, so the reach comes in from above. Timing is LASA's own; resampled to ``rate`` [Hz] with
    ``noise`` [m] std. ``demos``: the 0-based LASA demos to use.
    """
    from pipeline.ingest.lasa import load_lasa

    L = load_lasa(shape, units="m")
    rng = np.random.default_rng(seed)
    pos = [L[i].pos - np.mean([L[j].pos[-1] for j in range(len(L))], axis=0) for i in demos]
    span = np.ptp(np.concatenate(pos), axis=0).max()
    tilt, yaw = np.radians(tilt_deg), np.radians(yaw_deg)
    # in-plane axes: u sideways, w up the tilted plane and towards the robot base
    u = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    w = np.array([-np.cos(yaw) * np.cos(tilt), -np.sin(yaw) * np.cos(tilt), np.sin(tilt)])
    normal = np.cross(u, w)
    goal = np.asarray(target, float)
    out: list[Reach] = []
    t0 = 0.0
    # turn the shape in its plane so that the mean start lies straight "up" the plane (+w)
    s0 = np.mean([p[0] for p in pos], axis=0)
    ang = np.pi / 2 - np.arctan2(s0[1], s0[0])
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    for i, p in zip(demos, pos, strict=True):
        q = (p @ rot.T) * (size / span)
        prog = arc_length(q) / max(arc_length(q)[-1], 1e-12)
        x3 = goal + q[:, :1] * u + q[:, 1:2] * w + (lift * np.sin(np.pi * prog) ** 2)[:, None] * normal
        t_src = L[i].t
        n = int(np.floor(t_src[-1] * rate)) + 1
        tt = np.arange(n) / rate
        x = np.stack([np.interp(tt, t_src, x3[:, j]) for j in range(3)], axis=1)
        pre = np.repeat(x[:1], round(hold * rate), axis=0)
        post = np.repeat(x[-1:], round(hold * rate), axis=0)
        x = np.vstack([pre, x, post])
        t = np.arange(len(x)) / rate
        x = x + rng.normal(0.0, noise, x.shape)
        out.append(Reach(t0 + t, x))
        t0 += t[-1] + gap
    return out


def stack(reaches: list[Reach], t0: float = 1.7e9) -> tuple[np.ndarray, np.ndarray]:
    """All reaches of a recording as stamps [ns] from epoch ``t0`` [s] (N,) and positions (N, 3)."""
    t = np.concatenate([r.t for r in reaches])
    x = np.concatenate([r.x for r in reaches])
    return (np.round(t * 1e9).astype(np.int64) + int(t0 * 1e9)), x


# --------------------------------------------------------------------------- writers
# The libraries' own writers: rosbags (ROS 1, ROS 2 sqlite3/mcap) and mcap (plain JSON MCAP).

POSE = "geometry_msgs/msg/PoseStamped"
POINT = "geometry_msgs/msg/PointStamped"
TRANSFORM = "geometry_msgs/msg/TransformStamped"
TF = "tf2_msgs/msg/TFMessage"
ODOM = "nav_msgs/msg/Odometry"
STRING = "std_msgs/msg/String"


def typestore(ros1: bool) -> Any:
    """A rosbags typestore (ROS 1 Noetic or ROS 2 Humble) that also knows ``tf2_msgs/TFMessage``."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if TF not in ts.types:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    return ts


def ros_message(
    ts: Any,
    msgtype: str,
    stamp_ns: int,
    p: np.ndarray,
    frame_id: str = "base_link",
    child: str = "hand",
    seq: int = 0,
) -> Any:
    """A rosbags message object of ``msgtype`` holding position ``p`` (3,) [m] stamped ``stamp_ns``."""
    T = ts.types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
    hdr_cls = T["std_msgs/msg/Header"]
    fields = getattr(hdr_cls, "__dataclass_fields__", {})
    header = (
        hdr_cls(seq=seq, stamp=stamp, frame_id=frame_id)
        if "seq" in fields
        else hdr_cls(stamp=stamp, frame_id=frame_id)
    )
    point = T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2]))
    vec = T["geometry_msgs/msg/Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2]))
    quat = T["geometry_msgs/msg/Quaternion"](x=1.0, y=0.0, z=0.0, w=0.0)
    pose = T["geometry_msgs/msg/Pose"](position=point, orientation=quat)
    if msgtype == POSE:
        return T[POSE](header=header, pose=pose)
    if msgtype == POINT:
        return T[POINT](header=header, point=point)
    transform = T["geometry_msgs/msg/Transform"](translation=vec, rotation=quat)
    if msgtype == TRANSFORM:
        return T[TRANSFORM](header=header, child_frame_id=child, transform=transform)
    if msgtype == TF:
        return T[TF](transforms=[T[TRANSFORM](header=header, child_frame_id=child, transform=transform)])
    if msgtype == ODOM:
        zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return T[ODOM](
            header=header,
            child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
            ),
        )
    raise ValueError(f"unsupported message type {msgtype}")


@dataclass(frozen=True)
class Topic:
    """One topic to write: stamps [ns] (N,), positions (N, 3), and how to encode them."""

    name: str
    msgtype: str
    stamps: np.ndarray
    positions: np.ndarray
    child: str = "hand"
    log_latency_ns: int = 2_000_000  # log (receive) time = header stamp + latency
    children: tuple[str, ...] | None = None  # per-message child frame (overrides ``child``)
    log_stamps: np.ndarray | None = None  # per-message log time [ns] (overrides the latency)

    def log_of(self, i: int) -> int:
        if self.log_stamps is not None:
            return int(self.log_stamps[i])
        return int(self.stamps[i]) + self.log_latency_ns

    def child_of(self, i: int) -> str:
        return self.children[i] if self.children is not None else self.child


def _annotations(topics: list[Topic]) -> list[tuple[int, str]]:
    first = min(int(tp.stamps[0]) for tp in topics)
    return [(first, "recording started")]


def write_ros1(
    path: str | Path, topics: list[Topic], compression: str | None = None, annotate: bool = True
) -> None:
    """ROS 1 bag (:func:`pipeline.bags.write_ros1_bag`), messages in log-time order;
    ``compression`` None, ``"bz2"`` or ``"lz4"``."""
    ts = typestore(ros1=True)
    items = [
        BagMessage(k, tp.log_of(i), ros_message(ts, tp.msgtype, s, p, child=tp.child_of(i), seq=i))
        for k, tp in enumerate(topics)
        for i, (s, p) in enumerate(zip(tp.stamps, tp.positions, strict=True))
    ]
    names = [(tp.name, tp.msgtype) for tp in topics]
    if annotate:
        names.append(("/annotations", STRING))
        items += [BagMessage(len(topics), s, ts.types[STRING](data=text)) for s, text in _annotations(topics)]
    items.sort(key=lambda m: m.log_ns)
    write_ros1_bag(path, ts, names, items, compression=compression)


def write_ros2(path: str | Path, topics: list[Topic], storage: str = "mcap", annotate: bool = True) -> None:
    """ROS 2 bag folder via ``rosbags.rosbag2.Writer`` with the ``mcap`` or ``sqlite3`` plugin."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore(ros1=False)
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    with Writer(Path(path), version=9, storage_plugin=plugin) as w:
        items = []
        for tp in topics:
            conn = w.add_connection(tp.name, tp.msgtype, typestore=ts)
            for i, (s, p) in enumerate(zip(tp.stamps, tp.positions, strict=True)):
                msg = ros_message(ts, tp.msgtype, s, p, child=tp.child_of(i))
                items.append((tp.log_of(i), conn, bytes(ts.serialize_cdr(msg, tp.msgtype))))
        if annotate:
            conn = w.add_connection("/annotations", "std_msgs/msg/String", typestore=ts)
            for s, text in _annotations(topics):
                items.append(
                    (
                        s,
                        conn,
                        bytes(
                            ts.serialize_cdr(
                                ts.types["std_msgs/msg/String"](data=text), "std_msgs/msg/String"
                            )
                        ),
                    )
                )
        items.sort(key=lambda it: it[0])
        for log, conn, raw in items:
            w.write(conn, log, raw)


#: Compact JSON schemas of the Foxglove message types written here (field layout as published).
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {"type": "object", "properties": {"position": _VEC, "orientation": _QUAT}},
        },
    },
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VEC,
            "rotation": _QUAT,
        },
    },
}


def foxglove_message(
    schema: str, stamp_ns: int, p: np.ndarray, frame_id: str = "base_link", child: str = "hand"
) -> dict[str, Any]:
    """The JSON object of a Foxglove ``PoseInFrame`` / ``FrameTransform`` / ``PosesInFrame``."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    ts = {"sec": sec, "nsec": nsec}
    pos = {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}
    quat = {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}
    if schema == "foxglove.PoseInFrame":
        return {"timestamp": ts, "frame_id": frame_id, "pose": {"position": pos, "orientation": quat}}
    if schema == "foxglove.PosesInFrame":
        return {"timestamp": ts, "frame_id": frame_id, "poses": [{"position": pos, "orientation": quat}]}
    if schema == "foxglove.FrameTransform":
        return {
            "timestamp": ts,
            "parent_frame_id": frame_id,
            "child_frame_id": child,
            "translation": pos,
            "rotation": quat,
        }
    raise ValueError(f"unsupported schema {schema}")


def write_foxglove(path: str | Path, topics: list[Topic], annotate: bool = True) -> None:
    """Plain MCAP, JSON message encoding, via ``mcap.writer.Writer`` (lz4 chunks).

    ``Topic.msgtype`` is the Foxglove schema name (``foxglove.PoseInFrame`` ...).
    """
    import json

    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.LZ4)
        w.start(profile="", library="pipeline data/make_samples.py")
        items = []
        for tp in topics:
            schema = FOXGLOVE_SCHEMAS.get(tp.msgtype, {"title": tp.msgtype, "type": "object"})
            sid = w.register_schema(tp.msgtype, "jsonschema", json.dumps(schema).encode())
            cid = w.register_channel(tp.name, "json", sid)
            for i, (s, p) in enumerate(zip(tp.stamps, tp.positions, strict=True)):
                obj = foxglove_message(tp.msgtype, s, p, child=tp.child_of(i))
                data = json.dumps(obj, separators=(",", ":")).encode()
                items.append((tp.log_of(i), int(s), cid, data))
        if annotate:
            sid = w.register_schema("foxglove.Log", "jsonschema", b'{"type":"object"}')
            cid = w.register_channel("/annotations", "json", sid)
            for s, text in _annotations(topics):
                items.append((s, s, cid, json.dumps({"message": text}).encode()))
        items.sort(key=lambda it: it[0])
        for seq, (log, pub, cid, data) in enumerate(items):
            w.add_message(cid, log_time=log, data=data, publish_time=pub, sequence=seq)
        w.finish()


def encode_pose_stamped_ros1(
    stamps_ns: np.ndarray, positions: np.ndarray, frame_id: str = "base_link"
) -> tuple[np.ndarray, int]:
    """ROS 1 ``geometry_msgs/PoseStamped`` wire bytes of N messages in one (N, L) uint8 array.

    Layout (little endian): ``uint32 seq, uint32 sec, uint32 nsec, uint32 len, frame_id,
    float64 position[3], float64 orientation[4] (x, y, z, w)``. Returns ``(rows, L)``.
    """
    n = len(stamps_ns)
    fid = frame_id.encode()
    dtype = np.dtype(
        [
            ("seq", "<u4"),
            ("sec", "<u4"),
            ("nsec", "<u4"),
            ("flen", "<u4"),
            ("frame", f"S{len(fid)}") if fid else ("frame", "V0"),
            ("pos", "<f8", 3),
            ("ori", "<f8", 4),
        ]
    )
    rec = np.zeros(n, dtype)
    stamps = np.asarray(stamps_ns, np.int64)
    rec["seq"] = np.arange(n, dtype=np.uint32)
    rec["sec"] = stamps // 1_000_000_000
    rec["nsec"] = stamps % 1_000_000_000
    rec["flen"] = len(fid)
    if fid:
        rec["frame"] = fid
    rec["pos"] = positions
    rec["ori"] = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))  # x y z w: 180 deg about x
    return rec.view(np.uint8).reshape(n, dtype.itemsize), dtype.itemsize
