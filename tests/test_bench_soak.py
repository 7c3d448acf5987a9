"""``pipeline bench soak``: the shipped node in its own process, served by a 1 kHz driver over zenoh.

No timing is asserted (a shared machine swings every figure); what must hold on any load: each
joint state the node received got exactly one command, the commands carry the stamps of states
that were sent, the driver's bookkeeping adds up, nothing was dropped as malformed and the
in-process reference replayed every state the driver sent.
"""

from __future__ import annotations

import numpy as np

from pipeline.bench.soak import BOX_SWEEP, box_position, lines_of, soak


def test_box_path_sweeps_through_the_target_and_back() -> None:
    c = np.array([0.5, 0.1])
    t = np.linspace(0.0, 20.0, 20001)
    y = np.array([box_position(ti, c, 0.1)[1] for ti in t]) - c[1]
    assert abs(np.max(y) - BOX_SWEEP) < 1e-3
    assert abs(np.min(y) + BOX_SWEEP) < 1e-3
    assert np.max(np.abs(np.diff(y))) < 0.8 * 1e-3 + 1e-9  # continuous: no jump at the turns
    crossings = np.sum(np.diff(np.sign(y)) != 0)
    assert crossings >= 5  # it passes the target again and again


def test_a_short_soak_answers_every_received_state_once() -> None:
    fig = soak(2.0, "zenoh")
    counts = fig["node_counts"]
    assert fig["states"] == 2000
    assert fig["answered"] + fig["lost"] == fig["states"]
    assert fig["answered"] > 0
    # the node answers each joint state it decoded with one command (none dropped as malformed)
    assert counts["commands"] == counts["states"] >= fig["answered"]
    malformed = {k: v for k, v in fig["node_drops"].items() if k != "future_stamp"}
    assert not malformed, malformed
    assert fig["in_process_compute_us"]["n"] == fig["states"]
    assert fig["node"]["compute_us"]["n"] == counts["states"]
    assert len(lines_of(fig)) == 5


def test_a_watched_soak_feeds_a_viewer_and_a_recording() -> None:
    """``--watch``: a viewer in another process receives the live view's channels while the node
    answers the driver, and the recording is written; the comparison line names both."""
    from pipeline.bench.soak import watch_lines

    alone = soak(2.0, "zenoh")
    watched = soak(2.0, "zenoh", watch="live+record")
    assert watched["answered"] > 0 and watched["node_counts"]["commands"] == watched["node_counts"]["states"]
    assert watched["viewer"]["messages"] > 0 and watched["viewer"]["channels"] >= 6
    assert watched["record_bytes"] > 0
    (line,) = watch_lines([alone, watched])
    assert line.startswith("watch live+record:") and "the recording" in line


def test_scheduling_requests_are_checked_and_applied() -> None:
    """``--cpu`` / ``--priority``: an impossible request is a clear ConfigError; a possible one is
    applied to this thread (SCHED_FIFO where the system permits it) and undone by reset."""
    import os

    import pytest

    from pipeline.errors import ConfigError
    from pipeline.runtime.pacing import reset_scheduling, set_scheduling

    with pytest.raises(ConfigError, match="--priority must be in"):
        set_scheduling(0)
    with pytest.raises(ConfigError, match="--cpu 4096: cannot pin"):
        set_scheduling(None, [4096])
    before = os.sched_getaffinity(0)
    try:
        assert set_scheduling(None, sorted(before)) == f"CPUs {','.join(map(str, sorted(before)))}"
        try:
            desc = set_scheduling(10)
        except ConfigError as e:  # an unprivileged user: the refusal says how to get it
            assert "CAP_SYS_NICE" in str(e)
        else:
            assert desc == "SCHED_FIFO priority 10" and os.sched_getscheduler(0) == os.SCHED_FIFO
    finally:
        reset_scheduling()
        os.sched_setaffinity(0, before)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
