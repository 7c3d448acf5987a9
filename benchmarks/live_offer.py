"""What the live view and the session recorder cost a 1 kHz host (LWR 4+, two obstacles).

    python benchmarks/live_offer.py [--seconds 3] [--switch-interval 0.0002]

Prints, as JSON: ``offer``: :func:`pipeline.runtime.live.benchmark_offer` back to back and at a
1 ms period (µs p50/p99/max of all calls and of the kept ones); ``record``: one
``joint_state`` + ``joint_command`` call pair [µs]; ``ticks``: lateness of a 1 kHz loop [µs]
(p50/p99/max after each period's deadline) and the process's CPU use [cores] alone, then with the live view (server on a loopback
port, no viewer) and a recorder fed every tick. Numbers depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from pipeline.controller.api import JointCommand, JointState
from pipeline.robots import builtin_robot
from pipeline.runtime.live import LiveSnapshot, LiveView, benchmark_offer
from pipeline.runtime.live_scene import ObstacleView
from pipeline.runtime.session import SessionRecorder

OBSTACLES = [
    ObstacleView("box", (0.12, 0.1, 0.06), (4, 4, 2), (1.2, 1.2, 1.2), size=(0.2, 0.16, 0.1)),
    ObstacleView("box1", (0.12, 0.1, 0.06), (4, 4, 2), (1.2, 1.2, 1.2), size=(0.2, 0.16, 0.1)),
]


def _pct(a: list[float]) -> dict[str, float]:
    x = np.array(a)
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def ticks(seconds: float, view: LiveView | None, rec: SessionRecorder | None) -> dict[str, float]:
    """A 1 kHz loop (sleep to each deadline): how late each tick starts [µs]."""
    late = []
    period = 1e-3
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    k = 0
    while True:
        k += 1
        deadline = t0 + k * period
        while (now := time.perf_counter()) < deadline:
            if deadline - now > 3e-4:
                time.sleep(deadline - now - 2e-4)
        late.append((now - deadline) * 1e6)
        if now - t0 > seconds:
            break
        q = 0.3 * np.sin(np.arange(7) + k * 1e-3)
        if rec is not None:
            rec.joint_state(JointState(k * 1e-3, q, np.zeros(7)))
            rec.joint_command(JointCommand(k * 1e-3, q, np.zeros(7)))
        if view is not None and view.due():
            view.offer(
                LiveSnapshot(
                    k * 1e-3,
                    q=q,
                    obstacle_pos=np.array([[0.6, 0, 0.3], [0.5, 0.3, 0.4]]),
                    obstacle_quat=np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]),
                    v_command=np.array([0.1, 0, 0]),
                    v_modulated=np.array([0.1, 0.05, 0]),
                    clearance=np.full(len(view.link_names), 0.2),
                    gamma=np.array([2.0, 3.0]),
                )
            )
    return {**_pct(late), "cpu_cores": (time.process_time() - cpu0) / (time.perf_counter() - t0)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--switch-interval", type=float, default=None)
    args = ap.parse_args()
    if args.switch_interval:
        sys.setswitchinterval(args.switch_interval)
    spec = builtin_robot("lwr4")
    model = mujoco.MjModel.from_xml_string(spec.mjcf)
    out: dict[str, object] = {"switch_interval_s": sys.getswitchinterval()}
    with LiveView(model, port=0, site="ee", obstacles=OBSTACLES, rate_hz=60) as view:
        out["offer_back_to_back"] = benchmark_offer(view, 20_000)
        out["offer_1ms"] = benchmark_offer(view, 3000, period_s=1e-3)
    with tempfile.TemporaryDirectory() as tmp:
        rec = SessionRecorder(Path(tmp) / "s.mcap", joints=spec.joints, model=model, site="ee")
        cost = []
        for i in range(5000):
            q = np.full(7, i * 1e-4)
            c0 = time.perf_counter_ns()
            rec.joint_state(JointState(i * 1e-3, q, q))
            rec.joint_command(JointCommand(i * 1e-3, q, q))
            cost.append((time.perf_counter_ns() - c0) / 1e3)
            if i % 50 == 0:
                time.sleep(0.01)
        rec.close()
        out["record_pair_us"] = _pct(cost)
        out["ticks_alone_us"] = ticks(args.seconds, None, None)
        rec = SessionRecorder(Path(tmp) / "t.mcap", joints=spec.joints, model=model, site="ee")
        with LiveView(model, port=0, site="ee", obstacles=OBSTACLES, rate_hz=60, context=rec.context) as view:
            out["ticks_with_live_and_recorder_us"] = ticks(args.seconds, view, rec)
        rec.close()
        out["recorded"] = dict(rec.written)
        out["recorder_dropped"] = rec.dropped
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
