"""Readers: one input (file, folder or ``lasa:NAME``) -> position streams with timestamps.

Formats, chosen by the path (and the file's magic bytes when the suffix says nothing):

- ROS 1 ``.bag`` (chunks uncompressed, bz2 or lz4): :mod:`pipeline.ingest.ros1` decodes
  fixed-layout messages in bulk; anything else goes through rosbags' ``AnyReader``.
- ROS 2 bag folders (``metadata.yaml``; sqlite3 or mcap storage) and bare ROS 2 ``.mcap``
  files (CDR encoding): rosbags ``AnyReader``.
- Plain MCAP with JSON message encoding (Foxglove schemas ``foxglove.PoseInFrame``,
  ``foxglove.PosesInFrame`` with one pose, ``foxglove.FrameTransform``,
  ``foxglove.FrameTransforms``): the ``mcap`` package's reader.
- LASA ``.mat`` files or ``lasa:NAME`` (:mod:`pipeline.ingest.lasa`), CSV with a header
  ``t,x,y`` or ``t,x,y,z`` (seconds, metres).
- A folder without ``metadata.yaml``: every ``.bag``/``.mcap``/``.csv``/``.mat`` in it, sorted.

ROS message types: ``geometry_msgs/PoseStamped``, ``PointStamped``, ``TransformStamped`` and
``tf2_msgs/TFMessage`` (one child frame, ``--frame``), ``nav_msgs/Odometry``. Timestamps are the
message header stamps; when they are zero (unset) the log (receive) time is used instead, and
the stream says which.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import DataError, PipelineError

POSE = "geometry_msgs/msg/PoseStamped"
POINT = "geometry_msgs/msg/PointStamped"
TRANSFORM = "geometry_msgs/msg/TransformStamped"
TF = "tf2_msgs/msg/TFMessage"
ODOM = "nav_msgs/msg/Odometry"
#: ROS message types that carry a position (names as rosbags spells them).
ROS_TYPES: tuple[str, ...] = (POSE, POINT, TRANSFORM, TF, ODOM)
#: Foxglove JSON schemas that carry a position.
FOXGLOVE_TYPES: tuple[str, ...] = (
    "foxglove.PoseInFrame",
    "foxglove.PosesInFrame",
    "foxglove.FrameTransform",
    "foxglove.FrameTransforms",
)
_CHILD_TYPES = (TRANSFORM, TF, "foxglove.FrameTransform", "foxglove.FrameTransforms")
_DIR_SUFFIXES = (".bag", ".mcap", ".csv", ".mat")


@dataclass
class Stream:
    """Positions of one source in arrival order.

    ``t`` (N,) [s] from the earliest stamp, ``x`` (N, d) [m]; ``stamps`` says where ``t`` came
    from (``header``, ``log``, ``csv``, ``lasa``); ``xdot`` (N, d) when the source carries its
    own velocities (LASA); ``split`` whether gap splitting applies.
    """

    file: str
    topic: str | None
    msgtype: str
    t: np.ndarray
    x: np.ndarray
    stamps: str
    frame: str | None = None
    xdot: np.ndarray | None = None
    split: bool = True
    note: str = ""


# --------------------------------------------------------------------------- dispatch


def read_source(src: str, topic: str | None, frame: str | None, *, lasa_units: str = "m") -> list[Stream]:
    """Read one command-line source into streams (LASA: one per demo; others: one)."""
    if src.startswith("lasa:"):
        return read_lasa(src, lasa_units)
    p = Path(src)
    if not p.exists():
        raise DataError(f"{p}: no such file or directory")
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            return [read_rosbags(p, topic, frame)]
        files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in _DIR_SUFFIXES)
        if not files:
            raise DataError(
                f"{p}: no bag here (no metadata.yaml of a ROS 2 bag, no .bag/.mcap/.csv/.mat files)"
            )
        return [s for f in files for s in read_source(str(f), topic, frame, lasa_units=lasa_units)]
    suffix = p.suffix.lower()
    if suffix == ".db3":
        raise DataError(f"{p}: a ROS 2 sqlite3 file; pass its bag folder (with metadata.yaml) instead")
    if suffix in (".csv", ".txt"):
        return [read_csv(p)]
    if suffix == ".mat":
        return read_lasa(str(p), lasa_units)
    try:
        with open(p, "rb") as fh:
            magic = fh.read(16)
    except OSError as e:
        raise DataError(f"{p}: cannot read ({e.strerror or e})") from None
    if suffix == ".bag" or magic.startswith(b"#ROSBAG"):
        return [read_ros1(p, topic, frame)]
    if suffix == ".mcap" or magic.startswith(b"\x89MCAP"):
        return [read_mcap(p, topic, frame)]
    if not magic:
        raise DataError(f"{p}: empty file")
    raise DataError(
        f"{p}: unknown format (expected .bag, a ROS 2 bag folder, .mcap, .mat, .csv or lasa:NAME)"
    )


# --------------------------------------------------------------------------- topic/frame choice


def _listing(topics: dict[str, tuple[str, int]], names: Iterable[str] | None = None) -> str:
    keys = sorted(topics) if names is None else list(names)
    return ", ".join(f"{k} ({topics[k][0]}, {topics[k][1]} msgs)" for k in keys) or "none"


def choose_topic(
    path: Path, topics: dict[str, tuple[str, int]], topic: str | None, supported: tuple[str, ...]
) -> str:
    """The topic to read: ``topic`` if given (checked), else the only one with a supported type.

    ``topics`` maps name -> (message type, count). Raises :class:`DataError` listing the
    candidates with their types and counts when there are none or several.
    """
    if sum(n for _, n in topics.values()) == 0:
        what = f" (topics: {_listing(topics)})" if topics else ""
        raise DataError(f"{path}: no messages (empty recording){what}")
    if topic is not None:
        if topic not in topics:
            raise DataError(f"{path}: no topic {topic!r}; topics: {_listing(topics)}")
        typ, n = topics[topic]
        if typ not in supported:
            raise DataError(
                f"{path}: topic {topic} has message type {typ}, which carries no position; "
                f"supported: {', '.join(supported)}"
            )
        if n == 0:
            raise DataError(f"{path}: topic {topic} has no messages")
        return topic
    cands = [k for k in sorted(topics) if topics[k][0] in supported and topics[k][1] > 0]
    if len(cands) == 1:
        return cands[0]
    if not cands:
        raise DataError(
            f"{path}: no topic with a supported message type ({', '.join(supported)}); "
            f"topics: {_listing(topics)}"
        )
    raise DataError(f"{path}: several candidate topics, pick one with --topic: {_listing(topics, cands)}")


def choose_frame(path: Path, topic: str, children: np.ndarray, frame: str | None) -> np.ndarray:
    """Mask of the samples of child frame ``frame`` (or of the only child frame present)."""
    names, counts = np.unique(children, return_counts=True)
    listing = ", ".join(f"{n} ({c} msgs)" for n, c in zip(names, counts, strict=True))
    if frame is None:
        if len(names) != 1:
            raise DataError(
                f"{path}: topic {topic} has several child frames, pick one with --frame: {listing}"
            )
        return np.ones(len(children), bool)
    mask = children == frame
    if not mask.any():
        raise DataError(f"{path}: topic {topic} has no child frame {frame!r}; child frames: {listing}")
    return mask


def _nonfinite_rows(a: np.ndarray) -> tuple[int, int] | None:
    """(how many rows, index of the first) of the rows of ``a`` (N, k) holding NaN or inf; None if none."""
    bad = ~np.all(np.isfinite(a), axis=1)
    return (int(bad.sum()), int(np.flatnonzero(bad)[0])) if bad.any() else None


def _stream(
    path: Path,
    topic: str,
    msgtype: str,
    stamp_ns: np.ndarray,
    log_ns: np.ndarray,
    pos: np.ndarray,
    frame: str | None,
) -> Stream:
    """Pick header stamps (log time when unset), check finiteness, build the stream."""
    if len(pos) == 0:
        raise DataError(f"{path}: topic {topic} has no messages")
    bad = _nonfinite_rows(pos)
    if bad:
        raise DataError(
            f"{path}: topic {topic}: {bad[0]} of {len(pos)} positions are NaN or inf "
            f"(first at message {bad[1] + 1})"
        )
    zero = stamp_ns <= 0
    if not zero.any():
        t_ns, stamps, note = stamp_ns, "header", ""
    else:
        t_ns, stamps = log_ns, "log"
        note = "" if zero.all() else f"{int(zero.sum())} of {len(zero)} header stamps unset; used log time"
    t = (t_ns - t_ns.min()).astype(np.float64) * 1e-9
    return Stream(str(path), topic, msgtype, t, np.asarray(pos, np.float64), stamps, frame, note=note)


def _wrap(path: Path, e: BaseException, what: str) -> DataError:
    msg = " ".join(str(e).split()) or type(e).__name__
    return DataError(f"{path}: {what} ({type(e).__name__}: {msg})")


# --------------------------------------------------------------------------- ROS 1 / ROS 2


def read_ros1(path: Path, topic: str | None, frame: str | None) -> Stream:
    """A ROS 1 bag: the bulk numpy decoder, or rosbags for what it cannot prove fixed."""
    from pipeline.ingest.ros1 import Bag, NotFixedLayout

    with Bag(path) as bag:
        topics = bag.topics()
        name = choose_topic(path, topics, topic, ROS_TYPES)
        msgtype = topics[name][0]
        try:
            stamp, log, pos, child = bag.read_fixed(name, frame)
        except NotFixedLayout:
            pass
        else:
            return _stream(path, name, msgtype, stamp, log, pos, child)
    return read_rosbags(path, name, frame)


def read_rosbags(path: Path, topic: str | None, frame: str | None) -> Stream:
    """Any bag rosbags reads (ROS 1 .bag, ROS 2 folders, bare ROS 2 .mcap), message by message."""
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([path]) as reader:
            topics = {
                k: (v.msgtype or "|".join(sorted({c.msgtype for c in v.connections})), v.msgcount)
                for k, v in reader.topics.items()
            }
            name = choose_topic(path, topics, topic, ROS_TYPES)
            msgtype = topics[name][0]
            conns = [c for c in reader.connections if c.topic == name]
            rows: list[tuple[str, int, int, float, float, float]] = []
            for conn, log_ns, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                rows.extend((c, s, log_ns, *p) for c, s, p in _ros_positions(msg, conn.msgtype))
    except PipelineError:
        raise
    except FileNotFoundError as e:
        raise DataError(f"{path}: {e}") from None
    except Exception as e:  # rosbags, sqlite3, yaml, lz4, zstd raise many types on corrupt input
        raise _wrap(path, e, "unreadable bag, truncated or corrupt") from None
    return _rows_to_stream(path, name, msgtype, rows, frame)


def _rows_to_stream(
    path: Path,
    name: str,
    msgtype: str,
    rows: list[tuple[str, int, int, float, float, float]],
    frame: str | None,
) -> Stream:
    """Rows ``(child frame, header stamp [ns], log time [ns], x, y, z)`` of one topic -> a stream,
    keeping the child frame chosen by ``frame`` for transform messages."""
    if not rows:
        raise DataError(f"{path}: topic {name} has no poses")
    children = np.array([r[0] for r in rows])
    stamp = np.array([r[1] for r in rows], np.int64)
    log = np.array([r[2] for r in rows], np.int64)
    pos = np.array([r[3:] for r in rows], np.float64)
    child = None
    if msgtype in _CHILD_TYPES:
        mask = choose_frame(path, name, children, frame)
        stamp, log, pos = stamp[mask], log[mask], pos[mask]
        child = str(children[mask][0])
    return _stream(path, name, msgtype, stamp, log, pos, child)


def _ros_positions(msg: Any, msgtype: str) -> Iterator[tuple[str, int, tuple[float, float, float]]]:
    """(child frame, header stamp [ns], position) of each pose in a deserialised ROS message."""

    def ns(header: Any) -> int:
        return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)

    if msgtype == POSE:
        p = msg.pose.position
        yield "", ns(msg.header), (p.x, p.y, p.z)
    elif msgtype == POINT:
        p = msg.point
        yield "", ns(msg.header), (p.x, p.y, p.z)
    elif msgtype == ODOM:
        p = msg.pose.pose.position
        yield msg.child_frame_id, ns(msg.header), (p.x, p.y, p.z)
    elif msgtype == TRANSFORM:
        p = msg.transform.translation
        yield msg.child_frame_id, ns(msg.header), (p.x, p.y, p.z)
    elif msgtype == TF:
        for tr in msg.transforms:
            p = tr.transform.translation
            yield tr.child_frame_id, ns(tr.header), (p.x, p.y, p.z)


# --------------------------------------------------------------------------- MCAP


def read_mcap(path: Path, topic: str | None, frame: str | None) -> Stream:
    """A bare ``.mcap``: ROS 2 (CDR) through rosbags, JSON (Foxglove schemas) through ``mcap``."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            profile = reader.get_header().profile
            summary = reader.get_summary()
            if summary is None:
                raise DataError(f"{path}: MCAP file without a summary section (truncated or unfinished?)")
            encodings = {ch.message_encoding for ch in summary.channels.values()}
            mixed = "cdr" in encodings and len(encodings) > 1  # e.g. a served session with its live view
            if mixed:
                return _read_mixed_mcap(path, fh, summary, topic, frame)
            if profile == "ros2" or "cdr" in encodings:
                is_ros2 = True
            else:
                is_ros2 = False
                topics: dict[str, tuple[str, int]] = {}
                counts = summary.statistics.channel_message_counts if summary.statistics else {}
                for cid, ch in summary.channels.items():
                    schema = summary.schemas.get(ch.schema_id)
                    typ = schema.name if schema else "(no schema)"
                    if ch.message_encoding != "json" and typ in FOXGLOVE_TYPES:
                        typ = f"{typ} [{ch.message_encoding}]"
                    n = counts.get(cid, 0)
                    if ch.topic in topics:
                        n += topics[ch.topic][1]
                    topics[ch.topic] = (typ, n)
                name = choose_topic(path, topics, topic, FOXGLOVE_TYPES)
                rows = list(_foxglove_rows(path, reader.iter_messages(topics=[name]), topics[name][0]))
    except PipelineError:
        raise
    except Exception as e:  # mcap raises its own and struct/zstd/lz4 errors on corrupt input
        raise _wrap(path, e, "unreadable MCAP file, truncated or corrupt") from None
    if is_ros2:
        return read_rosbags(path, topic, frame)
    msgtype = topics[name][0]
    return _rows_to_stream(path, name, msgtype, rows, frame)


def _read_mixed_mcap(path: Path, fh: Any, summary: Any, topic: str | None, frame: str | None) -> Stream:
    """The ROS 2 (CDR) channels of an MCAP that also holds channels of other encodings (a served
    session recorded with its live view's protobuf/JSON channels, which rosbags cannot read):
    decoded with ``mcap_ros2`` from the schemas in the file."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    topics: dict[str, tuple[str, int]] = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        if ch.message_encoding != "cdr" or schema is None:
            continue
        n = counts.get(cid, 0) + (topics[ch.topic][1] if ch.topic in topics else 0)
        topics[ch.topic] = (schema.name, n)
    name = choose_topic(path, topics, topic, ROS_TYPES)
    msgtype = topics[name][0]
    rows: list[tuple[str, int, int, float, float, float]] = []
    fh.seek(0)
    decoding = make_reader(fh, decoder_factories=[DecoderFactory()])
    for _, _, message, decoded in decoding.iter_decoded_messages(topics=[name]):
        rows.extend((c, st, message.log_time, *pos) for c, st, pos in _ros_positions(decoded, msgtype))
    return _rows_to_stream(path, name, msgtype, rows, frame)


def _foxglove_rows(
    path: Path, messages: Iterable[tuple[Any, Any, Any]], schema: str
) -> Iterator[tuple[str, int, int, float, float, float]]:
    for k, (_, _, message) in enumerate(messages):
        try:
            obj = json.loads(message.data)
            for child, stamp, p in _foxglove_positions(obj, schema):
                yield child, stamp, int(message.log_time), float(p["x"]), float(p["y"]), float(p["z"])
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            what = f"field {e}" if isinstance(e, KeyError) else type(e).__name__
            raise DataError(
                f"{path}: message {k + 1} is not a valid {schema} ({what} missing or malformed)"
            ) from None


def _foxglove_positions(obj: dict[str, Any], schema: str) -> Iterator[tuple[str, int, dict[str, Any]]]:
    def ns(o: dict[str, Any]) -> int:
        ts = o.get("timestamp") or {}
        return int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0))

    if schema == "foxglove.PoseInFrame":
        yield "", ns(obj), obj["pose"]["position"]
    elif schema == "foxglove.PosesInFrame":
        poses = obj["poses"]
        if len(poses) != 1:
            raise ValueError(f"{len(poses)} poses in one message; expected 1")
        yield "", ns(obj), poses[0]["position"]
    elif schema == "foxglove.FrameTransform":
        yield obj["child_frame_id"], ns(obj), obj["translation"]
    elif schema == "foxglove.FrameTransforms":
        for tr in obj["transforms"]:
            yield tr["child_frame_id"], ns(tr), tr["translation"]


# --------------------------------------------------------------------------- CSV and LASA


def read_csv(path: Path) -> Stream:
    """CSV with a header ``t,x,y`` or ``t,x,y,z``: ``t`` [s], positions [m]."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: cannot read ({e})") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise DataError(f"{path}: empty CSV file (expected a header t,x,y or t,x,y,z)")
    cols = [c.strip().lower() for c in lines[0].split(",")]
    if cols not in (["t", "x", "y"], ["t", "x", "y", "z"]):
        raise DataError(f"{path}: CSV header must be 't,x,y' or 't,x,y,z', got {lines[0].strip()!r}")
    try:
        data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2, dtype=np.float64)
    except ValueError as e:
        raise DataError(f"{path}: malformed CSV row ({' '.join(str(e).split())})") from None
    if data.shape[0] == 0:
        raise DataError(f"{path}: CSV has a header but no rows")
    if data.shape[1] != len(cols):
        raise DataError(f"{path}: CSV rows have {data.shape[1]} columns, the header {len(cols)}")
    bad = _nonfinite_rows(data)
    if bad:
        raise DataError(f"{path}: {bad[0]} of {len(data)} CSV rows hold NaN or inf (first: row {bad[1] + 1})")
    t = data[:, 0] - data[:, 0].min()
    return Stream(str(path), None, "csv", t, data[:, 1:], "csv")


def read_lasa(src: str, units: str = "m") -> list[Stream]:
    """The 7 demos of a LASA shape (``lasa:NAME`` or a ``.mat`` path), in metres."""
    from pipeline.ingest.lasa import load_lasa

    demos = load_lasa(src, units=units)
    name = src if src.startswith("lasa:") else os.fspath(src)
    return [
        Stream(name, None, "lasa", d.t, d.pos, "lasa", xdot=d.vel, split=False, note=f"demo {i + 1}")
        for i, d in enumerate(demos)
    ]
