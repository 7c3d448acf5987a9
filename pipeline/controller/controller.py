"""The dodge controller: what the robot's own computer runs, behind the interface of
:mod:`pipeline.controller.api`.

A :class:`Controller` owns, per tracked obstacle, the Kalman filter of the tracker's frames and
its lag compensation (the estimate extrapolated from the frame's capture time to the control
time), the arm's kinematics (its own ``MjData`` on the kinematic model, filled from each joint
state: no plant state is read), the compiled 1 kHz tick (SEDS ``f`` → modulation / CBF → IK →
whole-arm QP, :mod:`pipeline.controller.tick`) and the integration of the joint reference
``q_ref += q̇ T``. The two hosts call the same methods: the in-process simulation
(:mod:`pipeline.sim.trial`) at every control instant of the MuJoCo plant, and the ROS 2 node for
every joint state it receives.

One tick of :meth:`Controller.command` for a :class:`~pipeline.controller.api.JointState` at ``t``:

1. forward kinematics at ``q`` (``mj_kinematics`` + ``mj_comPos``: body poses, joint axes,
   the flange site and its Jacobian);
2. each obstacle's state at ``t``: the filter's estimate at the capture time of its newest frame,
   extrapolated to ``t`` at constant twist (``[sensing] predict``), or the frame itself when it
   carries its twist (``[sensing] oracle``: a simulator's ground truth), or "at rest far away"
   before the first frame (an object outside the tracked volume);
3. the tick, then ``q_ref += q̇ T`` clipped to the joint range; the command is ``(q_ref, q̇)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Any

import mujoco
import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.controller.layout import B_AT, B_LEN, O_AT, P_AT
from pipeline.controller.tick import TickBuffers, advance_reference, arm_tick, boxes_tick
from pipeline.controller.tracking import BoxTracker, TrackerConfig, predict_motion, predict_state
from pipeline.controller.wholearm import WI_SLACK
from pipeline.errors import DataError

__all__ = ["Controller", "ObstacleFilter", "RestDetector", "chain_index", "tracker_config"]

#: the status says ``dodging`` while the nearest obstacle's Γ at the flange is below this (the
#: modulation's weight 1/Γ^(1/ρ) is then above ~0.45 for the paper's ρ = 2)
DODGING_GAMMA = 5.0
#: index of the packed parameters ``P`` in the tick's buffers
_P_INDEX = TickBuffers._fields.index("P")
#: where an obstacle without any frame is taken to be: at rest, far from any arm [m]
FAR_AWAY = (10.0, 10.0, 0.0)


def compiled_entry(kernel: Any, *args: Any) -> Any:
    """The machine code numba compiled of dispatcher ``kernel`` for the types of ``args``, called
    directly: the same code without numba's per-call type dispatch (which resolves a tuple of
    arrays in Python, about 1 µs a call); ``kernel`` itself when it has no such overload (yet)."""
    try:
        sig = tuple(kernel.typeof_pyval(a) for a in args)
        return kernel.overloads[sig].entry_point
    except (AttributeError, KeyError, TypeError):
        return kernel


def chain_index(adr: np.ndarray) -> slice | np.ndarray:
    """A slice for contiguous addresses (faster indexing), else the addresses."""
    return slice(int(adr[0]), int(adr[0]) + len(adr)) if np.all(np.diff(adr) == 1) else adr


def tracker_config(sensing: Any) -> TrackerConfig:
    """The filter's :class:`~pipeline.controller.tracking.TrackerConfig` of a ``[sensing]`` config
    (:class:`~pipeline.sim.config.SensingConfig`): its rate, latency and noise figures (the noise
    floored at 1e-9 so that the filter's covariances stay positive definite)."""
    return TrackerConfig(
        rate_hz=sensing.rate,
        latency_s=sensing.latency,
        latency_jitter_s=sensing.latency_jitter,
        position_noise_std=max(sensing.position_noise, 1e-9),
        orientation_noise_std=max(math.radians(sensing.orientation_noise_deg), 1e-9),
        dropout_probability=sensing.dropout,
        accel_psd=sensing.accel_psd,
        angular_accel_psd=sensing.angular_accel_psd,
    )


class ObstacleFilter:
    """The Kalman filter of one tracked obstacle: :meth:`update` with each frame (capture order);
    :attr:`state` (B_LEN,) ``[p, q (w x y z), v, ω]`` world frame, at :attr:`time` (the capture time
    of the newest fused frame; −1 before the first). A frame older than the newest is refused
    (:class:`~pipeline.errors.DataError`, the filter unchanged)."""

    #: the filter's state order (p, v, q, ω) -> the controller's (p, q, v, ω)
    _ORDER = np.array([0, 1, 2, 6, 7, 8, 9, 3, 4, 5, 10, 11, 12])

    def __init__(self, config: TrackerConfig) -> None:
        self.config = config
        self._kf = BoxTracker(config)
        self.state = np.zeros(B_LEN)
        self.state[B_AT.q] = 1.0
        self.time = -1.0

    def update(self, stamp: float, position: np.ndarray, orientation: np.ndarray) -> None:
        self._kf.update(stamp, position, orientation)
        self.state[: len(self._ORDER)] = self._kf.state()[self._ORDER]
        self.time = float(self._kf.time)


class RestDetector:
    """Whether a tracked object is at rest, from its raw frames (``[sensing] rest_*``): every frame
    of the last ``window`` [s] within ``tolerance`` [m] of their mean position and within ``angle``
    [rad] of the newest orientation, the frames spanning at least ``min_span`` [s]. A moving
    object (any of the scenarios' launched boxes: ≥ 0.6 m/s) leaves the tolerance within a few
    frames."""

    def __init__(self, window: float, tolerance: float, angle: float, min_span: float) -> None:
        self.window = float(window)
        self.min_span = min(float(min_span), self.window)
        self.tolerance = float(tolerance)
        self.cos_half = math.cos(0.5 * float(angle))
        self._t: deque[float] = deque()
        self._p: deque[np.ndarray] = deque()
        self._q: deque[np.ndarray] = deque()
        self.at_rest = False

    def add(self, stamp: float, position: np.ndarray, orientation: np.ndarray) -> bool:
        if self.window <= 0.0:
            return False
        t, p, q = self._t, self._p, self._q
        t.append(float(stamp))
        p.append(np.array(position, dtype=float))
        q.append(np.array(orientation, dtype=float))
        while t and t[0] < stamp - self.window:
            t.popleft()
            p.popleft()
            q.popleft()
        self.at_rest = False
        if t[-1] - t[0] < self.min_span:
            return False
        if max(map(abs, (p[-1] - p[0]).tolist())) > 2.0 * self.tolerance:  # moving: the cheap test first
            return False
        P = np.array(p)
        if float(np.max(np.linalg.norm(P - P.mean(axis=0), axis=1))) > self.tolerance:
            return False
        if float(np.min(np.abs(np.array(q) @ q[-1]))) < self.cos_half:
            return False
        self.at_rest = True
        return True


class _Tracked:
    """One tracked obstacle of a :class:`Controller`: its filter, the state the tick reads, the
    newest frame's capture stamp and its rest detector."""

    def __init__(self, config: TrackerConfig, rest: RestDetector) -> None:
        self.filter = ObstacleFilter(config)
        self.state = np.zeros(B_LEN)  # the oracle's state, or "far away", or at rest
        self.state[B_AT.q] = 1.0
        self.state[B_AT.p : B_AT.p + 3] = FAR_AWAY
        self.predicted = np.zeros(B_LEN)
        self.truth = False  # frames carry their twist (the oracle)
        self.stamp = -math.inf  # capture time of the newest frame
        self.rest = rest


class Controller:
    """The dodge controller of one arm (module docstring), in one avoidance ``mode``.

    ``prep``: the prepared inputs (:class:`pipeline.sim.context.Prepared`: kinematic model, packed
    SEDS model, packed parameters per mode, obstacle rows, whole-arm arrays); ``sensing``: the
    ``[sensing]`` config (filter noise, ``predict``); ``period`` [s]: the control period the
    reference is integrated over; ``obstacles``: the tracked obstacles' names, in the order of
    ``prep``'s obstacle rows (the boxes).
    """

    def __init__(
        self,
        prep: Any,
        mode: AvoidanceMode,
        sensing: Any,
        period: float,
        obstacles: tuple[str, ...] = ("box",),
    ) -> None:
        sc = prep.scene
        self.mode = AvoidanceMode(mode)
        self.period = float(period)
        self._m = sc.model
        self._d = mujoco.MjData(sc.model)
        self._site = sc.site
        self._qs, self._ds = chain_index(sc.qadr), chain_index(sc.dadr)
        self._joints = tuple(sc.joint_names)
        self._names = tuple(obstacles)
        self._index = {n: k for k, n in enumerate(self._names)}
        if len(self._index) != len(self._names):
            raise DataError(f"obstacle names must be unique, got {list(self._names)}")
        self._predict = bool(sensing.predict)
        self._hold_after = float(sensing.hold_after)
        self._lost_speed = float(sensing.lost_speed)
        self._lost_growth_max = float(sensing.lost_growth_max)
        tc = tracker_config(sensing)
        ball = getattr(prep, "ball_radius", None)
        # a thrown ball (the first object): the filter's motion model knows gravity in flight
        self._ground = [math.nan if ball is None or k > 0 else float(ball) for k in range(len(self._names))]
        self._tracked = [
            _Tracked(
                tc if math.isnan(self._ground[k]) else dataclasses.replace(tc, ground_height=self._ground[k]),
                RestDetector(
                    sensing.rest_window,
                    sensing.rest_tolerance,
                    math.radians(sensing.rest_angle_deg),
                    sensing.rest_min_span,
                ),
            )
            for k in range(len(self._names))
        ]
        self.estimates = np.zeros((len(self._names), B_LEN))
        self._pts = [int(b) for b in prep.points]
        n_pts = len(self._pts) if self.mode != AvoidanceMode.NONE else 0
        buffers = prep.tick_buffers(self.mode, self.estimates, n_pts)
        self._Xc, self._Jc, self.output = buffers.Xc, buffers.Jc, buffers.out
        # the tick's packed obstacles: the boxes (as seen this tick), then the table
        self.obstacle_rows = buffers.rows
        self._attractor = np.asarray(prep.target, dtype=float).copy()  # the model's x*
        self.target = self._attractor.copy()
        self._own_params: np.ndarray | None = None
        self._buffers = tuple(buffers)  # a plain tuple: numba's fast dispatch (see TickBuffers)
        self._J = np.zeros((3, self._m.nv))
        self._Jtmp = np.zeros((3, self._m.nv))
        self._whole_arm = bool(prep.whole_arm)
        if self._whole_arm:
            arm = prep.arm_arrays(self._d)
            self.arm_info, self.link_gamma = arm.info, arm.link_gamma  # the whole-arm QP's of the last tick
            self._arm = tuple(arm)
        self._q_lo = np.ascontiguousarray(sc.q_range[:, 0])
        self._q_hi = np.ascontiguousarray(sc.q_range[:, 1])
        # what the tick reads of its own MjData and Jacobian, as live views when the joints'
        # addresses are contiguous (else indexed at each tick)
        self._qpos = self._d.qpos
        self._flange = self._d.site_xpos[self._site]
        self._Jq = self._J[:, self._ds] if isinstance(self._ds, slice) else None
        self._qk = self._qpos[self._qs] if isinstance(self._qs, slice) else None
        self._qdot = self.output[O_AT.qdot : O_AT.qdot + 7]
        self._steps = tuple(zip(self._tracked, self._ground, strict=True))
        self._kernel: Any = None  # the tick's compiled code (compiled_entry), found at the first tick
        self.q_ref: np.ndarray | None = None
        self.ticks = 0
        self.saturated_ticks = 0
        self.relaxed_ticks = 0
        self.saturated = False  # the last tick scaled q̇ down to the speed limits
        self.rejected_frames = 0

    # ---------------------------------------------------------------- the interface (api.py)
    @property
    def joints(self) -> tuple[str, ...]:
        return self._joints

    @property
    def obstacles(self) -> tuple[str, ...]:
        return self._names

    def tracker_frame(self, frame: TrackerFrame) -> None:
        """Fuse one frame (module docstring, step 2); an unknown name, a frame older than the
        obstacle's newest, or a non-finite one is refused with :class:`~pipeline.errors.DataError`
        (counted in :attr:`rejected_frames`; the controller's state unchanged)."""
        k = self._index.get(frame.name)
        if k is None:
            self.rejected_frames += 1
            raise DataError(f"tracker frame of unknown obstacle {frame.name!r}; tracked: {list(self._names)}")
        tr = self._tracked[k]
        if not frame.stamp >= tr.stamp:  # NaN stamps fall here too
            self.rejected_frames += 1
            raise DataError(f"tracker frame of {frame.name!r} at {frame.stamp} is older than {tr.stamp}")
        if frame.linear_velocity is not None and frame.angular_velocity is not None:
            s = tr.state
            s[B_AT.p : B_AT.p + 3] = frame.position
            s[B_AT.q : B_AT.q + 4] = frame.orientation
            s[B_AT.v : B_AT.v + 3] = frame.linear_velocity
            s[B_AT.w : B_AT.w + 3] = frame.angular_velocity
            tr.truth = True
        else:
            try:
                tr.filter.update(frame.stamp, frame.position, frame.orientation)
            except DataError:
                self.rejected_frames += 1
                raise
            tr.rest.add(frame.stamp, frame.position, frame.orientation)
        tr.stamp = frame.stamp

    def set_target(self, position: np.ndarray) -> None:
        """Move the attractor to ``position`` (3,) [m]: the learned motion is translated with it
        (``f(x − (position − x*))``; stable, its Lyapunov function translated too). Refuses a
        non-finite target (:class:`~pipeline.errors.DataError`)."""
        p = np.asarray(position, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise DataError(f"a target must be 3 finite numbers [m], got {np.asarray(position).tolist()}")
        if self._own_params is None:  # the prepared parameters are shared: take a copy first
            b = list(self._buffers)
            self._own_params = b[_P_INDEX] = b[_P_INDEX].copy()
            self._buffers = tuple(b)
        self._own_params[P_AT.target_shift : P_AT.target_shift + 3] = p - self._attractor
        self.target = p.copy()

    def command(self, state: JointState) -> JointCommand:
        """One control tick (module docstring) answering ``state``."""
        qdot = self.tick(state.stamp, state.position)
        assert self.q_ref is not None
        return JointCommand(state.stamp, self.q_ref.copy(), qdot.copy())

    def resync(self, command: JointCommand) -> None:
        """Integrate the reference on from ``command`` (a host overrode this controller's)."""
        self.q_ref = np.array(command.position, dtype=float)

    def status(self) -> dict[str, float | int | str]:
        newest = max((tr.stamp for tr in self._tracked), default=-math.inf)
        return {
            "mode": self.mode.label,
            "ticks": self.ticks,
            "saturated_ticks": self.saturated_ticks,
            "relaxed_ticks": self.relaxed_ticks,
            "rejected_frames": self.rejected_frames,
            "newest_frame": newest if math.isfinite(newest) else -1.0,
            "gamma_min": float(self.output[O_AT.gamma_box]),
            "dodging": int(float(self.output[O_AT.gamma_box]) < DODGING_GAMMA),
            "at_rest": sum(tr.rest.at_rest for tr in self._tracked),
            "envelope_growth": float(np.max(self.estimates[:, B_AT.grow])) if len(self._tracked) else 0.0,
        }

    # ---------------------------------------------------------------- the tick
    def has_estimate(self, k: int) -> bool:
        """Whether obstacle ``k`` has been seen (a frame fused)."""
        return math.isfinite(self._tracked[k].stamp)

    def _growth(self, age: float, speed: float) -> float:
        """How far [m] a lost object may have moved: ``max(speed, lost_speed)`` [m/s] times the time
        since its hold (``age`` − ``hold_after``, ``age`` [s] since its newest frame), at most
        ``lost_growth_max``; 0 while ``age <= hold_after``."""
        if age <= self._hold_after:
            return 0.0
        return min(max(speed, self._lost_speed) * (age - self._hold_after), self._lost_growth_max)

    def _estimate(self, t: float, tr: _Tracked, ground: float = math.nan) -> np.ndarray:
        if tr.truth or not math.isfinite(tr.stamp):
            return tr.state
        f = tr.filter
        age = t - f.time
        if tr.rest.at_rest:  # the filter's pose, no twist
            s = tr.state
            s[B_AT.p : B_AT.p + 3] = f.state[B_AT.p : B_AT.p + 3]
            s[B_AT.q : B_AT.q + 4] = f.state[B_AT.q : B_AT.q + 4]
            s[B_AT.v : B_AT.v + 3] = 0.0
            s[B_AT.w : B_AT.w + 3] = 0.0
            s[B_AT.grow] = self._growth(age, 0.0)
            return s
        if self._predict:
            held = age > self._hold_after
            dt = self._hold_after if held else age
            pr = tr.predicted
            if math.isnan(ground):
                predict_state(f.state, dt, pr)
            else:  # a ball: gravity while it flies, the table's friction while it slides
                cfg = tr.filter.config
                predict_motion(f.state, dt, ground, cfg.flight_margin, cfg.slide_decel, pr)
            if held:  # lost: held where it was predicted to be then, at rest, grown by what it may travel
                v = pr[B_AT.v : B_AT.v + 3]
                pr[B_AT.grow] = self._growth(age, math.sqrt(float(v @ v)))
                pr[B_AT.v : B_AT.v + 3] = 0.0
                pr[B_AT.w : B_AT.w + 3] = 0.0
            else:
                pr[B_AT.grow] = 0.0
            return pr
        return f.state

    def tick(self, t: float, q: np.ndarray) -> np.ndarray:
        """The tick at time ``t`` [s] and joint positions ``q`` (7,): returns ``q̇`` (a view of
        :attr:`output`) and advances :attr:`q_ref` (initialised to ``q`` on the first tick)."""
        m, d = self._m, self._d
        self._qpos[self._qs] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        est = self.estimates
        for k, (tr, ground) in enumerate(self._steps):
            est[k] = self._estimate(t, tr, ground)
        mujoco.mj_jacSite(m, d, self._J, None, self._site)
        for c in range(self._Xc.shape[0]):
            b = self._pts[c]
            self._Xc[c] = d.xpos[b]
            mujoco.mj_jacBody(m, d, self._Jtmp, None, b)
            self._Jc[c] = self._Jtmp[:, self._ds]
        out = self.output
        J = self._J[:, self._ds] if self._Jq is None else self._Jq
        qk = self._qpos[self._qs] if self._qk is None else self._qk
        kernel = self._kernel
        if self._whole_arm:
            if kernel is None:  # the first tick through numba's dispatch (compiles or loads the kernel)
                arm_tick(self._flange, J, qk, self._buffers, self._arm)
                self._kernel = compiled_entry(arm_tick, self._flange, J, qk, self._buffers, self._arm)
            else:
                kernel(self._flange, J, qk, self._buffers, self._arm)
            if self.arm_info[WI_SLACK] > 1e-9:
                self.relaxed_ticks += 1
        elif kernel is None:
            boxes_tick(self._flange, J, qk, self._buffers)
            self._kernel = compiled_entry(boxes_tick, self._flange, J, qk, self._buffers)
        else:
            kernel(self._flange, J, qk, self._buffers)
        qdot = self._qdot
        self.saturated = bool(out[O_AT.ratio] > 1.0)
        if self.saturated:
            self.saturated_ticks += 1
        if self.q_ref is None:
            self.q_ref = np.array(q, dtype=float)
        advance_reference(self.q_ref, qdot, self.period, self._q_lo, self._q_hi)
        self.ticks += 1
        return qdot

    @property
    def data(self) -> mujoco.MjData:
        """The controller's own kinematic state (``MjData`` of its model at the last joint state)."""
        return self._d

    @property
    def model(self) -> mujoco.MjModel:
        """The kinematic model (the arm and the table; used for kinematics only)."""
        return self._m

    @property
    def site_name(self) -> str:
        return str(mujoco.mj_id2name(self._m, mujoco.mjtObj.mjOBJ_SITE, self._site))

    @property
    def flange(self) -> np.ndarray:
        """The flange (end-effector site) position (3,) [m] at the last tick's joint state."""
        return self._d.site_xpos[self._site]
