"""The ROS 2 node: every joint state answered by one command, with watchdogs and latency figures.

The robot's clock drives the loop. Each ``joint_states`` message is decoded, handed to the
controller (:class:`~pipeline.controller.api.ControllerLike`) and answered on ``joint_command``
from the transport's callback thread; tracker poses (``obstacles/<name>/pose``) and ``target``
go to the controller in between, under the same lock. A timer loop (:meth:`Node.run_until_stopped`)
publishes ``dodge/status`` at ``status_rate`` and watches the joint states.

Watchdogs (``NodeConfig``):

- **joint states** silent for longer than ``state_timeout`` [s] (wall clock, since the last
  arrival): status ERROR ``state_timeout``; with ``hold_on_state_timeout`` one command holding the
  last reference with zero velocity is sent, then nothing until states return (no motion
  commanded without a measured state). The first command after the gap is limited in
  acceleration from that zero velocity.
- **tracker** silent: its age is the newest joint state's stamp minus the newest capture stamp of
  the stalest obstacle (robot clock; before an obstacle's first frame, from the first joint
  state). Above ``tracker_timeout`` the status says WARN ``tracker_stale`` (growing the envelope
  is the controller's job, it sees the same stamps); above ``stop_timeout`` the node replaces the
  controller's command by a synchronised stop (:func:`brake_step`) from the last command, within
  the acceleration limits, and resumes the controller's commands when frames return.
- **malformed input** (undecodable, truncated, NaN, wrong names / type / frame, out of order) is
  dropped and counted per reason (:data:`pipeline.runtime.messages.REASONS`); nothing a message
  contains can raise out of a callback. Joint-state stamps that go back or jump ahead by more
  than ``max_stamp_jump`` are dropped until ``clock_resync`` of them agree (a clock reset is then
  followed, one corrupt stamp never); tracker frames stamped more than ``clock_tolerance`` ahead
  of the newest joint state are dropped (``future_stamp``) and count as no frame. A joint state
  whose source timestamp (rmw_zenoh's attachment, DDS sample info) is more than
  ``max_state_age`` behind this host's wall clock when its callback runs is dropped (``stale``):
  a node that fell behind skips the backlog instead of answering states long gone.
- **limits**: every outgoing command is checked against the joint position range, velocity and
  acceleration limits and the position step a velocity limit allows (:func:`enforce_limits`);
  violations are clamped and counted per kind.
- **stop** (SIGINT/SIGTERM through :func:`install_signal_handlers`, or the stop event): the node
  brakes to rest on the incoming joint states and returns once a zero-velocity command went out
  (or after ``stop_deadline`` [s] if the states stopped).

Latency bookkeeping (µs unless noted; per status period in the status, whole run in
:meth:`Node.summary`): ``state_to_command`` (joint-state arrival -> command published),
``capture_to_command`` [ms] (a tracker frame's capture stamp -> the stamp of the first command
computed with it, robot clock), ``frame_to_command`` (frame arrival -> that command published),
``period_error`` (arrival interval of joint states minus ``period``), ``compute`` (the controller's
``command`` call), and ``missed_deadlines`` (state -> command above ``deadline``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numba
import numpy as np

from pipeline.config import bounded, check_bounds, require
from pipeline.controller.api import ControllerLike, JointCommand, JointState, TrackerFrame
from pipeline.errors import ConfigError
from pipeline.runtime import messages
from pipeline.runtime.messages import MessageError
from pipeline.runtime.transport import Received, Transport

if TYPE_CHECKING:
    from pipeline.robots.arm import Arm

__all__ = [
    "JointLimits",
    "Node",
    "NodeConfig",
    "brake_step",
    "brake_time",
    "enforce_limits",
    "install_signal_handlers",
]

log = logging.getLogger(__name__)

TOPIC_STATE = "joint_states"
TOPIC_COMMAND = "joint_command"
TOPIC_STATUS = "dodge/status"
TOPIC_TARGET = "target"


def obstacle_topic(name: str) -> str:
    """The pose topic of obstacle ``name`` (relative to the namespace)."""
    return f"obstacles/{name}/pose"


@dataclass(frozen=True)
class NodeConfig:
    """The node's settings (TOML table ``[node]``)."""

    state_timeout: float = bounded(0.05, gt=0, le=10, unit="s", note="(joint states silent -> no motion)")
    tracker_timeout: float = bounded(0.1, gt=0, le=60, unit="s", note="(tracker silent -> status WARN)")
    stop_timeout: float = bounded(0.5, gt=0, le=60, unit="s", note="(tracker silent -> brake to rest)")
    status_rate: float = bounded(10.0, gt=0, le=1000, unit="Hz")
    period: float = bounded(0.001, gt=0, le=1, unit="s", note="(nominal joint-state period)")
    deadline: float = bounded(0.001, gt=0, le=1, unit="s", note="(state -> command budget)")
    stop_deadline: float = bounded(5.0, gt=0, le=600, unit="s", note="(longest wait for the stop brake)")
    max_stamp_jump: float = bounded(
        1.0, gt=0, le=3600, unit="s", note="(larger forward jumps of joint-state stamps are suspect)"
    )
    clock_resync: int = bounded(
        10, ge=2, le=100_000, note="(consistent joint states that confirm a clock jump)"
    )
    clock_tolerance: float = bounded(
        0.1, ge=0, le=60, unit="s", note="(frames stamped further ahead are refused)"
    )
    max_state_age: float = bounded(
        0.05,
        ge=0,
        le=60,
        unit="s",
        note="(older joint states, by their source timestamp, are dropped; 0 = off)",
    )
    hold_on_state_timeout: bool = True
    #: an obstacle never seen counts as silent since the first joint state (true: the tracker must
    #: see every obstacle from the start, as a lab's does); false: its age counts from its first frame
    #: (objects that enter the tracked volume later, as the simulation's delayed boxes do)
    unseen_is_silent: bool = True
    base_frame: str = ""  # expected header.frame_id of poses; "" accepts any
    depth: int = bounded(10, ge=1, le=10000, note="(keep-last depth of every topic)")
    window: int = bounded(200_000, ge=10, le=10_000_000, note="(latency samples kept per figure)")

    def __post_init__(self) -> None:
        check_bounds(self, "node")
        require(
            self.tracker_timeout <= self.stop_timeout,
            f"node.tracker_timeout ({self.tracker_timeout} s) must not exceed node.stop_timeout ({self.stop_timeout} s)",
        )


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, shape (n,): position range ``lower``..``upper`` [rad], ``velocity``
    [rad/s] and ``acceleration`` [rad/s²] (both > 0)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    def __post_init__(self) -> None:
        arrays = {
            f.name: np.asarray(getattr(self, f.name), dtype=np.float64) for f in dataclasses.fields(self)
        }
        n = arrays["lower"].shape
        for name, a in arrays.items():
            if a.ndim != 1 or a.shape != n:
                raise ConfigError(f"joint limits: {name} has shape {a.shape}, expected {n} like lower")
            if not np.all(np.isfinite(a)):
                raise ConfigError(f"joint limits: {name} must be finite, got {a.tolist()}")
            object.__setattr__(self, name, a)
        if not np.all(arrays["lower"] < arrays["upper"]):
            raise ConfigError("joint limits: every lower bound must be below its upper bound")
        for name in ("velocity", "acceleration"):
            if not np.all(arrays[name] > 0):
                raise ConfigError(f"joint limits: {name} must be positive, got {arrays[name].tolist()}")

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.lower.shape[0])

    @classmethod
    def from_arm(cls, arm: Arm, acceleration: float | np.ndarray) -> JointLimits:
        """The arm's MJCF joint ranges and speed limits with ``acceleration`` [rad/s²] (one value or (n,))."""
        acc = np.broadcast_to(np.asarray(acceleration, dtype=np.float64), arm.speed_limits.shape).copy()
        return cls(arm.q_range[:, 0].copy(), arm.q_range[:, 1].copy(), arm.speed_limits.copy(), acc)


# ------------------------------------------------------------------------------ pure maths


def brake_time(velocity: np.ndarray, acceleration: np.ndarray) -> float:
    """Time [s] a synchronised stop from ``velocity`` [rad/s] takes at most ``acceleration`` [rad/s²]."""
    return float(np.max(np.abs(velocity) / acceleration)) if len(velocity) else 0.0


def brake_step(
    position: np.ndarray, velocity: np.ndarray, dt: float, acceleration: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One ``dt`` [s] of a synchronised stop: every joint decelerates uniformly so that all reach
    zero velocity together at ``T = max |v_i| / a_i`` (each joint at ``|v_i| / T <= a_i``), which
    keeps the joint-space direction of motion. Exact for constant deceleration; from rest it
    returns the position and zero velocity. Returns ``(position, velocity)`` after ``dt``."""
    q = np.asarray(position, dtype=np.float64)
    v = np.asarray(velocity, dtype=np.float64)
    big_t = brake_time(v, acceleration)
    if big_t <= 0.0 or dt <= 0.0:
        return q.copy(), (np.zeros_like(v) if big_t <= 0.0 else v.copy())
    if dt >= big_t:
        return q + v * (big_t / 2.0), np.zeros_like(v)
    v1 = v * (1.0 - dt / big_t)
    return q + (v + v1) * (dt / 2.0), v1


_TOL = 1e-9
#: the bits of :func:`_clamp_kernel`'s result, in the order :func:`enforce_limits` names them
_KINDS = ("velocity", "acceleration", "step", "position")


@numba.njit(cache=True)
def _clamp_kernel(
    q: np.ndarray,
    v: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    vmax: np.ndarray,
    amax: np.ndarray,
    last_q: np.ndarray,
    last_v: np.ndarray,
    dt: float,
    out_q: np.ndarray,
    out_v: np.ndarray,
) -> int:  # pragma: no cover - compiled
    """:func:`enforce_limits` into ``out_q``/``out_v``; returns the violated kinds as bits of
    :data:`_KINDS` (``dt <= 0``: no previous command, acceleration and step unchecked)."""
    bits = 0
    n = q.shape[0]
    for i in range(n):
        vi = min(max(v[i], -vmax[i]), vmax[i])
        if abs(vi - v[i]) > _TOL:
            bits |= 1
        qi = q[i]
        if dt > 0.0:
            dv = amax[i] * dt
            v1 = min(max(vi, last_v[i] - dv), last_v[i] + dv)
            if abs(v1 - vi) > _TOL:
                bits |= 2
            vi = v1
            dq = vmax[i] * dt
            q1 = min(max(qi, last_q[i] - dq), last_q[i] + dq)
            if abs(q1 - qi) > _TOL:
                bits |= 4
            qi = q1
        q1 = min(max(qi, lower[i]), upper[i])
        if q1 != qi:
            if abs(q1 - qi) > _TOL:
                bits |= 8
            if (q1 - qi) * vi < 0.0:  # no velocity further out of the range
                vi = 0.0
        out_q[i] = q1
        out_v[i] = vi
    return bits


def enforce_limits(
    position: np.ndarray,
    velocity: np.ndarray,
    limits: JointLimits,
    last: JointCommand | None = None,
    dt: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Clamp a command into the limits; returns ``(position, velocity, violated kinds)``.

    Kinds: ``velocity`` (|v| above the limit), ``acceleration`` (|v - v_last| / dt above the limit,
    with ``last`` and ``dt > 0``), ``step`` (the reference moved more than ``velocity * dt`` from
    the last one), ``position`` (outside [lower, upper]; the velocity pointing further out is then
    zeroed). Every value is clamped; a kind counts when a clamp moved a value by more than 1e-9
    (rad or rad/s), which absorbs rounding. Compiled (one pass over the joints: a few µs, where
    the same steps as numpy calls on 7-vectors took about 30 µs per command).
    """
    q = np.ascontiguousarray(position, dtype=np.float64)
    v = np.ascontiguousarray(velocity, dtype=np.float64)
    out_q, out_v = np.empty_like(q), np.empty_like(v)
    use_last = last is not None and dt > 0
    last_q = np.ascontiguousarray(last.position, dtype=np.float64) if use_last and last is not None else q
    last_v = np.ascontiguousarray(last.velocity, dtype=np.float64) if use_last and last is not None else v
    bits = _clamp_kernel(
        q,
        v,
        limits.lower,
        limits.upper,
        limits.velocity,
        limits.acceleration,
        last_q,
        last_v,
        float(dt) if use_last else 0.0,
        out_q,
        out_v,
    )
    return out_q, out_v, tuple(k for b, k in enumerate(_KINDS) if bits >> b & 1)


# ------------------------------------------------------------------------------- statistics


class _Ring:
    """The last ``capacity`` samples of one figure, and how many were ever added."""

    def __init__(self, capacity: int) -> None:
        self.data = np.zeros(capacity)
        self.count = 0

    def add(self, value: float) -> None:
        self.data[self.count % len(self.data)] = value
        self.count += 1

    def last(self, k: int) -> np.ndarray:
        k = min(k, self.count, len(self.data))
        if k <= 0:
            return self.data[:0]
        end = self.count % len(self.data)
        idx = np.arange(end - k, end) % len(self.data)
        return self.data[idx]

    def all(self) -> np.ndarray:
        return self.last(self.count)


def _stats(values: np.ndarray, scale: float) -> dict[str, float]:
    if len(values) == 0:
        return {"n": 0}
    v = values * scale
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return {
        "n": len(v),
        "mean": float(np.mean(v)),
        "p50": float(p50),
        "p90": float(p90),
        "p99": float(p99),
        "max": float(np.max(v)),
    }


# ------------------------------------------------------------------------------------ node

_FIGURES = {  # name -> scale of the stored seconds in the reports
    "state_to_command_us": 1e6,
    "capture_to_command_ms": 1e3,
    "frame_to_command_us": 1e6,
    "period_error_us": 1e6,
    "compute_us": 1e6,
}


class Node:
    """Runs ``controller`` on ``transport``: see the module docstring for what it does.

    ``limits`` has one entry per ``controller.joints``; ``ready`` is called once with the ready
    line when every topic is declared; ``clock`` is the wall clock of the watchdogs and latencies
    (``time.monotonic``, the clock of :attr:`Received.arrival`).
    """

    def __init__(
        self,
        controller: ControllerLike,
        transport: Transport,
        limits: JointLimits,
        config: NodeConfig | None = None,
        *,
        ready: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.controller = controller
        self.transport = transport
        self.config = config or NodeConfig()
        self.joints = tuple(controller.joints)
        self.obstacles = tuple(controller.obstacles)
        if limits.n != len(self.joints):
            raise ConfigError(f"joint limits for {limits.n} joints, the controller has {len(self.joints)}")
        self.limits = limits
        mid = 0.5 * (limits.lower + limits.upper)  # compile (or load) the clamp before the first state
        enforce_limits(mid, np.zeros(limits.n), limits, JointCommand(0.0, mid, np.zeros(limits.n)), 1e-3)
        self.clock = clock
        self._lock = threading.RLock()
        cfg = self.config

        self.mode = "waiting"  # waiting | run | brake | state_timeout | stopping | stopped
        self.last_state: JointState | None = None
        self.last_state_arrival: float | None = None
        self.first_stamp: float | None = None
        self.last_command: JointCommand | None = None
        self.frame_stamp: dict[str, float] = {}
        self.target_stamp = -math.inf
        self._pending: list[tuple[float, float]] = []  # (capture stamp, arrival) not yet used
        self._suspect: list[float] = []  # refused joint-state stamps that may confirm a clock jump
        self._stop_requested = False
        self._stale_warned = False
        self._at_rest = threading.Event()
        self._closed = False

        self.counts: Counter[str] = Counter()
        self.drops: Counter[str] = Counter()
        self.drops_by_topic: dict[str, Counter[str]] = {}
        self.violations: Counter[str] = Counter()
        self.figures = {name: _Ring(cfg.window) for name in _FIGURES}
        self._status_marks = dict.fromkeys(_FIGURES, 0)
        self._status_drops = 0
        self._status_violations = 0

        q = self.transport.qualify
        self._cmd_pub = transport.publisher(TOPIC_COMMAND, messages.JOINT_STATE, depth=cfg.depth)
        self._status_pub = transport.publisher(TOPIC_STATUS, messages.DIAGNOSTIC_ARRAY, depth=cfg.depth)
        self._subs = [transport.subscribe(TOPIC_STATE, messages.JOINT_STATE, self._on_state, depth=cfg.depth)]
        self._pose_subs: dict[str, Any] = {}
        for name in self.obstacles:
            self._pose_subs[name] = transport.subscribe(
                obstacle_topic(name), messages.POSE_STAMPED, self._pose_callback(name), depth=cfg.depth
            )
            self._subs.append(self._pose_subs[name])
        self._subs.append(
            transport.subscribe(TOPIC_TARGET, messages.POSE_STAMPED, self._on_target, depth=cfg.depth)
        )
        inputs = [q(TOPIC_STATE)] + [q(obstacle_topic(n)) for n in self.obstacles] + [q(TOPIC_TARGET)]
        self.ready_line = (
            f"node ready: transport {transport.describe()}, {len(self.joints)} joints, "
            f"in {', '.join(inputs)}; out {q(TOPIC_COMMAND)}, {q(TOPIC_STATUS)} ({cfg.status_rate:g} Hz)"
        )
        if ready is not None:
            ready(self.ready_line)

    # ----------------------------------------------------------------------------- helpers

    def _drop(self, topic: str, reason: str) -> None:
        self.drops[reason] += 1
        self.drops_by_topic.setdefault(topic, Counter())[reason] += 1

    def _typed(self, rx: Received, msgtype: str, topic: str) -> bool:
        """False (and counted) when the transport says the sender used another type."""
        if rx.msgtype is None:
            return True
        if rx.msgtype != msgtype or (
            rx.type_hash is not None and rx.type_hash != messages.type_hash(msgtype)
        ):
            self._drop(topic, "wrong_type")
            return False
        return True

    def tracker_age(self, stamp: float | None = None) -> float:
        """Age [s] of the stalest obstacle's newest frame at ``stamp`` (default: the newest joint
        state's), robot clock; 0 without obstacles, inf before any joint state."""
        if not self.obstacles:
            return 0.0
        if stamp is None:
            if self.last_state is None:
                return math.inf
            stamp = self.last_state.stamp
        start = self.first_stamp if self.first_stamp is not None else stamp
        tol = self.config.clock_tolerance
        ages = [0.0]
        for name in self.obstacles:
            if name not in self.frame_stamp and not self.config.unseen_is_silent:
                continue
            age = stamp - self.frame_stamp.get(name, start)
            ages.append(stamp - start if age < -tol else age)  # a frame from the future counts as none
        return max(ages)

    # --------------------------------------------------------------------------- callbacks

    def _on_state(self, rx: Received) -> None:
        topic = TOPIC_STATE
        with self._lock:
            if self._closed:
                return
            if not self._typed(rx, messages.JOINT_STATE, topic):
                return
            if self._stale(rx):
                self._drop(topic, "stale")
                return
            try:
                state = messages.decode_joint_state(rx.payload, self.joints)
            except MessageError as e:
                self._drop(topic, e.reason)
                return
            reason = self._gate(state.stamp)
            if reason is not None:
                self._drop(topic, reason)
                return
            self._tick(state, rx.arrival)

    def _stale(self, rx: Received) -> bool:
        """Whether a joint state waited longer than ``max_state_age`` between its publisher and this
        callback (its source timestamp against this host's wall clock; hosts need synchronised
        clocks, e.g. chrony or PTP, else set ``max_state_age = 0``). A node that fell behind (a
        starved CPU) skips the queued backlog instead of answering states the robot left long ago."""
        age_max = self.config.max_state_age
        if age_max <= 0.0 or rx.source_timestamp is None:
            return False
        age = time.time() - rx.source_timestamp * 1e-9
        if age <= age_max:
            return False
        if not self._stale_warned:  # once: a driver on a host whose clock is off drops everything
            self._stale_warned = True
            log.warning(
                "a joint state arrived %.3f s after its source timestamp (max_state_age %.3f s): dropped as "
                "stale; if the robot driver runs on another host, synchronise the clocks (chrony, PTP) "
                "or set [node] max_state_age = 0",
                age,
                age_max,
            )
        return True

    def _gate(self, stamp: float) -> str | None:
        """Why a joint state of ``stamp`` is refused (None: accepted).

        Not newer than the last accepted state: ``out_of_order``; more than ``max_stamp_jump``
        ahead: ``stamp_jump``. Either is accepted as a clock jump (a driver restart, a clock
        reset) once ``clock_resync`` refused states in a row were consistent among themselves
        (increasing, each within ``max_stamp_jump`` of the previous), so that one corrupt stamp
        can neither lock the node out nor move its clock.
        """
        last = self.last_state
        if last is None:
            return None
        jump = self.config.max_stamp_jump
        if last.stamp < stamp <= last.stamp + jump:
            self._suspect.clear()
            return None
        if self._suspect and not (0 < stamp - self._suspect[-1] <= jump):
            self._suspect.clear()
        self._suspect.append(stamp)
        if len(self._suspect) >= self.config.clock_resync:
            self._suspect.clear()
            self.counts["clock_resyncs"] += 1
            log.warning("joint-state clock jumped from %.6f s to %.6f s; following it", last.stamp, stamp)
            self.frame_stamp.clear()  # frames of the old clock mean nothing on the new one
            self.first_stamp = stamp
            self.last_command = None  # limits restart from the measured state
            return None
        return "out_of_order" if stamp <= last.stamp else "stamp_jump"

    def _tick(self, state: JointState, arrival: float) -> None:
        cfg = self.config
        if self.last_state_arrival is not None:
            self.figures["period_error_us"].add((arrival - self.last_state_arrival) - cfg.period)
        if self.first_stamp is None:
            self.first_stamp = state.stamp
        if self.mode == "state_timeout":
            self.counts["state_resumed"] += 1
        self.last_state, self.last_state_arrival = state, arrival
        self.counts["states"] += 1

        t0 = time.perf_counter()
        try:
            proposal: JointCommand | None = self.controller.command(state)
        except Exception:  # a controller bug must not take the arm with it: brake instead
            log.exception("controller.command raised; braking")
            self.counts["controller_errors"] += 1
            proposal = None
        self.figures["compute_us"].add(time.perf_counter() - t0)
        n = len(self.joints)
        if proposal is not None and not (
            np.shape(proposal.position) == (n,)
            and np.shape(proposal.velocity) == (n,)
            and np.all(np.isfinite(proposal.position))
            and np.all(np.isfinite(proposal.velocity))
        ):
            log.error("controller.command returned a command of the wrong shape or not finite; braking")
            self.counts["controller_errors"] += 1
            proposal = None

        age = self.tracker_age(state.stamp)
        silent = age > cfg.stop_timeout
        braking = self._stop_requested or silent or proposal is None
        if self._stop_requested:
            self.mode = "stopping"
        elif silent:
            if self.mode != "brake":
                self.counts["tracker_stops"] += 1
            self.mode = "brake"
        else:
            self.mode = "run"

        # The first command is limited against the measured state, as if it had been commanded one
        # period earlier; every later one against the previous command.
        last = self.last_command or JointCommand(state.stamp - cfg.period, state.position, state.velocity)
        dt = state.stamp - last.stamp
        if braking or proposal is None:
            q, v = brake_step(last.position, last.velocity, dt, self.limits.acceleration)
            self.counts["brake_ticks"] += 1
        else:
            q, v = proposal.position, proposal.velocity
        q, v, kinds = enforce_limits(q, v, self.limits, last, dt)
        for k in kinds:
            self.violations[k] += 1
        command = JointCommand(stamp=state.stamp, position=q, velocity=v)
        if braking or proposal is None or kinds:  # the controller's command was not the one sent
            resync = getattr(self.controller, "resync", None)
            if resync is not None:  # it integrates its reference on from what the arm was told
                resync(command)
        self._send(command)
        done = self.clock()
        after = getattr(self.controller, "after_command", None)
        if after is not None:  # a host's own bookkeeping (SIL telemetry), after the command went out
            after(command)
        self.last_command = command
        self.counts["commands"] += 1
        latency = done - arrival
        self.figures["state_to_command_us"].add(latency)
        if latency > cfg.deadline:
            self.counts["missed_deadlines"] += 1
        for capture, frame_arrival in self._pending:
            self.figures["capture_to_command_ms"].add(state.stamp - capture)
            self.figures["frame_to_command_us"].add(done - frame_arrival)
        self._pending.clear()
        if braking and not np.any(v):
            self.counts["rest_ticks"] += 1
            if self._stop_requested:
                self._at_rest.set()

    def reset(self, controller: ControllerLike) -> None:
        """Serve ``controller`` from now on, as a node just started: a new trial of a SIL campaign
        (its joint-state clock restarts). The subscriptions follow its obstacles; counts and
        latency figures are kept."""
        with self._lock:
            if tuple(controller.joints) != self.joints:
                raise ConfigError("a reset controller must command the same joints")
            names = tuple(controller.obstacles)
            if names != self.obstacles:
                for name in names:
                    if name not in self._pose_subs:
                        self._pose_subs[name] = self.transport.subscribe(
                            obstacle_topic(name), messages.POSE_STAMPED, self._pose_callback(name),
                            depth=self.config.depth,
                        )  # fmt: skip
                        self._subs.append(self._pose_subs[name])
                self.obstacles = names
            self.controller = controller
            self.mode = "waiting"
            self.last_state = None
            self.last_state_arrival = None
            self.first_stamp = None
            self.last_command = None
            self.frame_stamp.clear()
            self._pending.clear()
            self._suspect.clear()
            self.counts["resets"] += 1

    def _send(self, command: JointCommand) -> None:
        """Publish ``command``; a transport failure is counted (``publish_errors``), not raised."""
        try:
            self._cmd_pub.publish(messages.encode_command(command, self.joints))
        except Exception as e:
            if not self.counts["publish_errors"]:
                log.warning("publishing joint_command failed: %s (counted from now on)", e)
            self.counts["publish_errors"] += 1

    def _pose_callback(self, name: str) -> Callable[[Received], None]:
        topic = obstacle_topic(name)

        def on_pose(rx: Received) -> None:
            with self._lock:
                if self._closed or name not in self.obstacles:  # an obstacle of an earlier reset
                    return
                if not self._typed(rx, messages.POSE_STAMPED, topic):
                    return
                try:
                    frame = messages.decode_tracker_frame(rx.payload, name, self.config.base_frame or None)
                except MessageError as e:
                    self._drop(topic, e.reason)
                    return
                if frame.stamp <= self.frame_stamp.get(name, -math.inf):
                    self._drop(topic, "out_of_order")
                    return
                if (
                    self.last_state is not None
                    and frame.stamp > self.last_state.stamp + self.config.clock_tolerance
                ):
                    self._drop(topic, "future_stamp")
                    return
                self._frame(frame, rx.arrival)

        return on_pose

    def _frame(self, frame: TrackerFrame, arrival: float) -> None:
        try:
            self.controller.tracker_frame(frame)
        except Exception:
            log.exception("controller.tracker_frame raised; frame dropped")
            self.counts["controller_errors"] += 1
            return
        self.frame_stamp[frame.name] = frame.stamp
        self.counts["frames"] += 1
        self._pending.append((frame.stamp, arrival))

    def _on_target(self, rx: Received) -> None:
        topic = TOPIC_TARGET
        with self._lock:
            if self._closed or not self._typed(rx, messages.POSE_STAMPED, topic):
                return
            try:
                stamp, position = messages.decode_target(rx.payload, self.config.base_frame or None)
            except MessageError as e:
                self._drop(topic, e.reason)
                return
            if stamp < self.target_stamp:  # equal stamps (e.g. unstamped targets) are accepted
                self._drop(topic, "out_of_order")
                return
            try:
                self.controller.set_target(position)
            except Exception:
                log.exception("controller.set_target raised; target dropped")
                self.counts["controller_errors"] += 1
                return
            self.target_stamp = stamp
            self.counts["targets"] += 1

    # ------------------------------------------------------------------------------- timer

    def check_watchdogs(self, now: float | None = None) -> None:
        """The joint-state watchdog (the timer loop calls it; tests may too)."""
        now = self.clock() if now is None else now
        with self._lock:
            if self._closed or self.last_state_arrival is None or self.mode == "state_timeout":
                return
            if now - self.last_state_arrival <= self.config.state_timeout:
                return
            self.mode = "state_timeout"
            self.counts["state_timeouts"] += 1
            log.warning("no joint states for %.3f s: no motion commanded", now - self.last_state_arrival)
            if (
                self.config.hold_on_state_timeout
                and self.last_command is not None
                and self.last_state is not None
            ):
                hold = JointCommand(
                    self.last_state.stamp, self.last_command.position.copy(), np.zeros(len(self.joints))
                )
                self._send(hold)
                self.last_command = hold
                self.counts["hold_commands"] += 1
            if self._stop_requested:  # no states to brake on: the stop ends here
                self._at_rest.set()

    def _watchdog(self) -> tuple[str, str, str]:
        """(level, watchdog state, message)."""
        cfg = self.config
        if self.mode == "waiting":
            return "WARN", "waiting", f"waiting for {self.transport.qualify(TOPIC_STATE)}"
        if self.mode == "state_timeout":
            return "ERROR", "state_timeout", "no joint states: no motion commanded"
        age = self.tracker_age()
        if self.mode in ("stopping", "stopped"):
            return (
                "WARN",
                self.mode,
                "stop requested: braking to rest" if self.mode == "stopping" else "stopped",
            )
        if self.mode == "brake":
            return "WARN", "tracker_silent", f"tracker silent for {age:.3f} s: braking to rest"
        if age > cfg.tracker_timeout:
            return "WARN", "tracker_stale", f"tracker frames {age:.3f} s old"
        return "OK", "ok", "running"

    def status(self) -> dict[str, Any]:
        """The status figures (what ``dodge/status`` carries) since the previous call."""
        with self._lock:
            level, watchdog, message = self._watchdog()
            now = self.clock()
            values: dict[str, Any] = {
                "mode": self.mode,
                "watchdog": watchdog,
                "state_age_s": (now - self.last_state_arrival)
                if self.last_state_arrival is not None
                else math.inf,
                "tracker_age_s": self.tracker_age(),
            }
            for k in (
                "states",
                "commands",
                "frames",
                "targets",
                "missed_deadlines",
                "brake_ticks",
                "state_timeouts",
                "tracker_stops",
                "controller_errors",
                "publish_errors",
            ):
                values[k] = self.counts[k]
            drops, viol = sum(self.drops.values()), sum(self.violations.values())
            values["drops"] = drops
            values.update({f"drops.{r}": c for r, c in sorted(self.drops.items())})
            values["violations"] = viol
            values.update({f"violations.{k}": c for k, c in sorted(self.violations.items())})
            for name, scale in _FIGURES.items():
                ring = self.figures[name]
                s = _stats(ring.last(ring.count - self._status_marks[name]), scale)
                self._status_marks[name] = ring.count
                if s["n"]:
                    values[f"{name}.p50"], values[f"{name}.p99"], values[f"{name}.max"] = (
                        s["p50"],
                        s["p99"],
                        s["max"],
                    )
            if level == "OK" and (drops > self._status_drops or viol > self._status_violations):
                level, message = "WARN", "messages dropped or limits clamped since the last status"
            self._status_drops, self._status_violations = drops, viol
            try:
                values.update({f"controller.{k}": v for k, v in self.controller.status().items()})
            except Exception:
                log.exception("controller.status raised")
            values["_level"], values["_message"] = level, message
            return values

    def publish_status(self) -> dict[str, Any]:
        """Publish one ``dodge/status`` DiagnosticArray; returns the figures sent."""
        values = self.status()
        level, message = values.pop("_level"), values.pop("_message")
        stamp = self.last_state.stamp if self.last_state is not None else 0.0
        payload = messages.encode_status(
            values,
            level=level,
            name="dodge",
            message=message,
            hardware_id=self.transport.qualify("dodge"),
            stamp=stamp,
        )
        self._status_pub.publish(payload)
        return {**values, "level": level, "message": message}

    def request_stop(self) -> None:
        """Brake to rest on the next joint states, then :meth:`run_until_stopped` returns."""
        with self._lock:
            self._stop_requested = True
            if self.last_state is None or self.mode == "state_timeout":
                self._at_rest.set()  # nothing moving that we command

    def run_until_stopped(
        self, stop: threading.Event | None = None, *, duration: float | None = None
    ) -> dict[str, Any]:
        """The timer loop: status at ``status_rate``, the state watchdog, until ``stop`` is set (or
        ``duration`` [s] passed); then brake to rest (at most ``stop_deadline``), publish a last
        status, close the subscriptions and return :meth:`summary`."""
        stop = stop or threading.Event()
        cfg = self.config
        step = min(1.0 / cfg.status_rate, cfg.state_timeout / 2.0)
        t_end = None if duration is None else self.clock() + duration
        next_status = self.clock()
        while not stop.is_set():
            now = self.clock()
            if t_end is not None and now >= t_end:
                break
            self.check_watchdogs(now)
            if now >= next_status:
                try:
                    self.publish_status()
                except Exception as e:  # the loop (and its watchdog) must outlive a status failure
                    self.counts["publish_errors"] += 1
                    log.warning("publishing dodge/status failed: %s", e)
                next_status += 1.0 / cfg.status_rate
                if next_status < now:
                    next_status = now + 1.0 / cfg.status_rate
            stop.wait(max(0.0, min(step, next_status - self.clock())))
        self.request_stop()
        t_stop = self.clock() + cfg.stop_deadline
        while not self._at_rest.wait(step):
            self.check_watchdogs()
            if self.clock() > t_stop:
                log.warning("stop: not at rest after %.1f s; leaving", cfg.stop_deadline)
                break
        with self._lock:  # no more answers from here on
            self._closed = True
            self.mode = "stopped"
        self.publish_status()
        self.close()
        return self.summary()

    def close(self) -> None:
        """Stop answering messages and undeclare the subscriptions (the transport stays open)."""
        with self._lock:
            self._closed = True
        for s in self._subs:
            try:
                s.close()
            except Exception:
                log.exception("closing a subscription failed")
        self._subs.clear()

    def summary(self) -> dict[str, Any]:
        """Whole-run figures: counts, drops and violations per kind, and per latency figure
        ``n``, ``mean``, ``p50``, ``p90``, ``p99``, ``max`` (units in the figure's name)."""
        with self._lock:
            return {
                "mode": self.mode,
                "counts": dict(self.counts),
                "drops": dict(self.drops),
                "drops_by_topic": {t: dict(c) for t, c in self.drops_by_topic.items()},
                "violations": dict(self.violations),
                "latency": {
                    name: _stats(self.figures[name].all(), scale) for name, scale in _FIGURES.items()
                },
            }


def install_signal_handlers(stop: threading.Event) -> Mapping[int, Any]:
    """Make SIGINT and SIGTERM set ``stop`` (call from the main thread, e.g. in the CLI before
    :meth:`Node.run_until_stopped`); returns the previous handlers, for ``signal.signal`` to restore."""
    previous: dict[int, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, lambda signum, frame: stop.set())
    return previous
