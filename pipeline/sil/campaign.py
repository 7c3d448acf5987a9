"""Campaigns with the plant and the node in separate processes over a real transport.

:class:`SilRunner` starts a node process (:func:`pipeline.sil.host.serve_node` with the SIL
topics, spawned, as ``pipeline serve`` would run it) and runs each trial's plant here against it,
through :class:`~pipeline.sil.remote.RemoteController`:

- **lockstep**: the plant waits for each command, the loop of the in-process host
  (:func:`pipeline.sim.trial.run_in_process`) over the wire. The trial files equal the in-process
  ones up to the transport's time stamps (``builtin_interfaces/Time`` holds nanoseconds, so the
  node sees each stamp rounded to the nanosecond; the arrays agree to ~1e-12, the outcomes exactly);
- **real time**: the plant keeps the wall clock, one physics step per period; an answer later than
  ``deadline`` is a missed deadline and the servos keep the last command.

Every SIL trial records ``sil`` in its summary: the transport, the mode of running and the
measured joint-state → command and tracker-capture → command latencies, missed deadlines and
the plant's period error (real time).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import queue
import random
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.errors import ConfigError, DataError
from pipeline.runtime.pacing import reset_scheduling, set_scheduling, wait_until
from pipeline.runtime.transport import free_port, open_transport
from pipeline.sil.remote import RemoteController
from pipeline.sim.context import TrialContext, prepare
from pipeline.sim.spec import TrialSpec
from pipeline.sim.trial import Plant, TrialResult, run_in_process, trial_result

__all__ = ["TRANSPORTS", "SilRunner", "SilRunners", "run_realtime"]

TRANSPORTS = ("zenoh", "dds")


def latency_summary(values: Sequence[float] | np.ndarray, scale: float) -> dict[str, float | int]:
    """``n``, ``p50``, ``p99``, ``max`` of latency samples ``values`` times ``scale`` (e.g. 1e6: µs)."""
    v = np.asarray(values, dtype=float) * scale
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "p50": float(np.percentile(v, 50)),
        "p99": float(np.percentile(v, 99)),
        "max": float(v.max()),
    }


def _node_process(
    ctx: TrialContext, mode: int, transport: dict[str, Any], ready: Any, stop: Any, result: Any
) -> None:
    from pipeline.runtime.node import NodeConfig
    from pipeline.sil.host import serve_node

    # A SIL plant tracks a box from its launch on (as the in-process host does): an obstacle not
    # seen yet is not a silent tracker. Lockstep runs slower than the wall clock, so there the
    # watchdogs (wall clock) must not fire. After the last trial no joint state comes: stop soon.
    # Without the SIL topics: the node as `pipeline serve` ships it (its default [node]).
    record, live, priority, sil, lockstep = (
        transport.pop("_record"),
        transport.pop("_live"),
        transport.pop("_priority", None),
        transport.pop("_sil", True),
        transport.pop("_lockstep"),
    )
    if priority is not None:
        set_scheduling(priority)  # before the transport's threads start: they inherit it
    if not sil:
        cfg = NodeConfig()
    elif lockstep:
        cfg = NodeConfig(
            state_timeout=10.0,
            tracker_timeout=60.0,
            stop_timeout=60.0,
            unseen_is_silent=False,
            stop_deadline=0.5,
        )
    else:
        cfg = NodeConfig(unseen_is_silent=False, stop_deadline=0.5)
    summary = serve_node(
        ctx,
        AvoidanceMode(mode),
        transport,
        node_config=cfg,
        sil=sil,
        ready=lambda line: ready.put(line),
        stop=stop,
        signals=True,
        record=record,
        live=live,
    )
    result.put(summary)


def loopback_endpoints(kind: str, domain: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """Transport options of the node and of the plant (or any other client), on loopback only."""
    if kind == "zenoh":
        ep = f"tcp/127.0.0.1:{free_port()}"
        return {"kind": kind, "domain": domain, "listen": [ep]}, {
            "kind": kind,
            "domain": domain,
            "connect": [ep],
        }
    if kind == "dds":
        return {"kind": kind, "domain": domain}, {"kind": kind, "domain": domain}
    raise ConfigError(f"unknown transport {kind!r}; valid: {', '.join(TRANSPORTS)}")


@contextlib.contextmanager
def node_process(
    ctx: TrialContext,
    mode: AvoidanceMode,
    node_opts: dict[str, Any],
    lockstep: bool,
    summary: dict[str, Any],
    record: str | None = None,
    live: int | None = None,
    priority: int | None = None,
    sil: bool = True,
) -> Iterator[str]:
    """A node process (spawned) for the context's block, yielding its ready line; its summary
    lands in ``summary`` at the end. ``sil``: with the SIL topics and the watchdogs of a SIL
    campaign (``lockstep``: none that fire); False: the node as ``pipeline serve`` ships it
    (default ``[node]``). ``priority``: its ``SCHED_FIFO`` priority."""
    spawn = mp.get_context("spawn")
    ready, stop, result = spawn.Queue(), spawn.Event(), spawn.Queue()
    proc = spawn.Process(
        target=_node_process,
        args=(
            ctx,
            int(mode),
            {
                **node_opts,
                "_lockstep": lockstep,
                "_record": record,
                "_live": live,
                "_priority": priority,
                "_sil": sil,
            },
            ready,
            stop,
            result,
        ),
        daemon=True,
    )
    proc.start()
    try:
        t_end = time.monotonic() + 180.0
        while True:
            try:
                line = ready.get(timeout=0.2)
                break
            except queue.Empty:
                if not proc.is_alive():
                    raise DataError(
                        f"the dodge node process exited with code {proc.exitcode} before it was ready"
                    ) from None
                if time.monotonic() > t_end:
                    raise DataError("the dodge node process did not start (no ready line in 180 s)") from None
        yield str(line)
    finally:
        stop.set()
        with contextlib.suppress(queue.Empty):
            summary.update(result.get(timeout=15.0))
        proc.join(timeout=15.0)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=5.0)


def run_realtime(
    plant: Plant,
    ctrl: RemoteController,
    period_error: list[float],
    *,
    on_step: Callable[[Plant], None] | None = None,
    stop: Any = None,
) -> None:
    """The plant on the wall clock: physics step ``k`` at ``t0 + k dt`` (sleeping in between; the
    lateness of each step start goes to ``period_error`` [s]). ``on_step(plant)`` after each
    step's command (a live view); ``stop`` (an event) ends the trial early."""
    dt = plant.dt
    t0 = time.perf_counter()

    def pace(step: int) -> bool:
        if stop is not None and step % 100 == 0 and stop.is_set():
            return True
        period_error.append(wait_until(t0 + step * dt))
        return False

    run_in_process(plant, ctrl, pace=pace, on_step=on_step)


class SilRunner:
    """A trial runner (``specs -> results``) for :func:`pipeline.sim.campaign.run_campaign` that
    runs each trial against a node process over ``transport`` (module docstring). After a run,
    :attr:`node_summary` holds the node's own figures (:meth:`pipeline.runtime.node.Node.summary`).

    ``domain``: the ROS domain id (None: zenoh 0; DDS a random one in 1..200, so that concurrent
    campaigns on one machine do not hear each other; zenoh is kept apart by its endpoints)."""

    def __init__(
        self,
        ctx: TrialContext,
        mode: AvoidanceMode,
        *,
        transport: str = "zenoh",
        lockstep: bool = True,
        domain: int | None = None,
        notify: Callable[[str], None] | None = None,
        record: str | None = None,
        live: int | None = None,
        priority: int | None = None,
    ) -> None:
        if ctx.config.sensing.oracle:
            raise ConfigError(
                "software in the loop needs tracked boxes: a tracker sends poses, not the oracle's twist"
            )
        if domain is None:
            domain = 0 if transport == "zenoh" else random.SystemRandom().randint(1, 200)
        self.ctx, self.mode, self.transport, self.lockstep = ctx, AvoidanceMode(mode), transport, lockstep
        self.notify = notify
        self.record, self.live = record, live
        self.priority = priority  # SCHED_FIFO of the node process, the plant one below it (real time)
        self.node_opts, self.plant_opts = loopback_endpoints(transport, domain)
        self.node_summary: dict[str, Any] = {}

    def __call__(self, specs: Sequence[TrialSpec]) -> Iterator[TrialResult]:
        if not specs:
            return
        ctx = self.ctx
        with node_process(
            ctx,
            self.mode,
            self.node_opts,
            self.lockstep,
            self.node_summary,
            self.record,
            self.live,
            self.priority,
        ) as line:
            if self.notify is not None:
                self.notify(line)
            if self.priority is not None:
                set_scheduling(max(self.priority - 1, 1))
            tr = open_transport(**self.plant_opts)
            try:
                joints = tuple(prepare(ctx).scene.joint_names)
                remote = RemoteController(tr, joints, ("box",), lockstep=self.lockstep)
                try:
                    for spec in specs:
                        yield _one(ctx, spec, remote, self.transport, self.lockstep)
                finally:
                    remote.close()
            finally:
                tr.close()
                if self.priority is not None:
                    reset_scheduling()


def _one(
    ctx: TrialContext, spec: TrialSpec, remote: RemoteController, transport: str, lockstep: bool
) -> TrialResult:
    ball = spec.object == "ball"
    prep = prepare(ctx, n_boxes=len(spec.boxes()), ball=ball)
    plant = Plant(spec, ctx.config, prep)
    remote.reset(spec.index, plant.obstacle_names, ball)
    period_error: list[float] = []
    if lockstep:
        run_in_process(plant, remote)
    else:
        run_realtime(plant, remote, period_error)
    result = trial_result(plant, remote, ctx)
    result.summary["sil"] = {
        "transport": transport,
        "lockstep": lockstep,
        "commands": remote.ticks,
        "missed_deadlines": remote.missed,
        "state_to_command_us": latency_summary(remote.state_to_command, 1e6),
        "capture_to_command_ms": latency_summary(remote.capture_to_command, 1e3),
        "period_error_us": latency_summary(period_error, 1e6),
    }
    remote.reset(-1 - spec.index, plant.obstacle_names)  # between trials: the node waits, no watchdog
    return result


class SilRunners:
    """The runner factory of ``pipeline simulate --transport KIND`` (:class:`pipeline.sim.commands.RunnerFactory`):
    one :class:`SilRunner` per mode, each with its own node process; ``record``: the sessions'
    MCAP (one per mode: ``<stem>-<mode>.mcap`` when there are several)."""

    def __init__(
        self,
        transport: str,
        *,
        lockstep: bool = True,
        notify: Callable[[str], None] | None = None,
        record: str | None = None,
        several: bool = False,
        priority: int | None = None,
    ) -> None:
        if transport not in TRANSPORTS:
            raise ConfigError(f"unknown transport {transport!r}; valid: {', '.join(TRANSPORTS)}")
        self.transport, self.lockstep, self.notify = transport, lockstep, notify
        self.record, self.several, self.priority = record, several, priority

    def describe(self) -> str:
        return f"{self.transport} ({'lockstep' if self.lockstep else 'real time'})"

    def __call__(self, ctx: TrialContext, mode: AvoidanceMode) -> SilRunner:
        record = self.record
        if record is not None and self.several:
            p = Path(record)
            record = str(p.with_name(f"{p.stem}-{AvoidanceMode(mode).label}{p.suffix}"))
        return SilRunner(
            ctx,
            mode,
            transport=self.transport,
            lockstep=self.lockstep,
            notify=self.notify,
            record=record,
            priority=self.priority,
        )
