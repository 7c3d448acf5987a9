"""Backends: a local process pool and Ray give the same per-trial results and lose nothing."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from _backend_util import (
    ToyConfig,
    ToyContext,
    log_lines,
    sample_trials,
    toy_campaign,
    toy_sweep,
    toy_trial,
    trial_files,
)

from pipeline.errors import ConfigError
from pipeline.sim.backends import Job, LocalBackend, RayBackend, TrialError, make_backend, run_trials

TESTS = Path(__file__).resolve().parent


def _jobs(n: int = 12, context: ToyContext | None = None, mode: str = "dynamic") -> list[Job]:
    ctx = context or ToyContext(ToyConfig())
    return [Job(s.index, s, ctx) for s in sample_trials(ctx.config, n, seed=7, avoidance=mode)]


def _collect(backend, jobs):
    ok, failed = {}, {}
    for o in backend.run(toy_trial, jobs):
        assert o.key not in ok and o.key not in failed, "a job came back twice"
        (ok if o.ok else failed)[o.key] = o
    return ok, failed


# --------------------------------------------------------------------------- local (fast)


def test_local_pool_matches_in_process_run():
    jobs = _jobs(12)
    serial, f1 = _collect(LocalBackend(workers=1), jobs)
    pooled, f2 = _collect(LocalBackend(workers=2), jobs)
    assert not f1 and not f2
    assert sorted(serial) == sorted(pooled) == list(range(12))
    for k in serial:
        assert serial[k].result.same_as(pooled[k].result)
    # it really ran in other processes
    assert {o.result.pid for o in pooled.values()}.isdisjoint({o.result.pid for o in serial.values()})


def test_failed_trials_are_reported_after_the_others(tmp_path):
    ctx = ToyContext(ToyConfig(), fail=(3, 8))
    specs = sample_trials(ctx.config, 10, seed=1, avoidance="dynamic")
    got = []
    with pytest.raises(TrialError, match=r"2 of 10 trials failed \(trial 3: ValueError: stand-in failure"):
        for spec, _ in run_trials(toy_trial, specs, ctx, backend="local", workers=2):
            got.append(spec.index)
    assert sorted(got) == [0, 1, 2, 4, 5, 6, 7, 9]


def test_local_worker_killed_mid_run_then_rerun_completes(tmp_path):
    marker = tmp_path / "kill"
    marker.touch()
    log = tmp_path / "log"
    ctx = ToyContext(ToyConfig(), marker=str(marker), kill=(9,), log=str(log), sleep=0.02)
    jobs = _jobs(16, ctx)
    ok, failed = _collect(LocalBackend(workers=2), jobs)
    assert 9 in failed and failed[9].error and "worker process died" in failed[9].error
    assert set(ok) | set(failed) == set(range(16))
    assert all(o.result.success in (True, False) for o in ok.values())
    # the rerun does only what is missing, and every trial is then done exactly once in "ok"
    marker.unlink()
    before = len(log_lines(log))
    ok2, failed2 = _collect(LocalBackend(workers=2), [j for j in jobs if j.key not in ok])
    assert not failed2
    assert set(ok) | set(ok2) == set(range(16)) and not set(ok) & set(ok2)
    assert len(log_lines(log)) - before == len(failed)


def test_backend_errors():
    with pytest.raises(ConfigError, match="unknown backend 'dask'; valid backends: local, ray"):
        make_backend("dask")
    with pytest.raises(ConfigError, match="--address is for --backend ray"):
        make_backend("local", address="127.0.0.1:6379")
    with pytest.raises(ConfigError, match="--workers must be at least 1"):
        make_backend("local", workers=0)


def test_ray_missing_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(
        ConfigError, match=r"needs Ray, which is not installed: pip install 'dodge-pipeline\[ray\]'"
    ):
        make_backend("ray")
    with pytest.raises(ConfigError, match="needs Ray"):
        list(run_trials(toy_trial, sample_trials(ToyConfig(), 2, 0, "none"), ToyContext(ToyConfig()), "ray"))


# --------------------------------------------------------------------------- ray (one runtime)


@pytest.fixture(scope="module")
def ray_runtime():
    ray = pytest.importorskip("ray")
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        ignore_reinit_error=True,
        logging_level="WARNING",
        runtime_env={"env_vars": {"PYTHONPATH": str(TESTS)}},  # workers import the stand-in
    )
    yield ray
    ray.shutdown()


def test_ray_matches_local(ray_runtime):
    ctx_a = ToyContext(ToyConfig())
    ctx_b = ToyContext(ToyConfig(avoidance=ToyConfig().avoidance.__class__(safety_factor=0.5)))
    jobs = [Job(("a", j.key), j.spec, ctx_a) for j in _jobs(10, ctx_a)]
    jobs += [Job(("b", j.key), j.spec, ctx_b) for j in _jobs(10, ctx_b, mode="cbf")]
    local, f1 = _collect(LocalBackend(workers=2), jobs)
    with make_backend("ray") as be:
        assert be.slots == 2
        remote, f2 = _collect(be, jobs)
    assert not f1 and not f2 and sorted(local) == sorted(remote)
    for k in local:
        assert local[k].result.same_as(remote[k].result)
    assert ray_runtime.is_initialized()  # a runtime the backend did not start is left running


def test_ray_retries_a_lost_worker(ray_runtime, tmp_path):
    """Trial 5 kills its worker once (deleting the marker first): Ray retries its batch."""
    marker = tmp_path / "kill"
    marker.touch()
    log = tmp_path / "log"
    ctx = ToyContext(ToyConfig(), marker=str(marker), kill=(5,), kill_once=True, log=str(log))
    with RayBackend(batch_size=3, max_retries=1) as be:
        ok, failed = _collect(be, _jobs(12, ctx))
    assert not failed and sorted(ok) == list(range(12))
    assert not marker.exists() and log_lines(log).count("dynamic 5") == 2  # died once, retried


# --------------------------------------------------------------------------- sweeps on ray


def test_ray_sweep_matches_local(ray_runtime, tmp_path):
    grid = ("box_speed=0.6:2.0:3", "safety_factor=1,1.5")
    toy_sweep(tmp_path / "local", grid=grid, workers=2)
    toy_sweep(tmp_path / "ray", grid=grid, backend="ray")
    a, b = trial_files(tmp_path / "local"), trial_files(tmp_path / "ray")
    assert sorted(a) == sorted(b) and len(a) == 72
    for k in a:
        assert a[k][0] == b[k][0] and np.array_equal(a[k][1], b[k][1]), k
    sa = json.loads((tmp_path / "local" / "sweep.json").read_text())
    sb = json.loads((tmp_path / "ray" / "sweep.json").read_text())
    assert sa["cells"] == sb["cells"] and sb["backend"] == "ray"


def test_ray_worker_killed_mid_sweep_then_rerun_completes(ray_runtime, tmp_path):
    out, log, marker = tmp_path / "sw", tmp_path / "log", tmp_path / "kill"
    marker.touch()
    grid = ("box_speed=0.6:2.0:3", "safety_factor=1,1.5")
    killer = toy_campaign(
        only=(1.3, 1.0), marker=str(marker), kill=(3,), kill_mode="none", log=str(log), sleep=0.005
    )
    with pytest.raises(TrialError, match="lost with its Ray worker"):
        toy_sweep(out, grid=grid, backend=RayBackend(max_retries=0), campaign=killer)
    written = trial_files(out)
    assert 0 < len(written) < 72 and not (out / "sweep.json").exists()
    mtimes = {p: p.stat().st_mtime_ns for p in out.glob("cells/*/*/trials/*.npz")}
    marker.unlink()
    before = len(log_lines(log))
    lines = toy_sweep(out, grid=grid, backend="ray", campaign=killer)
    assert any(f"({72 - len(written)} run now on ray, {len(written)} already done)" in ln for ln in lines)
    assert len(log_lines(log)) - before == 72 - len(written)  # only the missing trials ran
    assert all(p.stat().st_mtime_ns == t for p, t in mtimes.items())  # nothing finished was redone
    # and the completed sweep equals an undisturbed one
    toy_sweep(tmp_path / "ref", grid=grid, workers=1)
    ref = trial_files(tmp_path / "ref")
    now = trial_files(out)
    assert sorted(ref) == sorted(now)
    assert all(ref[k][0] == now[k][0] and np.array_equal(ref[k][1], now[k][1]) for k in ref)


# --------------------------------------------------------------------------- the real trials


@pytest.mark.slow  # compiles the scene and kernels in this process
def test_simulate_without_ray_says_what_to_install(monkeypatch, tmp_path):
    from pipeline.sim.commands import SimulateOptions, run_simulate

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(
        ConfigError, match=r"needs Ray, which is not installed: pip install 'dodge-pipeline\[ray\]'"
    ):
        run_simulate(tmp_path / "run", SimulateOptions(trials=2, backend="ray"))
    assert not list(tmp_path.glob("run/trials/*"))


@pytest.mark.slow
def test_simulate_on_ray_matches_local(ray_runtime, tmp_path):
    """`pipeline simulate --backend ray` writes the same trial files as the local pool."""
    from pipeline.sim.commands import SimulateOptions, run_simulate

    for backend in ("local", "ray"):
        run_simulate(tmp_path / backend, SimulateOptions(trials=4, seed=3, workers=2, backend=backend))
    for js in sorted((tmp_path / "local" / "trials").glob("*.json")):
        a = json.loads(js.read_text())
        b = json.loads((tmp_path / "ray" / "trials" / js.name).read_text())
        for key in (
            "params",
            "success",
            "min_clearance",
            "max_ee_deviation",
            "time_saturated",
            "contact_bodies",
        ):
            assert a[key] == b[key], (js.name, key)
        with (
            np.load(js.with_suffix(".npz"), allow_pickle=False) as za,
            np.load(tmp_path / "ray" / "trials" / js.with_suffix(".npz").name, allow_pickle=False) as zb,
        ):
            assert sorted(za.files) == sorted(zb.files)
            for name in za.files:
                assert np.array_equal(za[name], zb[name]), (js.name, name)
    assert len(list((tmp_path / "ray" / "trials").glob("*.npz"))) == 4
