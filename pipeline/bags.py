"""Writing recordings: ROS 1 bags and ROS 2 MCAP files of rosbags message objects, atomically.

The one writer of the recordings this package makes (the sample and test data of
:mod:`pipeline.ingest.synth` and :mod:`pipeline.geometry.sampling`). Each file is written to a
temporary name beside the destination and renamed onto it once complete
(:func:`pipeline.artifacts.atomic_path`): a failed write leaves no partial file and an existing
file is replaced whole. ``rosbags`` and ``mcap`` are imported when a file is written.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from pipeline.artifacts import atomic_path

__all__ = ["BagMessage", "write_mcap_ros2", "write_ros1_bag"]


class BagMessage(NamedTuple):
    """One message to write: ``topic`` its index in the writer's topic list, ``log_ns`` the log
    (receive) time [ns], ``msg`` the rosbags message object of the topic's type, ``sequence`` its
    MCAP sequence number (ROS 1 bags have none)."""

    topic: int
    log_ns: int
    msg: Any
    sequence: int = 0


def write_ros1_bag(
    path: str | os.PathLike[str],
    typestore: Any,
    topics: Sequence[tuple[str, str]],
    messages: Iterable[BagMessage],
    *,
    compression: str | None = None,
) -> Path:
    """Write ``messages`` to the ROS 1 bag ``path`` (``rosbags.rosbag1``) in the given order.

    ``topics``: ``(name, message type)`` pairs, one connection each in that order; ``typestore``
    serialises the messages (ROS 1 wire format); ``compression``: None, ``"bz2"`` or ``"lz4"``.
    Returns the path.
    """
    from rosbags.rosbag1 import Writer

    dest = Path(path)
    with atomic_path(dest, suffix=".bag") as tmp:
        tmp.unlink()  # the writer creates the file itself
        writer = Writer(tmp)
        if compression:
            writer.set_compression(Writer.CompressionFormat[compression.upper()])
        with writer as w:
            conns = [w.add_connection(name, typ, typestore=typestore) for name, typ in topics]
            for m in messages:
                w.write(conns[m.topic], m.log_ns, typestore.serialize_ros1(m.msg, topics[m.topic][1]))
    return dest


def write_mcap_ros2(
    path: str | os.PathLike[str],
    typestore: Any,
    topics: Sequence[tuple[str, str]],
    messages: Iterable[BagMessage],
    *,
    library: str = "dodge-pipeline",
) -> Path:
    """Write ``messages`` to the ROS 2 MCAP file ``path`` (``mcap`` writer, profile ``ros2``, CDR
    messages, ``ros2msg`` schemas from ``typestore``) in the given order; the publish time is the
    log time. Returns the path."""
    from mcap.writer import Writer

    dest = Path(path)
    with atomic_path(dest, suffix=".mcap") as tmp, open(tmp, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library=library)
        chans = []
        for name, typ in topics:
            schema = typestore.generate_msgdef(typ, ros_version=2)[0].encode()
            sid = w.register_schema(name=typ, encoding="ros2msg", data=schema)
            chans.append(w.register_channel(topic=name, message_encoding="cdr", schema_id=sid))
        for m in messages:
            data = bytes(typestore.serialize_cdr(m.msg, topics[m.topic][1]))
            w.add_message(
                chans[m.topic], log_time=m.log_ns, publish_time=m.log_ns, sequence=m.sequence, data=data
            )
        w.finish()
    return dest
