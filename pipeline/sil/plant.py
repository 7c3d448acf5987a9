"""``pipeline plant``: the MuJoCo arm, table and boxes with the simulated tracker, as a process that
behaves like a robot driver and a motion-capture tracker on the node's topics.

It runs the sampled trials of a campaign one after the other on the wall clock (one physics step
per millisecond): each trial starts with a ``sil/reset`` (the node, started with ``pipeline serve
--sil``, builds a fresh controller), then ``joint_states`` at 1 kHz and ``obstacles/<name>/pose``
at the tracker's rate go out, and each ``joint_command`` that comes back in time drives the
servos. Per trial it reports the outcome the simulation would (success, clearance, the arm's
deviation) and the measured latencies.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from pipeline import so3
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.runtime.transport import open_transport
from pipeline.sil.campaign import latency_summary, run_realtime
from pipeline.sil.remote import RemoteController
from pipeline.sim.campaign import sample_trials
from pipeline.sim.context import TrialContext, prepare
from pipeline.sim.trial import Plant, box_name, threat_fields

__all__ = ["plant_live_view", "run_plant"]


def plant_live_view(ctx: TrialContext, port: int | None, names: tuple[str, ...]) -> Any:
    """A live view of the plant's own scene (the true box poses)."""
    from pipeline.runtime.live import LiveView
    from pipeline.sil.host import obstacle_views

    sc = prepare(ctx, n_boxes=len(names)).scene
    return LiveView(
        sc.model, port=port, site=sc.site_name, joints=sc.joint_names, obstacles=obstacle_views(ctx, names)
    )


def _snapshot(plant: Plant, env: Any) -> Any:
    """The live view's snapshot of the plant now: kinematics, each box's Γ frame (true pose)."""
    from pipeline.runtime.live import LiveSnapshot

    d = plant.d
    pos, quat = [], []
    for bx in plant.boxes:
        p = d.qpos[bx.qadr : bx.qadr + 3]
        q = d.qpos[bx.qadr + 3 : bx.qadr + 7]
        pos.append(p + so3.quat_to_matrix(q) @ np.asarray(env.offset))
        quat.append(so3.quat_multiply(q, np.asarray(env.quat)))
    return LiveSnapshot(
        plant.t,
        xpos=d.xpos,
        xquat=d.xquat,
        obstacle_pos=np.array(pos),
        obstacle_quat=np.array(quat),
        target=plant.prep.target,
    )


def run_plant(
    ctx: TrialContext,
    transport: dict[str, Any],
    *,
    trials: int = 20,
    seed: int = 0,
    preset: str | None = None,
    live: int | None = None,
    say: Callable[[str], None] = print,
    stop: threading.Event | None = None,
    timeout: float = 10.0,
) -> Iterator[dict[str, Any]]:
    """Run ``trials`` sampled trials in real time against the node on ``transport`` (the keyword
    arguments of :func:`~pipeline.runtime.transport.open_transport`); yields each trial's summary
    (the ``trial/1`` fields plus ``sil``). ``live``: a Foxglove live view of the plant on that port."""
    stop = stop or threading.Event()
    specs = sample_trials(ctx.config, trials, seed, AvoidanceMode.DYNAMIC, preset)
    tr = open_transport(**transport)
    view = None
    try:
        joints = tuple(prepare(ctx).scene.joint_names)
        remote = RemoteController(tr, joints, ("box",), lockstep=False, timeout=timeout)
        names = tuple(box_name(k) for k in range(len(specs[0].boxes()))) if specs else ()
        if live is not None:
            view = plant_live_view(ctx, live, names)
            say(f"plant live view on ws://127.0.0.1:{view.port}")
        say(f"plant ready: transport {tr.describe()}; waiting for a node serving --sil (sil/reset)")
        try:
            for spec in specs:
                if stop.is_set():
                    break
                ball = spec.object == "ball"
                prep = prepare(ctx, n_boxes=len(spec.boxes()), ball=ball)
                plant = Plant(spec, ctx.config, prep)
                remote.reset(spec.index, plant.obstacle_names, ball)
                period_error: list[float] = []
                hook = (
                    (lambda p: view.offer(_snapshot(p, ctx.envelope)) if view.due() else None)
                    if view
                    else None
                )
                run_realtime(plant, remote, period_error, on_step=hook, stop=stop)
                summary = plant.summary(remote)
                summary.update(threat_fields(plant, ctx))
                summary["sil"] = {
                    "commands": remote.ticks,
                    "missed_deadlines": remote.missed,
                    "state_to_command_us": latency_summary(remote.state_to_command, 1e6),
                    "period_error_us": latency_summary(period_error, 1e6),
                }
                remote.reset(-1 - spec.index, plant.obstacle_names)
                yield summary
        finally:
            remote.close()
    finally:
        if view is not None:
            view.close()
        tr.close()
