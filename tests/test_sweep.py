"""Sweeps: grid parsing, config mapping, resume, per-cell statistics, Ray = local, the page."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from _backend_util import log_lines, read_trials, toy_campaign, toy_sweep
from conftest import REPO, assert_clean_error, run_cli

from pipeline.errors import ConfigError
from pipeline.runs import RunMismatchError
from pipeline.sim.backends import TrialError
from pipeline.sim.grid import ALIASES, apply_value, parse_axis, parse_grid
from pipeline.stats import wilson_interval

# --------------------------------------------------------------------------- grid


def test_parse_ranges_and_lists():
    a = parse_axis("box_speed=0.6:2.5:8")
    assert a.path == "scenario.speed"
    np.testing.assert_allclose(a.values, np.linspace(0.6, 2.5, 8), rtol=1e-11, atol=0)
    assert parse_axis("box_spin_deg=40:240:6").values == (40, 80, 120, 160, 200, 240)
    assert parse_axis("avoidance.rho=1,2,4").values == (1, 2, 4)
    assert parse_axis("sensing.oracle=true,false").values == (True, False)
    assert parse_axis("avoidance.rho=0.5,1e1").values == (0.5, 10.0)
    assert parse_axis("box_speed=1:1:1").values == (1,)


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("box_speed", "expected NAME=START:STOP:COUNT or NAME=A,B,C"),
        ("box_speed=", "expected NAME=START:STOP:COUNT"),
        ("box_speed=1:2", "three fields"),
        ("box_speed=1:2:0", "COUNT must be a positive integer"),
        ("box_speed=1:2:2.5", "COUNT must be a positive integer"),
        ("box_speed=a:2:3", "START and STOP must be numbers"),
        ("box_speed=1,1", "repeated values"),
        ("box speed=1,2", "not a parameter name"),
        ("box_speed=1,nan", "not finite"),
    ],
)
def test_bad_grid_items(item, message):
    with pytest.raises(ConfigError, match=message):
        parse_axis(item)


def test_grid_axes_must_differ():
    with pytest.raises(ConfigError, match="both set avoidance.rho"):
        parse_grid(["reactivity=1,2", "avoidance.rho=3,4"])
    with pytest.raises(ConfigError, match="at least one --grid"):
        parse_grid([])


def test_aliases_set_the_dodge_config_fields():
    from pipeline.sim.config import DodgeConfig

    base = DodgeConfig()
    for name, path in ALIASES.items():  # every alias names a real field
        head, _, leaf = path.rpartition(".")
        current = getattr(getattr(base, head), leaf)
        new = apply_value(base, path, current)
        assert new == base, name
    cfg = apply_value(base, "scenario.speed", 1.2)
    assert cfg.scenario.speed == (1.2, 1.2) and cfg.scenario.spin_deg == base.scenario.spin_deg
    assert apply_value(base, ALIASES["safety_factor"], 2).avoidance.eta == (2.0, 2.0, 2.0)
    assert apply_value(base, ALIASES["reactivity"], 4).avoidance.rho == 4.0
    with pytest.raises(ConfigError, match="eta must be >= 1"):
        apply_value(base, ALIASES["safety_factor"], 0.5)
    with pytest.raises(ConfigError, match="unknown config key 'avoidance.nope'"):
        apply_value(base, "avoidance.nope", 1)
    with pytest.raises(ConfigError, match="is a table"):
        apply_value(base, "avoidance", 1)


def test_wilson_interval():
    lo, hi = wilson_interval(16, 20)  # textbook value: [0.584, 0.919]
    assert lo == pytest.approx(0.584, abs=1e-3) and hi == pytest.approx(0.919, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    for k, n in [(0, 1), (3, 7), (19, 20), (500, 1000)]:
        lo, hi = wilson_interval(k, n)
        assert lo <= k / n <= hi
    # more trials, narrower
    assert np.diff(wilson_interval(8, 10)) > np.diff(wilson_interval(80, 100))


# --------------------------------------------------------------------------- sweeps (stand-in trials)


def test_sweep_writes_cells_counts_and_page(tmp_path):
    out = tmp_path / "sw"
    lines = toy_sweep(out, trials_per_cell=20)
    assert any("6 cells x 2 mode(s) x 20 trials = 240 trials" in ln for ln in lines)
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["schema"] == "sweep/1"
    assert [a["name"] for a in doc["axes"]] == ["box_speed", "safety_factor"]
    assert len(doc["cells"]) == 6
    for cell in doc["cells"]:
        for mode in ("dynamic", "none"):
            m = cell["modes"][mode]
            trials = read_trials(out / m["dir"])
            assert sorted(trials) == list(range(20))
            # the cell's value reached every trial (a fixed speed range samples that speed)
            assert {t["params"]["box_speed"] for t in trials.values()} == {cell["values"]["box_speed"]}
            assert all(t["avoidance"] == mode for t in trials.values())
            k = sum(t["success"] for t in trials.values())
            assert (m["trials"], m["successes"]) == (20, k)
            lo, hi = m["success_ci95"]
            assert lo <= k / 20 <= hi
            assert m["verdict"] == ("inside" if lo >= 0.8 else "outside" if hi < 0.8 else "uncertain")
            run = json.loads((out / m["dir"] / "run.json").read_text())
            assert run["schema"] == "run/1" and run["avoidance"] == mode and run["seed"] == 4
    # the stand-in never succeeds without avoidance; with it, slow boxes are dodged
    assert all(c["modes"]["none"]["verdict"] == "outside" for c in doc["cells"])
    slow = [c for c in doc["cells"] if c["values"]["box_speed"] == 0.6]
    assert all(c["modes"]["dynamic"]["verdict"] == "inside" for c in slow)
    fast = [c for c in doc["cells"] if c["values"] == {"box_speed": 2.0, "safety_factor": 1}]
    assert fast[0]["modes"]["dynamic"]["verdict"] == "outside"  # the envelope ends inside the grid
    env = doc["envelope"]["dynamic"]
    assert env["axis"] == "box_speed" and len(env["limits"]) == 2
    assert all(lim["last_inside"] is not None for lim in env["limits"])
    html = (out / "report.html").read_text()
    assert "Avoidance: dynamic" in html and '"heatmap"' in html
    assert "<script src=" not in html and "cdn" not in html.lower().split("<script>", 1)[0]


def test_common_random_numbers_across_cells(tmp_path):
    out = tmp_path / "sw"
    toy_sweep(out, grid=("box_speed=0.6,1.2",), modes=("dynamic",))
    a, b = (read_trials(p / "dynamic") for p in sorted((out / "cells").iterdir()))
    assert [a[i]["params"]["seed"] for i in a] == [b[i]["params"]["seed"] for i in b]
    assert [a[i]["params"]["box_spin_deg"] for i in a] == [b[i]["params"]["box_spin_deg"] for i in b]


def test_rerun_only_does_what_is_missing(tmp_path):
    out, log = tmp_path / "sw", tmp_path / "log"
    camp = toy_campaign(log=str(log))
    toy_sweep(out, campaign=camp)
    assert len(log_lines(log)) == 72
    first = json.loads((out / "sweep.json").read_text())
    toy_sweep(out, campaign=camp)
    assert len(log_lines(log)) == 72  # nothing left to do
    victims = sorted((out / "cells").glob("*/dynamic/trials/00[13].npz"))[:3]
    for v in victims:
        v.unlink()
    lines = toy_sweep(out, campaign=camp)
    assert len(log_lines(log)) == 75 and any("(3 run now on local, 69 already done)" in ln for ln in lines)
    again = json.loads((out / "sweep.json").read_text())
    assert again["cells"] == first["cells"]  # deterministic: the same counts and intervals
    # a grid extended by one value runs only the new cells
    toy_sweep(out, grid=("box_speed=0.6:2.0:3", "safety_factor=1,1.5,2"), campaign=camp)
    assert len(log_lines(log)) == 75 + 3 * 2 * 6


def test_rerun_with_another_seed_is_refused(tmp_path):
    out = tmp_path / "sw"
    toy_sweep(out, grid=("box_speed=0.6,1.2",))
    with pytest.raises(RunMismatchError, match=r"made with another config, mode, seed .*\(differs: seed\)"):
        toy_sweep(out, grid=("box_speed=0.6,1.2",), seed=5)


def test_failed_trials_leave_the_rest_written(tmp_path):
    out = tmp_path / "sw"
    with pytest.raises(
        TrialError, match=r"4 of 24 trials failed \(cell box_speed=0.6 dynamic trial 2: ValueError"
    ):
        toy_sweep(out, grid=("box_speed=0.6,1.2",), campaign=toy_campaign(fail=(2,)), workers=2)
    assert not (out / "sweep.json").exists()
    assert sum(len(read_trials(p)) for p in (out / "cells").glob("*/*")) == 20
    toy_sweep(out, grid=("box_speed=0.6,1.2",))  # the fixed runner completes it
    assert sum(len(read_trials(p)) for p in (out / "cells").glob("*/*")) == 24


# --------------------------------------------------------------------------- CLI


def test_cli_sweep_help_and_errors(tmp_path):
    res = run_cli("sweep", "--help")
    assert res.returncode == 0
    for opt in (
        "--grid",
        "--trials-per-cell",
        "--avoidance",
        "--backend",
        "--address",
        "--workers",
        "--seed",
    ):
        assert opt in res.stdout
    res = run_cli("sweep", "-o", tmp_path / "s", "--grid", "box_speed=1:2")
    assert_clean_error(res, "--grid 'box_speed=1:2'", "three fields")
    res = run_cli("sweep", "-o", tmp_path / "s", "--grid", "nope=1,2")
    assert_clean_error(res, "unknown config key 'nope'")


def test_cli_sweep_without_ray_says_what_to_install(tmp_path):
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "from pipeline.cli import main\n"
        f"raise SystemExit(main(['sweep', '-o', {str(tmp_path / 's')!r}, '--grid', 'box_speed=1,2',"
        " '--trials-per-cell', '1', '--backend', 'ray']))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert_clean_error(res, "needs Ray, which is not installed", "pip install 'dodge-pipeline[ray]'")
    assert not (tmp_path / "s" / "sweep.json").exists()


@pytest.mark.slow
def test_cli_sweep_real_trials(tmp_path):
    """Two cells of real MuJoCo trials through the command (in-process worker)."""
    out = tmp_path / "s"
    res = run_cli(
        "sweep", "-o", out, "--grid", "box_speed=0.8,1.4", "--trials-per-cell", "2",
        "--avoidance", "dynamic", "--workers", "1", "--seed", "1",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    doc = json.loads((out / "sweep.json").read_text())
    assert [c["id"] for c in doc["cells"]] == ["box_speed=0.8", "box_speed=1.4"]
    for cell in doc["cells"]:
        run = out / cell["modes"]["dynamic"]["dir"]
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["schema"] == "metrics/1" and metrics["trials"] == 2
        assert metrics["successes"] == cell["modes"]["dynamic"]["successes"]
        for p in (run / "trials").glob("*.json"):
            assert json.loads(p.read_text())["params"]["box_speed"] == cell["values"]["box_speed"]
        scene = json.loads((run / "run.json").read_text())["scene"]  # what the report draws
        assert scene["modes"] == ["dynamic"] and scene["resolved_by"] == "pipeline.sim"
    assert (out / "report.html").stat().st_size > 1_000_000  # plotly embedded
