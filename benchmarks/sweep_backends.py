"""Wall time of a ~1000-trial sweep on the local and the Ray backend, and the per-trial overhead.

    .venv/bin/python benchmarks/sweep_backends.py --trials-per-cell 20            # real MuJoCo trials
    .venv/bin/python benchmarks/sweep_backends.py --standin 0 --trials-per-cell 20      # stand-in trials

On a machine shared with other jobs set ``RAY_worker_niceness=0`` (Ray runs its workers at nice
15 by default, the local pool at 0). Figures measured here: docs/ray.md.

Grid: box_speed 0.6..2.5 (10 values) x box_spin_deg 40..240 (5 values) = 50 cells, times
``--trials-per-cell`` trials, mode dynamic. Each backend sweeps into its own temporary folder,
the per-trial results of the two are compared (they must be identical), and:

- ``compute``: the mean time of one trial run in this process (a serial sample of the same trials);
- ``write``: the mean time of writing one trial's npz + json (the driver does it as results arrive);
- ``driver CPU``: CPU time of the process running the sweep, per trial (receiving, writing,
  scheduling): what bounds the scaling on a cluster, since one driver serves every worker;
- ``in the trial``: the mean wall time of a trial measured inside the worker around the trial
  function (so load from other processes that slows the trial itself is not counted as overhead);
- ``overhead per trial`` = (wall x slots - sum of in-trial times) / trials: the worker-seconds each
  trial costs outside the trial function (worker start, imports, pickling, transfer, scheduling,
  the driver's writing when it is the bottleneck, the idle tail).

``--standin S``: instead of the MuJoCo trial, a CPU-bound stand-in that spins ``S`` seconds and
returns arrays of the real trial's size (t, q, qdot, ee, ... for 320 samples), written by the
real writer; ``S = 0`` measures the pure per-trial cost of each backend.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.sim.sweep import Campaign, SweepOptions, default_campaign, run_sweep

GRID = ["box_speed=0.6:2.5:10", "box_spin_deg=40:240:5"]


def standin_trial(spec: Any, context: Any) -> Any:
    """Spin ``context[1]`` seconds of CPU, then a result shaped like a real trial's."""
    from pipeline.sim.trial import TrialResult

    t_end = time.process_time() + float(context[1])
    x = 0.0
    while time.process_time() < t_end:
        x += 1.0
    rng = np.random.default_rng([spec.seed, spec.index])
    T = 320
    arrays = {
        "t": np.arange(T) * 0.004,
        "q": rng.normal(size=(T, 7)),
        "qdot": rng.normal(size=(T, 7)),
        "ee": rng.normal(size=(T, 3)),
        "box_position": rng.normal(size=(T, 3)),
        "box_orientation": rng.normal(size=(T, 4)),
        "box_position_est": rng.normal(size=(T, 3)),
        "xdot_cmd": rng.normal(size=(T, 3)),
        "clearance": rng.normal(size=T),
        "contact": np.zeros(T, bool),
    }
    ok = bool(rng.random() < 1.0 / (1.0 + spec.box_speed))
    summary = {
        "index": spec.index,
        "avoidance": spec.avoidance,
        "params": spec.to_dict(),
        "success": ok,
        "min_clearance": float(arrays["clearance"].min()),
        "max_ee_deviation": 0.0,
        "time_saturated": 0.0,
        "contact_bodies": [],
        "duration": spec.duration,
    }
    return TrialResult(index=spec.index, summary=summary, arrays=arrays)


def timed_real_trial(spec: Any, context: Any) -> Any:
    """The real trial, with its wall time inside the worker in ``summary["bench_s"]``."""
    from pipeline.sim.campaign import run_trial

    t0 = time.perf_counter()
    result = run_trial(spec, context)
    result.summary["bench_s"] = time.perf_counter() - t0
    return result


def timed_standin_trial(spec: Any, context: Any) -> Any:
    t0 = time.perf_counter()
    result = standin_trial(spec, context)
    result.summary["bench_s"] = time.perf_counter() - t0
    return result


def _campaign(standin: float | None) -> Campaign:
    real = default_campaign()
    if standin is None:
        return dataclasses.replace(real, run_trial=timed_real_trial, finish=None)
    return Campaign(
        load_config=real.load_config,
        sample_trials=real.sample_trials,
        make_context=lambda cfg: (cfg, standin),
        run_trial=timed_standin_trial,
        write_trial=real.write_trial,
        finish=None,
        inputs={"standin": standin},
    )


def _results(out: Path) -> tuple[dict[str, tuple[bool, float]], float]:
    """Per trial (success, min_clearance), and the sum of the in-worker trial wall times."""
    got, inside = {}, 0.0
    for p in sorted(out.glob("cells/*/*/trials/*.json")):
        d = json.loads(p.read_text())
        got[str(p.relative_to(out))] = (d["success"], d["min_clearance"])
        inside += float(d["bench_s"])
    return got, inside


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials-per-cell", type=int, default=20)
    ap.add_argument("--standin", type=float, default=None, help="stand-in trial cost [s]")
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--backends", default="local,ray")
    ap.add_argument("--sample", type=int, default=20, help="trials timed serially for 'compute'")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = ap.parse_args(argv)
    camp = _campaign(args.standin)
    n_cells = 50
    total = n_cells * args.trials_per_cell
    figures: dict[str, Any] = {
        "trials": total,
        "workers": args.workers,
        "standin": args.standin,
        "cpus": os.cpu_count(),
        "load_before": os.getloadavg(),
    }

    # compute: the same kind of trials, serially in this process (after one warm-up trial)
    cfg = camp.load_config(None)
    from pipeline.sim.grid import apply_value

    specs = []
    for k, speed in enumerate(np.linspace(0.6, 2.5, args.sample)):
        c = apply_value(cfg, "scenario.speed", float(speed))
        specs.append((camp.sample_trials(c, 1 + k % 3, 0, "dynamic")[-1], camp.make_context(c)))
    camp.run_trial(*specs[0])
    t0 = time.perf_counter()
    for spec, ctx in specs:
        camp.run_trial(spec, ctx)
    compute = (time.perf_counter() - t0) / len(specs)
    figures["compute_s"] = compute
    with tempfile.TemporaryDirectory(prefix="sweep-write-") as tmp:
        res = [camp.run_trial(spec, ctx) for spec, ctx in specs]
        t0 = time.perf_counter()
        for i, r in enumerate(res):
            r.index = i
            camp.write_trial(Path(tmp), r)
        write = (time.perf_counter() - t0) / len(res)
    figures["write_s"] = write
    print(
        f"per trial, serially in this process: compute {compute * 1e3:.1f} ms, "
        f"writing its two files {write * 1e3:.1f} ms (done by the driver for both backends)",
        flush=True,
    )

    results = {}
    if "ray" in args.backends.split(","):
        from pipeline.sim.backends import RayBackend

        t0 = time.perf_counter()
        RayBackend(workers=args.workers).close()  # the runtime stays up for the sweep below
        figures["ray_startup_s"] = time.perf_counter() - t0
        print(f"ray: local runtime start-up {figures['ray_startup_s']:.1f} s (not in the wall time below)")
    for backend in args.backends.split(","):
        with tempfile.TemporaryDirectory(prefix=f"sweep-{backend}-") as tmp:
            out = Path(tmp) / "sweep"
            c0 = time.process_time()
            t0 = time.perf_counter()
            opts = SweepOptions(
                grid=tuple(GRID), trials_per_cell=args.trials_per_cell, backend=backend, workers=args.workers
            )
            run_sweep(out, opts, campaign=camp)
            wall = time.perf_counter() - t0
            driver_cpu = time.process_time() - c0
            results[backend], inside = _results(out)
        over = (wall * args.workers - inside) / total
        figures[backend] = {
            "wall_s": wall,
            "per_trial_ms": wall / total * 1e3,
            "in_trial_ms": inside / total * 1e3,
            "overhead_per_trial_ms": over * 1e3,
            "driver_cpu_per_trial_ms": driver_cpu / total * 1e3,
        }
        print(
            f"{backend:>5}: {total} trials in {wall:.1f} s ({wall / total * 1e3:.1f} ms/trial wall, "
            f"{args.workers} workers); in the trial {inside / total * 1e3:.1f} ms, "
            f"overhead {over * 1e3:.1f} worker-ms per trial; "
            f"driver CPU {driver_cpu / total * 1e3:.1f} ms/trial",
            flush=True,
        )
    if len(results) == 2:
        a, b = results.values()
        same = a == b
        figures["identical"] = same
        print(f"per-trial results identical across backends: {same} ({len(a)} trials)")
        if "local" in figures and "ray" in figures:
            r = figures["ray"]["wall_s"] / figures["local"]["wall_s"]
            print(f"ray / local wall time: {r:.2f}")
    figures["load_after"] = os.getloadavg()
    print(f"load average before {figures['load_before']}, after {figures['load_after']}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
