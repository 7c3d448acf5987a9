"""``pipeline bench runtime``: the dodge node over each transport against the in-process controller.

For each backend (zenoh, DDS), in the same run:

- the transport's round trip (a ``sensor_msgs/JointState`` echoed by a second process,
  :func:`pipeline.runtime.transport.measure_roundtrip`);
- a real-time software-in-the-loop campaign (:class:`pipeline.sil.campaign.SilRunner`: the MuJoCo
  plant here at 1 kHz on the wall clock, the node in its own process): the node's compute per
  tick, joint-state → command latency (arrival to publish, measured in the node, and publish to
  answer, measured by the plant), tracker capture → command latency, the node's period error
  (arrival intervals of the joint states minus 1 ms), deadlines missed (no answer within 0.8 ms:
  the plant keeps the last command) and messages lost (states never answered);
- the reference: the same controller called in process (``Controller.command`` per tick on the
  same trials), whose compute per tick the node's is compared against.

Every figure comes with the load average (a shared machine swings them). ``--quick``: 2 trials per
backend; default: 20 (about 30 s of real time each).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.bench.common import BenchRun, Measured, Progress
from pipeline.runs import RunFolder
from pipeline.runtime.transport import measure_roundtrip
from pipeline.sil.campaign import SilRunner
from pipeline.sim.campaign import run_campaign, sample_trials
from pipeline.sim.commands import load_inputs
from pipeline.sim.trial import Plant, prepare, trial_controller

#: goals of the deployment issue (a dedicated core; on a shared 2-core box the tails are the load's)
GOALS = {"state_to_command_us_p99": 500.0, "compute_us_p99": 50.0, "capture_to_command_ms_p99": 2.0}


def _in_process_ticks(ctx: Any, specs: list[Any]) -> np.ndarray:
    """Seconds per ``Controller.command`` call over whole in-process trials."""
    prep = prepare(ctx)
    out: list[float] = []
    for spec in specs:
        plant = Plant(spec, ctx.config, prep)
        ctrl = trial_controller(spec, ctx.config, prep, plant)
        for step in range(plant.max_steps + 1):
            for fr in plant.begin_step(step):
                ctrl.tracker_frame(fr)
            if plant.control_due():
                st = plant.joint_state()
                t0 = time.perf_counter()
                cmd = ctrl.command(st)
                out.append(time.perf_counter() - t0)
                plant.apply(cmd)
            if plant.finished():
                break
            plant.end_step()
    return np.asarray(out)


def _pct(v: np.ndarray, q: float, scale: float) -> float:
    return float(np.percentile(v, q) * scale) if v.size else float("nan")


def _sil(ctx: Any, specs: list[Any], kind: str) -> dict[str, Any]:
    runner = SilRunner(ctx, AvoidanceMode.DYNAMIC, transport=kind, lockstep=False)
    with tempfile.TemporaryDirectory(prefix="bench-runtime-") as tmp:
        t0 = time.perf_counter()
        metrics = run_campaign(Path(tmp) / "run", specs, ctx, runner=runner)
        wall = time.perf_counter() - t0
        sil = [dict(t.info["sil"]) for t in RunFolder(Path(tmp) / "run").trials()]
    node = runner.node_summary
    lat = node.get("latency", {})
    counts = node.get("counts", {})
    states = sum(s["commands"] + s["missed_deadlines"] for s in sil)
    plant_rt = [s["state_to_command_us"].get("p99", np.nan) for s in sil]
    return {
        "trials": metrics["trials"],
        "successes": metrics["successes"],
        "wall_s": wall,
        "states": states,
        "commands_received": sum(s["commands"] for s in sil),
        "missed_deadlines": sum(s["missed_deadlines"] for s in sil),
        "lost": int(states - counts.get("commands", 0)),
        "node": {k: lat.get(k, {}) for k in lat},
        "node_counts": counts,
        "node_drops": node.get("drops", {}),
        "plant_state_to_answer_us_p99_median": float(np.nanmedian(plant_rt)) if plant_rt else float("nan"),
        "plant_period_error_us_p99_median": float(
            np.nanmedian([s["period_error_us"].get("p99", np.nan) for s in sil])
        ),
    }


def measure(quick: bool, shapes: str | None, say: Progress) -> Measured:
    ctx = load_inputs()
    n = 2 if quick else 20
    specs = sample_trials(ctx.config, n, 0, AvoidanceMode.DYNAMIC)
    say(0, 3, "in-process controller")
    ref = _in_process_ticks(ctx, specs)
    load = os.getloadavg()[0]
    lines = [
        f"in process: Controller.command {_pct(ref, 50, 1e6):.1f} µs median, p99 {_pct(ref, 99, 1e6):.1f} µs "
        f"({ref.size} ticks of {n} trials)",
    ]
    fields: dict[str, Any] = {
        "in_process": {
            "ticks": int(ref.size),
            "compute_us_p50": _pct(ref, 50, 1e6),
            "compute_us_p99": _pct(ref, 99, 1e6),
        },
        "backends": {},
    }
    for i, kind in enumerate(("zenoh", "dds")):
        say(i + 1, 3, kind)
        rt = measure_roundtrip(kind, 300 if quick else 3000, processes=2)
        s = _sil(ctx, specs, kind)
        node = s["node"]
        comp, s2c = node.get("compute_us", {}), node.get("state_to_command_us", {})
        c2c, per = node.get("capture_to_command_ms", {}), node.get("period_error_us", {})
        f2c = node.get("frame_to_command_us", {})
        ratio = comp.get("p50", np.nan) / max(_pct(ref, 50, 1e6), 1e-9)
        lines += [
            f"{kind}: round trip {rt['p50_us']:.0f} µs median, p99 {rt['p99_us']:.0f} µs ({rt['lost']} lost of {rt['n']})",
            f"{kind}: node compute {comp.get('p50', np.nan):.0f} µs median, p99 {comp.get('p99', np.nan):.0f} µs "
            f"({ratio:.1f}x in process); joint state -> command {s2c.get('p50', np.nan):.0f} µs median, "
            f"p99 {s2c.get('p99', np.nan):.0f} µs (goal {GOALS['state_to_command_us_p99']:.0f})",
            f"{kind}: tracker capture -> command {c2c.get('p50', np.nan):.2f} ms median, p99 "
            f"{c2c.get('p99', np.nan):.2f} ms (the simulated tracker's own latency included: "
            f"{ctx.config.sensing.latency * 1e3:.0f} ms); frame arrival -> command {f2c.get('p50', np.nan):.0f} µs "
            f"median, p99 {f2c.get('p99', np.nan):.0f} µs; period error p99 {per.get('p99', np.nan):.0f} µs",
            f"{kind}: {s['states']} joint states, {s['missed_deadlines']} answers later than 0.8 ms "
            f"({100 * s['missed_deadlines'] / max(s['states'], 1):.2f} %), {s['lost']} lost; "
            f"dynamic {s['successes']}/{s['trials']} in real time",
        ]
        fields["backends"][kind] = {"roundtrip": rt, **s}
    lines.append(f"load average {load:.1f} on {os.cpu_count()} CPUs")
    fields["load_average"] = load
    return Measured(lines, {"quick": quick, "trials": n}, fields)


run = BenchRun(measure)
