"""The ``pipeline`` command line (typer): the only place that prints and exits.

Exit status: 0 success; 1 bad data or configuration, with one line ``error: ...`` on stderr
and no traceback; 2 usage error. Each command imports its stage lazily so that ``pipeline
--help`` and quick commands start fast.

Stage entry points (``pipeline.<stage>.commands``) do the work, write their outputs
atomically and return the lines to print; they never print themselves. Long work reports
through the ``progress`` callback given here.
"""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Callable
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.errors import PipelineError

app = typer.Typer(
    name="pipeline",
    help="From robot demonstrations to a stable DS that dodges fast moving objects "
    "(Khansari-Zadeh & Billard 2012).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


F = TypeVar("F", bound=Callable[..., Any])


def _fail(message: str) -> typer.Exit:
    sys.stderr.write(f"error: {' '.join(message.split())}\n")
    sys.stderr.flush()
    return typer.Exit(1)


def command(func: F) -> F:
    """Register ``func`` as a subcommand that turns project errors into ``error: ...`` + exit 1."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except PipelineError as e:
            for line in getattr(e, "details", ()):  # e.g. the gate: one line per regressed metric
                sys.stderr.write(f"{line}\n")
            raise _fail(str(e)) from None
        except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError) as e:
            where = f"{e.filename}: " if e.filename else ""
            raise _fail(f"{where}{e.strerror or e}") from None
        except KeyboardInterrupt:
            raise _fail("interrupted (finished outputs are kept)") from None

    app.command()(wrapper)
    return func


class Progress:
    """Progress reporter on stderr: a live bar on a terminal, sparse lines otherwise.

    Stages call it as ``progress(done, total, label)``.
    """

    def __init__(self) -> None:
        self._tty = sys.stderr.isatty()
        self._last = 0.0
        self._label = ""

    def __call__(self, done: int, total: int, label: str = "") -> None:
        now = time.monotonic()
        finished = total > 0 and done >= total
        if self._tty:
            if now - self._last < 0.05 and not finished:
                return
            width = 30
            frac = done / total if total else 0.0
            bar = "#" * int(width * frac) + "-" * (width - int(width * frac))
            sys.stderr.write(f"\r{label:<24.24} [{bar}] {done}/{total}")
            if finished:
                sys.stderr.write("\n")
            sys.stderr.flush()
            self._last = now
        elif finished or now - self._last > 5.0 or label != self._label:
            sys.stderr.write(f"{label}: {done}/{total}\n")
            sys.stderr.flush()
            self._last = now
        self._label = label


def _emit(lines: list[str] | str | None) -> None:
    if not lines:
        return
    if isinstance(lines, str):
        lines = [lines]
    for line in lines:
        typer.echo(line)


# --------------------------------------------------------------------------- ingest


@command
def ingest(
    sources: Annotated[list[str], typer.Argument(help="Bag files/folders, .mcap, .mat, .csv or lasa:SHAPE.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output demos .npz (header in sibling .json).")],
    topic: Annotated[
        str | None, typer.Option("--topic", help="Topic to read (default: the only pose topic).")
    ] = None,
    frame: Annotated[
        str | None, typer.Option("--frame", help="Child frame id for TransformStamped / TFMessage.")
    ] = None,
    select: Annotated[str | None, typer.Option("--select", help="Demos to keep, 1-based: '1-4,7'.")] = None,
    gap: Annotated[
        float | None, typer.Option("--gap", help="Split one recording at time gaps longer than this [s].")
    ] = None,
    config: Annotated[Path | None, typer.Option("--config", help="Ingest config TOML.")] = None,
) -> None:
    """Read demonstrations from ROS 1/2 bags, MCAP, LASA .mat or CSV into a demos artifact."""
    from pipeline.ingest.commands import run_ingest

    _emit(run_ingest(sources, out, topic=topic, frame=frame, select=select, gap=gap, config=config))


# --------------------------------------------------------------------------- fit


@command
def fit(
    demos: Annotated[Path, typer.Argument(help="Demos .npz from `pipeline ingest`.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output model JSON (schema seds/1).")],
    config: Annotated[
        Path | None, typer.Option("--config", help="SEDS config TOML (configs/seds.toml).")
    ] = None,
) -> None:
    """Fit a globally stable SEDS model (GMM gating + SDP dynamics, Clarabel) and export it."""
    from pipeline.seds.commands import run_fit

    _emit(run_fit(demos, out, config=config, progress=Progress()))


# --------------------------------------------------------------------------- envelope


class ShapeKind(str, Enum):
    ellipsoid = "ellipsoid"
    superquadric = "superquadric"
    capsule = "capsule"


@command
def envelope(
    cloud: Annotated[str, typer.Argument(help="Point cloud: bag/MCAP with PointCloud2, .ply, .pcd or .npy.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output shape JSON (schema envelope/1).")],
    topic: Annotated[str | None, typer.Option("--topic", help="PointCloud2 topic.")] = None,
    shape: Annotated[ShapeKind, typer.Option("--shape", help="Envelope family.")] = ShapeKind.superquadric,
    index: Annotated[
        int | None, typer.Option("--index", help="Use the N-th cloud message (0-based).")
    ] = None,
    window: Annotated[
        str | None, typer.Option("--window", help="Merge clouds stamped in START:END seconds from the first.")
    ] = None,
    trim: Annotated[
        float | None, typer.Option("--trim", help="Drop this fraction of the worst outliers (robust mode).")
    ] = None,
    max_power: Annotated[
        int | None, typer.Option("--max-power", help="Largest superquadric power to consider (even, 2-16).")
    ] = None,
    reference: Annotated[
        str,
        typer.Option(
            "--reference",
            help="Gamma reference point: 'centre' or 'base' (bottom face centre, +z up; the paper's box).",
        ),
    ] = "centre",
    powers: Annotated[
        str | None, typer.Option("--powers", help="Fixed powers, comma separated (the paper's box: 2,2,4).")
    ] = None,
) -> None:
    """Fit a convex Gamma-envelope (ellipsoid or superquadric) containing an obstacle point cloud."""
    from pipeline.geometry.commands import run_envelope

    _emit(
        run_envelope(
            cloud,
            out,
            topic=topic,
            shape=shape.value,
            index=index,
            window=window,
            trim=trim,
            max_power=max_power,
            reference=reference,
            powers=powers,
        )
    )


# --------------------------------------------------------------------------- simulate


#: The CLI's choices are the labels of :class:`pipeline.avoidance.modes.AvoidanceMode`.
Avoidance = Enum("Avoidance", {m.name.lower(): m.label for m in AvoidanceMode}, type=str)  # type: ignore[misc]


#: Options shared by the simulation commands (simulate, sweep, ablations): one definition each.
DodgeConfigOpt = Annotated[
    Path | None, typer.Option("--config", help="Dodge config TOML (configs/dodge.toml).")
]
ModelOpt = Annotated[Path | None, typer.Option("--model", help="SEDS model JSON (3D Cartesian).")]
BoxShapeOpt = Annotated[
    Path | None, typer.Option("--shape", help="Box envelope JSON from `pipeline envelope`.")
]
SeedOpt = Annotated[
    int, typer.Option("--seed", help="Seed of the trial sampler (trial i is the same in every mode).")
]


def _modes(avoidance: list[Avoidance] | None) -> tuple[AvoidanceMode, ...]:
    """The ``--avoidance`` choices as :class:`AvoidanceMode` values (default: dynamic): the one place
    a mode's label is parsed; everything below takes the enum."""
    return tuple(AvoidanceMode.parse(a.value) for a in avoidance) if avoidance else (AvoidanceMode.DYNAMIC,)


AvoidanceOpt = Annotated[
    list[Avoidance] | None, typer.Option("--avoidance", help="Avoidance mode(s); repeat for several.")
]
PresetOpt = Annotated[
    str | None, typer.Option("--preset", help="Scenario preset from the config (hard, two-boxes).")
]
WorkersOpt = Annotated[
    int | None, typer.Option("--workers", help="Parallel worker processes (default: all CPUs).")
]
BackendOpt = Annotated[str, typer.Option("--backend", help="local | ray")]
AddressOpt = Annotated[str | None, typer.Option("--address", help="Ray cluster address.")]


@command
def simulate(
    out: Annotated[Path, typer.Option("-o", "--out", help="Run folder to create or resume.")],
    config: DodgeConfigOpt = None,
    model: ModelOpt = None,
    shape: BoxShapeOpt = None,
    trials: Annotated[int, typer.Option("--trials", min=1, help="Number of trials.")] = 20,
    seed: SeedOpt = 0,
    avoidance: AvoidanceOpt = None,
    preset: PresetOpt = None,
    oracle: Annotated[bool, typer.Option("--oracle", help="Give the controller the true box state.")] = False,
    robot: Annotated[
        str | None,
        typer.Option(
            "--robot",
            help="Arm: a built-in name (lwr4, iiwa14, panda; default lwr4) or an MJCF file "
            "([robot] joints, site, speed_limits_deg in --config; docs/robots.md).",
        ),
    ] = None,
    workers: WorkersOpt = None,
    backend: BackendOpt = "local",
    address: AddressOpt = None,
    record: Annotated[
        bool,
        typer.Option(
            "--record/--no-record",
            help="Write rerun .rrd recordings of the notable trials (failures, closest dodges).",
        ),
    ] = True,
    record_all: Annotated[
        bool, typer.Option("--record-all", help="Record every trial as it is written (slower).")
    ] = False,
    task: Annotated[
        str,
        typer.Option("--task", help="hold: hold the target (the paper); reach: reach it from a demo start."),
    ] = "hold",
    transport: Annotated[
        Transport | None,
        typer.Option(
            "--transport",
            help="Software in the loop: the controller runs as a node in its own process, over this "
            "transport (docs/deploy.md).",
        ),
    ] = None,
    lockstep: Annotated[
        bool,
        typer.Option(
            "--lockstep/--realtime",
            help="With --transport: the plant waits for each command (trial files equal the in-process "
            "ones) or keeps the wall clock (latencies recorded).",
        ),
    ] = True,
    session: Annotated[
        Path | None, typer.Option("--session", help="With --transport: record the node's session MCAP.")
    ] = None,
    priority: Annotated[
        int | None,
        typer.Option(
            "--priority",
            min=1,
            max=99,
            help="With --realtime: SCHED_FIFO priority of the node (the plant one below; root or CAP_SYS_NICE).",
        ),
    ] = None,
) -> None:
    """Run closed-loop MuJoCo dodge trials of the KUKA arm against a sliding, spinning box."""
    from pipeline.compose import simulate as run_simulate
    from pipeline.sim.commands import SimulateOptions

    runner_for = None
    if transport is not None:
        from pipeline.sil.campaign import SilRunners

        modes = _modes(avoidance)
        runner_for = SilRunners(
            transport.value,
            lockstep=lockstep,
            notify=_note,
            record=None if session is None else str(session),
            several=len(modes) > 1,
            priority=priority,
        )
        if priority is not None and lockstep:
            raise _fail("--priority needs --realtime (a lockstep run does not keep the wall clock)")
    elif session is not None or not lockstep or priority is not None:
        raise _fail("--session, --realtime and --priority need --transport")

    options = SimulateOptions(
        config=config,
        model=model,
        shape=shape,
        trials=trials,
        seed=seed,
        modes=_modes(avoidance),
        preset=preset,
        oracle=oracle,
        robot=robot,
        workers=workers,
        backend=backend,
        address=address,
        task=task,
    )
    _emit(
        run_simulate(
            out,
            options,
            record=record,
            record_all=record_all,
            progress=Progress(),
            notify=_note,
            runner_for=runner_for,
        )
    )


def _note(line: str) -> None:
    """A line of information on stderr (not part of the command's output)."""
    sys.stderr.write(f"{line}\n")
    sys.stderr.flush()


# --------------------------------------------------------------------------- deployment


class Transport(str, Enum):
    zenoh = "zenoh"
    dds = "dds"


TransportOpt = Annotated[Transport, typer.Option("--transport", help="zenoh (rmw_zenoh's wire format) | dds")]
NamespaceOpt = Annotated[str, typer.Option("--namespace", help="ROS 2 namespace of every topic.")]
DomainOpt = Annotated[int, typer.Option("--domain", min=0, max=232, help="ROS domain id.")]
#: where the node listens and the plant connects when neither is told (zenoh peers, no router needed)
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7448"


def _transport_options(
    transport: Transport, namespace: str, domain: int, listen: list[str] | None, connect: list[str] | None,
    default: str,
) -> dict[str, Any]:  # fmt: skip
    opts: dict[str, Any] = {"kind": transport.value, "domain": domain, "namespace": namespace}
    if transport is Transport.zenoh:
        if not listen and not connect:
            listen, connect = (
                ([DEFAULT_ENDPOINT], None) if default == "listen" else (None, [DEFAULT_ENDPOINT])
            )
        opts["listen"], opts["connect"] = list(listen or ()), list(connect or ())
    elif listen or connect:
        raise _fail("--listen/--connect are zenoh endpoints; DDS finds its peers by discovery")
    return opts


@command
def serve(
    model: ModelOpt = None,
    shape: BoxShapeOpt = None,
    config: DodgeConfigOpt = None,
    robot: Annotated[
        str | None, typer.Option("--robot", help="Arm: lwr4, iiwa14, panda or an MJCF file.")
    ] = None,
    avoidance: Annotated[Avoidance, typer.Option("--avoidance", help="Avoidance mode.")] = Avoidance(
        AvoidanceMode.DYNAMIC.label
    ),
    transport: TransportOpt = Transport.zenoh,
    namespace: NamespaceOpt = "",
    domain: DomainOpt = 0,
    listen: Annotated[list[str] | None, typer.Option("--listen", help="Zenoh endpoint to listen on.")] = None,
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="Zenoh endpoint to connect to (e.g. a router).")
    ] = None,
    acceleration: Annotated[
        float,
        typer.Option(
            "--acceleration", min=0.1, help="Joint acceleration limit [rad/s²] every command keeps."
        ),
    ] = 1e4,
    sil: Annotated[
        bool, typer.Option("--sil", help="Also serve the software-in-the-loop topics (pipeline plant).")
    ] = False,
    record_session: Annotated[
        Path | None, typer.Option("--record", help="Record the session to this MCAP file.")
    ] = None,
    live: Annotated[
        int | None, typer.Option("--live", min=0, max=65535, help="Serve a Foxglove live view on this port.")
    ] = None,
    priority: Annotated[
        int | None,
        typer.Option(
            "--priority", min=1, max=99, help="Real-time SCHED_FIFO priority (Linux; root or CAP_SYS_NICE)."
        ),
    ] = None,
    cpu: Annotated[
        list[int] | None, typer.Option("--cpu", help="Pin the node to this CPU (repeat for several).")
    ] = None,
) -> None:
    """Run the dodge controller as a ROS 2 node: joint states in, joint commands out, at the robot's rate."""
    from pipeline.config import load_config
    from pipeline.runtime.node import NodeConfig
    from pipeline.sil.host import serve_node
    from pipeline.sim.commands import load_inputs

    ctx = load_inputs(config=config, model=model, shape=shape, robot=robot)
    node_config = load_config(NodeConfig, config, section="node")  # the file's [node] table
    if priority is not None or cpu:
        from pipeline.runtime.pacing import set_scheduling

        _emit(f"scheduling: {set_scheduling(priority, cpu or None)}")  # before the transport's threads start
    opts = _transport_options(transport, namespace, domain, listen, connect, "listen")
    summary = serve_node(
        ctx,
        AvoidanceMode.parse(avoidance.value),
        opts,
        node_config=node_config,
        acceleration=acceleration,
        sil=sil,
        ready=_ready,
        record=None if record_session is None else str(record_session),
        live=live,
    )
    counts = summary.get("counts", {})
    _emit(
        f"node stopped: {counts.get('states', 0)} joint states answered, {sum(summary.get('drops', {}).values())} "
        f"messages dropped, {sum(summary.get('violations', {}).values())} limit clamps"
    )


def _ready(line: str) -> None:
    typer.echo(line)
    sys.stdout.flush()


@command
def plant(
    config: DodgeConfigOpt = None,
    model: ModelOpt = None,
    shape: BoxShapeOpt = None,
    robot: Annotated[
        str | None, typer.Option("--robot", help="Arm: lwr4, iiwa14, panda or an MJCF file.")
    ] = None,
    preset: PresetOpt = None,
    seed: SeedOpt = 0,
    trials: Annotated[int, typer.Option("--trials", min=1, help="Trials to run.")] = 20,
    transport: TransportOpt = Transport.zenoh,
    namespace: NamespaceOpt = "",
    domain: DomainOpt = 0,
    listen: Annotated[list[str] | None, typer.Option("--listen", help="Zenoh endpoint to listen on.")] = None,
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="Zenoh endpoint to connect to (the node's).")
    ] = None,
    live: Annotated[
        int | None, typer.Option("--live", min=0, max=65535, help="Serve a Foxglove live view on this port.")
    ] = None,
    teach: Annotated[
        bool,
        typer.Option(
            "--teach", help="Instead of trials: a scripted hand moves the arm (for `pipeline teach`)."
        ),
    ] = False,
    paths: Annotated[
        str | None,
        typer.Option(
            "--paths", help="--teach: hand paths from a recording ingest reads (default: generated reaches)."
        ),
    ] = None,
    fast: Annotated[
        bool, typer.Option("--fast", help="--teach: as fast as possible, not on the wall clock.")
    ] = False,
) -> None:
    """The simulated arm, table, boxes and tracker as a robot driver on the node's topics (real time)."""
    import signal
    import threading

    from pipeline.sil.plant import run_plant
    from pipeline.sim.commands import load_inputs

    ctx = load_inputs(config=config, model=model, shape=shape, robot=robot, preset=preset)
    opts = _transport_options(transport, namespace, domain, listen, connect, "connect")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if teach:
        from pipeline.sil.teach import demo_paths, teach_plant

        hand = demo_paths(paths) if paths else None
        figures = teach_plant(ctx, opts, hand, realtime=not fast, wait=1.0, say=_ready, stop=stop)
        _emit(f"plant: {figures['states']} joint states of the scripted hand sent")
        return
    ok = n = 0
    for s in run_plant(ctx, opts, trials=trials, seed=seed, preset=preset, live=live, say=_ready, stop=stop):
        n += 1
        ok += bool(s["success"])
        lat = s["sil"]["state_to_command_us"]
        typer.echo(
            f"trial {s['index']:3d}: {'success' if s['success'] else 'FAILED '}  min clearance "
            f"{1e3 * s['min_clearance']:6.1f} mm, {s['sil']['missed_deadlines']} late answers, "
            f"joint state -> command {lat.get('p50', float('nan')):.0f} µs median"
        )
    _emit(f"plant: {ok}/{n} trials without contact")


@command
def teach(
    out: Annotated[Path, typer.Option("-o", "--out", help="ROS 2 bag folder (mcap storage) to write.")],
    config: DodgeConfigOpt = None,
    robot: Annotated[
        str | None, typer.Option("--robot", help="Arm: lwr4, iiwa14, panda or an MJCF file.")
    ] = None,
    transport: TransportOpt = Transport.zenoh,
    namespace: NamespaceOpt = "",
    domain: DomainOpt = 0,
    listen: Annotated[list[str] | None, typer.Option("--listen", help="Zenoh endpoint to listen on.")] = None,
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="Zenoh endpoint to connect to.")
    ] = None,
    demos: Annotated[
        int | None, typer.Option("--demos", min=1, help="Stop after this many demonstrations.")
    ] = None,
    idle: Annotated[
        float | None, typer.Option("--idle", min=0.1, help="Stop when no joint state came for this long [s].")
    ] = None,
    timeout: Annotated[
        float | None, typer.Option("--timeout", min=0.1, help="Stop after this long [s].")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing bag.")] = False,
) -> None:
    """Record kinesthetic demonstrations from `joint_states` (forward kinematics -> flange poses) into a bag."""
    import signal
    import threading

    from pipeline.sil.teach import record_demos

    opts = _transport_options(transport, namespace, domain, listen, connect, "listen")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    summary = record_demos(
        out,
        opts,
        config=config,
        robot=robot,
        demos=demos,
        idle=idle,
        timeout=timeout,
        overwrite=force,
        say=_ready,
        stop=stop,
        ready=_ready,
    )
    _emit(
        f"wrote {out}: {len(summary.get('demos', []))} demonstrations (read it with `pipeline ingest {out}`)"
    )


@command
def warmup() -> None:
    """Compile the simulation's numba kernels into numba's on-disk cache (`make` runs it on install)."""
    from pipeline.sim.commands import COMPILING, kernels_cached
    from pipeline.sim.commands import warmup as run_warmup

    if kernels_cached() is False:
        _note(COMPILING.split(" (")[0] + " ...")
    _emit(run_warmup())


@command
def record(
    runs: Annotated[list[Path], typer.Argument(help="Run folders from `pipeline simulate`.")],
    trial: Annotated[
        list[int] | None, typer.Option("--trial", help="Trial index to record (repeat for several).")
    ] = None,
    all_trials: Annotated[bool, typer.Option("--all", help="Record every trial.")] = False,
) -> None:
    """Write rerun .rrd recordings of finished trials (default: the notable ones) into RUN/recordings/."""
    from pipeline.compose import record as run_record

    if trial and all_trials:
        raise _fail("give --trial or --all, not both")
    _emit(run_record(runs, trials=trial, all_trials=all_trials))


# --------------------------------------------------------------------------- sweep


@command
def sweep(
    out: Annotated[Path, typer.Option("-o", "--out", help="Sweep folder to create or resume.")],
    grid: Annotated[
        list[str],
        typer.Option(
            "--grid", help="Axis NAME=START:STOP:COUNT or NAME=A,B,C (repeat per axis); see docs/ray.md."
        ),
    ],
    trials_per_cell: Annotated[
        int, typer.Option("--trials-per-cell", min=1, help="Trials per cell and mode.")
    ] = 20,
    avoidance: AvoidanceOpt = None,
    config: DodgeConfigOpt = None,
    model: ModelOpt = None,
    shape: BoxShapeOpt = None,
    seed: SeedOpt = 0,
    backend: BackendOpt = "local",
    address: AddressOpt = None,
    workers: WorkersOpt = None,
) -> None:
    """Sweep a grid of scenario/controller parameters: dodge trials per cell, success heatmaps."""
    from pipeline.compose import sweep as run_sweep
    from pipeline.sim.sweep import SweepOptions

    options = SweepOptions(
        grid=tuple(grid),
        trials_per_cell=trials_per_cell,
        modes=_modes(avoidance),
        config=config,
        seed=seed,
        backend=backend,
        address=address,
        workers=workers,
        model=model,
        shape=shape,
    )
    _emit(run_sweep(out, options, progress=Progress()))


# --------------------------------------------------------------------------- report


@command
def report(
    runs: Annotated[list[Path], typer.Argument(help="Run folders from `pipeline simulate`.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output self-contained HTML.")],
    check: Annotated[
        Path | None, typer.Option("--check", help="Baseline JSON; exit 1 naming each regressed metric.")
    ] = None,
    lasa: Annotated[Path | None, typer.Option("--lasa", help="LASA benchmark JSON to include.")] = None,
    model: Annotated[Path | None, typer.Option("--model", help="SEDS model JSON to plot.")] = None,
    demos: Annotated[Path | None, typer.Option("--demos", help="Demos .npz to plot with the model.")] = None,
    shape: Annotated[Path | None, typer.Option("--shape", help="Envelope JSON to plot.")] = None,
    cloud: Annotated[
        str | None, typer.Option("--cloud", help="Point cloud the envelope was fitted to.")
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="Report config TOML (configs/report.toml).")
    ] = None,
    update_baseline: Annotated[
        bool,
        typer.Option(
            "--update-baseline", help="Rewrite the --check baseline's expected values from this run."
        ),
    ] = False,
    bench: Annotated[
        list[Path] | None,
        typer.Option("--bench", help="Other `pipeline bench -o` JSON to include (repeat; e.g. control)."),
    ] = None,
) -> None:
    """Write a self-contained HTML report (and metrics.json) from run folders, or the page of a
    served session (one SESSION.mcap from `pipeline serve --record`)."""
    if len(runs) == 1 and runs[0].suffix == ".mcap":
        from pipeline.report.session import session_report

        m = session_report(runs[0], out)
        _emit(
            f"wrote {out}: {m['joint_states']} joint states, {m['dodges']} dodges, "
            f"{m['watchdog_events']} watchdog events over {m['duration_s']:.1f} s"
        )
        return
    from pipeline.compose import report as run_report
    from pipeline.report.commands import ReportOptions

    options = ReportOptions(
        check=check,
        lasa=lasa,
        model=model,
        demos=demos,
        shape=shape,
        cloud=cloud,
        config=config,
        bench=tuple(bench or ()),
        update=update_baseline,
    )
    _emit(run_report(runs, out, options, progress=Progress()))


# --------------------------------------------------------------------------- tools around the stages


@command
def keyframes(
    trial: Annotated[Path, typer.Argument(help="A trial's .npz in a run folder (RUN_DIR/trials/NNN.npz).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Folder for NN.png and frames.json.")],
    count: Annotated[int, typer.Option("--count", min=1, max=12, help="Number of keyframes.")] = 4,
    width: Annotated[int, typer.Option("--width", min=32, max=1920, help="Image width [px].")] = 320,
    height: Annotated[int, typer.Option("--height", min=32, max=1080, help="Image height [px].")] = 240,
) -> None:
    """Render MuJoCo keyframes of one trial offscreen (MUJOCO_GL=egl or osmesa) to PNG files."""
    from pipeline.compose import keyframes as run_keyframes

    _emit(run_keyframes(trial, out, count=count, width=width, height=height))


@command
def figures(
    out: Annotated[Path, typer.Option("-o", "--out", help="Folder for the PNG figures.")],
) -> None:
    """Draw the avoidance figures (modulated flows around moving obstacles) as PNGs into a folder."""
    from pipeline.avoidance.figures import make_figures

    _emit(make_figures(out))


@command
def ablations(
    variants: Annotated[
        list[str] | None, typer.Argument(help="Variants to run (default: all; see docs/simulation.md).")
    ] = None,
    out: Annotated[Path | None, typer.Option("-o", "--out", help="Write the figures as JSON.")] = None,
    trials: Annotated[int, typer.Option("--trials", min=1, help="Trials per variant.")] = 200,
    seed: SeedOpt = 0,
    preset: PresetOpt = None,
    model: ModelOpt = None,
    shape: BoxShapeOpt = None,
    workers: WorkersOpt = None,
) -> None:
    """Run the dodge campaign's ablations (modes, sensing, joint limits, envelope powers, ...)."""
    from pipeline.sim.ablations import run_ablations

    _emit(
        run_ablations(
            out,
            variants,
            trials=trials,
            seed=seed,
            preset=preset,
            model=model,
            shape=shape,
            workers=workers,
            on_line=typer.echo,
        )
    )


@command
def check_page(
    html: Annotated[Path, typer.Argument(help="A report or sweep page (.html).")],
    screenshot: Annotated[
        Path | None, typer.Option("--screenshot", help="Write a PNG of the summary section here.")
    ] = None,
) -> None:
    """Load a page in headless Chromium: load time, plots drawn, errors (exit 1 on any error)."""
    from pipeline.report.browser import inspect_page

    lines, ok = inspect_page(html, screenshot)
    _emit(lines)
    if not ok:
        raise typer.Exit(1)


# --------------------------------------------------------------------------- bench


class BenchName(str, Enum):
    lasa = "lasa"
    modulation = "modulation"
    control = "control"
    campaign = "campaign"
    runtime = "runtime"
    soak = "soak"
    ingest = "ingest"
    envelope = "envelope"


@command
def bench(
    name: Annotated[BenchName, typer.Argument(help="Which benchmark.")],
    out: Annotated[Path | None, typer.Option("-o", "--out", help="Write the figures as JSON.")] = None,
    quick: Annotated[bool, typer.Option("--quick", help="A smaller, faster run (for CI).")] = False,
    shapes: Annotated[str | None, typer.Option("--shapes", help="LASA shapes, comma separated.")] = None,
    trials: Annotated[
        int | None,
        typer.Option("--trials", help="campaign only: trials (>= 100: the throughput variant, e.g. 200)."),
    ] = None,
    seconds: Annotated[
        float | None, typer.Option("--seconds", help="soak only: length of the 1 kHz run [s] (default 600).")
    ] = None,
    priority: Annotated[
        int | None,
        typer.Option(
            "--priority", min=1, max=99, help="soak only: SCHED_FIFO priority of the node and the driver."
        ),
    ] = None,
    watch: Annotated[
        bool,
        typer.Option(
            "--watch",
            help="soak only: also with a connected Foxglove viewer, then also recording (what watching costs).",
        ),
    ] = False,
) -> None:
    """Timing and accuracy benchmarks; print figures and ratios against a reference in the same run."""
    import importlib

    if trials is not None and name is not BenchName.campaign:
        raise _fail("--trials is an option of `pipeline bench campaign` only")
    if (seconds is not None or priority is not None or watch) and name is not BenchName.soak:
        raise _fail("--seconds, --priority and --watch are options of `pipeline bench soak` only")
    module = importlib.import_module(f"pipeline.bench.{name.value}")
    extra: dict[str, Any] = {"trials": trials} if trials is not None else {}
    if seconds is not None:
        extra["seconds"] = seconds
    if priority is not None:
        extra["priority"] = priority
    if watch:
        extra["watch"] = True
    _emit(module.run(out=out, quick=quick, shapes=shapes, progress=Progress(), **extra))


# --------------------------------------------------------------------------- entry point


def main(argv: list[str] | None = None) -> int:
    """Console entry point; returns the exit status (0 ok, 1 bad data/config, 2 usage)."""
    try:
        app(args=argv, prog_name="pipeline")
    except SystemExit as e:
        if e.code is None:
            return 0
        return e.code if isinstance(e.code, int) else 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
