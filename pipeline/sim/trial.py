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
   :func:`pipeline.sim.control.control_tick`, integrates the joint reference ``q_ref += q̇ dt`` and
   sets the servos (position ``q_ref``, velocity ``q̇``);
4. ``mj_step2`` integrates.

The trial ends once it has lasted its sampled duration and the box has passed the arm or stopped,
or at ``max_duration``. The arrays and the summary it returns are the ``trial/1`` files of a run
folder (docs/architecture.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.sim.config import DodgeConfig
from pipeline.sim.context import Prepared, TrialContext, advance_reference, prepare
from pipeline.sim.control import B_LEN, O_AT
from pipeline.sim.control.tick import arm_tick, boxes_tick
from pipeline.sim.envelope import BoxEnvelope, box_envelope
from pipeline.sim.reach import reach_nominal, start_posture
from pipeline.sim.scene import launch_box, obstacle_contact
from pipeline.sim.sensing import BoxSensing
from pipeline.sim.tracking import predict_state
from pipeline.sim.wholearm import WI_SLACK

__all__ = [
    "BoxEnvelope",
    "Prepared",
    "TrialContext",
    "TrialResult",
    "box_envelope",
    "prepare",
    "simulate_trial",
]


@dataclass
class TrialResult:
    """A finished trial: the ``trial/1`` summary and the run-folder arrays."""

    index: int
    summary: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(repr=False)


def _chain(adr: np.ndarray) -> slice | np.ndarray:
    """A slice for contiguous addresses (faster indexing), else the addresses."""
    return slice(int(adr[0]), int(adr[0]) + len(adr)) if np.all(np.diff(adr) == 1) else adr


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
    """One box of a trial: its ids in the scene, its launch (the first box from the spec's own
    fields, box k ≥ 1 from ``spec.extra_boxes[k − 1]``, keys of :class:`pipeline.sim.campaign.TrialSpec`)
    and its tracker."""

    def __init__(
        self,
        spec: Any,
        extra: dict[str, Any] | None,
        k: int,
        sc: Any,
        target: np.ndarray,
        cfg: DodgeConfig,
        dt: float,
    ) -> None:
        src = (
            extra
            if extra is not None
            else {
                name: getattr(spec, name)
                for name in (
                    "box_speed",
                    "box_spin_deg",
                    "heading_deg",
                    "launch_distance",
                    "aim",
                    "aim_dx",
                    "aim_dy",
                    "yaw_deg",
                    "launch_time",
                )
            }
        )
        self.body, self.geom, self.qadr, self.dadr = (
            sc.boxes[k]
            if k > 0
            else (
                sc.box_body,
                sc.box_geom,
                sc.box_qadr,
                sc.box_dadr,
            )
        )
        heading = math.radians(float(src["heading_deg"]))
        self.u = np.array([math.cos(heading), math.sin(heading)])
        aim = src.get("aim")
        base = np.asarray(target[:2] if aim is None else aim, dtype=float)
        self.aim = base + np.array([float(src.get("aim_dx", 0.0)), float(src.get("aim_dy", 0.0))])
        self.start = self.aim - float(src["launch_distance"]) * self.u
        self.yaw = math.radians(float(src.get("yaw_deg", 0.0)))
        self.velocity = float(src["box_speed"]) * self.u
        self.spin = math.radians(float(src.get("box_spin_deg", 0.0)))
        self.launch_step = round(float(src.get("launch_time", 0.0)) / dt)
        seq = [spec.seed, spec.index, 7] if k == 0 else [spec.seed, spec.index, 7, k]
        self.sensing = BoxSensing(cfg.sensing, np.random.default_rng(np.random.SeedSequence(seq)))
        self.state = np.zeros(B_LEN)
        self.state[3] = 1.0
        self.est_pred = np.zeros(B_LEN)
        self.done = False


class _Trial:
    """The state of one running trial (the loop of the module docstring)."""

    def __init__(self, spec: Any, cfg: DodgeConfig, prep: Prepared) -> None:
        self.spec = spec
        self.cfg = cfg
        self.prep = prep
        sc = self.sc = prep.scene
        m = self.m = sc.model
        self.d = mujoco.MjData(m)
        mode = AvoidanceMode.parse(spec.avoidance)
        self.dt = m.opt.timestep
        self.ctrl_every = round(1.0 / (cfg.control.rate * self.dt))
        self.qs, self.ds = _chain(sc.qadr), _chain(sc.dadr)
        self.ap = slice(int(sc.act_pos[0]), int(sc.act_pos[0]) + 7)
        self.av = slice(int(sc.act_vel[0]), int(sc.act_vel[0]) + 7)
        self.oracle = cfg.sensing.oracle
        self.predict = cfg.sensing.predict
        self.reach = spec.task == "reach"
        self.tol = cfg.reach.tolerance
        self.t_reach = math.inf
        self.dist = math.inf
        self.boxes = [
            _Box(spec, b, k, sc, prep.target, cfg, self.dt) for k, b in enumerate([None, *spec.extra_boxes])
        ]
        self.est = np.zeros((len(self.boxes), B_LEN))
        self.q_ref = self._launch()
        self.sensing = self.boxes[0].sensing
        dur = cfg.scenario.max_duration if spec.max_duration is None else spec.max_duration
        self.max_steps = round(dur / self.dt)
        self.min_steps = round(spec.duration / self.dt)
        # per-link clearance: the links (bodies of the moving collision geoms) in chain order
        self.link_names = tuple(dict.fromkeys(prep.geom_link))
        self.geom_li = np.array([self.link_names.index(n) for n in prep.geom_link], dtype=np.int64)
        self.link_min = np.full(len(self.link_names), np.inf)
        self.rec = _Record(self.max_steps // cfg.physics.record_every + 2, len(self.link_names))
        self.J = np.zeros((3, m.nv))
        self.pts = [int(b) for b in prep.points]
        n_pts = len(self.pts) if mode != AvoidanceMode.NONE else 0
        buffers = prep.tick_buffers(mode, self.est, n_pts)
        self.Xc, self.Jc, self.out = buffers.Xc, buffers.Jc, buffers.out
        self.buffers = tuple(buffers)  # a plain tuple: numba's fast dispatch (see TickBuffers)
        self.Jtmp = np.zeros((3, m.nv))
        self.cur = self.boxes[0].state
        self.whole_arm = prep.whole_arm
        if self.whole_arm:
            arm = prep.arm_arrays(self.d)
            self.arm_info, self.link_gamma = arm.info, arm.link_gamma
            self.arm = tuple(arm)
        self.relaxed_ticks = 0
        self.hit = np.zeros(m.ngeom, dtype=bool)
        self.contact_flag = self.any_contact = self.sat_flag = False
        self.sat_ticks = 0
        self.max_dev = 0.0
        self.min_clear = np.inf
        self.fromto = np.zeros(6)
        self.pass_dist = 0.5 * math.hypot(cfg.box.size[0], cfg.box.size[1]) + 0.15
        self.boxes_position = np.zeros((self.rec.t.shape[0], len(self.boxes), 3))
        self.q_lo = np.ascontiguousarray(sc.q_range[:, 0])
        self.q_hi = np.ascontiguousarray(sc.q_range[:, 1])
        self.step = 0
        self.end = "max_duration"

    def _launch(self) -> np.ndarray:
        """Arm at rest at its home posture (hold) or at ``spec.start`` (reach,
        :mod:`pipeline.sim.reach`), every box at its launch pose (moving from its ``launch_time``
        on); returns the joint reference."""
        spec, sc, d, prep = self.spec, self.sc, self.d, self.prep
        q0 = prep.q_home if not self.reach else start_posture(sc, np.asarray(spec.start), prep.q_home)
        d.qpos[sc.qadr] = q0
        q_ref = q0.copy()
        d.ctrl[self.ap] = q_ref
        d.ctrl[self.av] = 0.0
        for k, bx in enumerate(self.boxes):
            moving = bx.launch_step <= 0
            launch_box(
                sc, d, bx.start, bx.yaw, bx.velocity if moving else np.zeros(2), bx.spin if moving else 0.0, k
            )
        mujoco.mj_forward(self.m, d)
        return q_ref

    def _box_estimate(self, t: float, bx: _Box) -> np.ndarray:
        """The state of box ``bx`` the controller sees at ``t``: the truth (oracle), the filter's
        estimate extrapolated to ``t`` (or not), or "at rest far away" before the first frame and
        before the box's launch (a waiting box is outside the tracked volume)."""
        d = self.d
        ba, bv = bx.qadr, bx.dadr
        if self.step < bx.launch_step:
            bx.state[0:3] = (10.0, 10.0, 0.0)
            return bx.state
        if self.oracle:
            bx.state[0:7] = d.qpos[ba : ba + 7]
            bx.state[7:10] = d.qvel[bv : bv + 3]
            bx.state[10:13] = d.xmat[bx.body].reshape(3, 3) @ d.qvel[bv + 3 : bv + 6]
            return bx.state
        sensing = bx.sensing
        if sensing.time < 0:
            bx.state[0:3] = (10.0, 10.0, 0.0)
            return bx.state
        if self.predict:
            predict_state(sensing.state, t - sensing.time, bx.est_pred)
            return bx.est_pred
        return sensing.state

    def _control(self, t: float) -> None:
        d, m, sc = self.d, self.m, self.sc
        for k, bx in enumerate(self.boxes):
            self.est[k] = self._box_estimate(t, bx)
        cur = self.est
        self.cur = cur[0]
        mujoco.mj_jacSite(m, d, self.J, None, sc.site)
        for c in range(self.Xc.shape[0]):
            b = self.pts[c]
            self.Xc[c] = d.xpos[b]
            mujoco.mj_jacBody(m, d, self.Jtmp, None, b)
            self.Jc[c] = self.Jtmp[:, self.ds]
        out = self.out
        x, J, q = d.site_xpos[sc.site], self.J[:, self.ds], d.qpos[self.qs]
        if self.whole_arm:
            arm_tick(x, J, q, self.buffers, self.arm)
            if self.arm_info[WI_SLACK] > 1e-9:
                self.relaxed_ticks += 1
        else:
            boxes_tick(x, J, q, self.buffers)
        qdot = out[O_AT.qdot : O_AT.qdot + 7]
        if out[O_AT.ratio] > 1.0:
            self.sat_ticks += 1
            self.sat_flag = True
        advance_reference(self.q_ref, qdot, self.ctrl_every * self.dt, self.q_lo, self.q_hi)
        d.ctrl[self.ap] = self.q_ref
        d.ctrl[self.av] = qdot

    def _record(self, t: float, bpos: np.ndarray, bquat: np.ndarray) -> None:
        d, m, sc, rec = self.d, self.m, self.sc, self.rec
        k = rec.k
        bv = sc.box_dadr
        ee = d.site_xpos[sc.site]
        rec.t[k] = t
        rec.q[k] = d.qpos[self.qs]
        rec.qdot[k] = d.qvel[self.ds]
        rec.ee[k] = ee
        rec.box_position[k] = bpos
        rec.box_orientation[k] = bquat
        if not self.oracle and self.sensing.time >= 0:
            rec.box_position_est[k] = self.cur[0:3]
            rec.box_orientation_est[k] = self.cur[3:7]
        else:
            rec.box_position_est[k] = bpos
            rec.box_orientation_est[k] = bquat
        rec.box_linvel[k] = d.qvel[bv : bv + 3]
        rec.box_angvel[k] = d.xmat[sc.box_body].reshape(3, 3) @ d.qvel[bv + 3 : bv + 6]
        rec.xdot_cmd[k] = self.out[O_AT.xdot : O_AT.xdot + 3]
        rec.gamma_box[k] = self.out[O_AT.gamma_box]
        clr = 1.0
        lc = rec.link_clearance[k]
        lc[:] = 1.0
        for b, bx in enumerate(self.boxes):
            self.boxes_position[k, b] = d.xpos[bx.body]
            for gi, g in enumerate(sc.moving_geoms):
                dg = mujoco.mj_geomDistance(m, d, int(g), bx.geom, 1.0, self.fromto)
                li = self.geom_li[gi]
                if dg < lc[li]:
                    lc[li] = dg
                clr = min(clr, dg)
        np.minimum(self.link_min, lc, out=self.link_min)
        rec.clearance[k] = clr
        self.min_clear = min(self.min_clear, clr)
        rec.contact[k] = self.contact_flag
        rec.saturated[k] = self.sat_flag
        self.contact_flag = False
        self.sat_flag = False
        tx, ty, tz = (float(v) for v in self.prep.target)
        dev = math.sqrt((ee[0] - tx) ** 2 + (ee[1] - ty) ** 2 + (ee[2] - tz) ** 2)
        if dev > self.max_dev:
            self.max_dev = dev
        self.dist = dev
        if dev > self.tol:
            self.t_reach = math.inf
        elif t < self.t_reach:
            self.t_reach = t  # last entry into the tolerance ball
        rec.k = k + 1

    def _finished(self) -> bool:
        """Past the sampled duration: has every box been launched and passed the arm or stopped
        (and, in the reach task, is the flange within the tolerance of the target)?"""
        d = self.d
        if self.reach and self.dist > self.tol:
            return False
        ends = []
        for bx in self.boxes:
            if self.step < bx.launch_step:
                return False
            bpos = d.qpos[bx.qadr : bx.qadr + 2]
            if (bpos - bx.aim) @ bx.u > self.pass_dist:
                ends.append("passed")
            elif math.hypot(d.qvel[bx.dadr], d.qvel[bx.dadr + 1]) < 0.02:
                ends.append("stopped")
            else:
                return False
        self.end = "passed" if all(e == "passed" for e in ends) else "stopped"
        return True

    def run(self) -> None:
        m, d, sc = self.m, self.d, self.sc
        ba = sc.box_qadr
        obst = sc.obstacle_mask
        rec_every = self.cfg.physics.record_every
        for step in range(self.max_steps + 1):
            self.step = step
            t = step * self.dt
            for bx in self.boxes:
                if step == bx.launch_step and step > 0:  # a delayed box starts now
                    d.qvel[bx.dadr : bx.dadr + 3] = (bx.velocity[0], bx.velocity[1], 0.0)
                    d.qvel[bx.dadr + 5] = bx.spin
            mujoco.mj_step1(m, d)
            if d.ncon and obstacle_contact(d.contact.geom, sc.moving_mask, obst, self.hit):
                self.contact_flag = True
                self.any_contact = True
            bpos = d.qpos[ba : ba + 3]
            bquat = d.qpos[ba + 3 : ba + 7]
            if not self.oracle:
                for bx in self.boxes:
                    if step < bx.launch_step:  # the box enters the tracked volume at its launch
                        continue
                    bx.sensing.observe(t, d.qpos[bx.qadr : bx.qadr + 3], d.qpos[bx.qadr + 3 : bx.qadr + 7])
            if step % self.ctrl_every == 0:
                self._control(t)
            if step % rec_every == 0:
                self._record(t, bpos, bquat)
            if step >= self.min_steps and self._finished():
                break
            mujoco.mj_step2(m, d)

    def summary(self) -> dict[str, Any]:
        spec = self.spec
        lm = self.link_min
        extra: dict[str, Any] = {}
        if self.reach:
            extra = {
                "start": [float(v) for v in spec.start],
                "reached": bool(self.dist <= self.tol),
                "time_to_reach": float(self.t_reach) if math.isfinite(self.t_reach) else None,
                "final_distance": float(self.dist),
            }
        return {
            "index": spec.index,
            "avoidance": spec.avoidance,
            "params": spec.to_dict(),
            "success": not self.any_contact and extra.get("reached", True),
            "min_clearance": float(self.min_clear),
            "max_ee_deviation": self.max_dev,
            "time_saturated": self.sat_ticks * self.ctrl_every * self.dt,
            "contact_bodies": self.sc.geom_body_names(np.flatnonzero(self.hit)),
            "duration": self.step * self.dt,
            "end": self.end,
            "oracle": bool(self.oracle),
            "predict": bool(self.predict),
            "link_clearance": {n: float(v) for n, v in zip(self.link_names, lm, strict=True)},
            "closest_link": self.link_names[int(np.argmin(lm))] if len(lm) else None,
            "whole_arm": bool(self.whole_arm),
            "posture_seed": int(self.prep.posture_index),
            "time_relaxed": self.relaxed_ticks * self.ctrl_every * self.dt,
            **extra,
        }


def simulate_trial(spec: Any, ctx: TrialContext) -> TrialResult:
    """Run one trial (see the module docstring); ``spec`` is a :class:`pipeline.sim.campaign.TrialSpec`
    (its ``avoidance`` an :class:`~pipeline.avoidance.modes.AvoidanceMode` label)."""
    trial = _Trial(spec, ctx.config, prepare(ctx, n_boxes=1 + len(spec.extra_boxes)))
    trial.run()
    arrays = trial.rec.arrays(trial.prep.target)
    if len(trial.boxes) > 1:  # every box's true position (T, nb, 3) [m]
        arrays["boxes_position"] = trial.boxes_position[: trial.rec.k].copy()
    if trial.reach:
        arrays["nominal"] = reach_nominal(ctx, spec.start)
    return TrialResult(index=spec.index, summary=trial.summary(), arrays=arrays)
