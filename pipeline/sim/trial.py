"""One closed-loop dodge trial: physics at 1 kHz, tracker at 240 Hz, controller on the estimate.

:func:`simulate_trial` is a pure function of ``(spec, context)``: the scene, the initial posture
and the packed controller parameters are built from the context (cached per process), the
scenario comes from the spec, and every random draw (sensor noise) comes from a generator seeded
by the spec's seed. The loop per physics step ``t_i``:

1. ``mj_step1`` (kinematics, collisions at the current state); contacts of moving robot links
   with the box or the table are flagged;
2. the tracker samples the true box pose when its 240 Hz instant has come and delivers samples
   ``latency`` later to the estimator;
3. at each control instant the controller reads the end-effector position and Jacobian and the
   box estimate (extrapolated to ``t_i`` when ``predict``; the truth when ``oracle``), runs
   :func:`pipeline.controller.control_tick`, integrates the joint reference ``q_ref += q̇ dt`` and
   sets the servos (position ``q_ref``, velocity ``q̇``);
4. ``mj_step2`` integrates.

The trial ends once it has lasted its sampled duration and the box has passed the arm or stopped,
or at ``max_duration``. The arrays and the summary it returns are the ``trial/1`` files of a run
folder (docs/architecture.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.controller.controller import Controller, chain_index
from pipeline.controller.layout import B_AT, O_AT
from pipeline.sim.config import DodgeConfig
from pipeline.sim.context import Prepared, TrialContext, prepare
from pipeline.sim.envelope import BoxEnvelope, box_envelope
from pipeline.sim.reach import reach_nominal, start_posture
from pipeline.sim.scene import launch_box, obstacle_contact
from pipeline.sim.sensing import tracker_sensor
from pipeline.sim.spec import BoxLaunch, TrialSpec
from pipeline.sim.threat import assess_threat, free_flight

__all__ = [
    "BoxEnvelope",
    "Plant",
    "Prepared",
    "TrialContext",
    "TrialResult",
    "box_envelope",
    "build_controller",
    "control_period",
    "prepare",
    "run_in_process",
    "simulate_trial",
    "trial_controller",
    "trial_result",
]


@dataclass
class TrialResult:
    """A finished trial: the ``trial/1`` summary and the run-folder arrays."""

    index: int
    summary: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(repr=False)


class _Record:
    """The recorded samples of a trial (one per ``record_every`` physics steps)."""

    def __init__(self, n: int, n_links: int) -> None:
        self.k = 0
        self.link_clearance = np.zeros((n, n_links))
        self.t = np.zeros(n)
        self.q = np.zeros((n, 7))
        self.qdot = np.zeros((n, 7))
        self.ee = np.zeros((n, 3))
        self.box_position = np.zeros((n, 3))
        self.box_orientation = np.zeros((n, 4))
        self.box_position_est = np.zeros((n, 3))
        self.box_orientation_est = np.zeros((n, 4))
        self.box_linvel = np.zeros((n, 3))
        self.box_angvel = np.zeros((n, 3))
        self.xdot_cmd = np.zeros((n, 3))
        self.clearance = np.zeros(n)
        self.contact = np.zeros(n, dtype=bool)
        self.saturated = np.zeros(n, dtype=bool)
        self.gamma_box = np.zeros(n)

    def arrays(self, target: np.ndarray) -> dict[str, np.ndarray]:
        k = self.k
        g = self.gamma_box[:k]
        out = {
            name: getattr(self, name)[:k]
            for name in (
                "t",
                "q",
                "qdot",
                "ee",
                "box_position",
                "box_orientation",
                "box_position_est",
                "box_orientation_est",
                "box_linvel",
                "box_angvel",
                "xdot_cmd",
                "clearance",
                "contact",
                "saturated",
                "link_clearance",
            )
        }
        out["gamma_box"] = np.where(np.isfinite(g), g, -1.0)
        out["target"] = target.copy()
        return out


class _Box:
    """One box of a trial on the plant side: its ids in the scene, its launch (:class:`BoxLaunch`)
    and the simulated tracker that watches it."""

    def __init__(
        self,
        spec: TrialSpec,
        launch: BoxLaunch,
        k: int,
        sc: Any,
        target: np.ndarray,
        cfg: DodgeConfig,
        dt: float,
    ) -> None:
        self.name = box_name(k)
        self.body, self.geom, self.qadr, self.dadr = (
            sc.boxes[k] if k > 0 else (sc.box_body, sc.box_geom, sc.box_qadr, sc.box_dadr)
        )
        heading = math.radians(launch.heading_deg)
        self.u = np.array([math.cos(heading), math.sin(heading)])
        base = np.asarray(target[:2] if launch.aim is None else launch.aim, dtype=float)
        self.aim = base + np.array([launch.aim_dx, launch.aim_dy])
        self.start = self.aim - launch.launch_distance * self.u
        self.yaw = math.radians(launch.yaw_deg)
        self.velocity = launch.box_speed * self.u
        self.spin = math.radians(launch.box_spin_deg)
        self.launch_step = round(launch.launch_time / dt)
        # a thrown ball (pipeline.sim.thrown): launched in the air, parked on the table before
        self.ball = launch.launch_position is not None
        if self.ball:
            assert launch.launch_velocity is not None
            self.p0 = np.asarray(launch.launch_position, float)
            self.v0 = np.asarray(launch.launch_velocity, float)
            self.start = self.p0[:2].copy()
        seq = [spec.seed, spec.index, 7] if k == 0 else [spec.seed, spec.index, 7, k]
        self.sensor = tracker_sensor(cfg.sensing, np.random.default_rng(np.random.SeedSequence(seq)))

    def bind(self, d: Any) -> None:
        """Views of this box's state in the plant's ``MjData`` ``d`` (live: read at every step
        without a new array each time): position, orientation, linear and angular velocity (qvel),
        the body's rotation matrix."""
        a, v = self.qadr, self.dadr
        self.position = d.qpos[a : a + 3]
        self.orientation = d.qpos[a + 3 : a + 7]
        self.xy = d.qpos[a : a + 2]
        self.linvel = d.qvel[v : v + 3]
        self.angvel = d.qvel[v + 3 : v + 6]
        self.xmat = d.xmat[self.body].reshape(3, 3)


def box_name(k: int) -> str:
    """The tracked name of box ``k`` (``box``, ``box_1``, …): its ``obstacles/<name>/pose`` topic."""
    return "box" if k == 0 else f"box_{k}"


class Plant:
    """The simulated world of one trial: the MuJoCo scene (arm, table, boxes), the box launches and
    the simulated 240 Hz tracker, what a lab has around its robot. It speaks to a controller only
    through :mod:`pipeline.controller.api` records: :meth:`joint_state` and :meth:`frames` out,
    :meth:`apply` in. One physics step is :meth:`begin_step` (launch, ``mj_step1``, contacts,
    tracker), the controller's turn when :meth:`control_due`, :meth:`record`, then :meth:`end_step`.
    """

    def __init__(self, spec: TrialSpec, cfg: DodgeConfig, prep: Prepared) -> None:
        self.spec = spec
        self.cfg = cfg
        self.prep = prep
        sc = self.sc = prep.scene
        m = self.m = sc.model
        self.d = mujoco.MjData(m)
        self.dt = m.opt.timestep
        self.ctrl_every = round(1.0 / (cfg.control.rate * self.dt))  # control_period() in steps
        self.qs, self.ds = chain_index(sc.qadr), chain_index(sc.dadr)
        self.ap = slice(int(sc.act_pos[0]), int(sc.act_pos[0]) + 7)
        self.av = slice(int(sc.act_vel[0]), int(sc.act_vel[0]) + 7)
        self.oracle = cfg.sensing.oracle
        self.predict = cfg.sensing.predict
        self.reach = spec.task == "reach"
        self.tol = cfg.reach.tolerance
        self.t_reach = math.inf
        self.dist = math.inf
        self.boxes = [_Box(spec, b, k, sc, prep.target, cfg, self.dt) for k, b in enumerate(spec.boxes())]
        for bx in self.boxes:
            bx.bind(self.d)
        # the boxes that start later than step 0, by their launch step
        self._delayed: dict[int, list[_Box]] = {}
        for bx in self.boxes:
            if bx.launch_step > 0:
                self._delayed.setdefault(bx.launch_step, []).append(bx)
        # every box's pose (7 qpos entries) in one index: the truth of a step in one copy
        self._pose_index = np.array(
            [np.arange(bx.qadr, bx.qadr + 7) for bx in self.boxes], dtype=np.int64
        ).reshape(len(self.boxes), 7)
        d = self.d
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._ee = d.site_xpos[sc.site]
        self.q0 = self._launch()
        dur = cfg.scenario.max_duration if spec.max_duration is None else spec.max_duration
        self.max_steps = round(dur / self.dt)
        self.min_steps = round(spec.duration / self.dt)
        # per-link clearance: the links (bodies of the moving collision geoms) in chain order
        self.link_names = tuple(dict.fromkeys(prep.geom_link))
        self.geom_li = np.array([self.link_names.index(n) for n in prep.geom_link], dtype=np.int64)
        self.link_min = np.full(len(self.link_names), np.inf)
        self.rec = _Record(self.max_steps // cfg.physics.record_every + 2, len(self.link_names))
        self.hit = np.zeros(m.ngeom, dtype=bool)
        self.contact_flag = self.any_contact = self.sat_flag = False
        #: per object, the first step it touched a moving link (-1: never): where its free path ends
        self.touched = np.full(len(self.boxes), -1, dtype=np.int64)
        self.max_dev = 0.0
        self.min_clear = np.inf
        self.fromto = np.zeros(6)
        # the clearance pairs of :meth:`record`: (moving geom, its link) as Python ints, per box
        self._pairs = [(int(g), int(li)) for g, li in zip(sc.moving_geoms, self.geom_li, strict=True)]
        self._target = tuple(float(v) for v in prep.target)
        self.pass_dist = 0.5 * math.hypot(float(sc.box_size[0]), float(sc.box_size[1])) + 0.15
        if spec.object == "ball":
            self.pass_dist = cfg.ball.radius + 0.15
        # every object's true pose at every step (the counterfactual threat, pipeline.sim.threat)
        self.truth = np.zeros((self.max_steps + 1, len(self.boxes), 7))
        self.boxes_position = np.zeros((self.rec.t.shape[0], len(self.boxes), 3))
        self.step = 0
        self.t = 0.0
        self.end = "max_duration"

    @property
    def obstacle_names(self) -> tuple[str, ...]:
        """The tracked boxes' names, in scene order."""
        return tuple(bx.name for bx in self.boxes)

    def _launch(self) -> np.ndarray:
        """Arm at rest at its home posture (hold) or at ``spec.start`` (reach,
        :mod:`pipeline.sim.reach`), every box at its launch pose (moving from its ``launch_time``
        on); returns the initial joint positions (the servos hold them)."""
        spec, sc, d, prep = self.spec, self.sc, self.d, self.prep
        q0 = prep.q_home if not self.reach else start_posture(sc, np.asarray(spec.start), prep.q_home)
        d.qpos[sc.qadr] = q0
        d.ctrl[self.ap] = q0
        d.ctrl[self.av] = 0.0
        for k, bx in enumerate(self.boxes):
            moving = bx.launch_step <= 0
            if bx.ball:
                self._throw(bx, moving)
                continue
            launch_box(
                sc, d, bx.start, bx.yaw, bx.velocity if moving else np.zeros(2), bx.spin if moving else 0.0, k
            )
        mujoco.mj_forward(self.m, d)
        return q0

    #: [m] where a ball waits on the table before its launch (far from every arm, outside the tracked volume)
    BALL_PARK = (1.45, 1.05)

    def _throw(self, bx: _Box, now: bool) -> None:
        """Put the ball at its launch point with its launch velocity (``now``), else parked at rest
        on the table's far corner."""
        d = self.d
        a, v = bx.qadr, bx.dadr
        if now:
            d.qpos[a : a + 3] = bx.p0
            d.qvel[v : v + 3] = bx.v0
            d.qvel[v + 3 : v + 6] = (0.0, 0.0, bx.spin)
        else:
            r = 0.5 * float(self.sc.box_size[2])
            d.qpos[a : a + 3] = (self.BALL_PARK[0], math.copysign(self.BALL_PARK[1], -bx.u[1]), r)
            d.qvel[v : v + 6] = 0.0
        d.qpos[a + 3 : a + 7] = (1.0, 0.0, 0.0, 0.0)

    # ---------------------------------------------------------------- one physics step
    def begin_step(self, step: int) -> list[TrackerFrame]:
        """Physics step ``step`` up to the controller's turn: a delayed box starts, ``mj_step1``
        (kinematics, collisions), contacts of moving links flagged; returns the tracker frames
        delivered by now (none before a box's launch: it enters the tracked volume then; with
        ``[sensing] oracle`` the true state with its twist at each control instant)."""
        d = self.d
        self.step = step
        t = self.t = step * self.dt
        if step in self._delayed:  # a delayed box starts now
            for bx in self._delayed[step]:
                if bx.ball:
                    self._throw(bx, True)
                    continue
                bx.linvel[:] = (bx.velocity[0], bx.velocity[1], 0.0)
                bx.angvel[2] = bx.spin
        mujoco.mj_step1(self.m, d)
        self.truth[step] = self._qpos[self._pose_index]
        if d.ncon:
            sc = self.sc
            if obstacle_contact(d.contact.geom, sc.moving_mask, sc.obstacle_mask, self.hit):
                self.contact_flag = True
                self.any_contact = True
                self._mark_touched(d.contact.geom)
        frames: list[TrackerFrame] = []
        for bx in self.boxes:
            if step < bx.launch_step:
                continue
            if self.oracle:
                if self.control_due():
                    frames.append(
                        TrackerFrame(
                            bx.name,
                            t,
                            bx.position.copy(),
                            bx.orientation.copy(),
                            bx.linvel.copy(),
                            bx.xmat @ bx.angvel,
                        )
                    )
                continue
            for fr in bx.sensor.observe(t, bx.position, bx.orientation):
                frames.append(TrackerFrame(bx.name, fr.t_capture, fr.position, fr.orientation))
        return frames

    def _mark_touched(self, pairs: np.ndarray) -> None:
        """Note the step at which each object first touches a moving link (contact ``pairs``)."""
        mask = self.sc.moving_mask
        for b, bx in enumerate(self.boxes):
            if self.touched[b] >= 0:
                continue
            g = bx.geom
            if any((g1 == g and mask[g2]) or (g2 == g and mask[g1]) for g1, g2 in pairs.tolist()):
                self.touched[b] = self.step

    def control_due(self) -> bool:
        """Whether this step is a control instant (``[control] rate``)."""
        return self.step % self.ctrl_every == 0

    def joint_state(self) -> JointState:
        """The arm's measured state now (the joint encoders)."""
        return JointState(self.t, self._qpos[self.qs].copy(), self._qvel[self.ds].copy())

    def apply(self, command: JointCommand) -> None:
        """Set the joint servos to the command (position reference, velocity feed-forward)."""
        ctrl = self._ctrl
        ctrl[self.ap] = command.position
        ctrl[self.av] = command.velocity

    def end_step(self) -> None:
        """``mj_step2``: integrate."""
        mujoco.mj_step2(self.m, self.d)

    def record_due(self) -> bool:
        return self.step % self.cfg.physics.record_every == 0

    def record(self, ctrl: Any) -> None:
        """One recorded sample; ``ctrl`` the controller's telemetry of its last tick (the command's
        ẋ, Γ of the nearest box, the box estimate, whether it saturated): a
        :class:`~pipeline.controller.controller.Controller` in process."""
        d, m, rec = self.d, self.m, self.rec
        t = self.t
        k = rec.k
        box = self.boxes[0]
        bpos, bquat = box.position, box.orientation
        ee = self._ee
        rec.t[k] = t
        rec.q[k] = self._qpos[self.qs]
        rec.qdot[k] = self._qvel[self.ds]
        rec.ee[k] = ee
        rec.box_position[k] = bpos
        rec.box_orientation[k] = bquat
        if not self.oracle and ctrl.has_estimate(0):
            est = ctrl.estimates[0]
            rec.box_position_est[k] = est[B_AT.p : B_AT.p + 3]
            rec.box_orientation_est[k] = est[B_AT.q : B_AT.q + 4]
        else:
            rec.box_position_est[k] = bpos
            rec.box_orientation_est[k] = bquat
        rec.box_linvel[k] = box.linvel
        rec.box_angvel[k] = box.xmat @ box.angvel
        out = ctrl.output
        rec.xdot_cmd[k] = out[O_AT.xdot : O_AT.xdot + 3]
        rec.gamma_box[k] = out[O_AT.gamma_box]
        # the signed distances of every moving geom to every box, capped at 1 m (per link and overall)
        clr = 1.0
        lc = [1.0] * len(self.link_names)
        distance, fromto = mujoco.mj_geomDistance, self.fromto
        for b, bx in enumerate(self.boxes):
            self.boxes_position[k, b] = d.xpos[bx.body]
            bg = bx.geom
            for g, li in self._pairs:
                dg = distance(m, d, g, bg, 1.0, fromto)
                if dg < lc[li]:
                    lc[li] = dg
                clr = min(clr, dg)
        rec.link_clearance[k] = lc
        np.minimum(self.link_min, rec.link_clearance[k], out=self.link_min)
        rec.clearance[k] = clr
        self.min_clear = min(self.min_clear, clr)
        rec.contact[k] = self.contact_flag
        rec.saturated[k] = self.sat_flag
        self.contact_flag = False
        self.sat_flag = False
        tx, ty, tz = self._target
        dev = math.sqrt((ee[0] - tx) ** 2 + (ee[1] - ty) ** 2 + (ee[2] - tz) ** 2)
        if dev > self.max_dev:
            self.max_dev = dev
        self.dist = dev
        if dev > self.tol:
            self.t_reach = math.inf
        elif t < self.t_reach:
            self.t_reach = t  # last entry into the tolerance ball
        rec.k = k + 1

    def finished(self) -> bool:
        """Past the sampled duration: has every box been launched and passed the arm or stopped
        (and, in the reach task, is the flange within the tolerance of the target)?"""
        if self.step < self.min_steps:
            return False
        if self.reach and self.dist > self.tol:
            return False
        ends = []
        for bx in self.boxes:
            if self.step < bx.launch_step:
                return False
            if (bx.xy - bx.aim) @ bx.u > self.pass_dist:
                ends.append("passed")
            elif math.hypot(bx.linvel[0], bx.linvel[1]) < 0.02:
                ends.append("stopped")
            else:
                return False
        self.end = "passed" if all(e == "passed" for e in ends) else "stopped"
        return True

    def summary(self, ctrl: Any) -> dict[str, Any]:
        """The ``trial/1`` summary; ``ctrl`` the controller (its saturated and relaxed tick counts)."""
        spec = self.spec
        lm = self.link_min
        tick = self.ctrl_every * self.dt
        extra: dict[str, Any] = {}
        if self.reach:
            assert spec.start is not None
            extra = {
                "start": [float(v) for v in spec.start],
                "reached": bool(self.dist <= self.tol),
                "time_to_reach": float(self.t_reach) if math.isfinite(self.t_reach) else None,
                "final_distance": float(self.dist),
            }
        return {
            "index": spec.index,
            "avoidance": spec.avoidance.label,
            "params": spec.to_dict(),
            "success": not self.any_contact and extra.get("reached", True),
            "min_clearance": float(self.min_clear),
            "max_ee_deviation": self.max_dev,
            "time_saturated": ctrl.saturated_ticks * tick,
            "contact_bodies": self.sc.geom_body_names(np.flatnonzero(self.hit)),
            "duration": self.step * self.dt,
            "end": self.end,
            "oracle": bool(self.oracle),
            "predict": bool(self.predict),
            "link_clearance": {n: float(v) for n, v in zip(self.link_names, lm, strict=True)},
            "closest_link": self.link_names[int(np.argmin(lm))] if len(lm) else None,
            "whole_arm": bool(self.prep.whole_arm),
            "posture_seed": int(self.prep.posture_index),
            "time_relaxed": ctrl.relaxed_ticks * tick,
            **extra,
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The ``trial/1`` arrays recorded so far."""
        arrays = self.rec.arrays(self.prep.target)
        if len(self.boxes) > 1:  # every box's true position (T, nb, 3) [m]
            arrays["boxes_position"] = self.boxes_position[: self.rec.k].copy()
        return arrays


def control_period(cfg: DodgeConfig, timestep: float) -> float:
    """The control period [s]: ``[control] rate`` rounded to a whole number of physics steps."""
    return round(1.0 / (cfg.control.rate * timestep)) * timestep


def trial_controller(spec: TrialSpec, cfg: DodgeConfig, prep: Prepared, plant: Plant) -> Controller:
    """The controller of a trial: ``spec``'s mode, the config's sensing, the plant's control
    period and tracked boxes."""
    return Controller(prep, spec.avoidance, cfg.sensing, plant.ctrl_every * plant.dt, plant.obstacle_names)


def build_controller(
    ctx: TrialContext, mode: AvoidanceMode, obstacles: tuple[str, ...] = ("box",), *, ball: bool = False
) -> Controller:
    """The controller a deployment runs (``pipeline serve``): the same one a trial of ``ctx`` in
    ``mode`` builds, tracking ``obstacles`` (each with the envelope of ``ctx``; ``ball``: the first
    is a thrown ball, whose filter knows gravity in flight)."""
    prep = prepare(ctx, n_boxes=len(obstacles), ball=ball)
    period = control_period(ctx.config, prep.scene.model.opt.timestep)
    return Controller(prep, AvoidanceMode.parse(mode), ctx.config.sensing, period, tuple(obstacles))


def run_in_process(
    plant: Plant,
    ctrl: Any,
    *,
    pace: Callable[[int], bool] | None = None,
    on_step: Callable[[Plant], None] | None = None,
) -> None:
    """The in-process host: the plant's physics loop with the controller called at each control
    instant through the :mod:`pipeline.controller.api` records (frames, joint state, command).

    ``pace(step)`` before each step (a real-time host waits for the wall clock there; True ends
    the trial early); ``on_step(plant)`` after each step's command (a live view)."""
    ctrl_every, record_every = plant.ctrl_every, plant.cfg.physics.record_every
    begin, frame, command, state, apply = (
        plant.begin_step,
        ctrl.tracker_frame,
        ctrl.command,
        plant.joint_state,
        plant.apply,
    )
    for step in range(plant.max_steps + 1):
        if pace is not None and pace(step):
            break
        for fr in begin(step):
            frame(fr)
        if step % ctrl_every == 0:  # plant.control_due()
            apply(command(state()))
            if ctrl.saturated:
                plant.sat_flag = True
        if on_step is not None:
            on_step(plant)
        if step % record_every == 0:  # plant.record_due()
            plant.record(ctrl)
        if step >= plant.min_steps and plant.finished():
            break
        plant.end_step()


def simulate_trial(spec: TrialSpec, ctx: TrialContext) -> TrialResult:
    """Run one trial (see the module docstring): the plant and the controller in this process."""
    prep = prepare(ctx, n_boxes=len(spec.boxes()), ball=spec.object == "ball")
    plant = Plant(spec, ctx.config, prep)
    ctrl = trial_controller(spec, ctx.config, prep, plant)
    run_in_process(plant, ctrl)
    return trial_result(plant, ctrl, ctx)


def trial_result(plant: Plant, ctrl: Any, ctx: TrialContext) -> TrialResult:
    """The ``trial/1`` files of a finished plant run with controller ``ctrl`` (in process or remote):
    the recorded arrays (a reach's nominal path too), the summary and the counterfactual threat."""
    arrays = plant.arrays()
    if plant.reach:
        arrays["nominal"] = reach_nominal(ctx, plant.spec.start)
    summary = plant.summary(ctrl)
    summary.update(threat_fields(plant, ctx))
    return TrialResult(index=plant.spec.index, summary=summary, arrays=arrays)


def threat_fields(plant: Plant, ctx: TrialContext) -> dict[str, Any]:
    """The ``trial/1`` fields of the counterfactual (:func:`pipeline.sim.threat.assess_threat`) of a
    finished plant: ``threatened`` (bool) and ``threat`` (its clearance, time, link and the
    physical limit's ``need`` / ``had`` / ``margin`` [s])."""
    launch = np.array([bx.launch_step * plant.dt for bx in plant.boxes])
    flying = np.array([bx.ball for bx in plant.boxes], dtype=bool)
    floor = plant.cfg.ball.radius  # a ball's centre resting on the table top (z = 0)
    gz = float(plant.m.opt.gravity[2])
    poses = free_flight(plant.truth[: plant.step + 1], plant.touched, flying, plant.dt, gz, floor)
    res = assess_threat(
        plant.prep,
        ctx,
        plant.spec,
        poses,
        launch,
        plant.dt,
        plant.cfg.physics.record_every * plant.dt,
        plant.obstacle_names,
    )
    return {"threatened": bool(res.threatened), "threat": res.to_json()}
