"""Run folders (pipeline.runs): trial/1 checks, the one aggregation, run/1 headers, resume after a kill."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from pipeline.artifacts import load_json, save_npz, temp_target
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.errors import DataError
from pipeline.runs import (
    RunFolder,
    RunHeader,
    RunMismatchError,
    TrialSummary,
    aggregate,
    run_metrics,
    trial_stem,
)
from pipeline.stats import wilson_interval

# --------------------------------------------------------------------------- trial/1


def _info(index: int, success: bool = True, clearance: float = 0.05, **extra: object) -> dict:
    return {"index": index, "avoidance": "dynamic", "success": success, "min_clearance": clearance, **extra}


def test_trial_stem():
    assert [trial_stem(i) for i in (0, 7, 999, 1000, 12345)] == ["000", "007", "999", "1000", "12345"]


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"index": -1}, "'index' must be a non-negative integer"),
        ({"index": True}, "'index' must be a non-negative integer"),
        ({"success": 1}, "'success' must be true or false"),
        ({"avoidance": None}, "'avoidance' must be a string"),
        ({"min_clearance": None}, "missing field 'min_clearance'"),
        ({"min_clearance": float("nan")}, "'min_clearance' must be a finite number"),
        ({"time_saturated": "0.1"}, "'time_saturated' must be a finite number"),
        ({"params": [1]}, "'params' must be an object"),
        ({"contact_bodies": ["link5", 3]}, "'contact_bodies' must be a list of names"),
    ],
)
def test_trial_summary_refuses_bad_fields(change: dict, needle: str):
    with pytest.raises(DataError, match=f"trial.json: .*{needle}"):
        TrialSummary.from_json({**_info(0), **change}, "trial.json")


def test_trial_summary_keeps_fields_and_extras():
    s = TrialSummary.from_json(_info(3, False, -0.01, contact_bodies=["link5"], end="passed", tick_us=9.0))
    assert (s.index, s.success, s.min_clearance, s.contact_bodies) == (3, False, -0.01, ("link5",))
    assert s.time_saturated is None and s.info["end"] == "passed" and s.control_time_us == 9.0


# --------------------------------------------------------------------------- aggregate


def test_aggregate_counts_and_statistics():
    infos = [
        _info(0, True, 0.08, time_saturated=0.1, max_ee_deviation=0.2),
        _info(1, False, -0.004, time_saturated=0.3, max_ee_deviation=0.4, contact_bodies=["link5", "link6"]),
        _info(2, True, 0.02, max_ee_deviation=0.3),  # records no saturation: counts 0
        _info(3, False, 0.0, time_saturated=0.0, contact_bodies=["link6"]),  # no deviation recorded
    ]
    a = aggregate([TrialSummary.from_json(i) for i in infos])
    assert (a.avoidance, a.trials, a.successes, a.failures, a.success_rate) == ("dynamic", 4, 2, 2, 0.5)
    assert a.success_ci95 == wilson_interval(2, 4)
    assert (a.min_clearance.min, a.min_clearance.median) == (-0.004, 0.01)
    assert a.min_clearance.mean == pytest.approx((0.08 - 0.004 + 0.02 + 0.0) / 4)
    assert a.time_saturated_mean == pytest.approx(0.1) and a.time_saturated_max == 0.3
    assert a.max_ee_deviation_mean == pytest.approx(0.3)
    assert a.contact_bodies == {"link5": 1, "link6": 2} and a.contacts == 2
    assert a.failed_trials == (1, 3) and a.control_time_us is None
    empty = aggregate([], "cbf")
    assert (empty.trials, empty.success_rate, empty.min_clearance.min, empty.success_ci95) == (
        0,
        None,
        None,
        (0, 1),
    )


def test_run_metrics_layout():
    a = aggregate([TrialSummary.from_json(_info(0, True, 0.1, time_saturated=0.0, max_ee_deviation=0.2))])
    m = run_metrics(a, {"seed": 1})
    assert m["schema"] == "metrics/1"
    assert list(m)[5:] == [
        "avoidance",
        "trials",
        "successes",
        "success_rate",
        "success_ci95",
        "min_clearance",
        "time_saturated_mean",
        "max_ee_deviation_mean",
        "contact_bodies",
        "failed_trials",
        "config",
    ]
    assert m["success_ci95"] == list(wilson_interval(1, 1)) and m["config"] == {"seed": 1}


# --------------------------------------------------------------------------- run/1 and the folder


def _header(**change: object) -> RunHeader:
    args: dict = {
        "avoidance": "dynamic",
        "seed": 0,
        "trials": 3,
        "config": {"box": {"size": (0.1, 0.2, 0.3)}},
        "inputs": {"model": "m.json", "shape": "s.json"},
    }
    args.update(change)
    return RunHeader(**args)


def test_open_writes_the_header_and_refuses_another_campaign(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "m.json").write_text("{}")
    rf = RunFolder(tmp_path / "run")
    rf.open(_header())
    head = load_json(rf.run_json, "run")
    assert head["config"] == {"box": {"size": [0.1, 0.2, 0.3]}} and head["model"] == "m.json"
    rf.open(_header(inputs={"model": str(tmp_path / "m.json"), "shape": "s.json"}))  # the same file
    rf.open(_header(trials=5))  # a longer run of the same campaign extends it
    assert load_json(rf.run_json)["trials"] == 5
    for change, what in [
        ({"seed": 1}, "seed"),
        ({"avoidance": "cbf"}, "avoidance mode"),
        ({"config": {"box": {"size": (0.1, 0.2, 0.4)}}}, "config"),
        ({"inputs": {"model": "other.json", "shape": "s.json"}}, "model"),
    ]:
        with pytest.raises(RunMismatchError, match=rf"run.json: made with another .*\(differs: {what}\)"):
            rf.open(_header(**change))


def test_a_refitted_input_under_the_same_name_is_another_campaign(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    """run.json records the inputs' SHA-256: a model refitted to the same path is refused on resume
    (its trials would mix two models); headers written before the digests are not compared."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "m.json").write_text('{"K": 1}')
    rf = RunFolder(tmp_path / "run")
    rf.open(_header())
    assert set(load_json(rf.run_json)["input_digests"]) == {"model"}  # s.json does not exist
    rf.open(_header())  # same content: resumed
    (tmp_path / "m.json").write_text('{"K": 15}')
    with pytest.raises(RunMismatchError, match=r"differs: model file content"):
        rf.open(_header())
    old = load_json(rf.run_json)
    old.pop("input_digests")
    rf.run_json.write_text(json.dumps(old))
    rf.open(_header())  # a folder from before the digests: names compared only


def test_resume_refuses_a_trial_of_another_spec(tmp_path: Path):
    rf = RunFolder(tmp_path)
    t = np.linspace(0.0, 1.0, 5)
    rf.write_trial({**_info(0), "params": {"seed": 0, "box_speed": 1.0}}, {"t": t})
    assert rf.is_finished(0) and not rf.is_finished(1)
    assert rf.resume(1, {}) is None
    assert rf.resume(0, {"seed": 0, "box_speed": 1.0}).index == 0
    with pytest.raises(RunMismatchError, match="000.json: this run folder holds a trial of another campaign"):
        rf.resume(0, {"seed": 0, "box_speed": 2.0})


def test_a_header_is_renamed_only_after_its_arrays(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A writer stopped between the two renames leaves an unfinished trial, not a header without arrays."""
    real = os.replace

    def replace(src: str, dst: str) -> None:
        if str(dst).endswith(".json"):
            raise OSError("disk full")
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OSError, match="disk full"):
        save_npz(tmp_path / "trials" / "000.npz", {"t": np.zeros(2)}, {"schema": "trial/1"})
    monkeypatch.undo()
    assert sorted(p.name for p in (tmp_path / "trials").iterdir()) == ["000.npz"]
    rf = RunFolder(tmp_path)
    assert not rf.is_finished(0) and rf.trials() == []


def test_temp_names():
    assert temp_target(".002.npz.k3j_x9ab.tmp.npz") == "002.npz"
    assert temp_target(".002.json.a1b2c3d4.tmp") == "002.json"
    assert temp_target(".002.rrd.zz9_0000.tmp.rrd") == "002.rrd"
    for name in ("002.npz", ".hidden", "notes.tmp", ".002.npz.abc.tmp.rrd", "002.json.abc.tmp"):
        assert temp_target(name) is None, name


# --------------------------------------------------------------------------- resume after a kill (real trials)


def _kill_mid_write(run_dir: Path, index: int) -> None:
    """A writer SIGKILLed while compressing trial ``index``: its temporary files stay behind."""
    code = (
        "import os, signal, sys\n"
        "import numpy as np\n"
        "from pipeline.runs import RunFolder\n"
        "def die(out, **arrays):\n"
        "    out.write(b'PK partial'); out.flush(); os.kill(os.getpid(), signal.SIGKILL)\n"
        "np.savez_compressed = die\n"
        f"RunFolder(sys.argv[1]).write_trial({{'index': {index}, 'params': {{}}}}, {{'t': np.zeros(3)}})\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code, str(run_dir)], cwd=REPO, capture_output=True, timeout=120
    )
    assert res.returncode == -9, res.stderr


def _temps(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if temp_target(p.name))


def _trials(run_dir: Path) -> dict[str, object]:
    out: dict[str, object] = {}
    for p in sorted((run_dir / "trials").iterdir()):
        if p.suffix == ".json":
            out[p.name] = {
                k: v for k, v in json.loads(p.read_text()).items() if k not in ("created", "version")
            }
        else:
            with np.load(p, allow_pickle=False) as z:
                out[p.name] = {k: z[k].tobytes() + str(z[k].dtype).encode() for k in z.files}
    return out


def test_resume_after_a_kill_sweeps_temps_and_completes_the_run(tmp_path: Path):
    from pipeline.sim.commands import SimulateOptions, run_simulate

    ref, run = tmp_path / "ref", tmp_path / "run"
    run_simulate(ref, SimulateOptions(trials=3, seed=2, workers=1))
    # what a killed campaign leaves: trial 0 done, trial 1 with its arrays but not its header
    # (killed between the renames), trial 2 killed while being written, a recording half written
    shutil.copytree(ref, run)
    (run / "trials" / "001.json").unlink()
    for p in (run / "trials" / "002.npz", run / "trials" / "002.json", run / "metrics.json"):
        p.unlink()
    _kill_mid_write(run, 2)
    (run / "recordings").mkdir()
    (run / "recordings" / ".000.rrd.ab12cd34.tmp.rrd").write_bytes(b"partial")
    (run / "notes.txt").write_text("not a temporary file\n")
    # the three kinds a killed campaign leaves: .002.npz.<random>.tmp.npz and .002.json.<random>.tmp
    # (trials/), .000.rrd.<random>.tmp.rrd (recordings/)
    left = _temps(run)
    assert sorted(temp_target(Path(t).name) for t in left) == ["000.rrd", "002.json", "002.npz"], left
    assert {Path(t).parent.name for t in left} == {"trials", "recordings"}
    done_before = (run / "trials" / "000.npz").stat().st_mtime_ns

    run_simulate(run, SimulateOptions(trials=3, seed=2, workers=1))

    assert _temps(run) == []
    assert (run / "notes.txt").is_file()
    assert (run / "trials" / "000.npz").stat().st_mtime_ns == done_before  # not redone
    assert _trials(run) == _trials(ref)  # the completed run is the uninterrupted one
    m_ref, m_run = (load_json(d / "metrics.json", "metrics") for d in (ref, run))
    assert {k: v for k, v in m_run.items() if k != "created"} == {
        k: v for k, v in m_ref.items() if k != "created"
    }


def test_resume_sweeps_the_temps_of_a_multi_mode_folder(tmp_path: Path):
    """The folder of run folders (``--avoidance A --avoidance B``) keeps no temporary file either."""
    from pipeline.sim.commands import SimulateOptions, run_simulate

    run = tmp_path / "run"
    (run / "dynamic" / "trials").mkdir(parents=True)
    (run / ".metrics.json.q1w2e3r4.tmp").write_text("{")  # root metrics.json, killed mid-write
    (run / "dynamic" / "trials" / ".000.json.a1b2c3d4.tmp").write_text("{")
    run_simulate(
        run, SimulateOptions(trials=1, seed=2, workers=1, modes=(AvoidanceMode.DYNAMIC, AvoidanceMode.NONE))
    )
    assert _temps(run) == []
    assert (run / "metrics.json").is_file() and (run / "none" / "trials" / "000.json").is_file()


def test_a_folder_from_before_a_new_setting_resumes_while_that_setting_is_its_default(tmp_path: Path):
    """A config key added since a folder was made (absent from its run.json) counts as its default
    on resume: the folder resumes while the run keeps the default, and is refused once it does not."""
    defaults = {"box": {"size": [0.1, 0.2, 0.3]}, "sensing": {"hold_after": 0.1, "lost_speed": 0.5}}
    rf = RunFolder(tmp_path / "run")
    rf.open(_header(config={"box": {"size": (0.1, 0.2, 0.3)}, "sensing": {"hold_after": 0.1}}))
    now = {"box": {"size": (0.1, 0.2, 0.3)}, "sensing": {"hold_after": 0.1, "lost_speed": 0.5}}
    rf.open(_header(config=now, config_defaults=defaults))  # resumed; run.json now lists the new key
    assert load_json(rf.run_json)["config"]["sensing"]["lost_speed"] == 0.5
    rf2 = RunFolder(tmp_path / "run2")
    rf2.open(_header(config={"box": {"size": (0.1, 0.2, 0.3)}, "sensing": {"hold_after": 0.1}}))
    changed = {"box": {"size": (0.1, 0.2, 0.3)}, "sensing": {"hold_after": 0.1, "lost_speed": 2.0}}
    with pytest.raises(RunMismatchError, match=r"differs: config"):
        rf2.open(_header(config=changed, config_defaults=defaults))
    with pytest.raises(RunMismatchError, match=r"differs: config"):  # without defaults: compared as written
        rf2.open(_header(config=now))
