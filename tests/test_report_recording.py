"""Rerun recordings: one .rrd per trial, written without a viewer or a socket."""

from __future__ import annotations

import socket
import subprocess
from pathlib import Path

import numpy as np
import pytest
from _report_util import make_run_folder

from pipeline.compose import sim_hooks
from pipeline.errors import DataError
from pipeline.report.recording import record_run, record_trial
from pipeline.runs import RunFolder, TrialSummary, notable_trials


def _entities(rrd: Path) -> dict[str, int]:
    from rerun.chunk import RrdReader

    summary = RrdReader(rrd).store().summary()
    out = {}
    for line in str(summary).splitlines():
        parts = line.split()
        if parts and parts[0].startswith("/") and parts[1].startswith("rows="):
            out[parts[0]] = int(parts[1][5:])
    return out


def test_record_trial_offline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run = make_run_folder(tmp_path / "run", "dynamic", [True])

    def no_network(*args: object, **kwargs: object) -> None:
        raise AssertionError("record_trial tried to open a connection")

    def no_process(*args: object, **kwargs: object) -> None:
        raise AssertionError("record_trial tried to start a process (a viewer?)")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    monkeypatch.setattr(subprocess, "Popen", no_process)
    rrd = record_trial(
        run / "trials" / "000.npz",
        run / "trials" / "000.json",
        run / "recordings" / "000.rrd",
        hooks=sim_hooks(),
    )
    assert rrd.is_file() and rrd.stat().st_size > 1000
    assert [p.name for p in rrd.parent.iterdir()] == ["000.rrd"]  # no temporary file left
    monkeypatch.undo()
    ent = _entities(rrd)
    T = np.load(run / "trials" / "000.npz")["t"].size
    for path in (
        "/world/ee",
        "/world/box",
        "/world/box_est",
        "/plots/box_speed",
        "/plots/box_angular_speed",
        "/plots/ee_speed",
        "/plots/clearance",
    ):
        assert ent.get(path) == T, (path, ent.get(path))
    for path in ("/world/box/envelope", "/world/box/geometry", "/world/ee_path", "/trial"):
        assert ent.get(path) == 1, path
    assert ent.get("/world/robot", 0) > 0  # link chain by forward kinematics of the sim's scene


def test_record_bad_trial_leaves_nothing(tmp_path: Path) -> None:
    run = make_run_folder(tmp_path / "run", "dynamic", [True])
    npz = run / "trials" / "000.npz"
    npz.write_bytes(b"truncated")
    with pytest.raises(DataError, match=r"000.npz: not a readable .npz"):
        record_trial(npz, npz.with_suffix(".json"), run / "recordings" / "000.rrd")
    assert not (run / "recordings").exists() or not any((run / "recordings").iterdir())


def test_record_run(tmp_path: Path) -> None:
    run = make_run_folder(tmp_path / "run", "none", [False, True])
    files = record_run(run)  # without the simulation's hooks: everything but the robot
    assert [p.name for p in files] == ["000.rrd", "001.rrd"]
    ent = _entities(files[0])
    assert ent.get("/world/box") and "/world/robot" not in ent


# --------------------------------------------------------------------------- which trials are recorded


def _summary(i: int, ok: bool, c: float) -> TrialSummary:
    return TrialSummary(index=i, avoidance="dynamic", success=ok, min_clearance=c)


def test_notable_trials_are_failures_then_the_closest_dodges() -> None:
    trials = [
        _summary(0, True, 0.09),
        _summary(1, False, -0.004),
        _summary(2, True, 0.03),
        _summary(3, True, 0.05),
        _summary(4, False, -0.001),
        _summary(5, False, -0.006),
        _summary(6, True, 0.02),
    ]
    # 3 failures, n = 4: the two worst failures, the two closest dodges, by index
    assert [t.index for t in notable_trials(trials, 4)] == [1, 2, 5, 6]
    # all dodged: the closest ones
    oks = [t for t in trials if t.success]
    assert [t.index for t in notable_trials(oks, 2)] == [2, 6]
    # all failed: failures fill every slot
    fails = [t for t in trials if not t.success]
    assert [t.index for t in notable_trials(fails, 4)] == [1, 4, 5]
    assert notable_trials(trials, 0) == []


def test_record_run_picks_indices_or_notable_and_keeps_current_files(tmp_path: Path) -> None:
    run = make_run_folder(tmp_path / "run", "dynamic", [True, False, True, True])
    files = record_run(run, indices=[3, 3, 0])
    assert [p.name for p in files] == ["003.rrd", "000.rrd"]
    with pytest.raises(DataError, match="no trial 7"):
        record_run(run, indices=[7])
    want = [f"{t.index:03d}.rrd" for t in notable_trials(RunFolder(run).trials(), 2)]
    stamp = files[0].stat().st_mtime_ns
    files = record_run(run, notable=2, skip_current=True)
    assert [p.name for p in files] == want and "001.rrd" in want  # the failure is always among them
    if "003.rrd" in want:
        assert (run / "recordings" / "003.rrd").stat().st_mtime_ns == stamp  # current: not rewritten


def test_simulate_records_the_notable_trials_and_record_adds_others(tmp_path: Path) -> None:
    """`pipeline simulate` records what the report shows; `pipeline record RUN --trial N` the rest."""
    from conftest import assert_clean_error, run_cli

    from pipeline.compose import NOTABLE_RECORDINGS, simulate
    from pipeline.sim.commands import SimulateOptions

    out = tmp_path / "run"
    lines = simulate(out, SimulateOptions(trials=6, seed=0, workers=1))
    want = {f"{t.index:03d}.rrd" for t in notable_trials(RunFolder(out).trials(), NOTABLE_RECORDINGS)}
    assert {p.name for p in (out / "recordings").iterdir()} == want and len(want) == NOTABLE_RECORDINGS
    assert any(f"recorded {NOTABLE_RECORDINGS} notable trials" in ln for ln in lines)
    other = next(i for i in range(6) if f"{i:03d}.rrd" not in want)
    res = run_cli("record", str(out), "--trial", str(other))
    assert res.returncode == 0, res.stderr
    assert (out / "recordings" / f"{other:03d}.rrd").is_file() and "dynamic: wrote 1 recordings" in res.stdout
    assert_clean_error(run_cli("record", str(out), "--trial", "42"), "no trial 42")


def test_robot_chain_draws_the_runs_builtin_arm() -> None:
    """A run of a built-in arm (run.json ``robot = builtin:NAME``) is drawn with that arm: at q = 0
    the chain ends at the arm's own flange height (iiwa 14: 0.36 + 0.42 + 0.40 + 0.126 m; LWR 4+:
    0.31 + 0.40 + 0.39 + 0.078 m above the mounting plane)."""
    from pipeline.report.recording import robot_chain
    from pipeline.sim.scene import build_scene

    q = np.zeros((1, 7))
    heights = {}
    for robot in ("builtin:iiwa14", "builtin:kuka_lwr4"):
        res = robot_chain(q, {"robot": robot}, build_scene)
        assert res is not None
        heights[robot] = float(res[0][0, -1, 2])
    assert abs(heights["builtin:iiwa14"] - 1.306) < 1e-6
    assert abs(heights["builtin:kuka_lwr4"] - 1.178) < 1e-6
