"""Software in the loop: the plant here, the node in another process, over zenoh and DDS.

Lockstep trials equal the in-process ones (the same controller code path behind the transport;
the only difference is the wire's nanosecond stamps, ~1e-12 in the arrays); real time records
its latencies; a trial of two boxes re-subscribes the node to the second box's topic.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.sil.campaign import SilRunner
from pipeline.sim.campaign import run_campaign, sample_trials
from pipeline.sim.commands import load_inputs
from pipeline.sim.trial import simulate_trial


@pytest.fixture(scope="module")
def ctx():  # type: ignore[no-untyped-def]
    return load_inputs()


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("kind", ["zenoh", "dds"])
def test_lockstep_trials_equal_the_in_process_ones(ctx, kind: str, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    specs = sample_trials(ctx.config, 2, 0, AvoidanceMode.DYNAMIC)
    run = tmp_path / "run"
    metrics = run_campaign(run, specs, ctx, runner=SilRunner(ctx, AvoidanceMode.DYNAMIC, transport=kind))
    assert metrics["trials"] == 2
    for spec in specs:
        ref = simulate_trial(spec, ctx)
        got = _arrays(run / "trials" / f"{spec.index:03d}.npz")
        head = json.loads((run / "trials" / f"{spec.index:03d}.json").read_text())
        assert head["success"] == ref.summary["success"]
        assert head["end"] == ref.summary["end"]
        assert head["sil"]["transport"] == kind and head["sil"]["lockstep"] is True
        assert head["sil"]["commands"] > 0 and head["sil"]["missed_deadlines"] == 0
        assert set(got) == set(ref.arrays)
        for k, want in ref.arrays.items():
            assert got[k].shape == want.shape, k
            np.testing.assert_allclose(got[k].astype(float), want.astype(float), rtol=0, atol=1e-9, err_msg=k)


def test_realtime_trials_record_their_latencies(ctx, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    specs = sample_trials(ctx.config, 1, 0, AvoidanceMode.DYNAMIC)
    run = tmp_path / "rt"
    run_campaign(
        run, specs, ctx, runner=SilRunner(ctx, AvoidanceMode.DYNAMIC, transport="zenoh", lockstep=False)
    )
    head = json.loads((run / "trials" / "000.json").read_text())
    sil = head["sil"]
    assert sil["lockstep"] is False
    n = sil["commands"] + sil["missed_deadlines"]
    assert n == pytest.approx(head["duration"] / 0.001 + 1, abs=1)  # one joint state per physics step
    assert sil["state_to_command_us"]["n"] == sil["commands"] > 0
    assert 0 < sil["state_to_command_us"]["p50"] < 1e6
    assert sil["capture_to_command_ms"]["p50"] > 0  # the tracker's latency at least
    assert sil["period_error_us"]["n"] == n


def test_two_boxes_over_the_wire(ctx, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The node re-subscribes for the second box after the reset; lockstep equals in process."""
    import dataclasses

    from pipeline.sim.commands import load_inputs as load

    c2 = load(preset="two-boxes")
    spec = sample_trials(c2.config, 1, 0, AvoidanceMode.DYNAMIC, "two-boxes")[0]
    assert len(spec.extra_boxes) == 1
    spec = dataclasses.replace(spec, index=0)
    run = tmp_path / "two"
    run_campaign(run, [spec], c2, runner=SilRunner(c2, AvoidanceMode.DYNAMIC, transport="zenoh"))
    ref = simulate_trial(spec, c2)
    got = _arrays(run / "trials" / "000.npz")
    np.testing.assert_allclose(got["q"], ref.arrays["q"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got["boxes_position"], ref.arrays["boxes_position"], rtol=0, atol=1e-9)


def test_a_served_session_is_recorded_and_reads_back(ctx, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """``serve --record``: the node's topics land in one MCAP; ``pipeline ingest`` of its
    ``flange/pose`` gives the flange path the plant had, and the session page reads it."""
    from pipeline.ingest.sources import read_source
    from pipeline.report.session import session_report

    spec = sample_trials(ctx.config, 1, 0, AvoidanceMode.DYNAMIC)[0]
    mcap = tmp_path / "session.mcap"
    run = tmp_path / "run"
    run_campaign(run, [spec], ctx, runner=SilRunner(ctx, AvoidanceMode.DYNAMIC, record=str(mcap)))
    arrays = _arrays(run / "trials" / "000.npz")
    (stream,) = read_source(str(mcap), "flange/pose", None)
    # one flange pose per joint state (one per physics step, from t = 0, which ingest takes for an
    # unset stamp: it orders by log time then); the trial recorded every record_every-th step
    assert len(stream.t) == round(arrays["t"][-1] / 0.001) + 1 or len(stream.t) >= len(arrays["t"])
    idx = np.round(arrays["t"] / 0.001).astype(int)
    np.testing.assert_allclose(stream.x[idx], arrays["ee"], rtol=0, atol=1e-9)
    m = session_report(mcap, tmp_path / "session.html")
    assert m["joint_states"] == m["commands"] == len(stream.t)
    assert (tmp_path / "session.html").stat().st_size > 10_000
