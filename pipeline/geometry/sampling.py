"""Synthetic obstacle clouds: points on the faces of a box, with sensor noise (for data/ and benchmarks)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline import bags
from pipeline.bags import BagMessage

#: Faces by (axis, sign); "visible" = every face but the bottom one (resting on the table).
ALL_FACES = tuple((ax, sg) for ax in range(3) for sg in (-1, 1))
VISIBLE_FACES = tuple(f for f in ALL_FACES if f != (2, -1))


def sample_box_surface(
    size: npt.ArrayLike,
    n: int,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    faces: tuple[tuple[int, int], ...] = VISIBLE_FACES,
    base: bool = True,
) -> np.ndarray:
    """``n`` points (n, 3) [m] uniformly on the chosen faces of an axis-aligned box, plus noise.

    size : (3,) edge lengths [m] (x, y, z). noise : standard deviation [m] of isotropic Gaussian
    noise. base : put the origin at the bottom face centre (the box stands on z = 0); otherwise at
    the box centre. Faces are picked with probability proportional to their area.
    """
    rng = rng or np.random.default_rng(0)
    s = np.asarray(size, dtype=float).reshape(3)
    h = s / 2
    area = np.array([np.prod(np.delete(s, ax)) for ax, _ in faces])
    k = rng.choice(len(faces), size=n, p=area / area.sum())
    pts = rng.uniform(-1.0, 1.0, size=(n, 3)) * h
    for i, (ax, sg) in enumerate(faces):
        pts[k == i, ax] = sg * h[ax]
    if base:
        pts[:, 2] += h[2]
    if noise > 0:
        pts += rng.normal(0.0, noise, size=pts.shape)
    return pts


def sample_capsule_surface(
    radius: float,
    half_length: float,
    n: int,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """``n`` points (n, 3) [m] uniformly by area on a capsule's surface, plus noise: radius ``r``,
    half length ``h`` of its axis segment along z, centred at the origin (cylinder ``2πr·2h``, the
    two hemispherical caps ``4πr²``). ``noise``: standard deviation [m] of isotropic Gaussian noise."""
    rng = rng or np.random.default_rng(0)
    r, h = float(radius), float(half_length)
    on_side = rng.random(n) < (4 * np.pi * r * h) / (4 * np.pi * r * h + 4 * np.pi * r * r)
    theta = rng.uniform(0.0, 2 * np.pi, n)
    side = np.stack([r * np.cos(theta), r * np.sin(theta), rng.uniform(-h, h, n)], axis=1)
    v = rng.normal(size=(n, 3))
    caps = r * v / np.linalg.norm(v, axis=1, keepdims=True)
    caps[:, 2] += np.where(caps[:, 2] >= 0, h, -h)
    pts = np.where(on_side[:, None], side, caps)
    if noise > 0:
        pts += rng.normal(0.0, noise, size=pts.shape)
    return pts  # type: ignore[no-any-return]


def yaw_matrix(yaw: float) -> np.ndarray:
    """Rotation (3, 3) about +z by ``yaw`` [rad]."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- cloud files (for data/ and tests)


def pointcloud2_message(
    typestore: Any,
    points: npt.ArrayLike,
    *,
    frame_id: str = "world",
    stamp_ns: int = 0,
    dtype: str = "f4",
    big_endian: bool = False,
    x_offset: int = 0,
    point_step: int | None = None,
    height: int = 1,
    row_pad: int = 0,
    ros1: bool = False,
) -> Any:
    """A ``sensor_msgs/msg/PointCloud2`` of ``typestore`` holding ``points`` (N, 3) [m].

    Layout knobs: coordinate ``dtype`` ("f4"/"f8"), byte order, offset of ``x`` in the point,
    ``point_step`` (default: fields + an ``intensity`` float32, padded to 8 bytes), organised
    ``height`` (N divisible by it) and ``row_pad`` bytes after each row. ``is_dense`` is false when a
    point is non-finite.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    size = np.dtype(dtype).itemsize
    code = {"f4": 7, "f8": 8}[dtype]
    end = x_offset + 3 * size + 4
    step = point_step if point_step is not None else -(-end // 8) * 8
    if step < end:
        raise ValueError(f"point_step {step} < {end}")
    n = P.shape[0]
    if n % height:
        raise ValueError("number of points not divisible by height")
    width = n // height
    order = ">" if big_endian else "<"
    rec_dt = np.dtype(
        {
            "names": ["x", "y", "z", "intensity"],
            "formats": [order + dtype] * 3 + [order + "f4"],
            "offsets": [x_offset, x_offset + size, x_offset + 2 * size, x_offset + 3 * size],
            "itemsize": step,
        }
    )
    rec = np.zeros(n, dtype=rec_dt)
    rec["x"], rec["y"], rec["z"] = P[:, 0], P[:, 1], P[:, 2]
    rec["intensity"] = np.linspace(0.0, 1.0, n)
    raw = rec.view(np.uint8).reshape(height, width * step)
    if row_pad:
        raw = np.hstack([raw, np.full((height, row_pad), 0xAB, dtype=np.uint8)])
    T = typestore.types
    PF = T["sensor_msgs/msg/PointField"]
    fields = [
        PF(name=nm, offset=x_offset + i * size, datatype=code, count=1) for i, nm in enumerate("xyz")
    ] + [PF(name="intensity", offset=x_offset + 3 * size, datatype=7, count=1)]
    stamp = T["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9))
    Header = T["std_msgs/msg/Header"]
    header = Header(seq=0, stamp=stamp, frame_id=frame_id) if ros1 else Header(stamp=stamp, frame_id=frame_id)
    return T["sensor_msgs/msg/PointCloud2"](
        header=header,
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big_endian,
        point_step=step,
        row_step=width * step + row_pad,
        data=np.ascontiguousarray(raw).reshape(-1),
        is_dense=bool(np.all(np.isfinite(P))),
    )


def _pose_message(typestore: Any, frame_id: str, ros1: bool) -> Any:
    T = typestore.types
    Header = T["std_msgs/msg/Header"]
    stamp = T["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
    header = Header(seq=0, stamp=stamp, frame_id=frame_id) if ros1 else Header(stamp=stamp, frame_id=frame_id)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    return T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose)


PC2 = "sensor_msgs/msg/PointCloud2"
POSE = "geometry_msgs/msg/PoseStamped"
#: ``[(log time ns, points (N, 3) [m])]``: the scans of a bag, in order.
Scans = list[tuple[int, np.ndarray]]


def write_cloud_bag(
    path: str | Path,
    clouds: Scans,
    fmt: str,
    topic: str = "/box/points",
    pose_topic: str | None = "/box/pose",
    **layout: Any,
) -> Path:
    """Write ``clouds`` as PointCloud2 messages on ``topic`` to a ROS 1 bag (``fmt="ros1"``) or to a
    ROS 2 ``.mcap`` (``fmt="mcap"``: CDR, ``ros2msg`` schemas).

    After each scan an identity ``PoseStamped`` goes to ``pose_topic`` (none if None). ``layout``:
    the keywords of :func:`pointcloud2_message`. Returns the path.
    """
    from rosbags.typesys import Stores, get_typestore

    if fmt not in ("ros1", "mcap"):
        raise ValueError(f"fmt must be 'ros1' or 'mcap', got {fmt!r}")
    ros1 = fmt == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    topics = [(name, typ) for name, typ in ((topic, PC2), (pose_topic, POSE)) if name]

    def messages() -> Iterator[BagMessage]:
        for seq, (t_ns, pts) in enumerate(clouds):
            yield BagMessage(0, t_ns, pointcloud2_message(ts, pts, stamp_ns=t_ns, ros1=ros1, **layout), seq)
            if pose_topic:
                yield BagMessage(1, t_ns, _pose_message(ts, "world", ros1), seq)

    if ros1:
        return bags.write_ros1_bag(path, ts, topics, messages())
    return bags.write_mcap_ros2(path, ts, topics, messages())


def write_ros1_bag(path: str | Path, clouds: Scans, **options: Any) -> Path:
    """:func:`write_cloud_bag` to a ROS 1 ``.bag`` (``topic``, ``pose_topic`` and layout keywords)."""
    return write_cloud_bag(path, clouds, "ros1", **options)


def write_mcap(path: str | Path, clouds: Scans, **options: Any) -> Path:
    """:func:`write_cloud_bag` to a ROS 2 ``.mcap`` (``topic``, ``pose_topic`` and layout keywords)."""
    return write_cloud_bag(path, clouds, "mcap", **options)


def write_ply(path: str | Path, points: npt.ArrayLike, text: bool = False, byte_order: str = "<") -> Path:
    """Write points (N, 3) as the ``vertex`` element of a PLY file (plyfile), ASCII or binary float32."""
    from plyfile import PlyData, PlyElement

    P = np.asarray(points, dtype=float).reshape(-1, 3)
    v = np.zeros(P.shape[0], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    v["x"], v["y"], v["z"] = P[:, 0], P[:, 1], P[:, 2]
    PlyData([PlyElement.describe(v, "vertex")], text=text, byte_order=byte_order).write(str(path))
    return Path(path)


def write_pcd(path: str | Path, points: npt.ArrayLike, encoding: str = "binary") -> Path:
    """Write points (N, 3) float32 as a PCL ``.pcd`` (pypcd4), ``encoding`` ascii|binary.

    (pypcd4 1.5's writer labels a ``binary_compressed`` request ``binary``; the tests write that
    encoding by hand.)
    """
    from pypcd4 import Encoding, PointCloud

    P = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    enc = {
        "ascii": Encoding.ASCII,
        "binary": Encoding.BINARY,
    }[encoding]
    PointCloud.from_xyz_points(P).save(str(path), encoding=enc)
    return Path(path)
