"""What every trial of a campaign shares: the checked inputs (:class:`TrialContext`) and, built
from them once per process, the compiled scene and the packed controller inputs (:func:`prepare`)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import mujoco
import numpy as np

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.config import to_dict
from pipeline.controller.layout import B_LEN, O_LEN
from pipeline.controller.params import ControlParams, ObstacleParams, pack_params, pack_rows
from pipeline.controller.tick import ArmArrays, TickBuffers, advance_reference, arm_tick, boxes_tick
from pipeline.controller.tracking import predict_motion, predict_state
from pipeline.controller.wholearm import (
    MOTION_LINEAR,
    MOTION_NONE,
    WI_LEN,
    ArmSpheres,
    WholeArmParams,
    arm_spheres,
    pack_wholearm,
    wholearm_workspace,
    with_motion,
)
from pipeline.errors import ConfigError, DataError
from pipeline.geometry.shapes import KIND_CODES
from pipeline.seds.model import SedsModel
from pipeline.sim.config import DodgeConfig
from pipeline.sim.envelope import BoxEnvelope, box_envelope
from pipeline.sim.posture import choose_posture
from pipeline.sim.scene import Scene, arm_contact, build_scene, obstacle_contact
from pipeline.sim.sensing import BoxSensing

__all__ = ["Prepared", "TrialContext", "prepare", "resolve_robot"]


def resolve_robot(cfg: DodgeConfig, robot: str | None = None) -> tuple[DodgeConfig, str | None, str | None]:
    """The config with ``[robot] joints``, ``site``, ``speed_limits_deg`` and ``q_seed`` filled, and
    the MJCF as ``(config, robot_xml, robot_path)``.

    ``robot``: None (the built-in LWR 4+, passed on as ``robot_xml = None``), a built-in name
    (``lwr4``, ``iiwa14``, ``panda``: unset fields from its spec) or an MJCF file path (``joints``,
    ``site`` and ``speed_limits_deg`` required). The arm is checked by
    :func:`pipeline.robots.load_arm`: a :class:`~pipeline.errors.ConfigError` or
    :class:`~pipeline.errors.DataError` naming the file on a missing or wrong-length field, a
    missing joint or site, a non-serial chain.
    """
    from pathlib import Path

    from pipeline.robots import BUILTIN_ROBOTS, builtin_robot, load_arm

    rc = cfg.robot
    if robot is None or robot in BUILTIN_ROBOTS:
        spec = builtin_robot(robot or "lwr4")
        arm = load_arm(
            spec, joints=rc.joints, site=rc.site, speed_limits_deg=rc.speed_limits_deg, q_seed=rc.q_seed
        )
        speeds = rc.speed_limits_deg if rc.speed_limits_deg is not None else spec.speed_limits_deg
        seed = rc.q_seed if rc.q_seed is not None else spec.q_seed
        xml, path = (None if robot is None else spec.mjcf), None
    else:
        p = Path(robot)
        arm = load_arm(
            p, joints=rc.joints, site=rc.site, speed_limits_deg=rc.speed_limits_deg, q_seed=rc.q_seed
        )
        speeds, seed = arm.speed_limits_deg, rc.q_seed
        if rc.speed_limits_deg is not None:
            speeds = rc.speed_limits_deg  # the config's values exactly (no deg -> rad -> deg round trip)
        xml, path = None, str(p.resolve())
    new = dataclasses.replace(
        rc,
        joints=arm.joints,
        site=arm.site,
        speed_limits_deg=tuple(float(v) for v in speeds),
        q_seed=None if seed is None else tuple(float(v) for v in seed),
    )
    return dataclasses.replace(cfg, robot=new), xml, path


def _builtin_name(robot_xml: str | None) -> str | None:
    """The built-in arm whose MJCF is ``robot_xml`` (None: the default LWR 4+); None for another MJCF."""
    from pipeline.robots import BUILTIN_ROBOTS, builtin_robot

    if robot_xml is None:
        return "lwr4"
    return next((n for n in BUILTIN_ROBOTS if builtin_robot(n).mjcf == robot_xml), None)


@dataclass(frozen=True)
class TrialContext:
    """Everything a trial needs besides its spec (picklable; sent to worker processes).

    ``config``: the dodge settings; ``model``: the SEDS model (3D Cartesian, [m]); ``envelope``:
    the box envelope in the box's body frame (:func:`pipeline.sim.envelope.box_envelope` of the
    ``envelope/1`` JSON under ``config``); ``robot_path`` / ``robot_xml``: another robot MJCF
    (None: the built-in LWR 4+); ``model_name`` / ``shape_name``: where model and envelope came from;
    ``robot_name``: the built-in arm's name (``lwr4``, ``iiwa14``, ``panda``; None for an MJCF file),
    found from ``robot_xml`` when not given. :meth:`from_json` builds one from the JSON objects,
    checking them.
    """

    config: DodgeConfig
    model: SedsModel
    envelope: BoxEnvelope
    robot_path: str | None = None
    robot_xml: str | None = None
    model_name: str = "model"
    shape_name: str = "shape"
    robot_name: str | None = None

    def __post_init__(self) -> None:
        if self.robot_name is None and self.robot_path is None:
            object.__setattr__(self, "robot_name", _builtin_name(self.robot_xml))
        if not isinstance(self.model, SedsModel):
            raise DataError(f"{self.model_name}: a trial needs a SedsModel, got {type(self.model).__name__}")
        if not isinstance(self.envelope, BoxEnvelope):
            raise DataError(
                f"{self.shape_name}: a trial needs a BoxEnvelope, got {type(self.envelope).__name__}"
            )
        rc = self.config.robot
        if (
            self.robot_xml is None
            and self.robot_path is None
            and (rc.joints is None or rc.site is None or rc.speed_limits_deg is None)
        ):
            object.__setattr__(self, "config", resolve_robot(self.config)[0])  # the built-in LWR 4+
        elif rc.joints is None or rc.site is None or rc.speed_limits_deg is None:
            raise ConfigError(
                f"{self.robot_path or 'robot MJCF'}: [robot] joints, site and speed_limits_deg are needed "
                "for an arm that is not built in (pipeline.sim.context.resolve_robot fills them for one)"
            )
        if self.model.dim != 3:
            raise DataError(
                f"{self.model_name}: model has dimension {self.model.dim}; the dodge trials need a 3D Cartesian model"
            )

    @classmethod
    def from_json(
        cls,
        config: DodgeConfig,
        model: Mapping[str, Any],
        shape: Mapping[str, Any],
        *,
        robot_path: str | None = None,
        robot_xml: str | None = None,
        model_name: str = "model",
        shape_name: str = "shape",
        robot_name: str | None = None,
    ) -> TrialContext:
        """The context of a ``seds/1`` model JSON and an ``envelope/1`` (or bare shape) JSON, both
        validated (:meth:`SedsModel.from_json` with its certificate, :func:`box_envelope`)."""
        return cls(
            config,
            SedsModel.from_json(model, model_name),
            box_envelope(shape, config, shape_name),
            robot_path=robot_path,
            robot_xml=robot_xml,
            model_name=model_name,
            shape_name=shape_name,
            robot_name=robot_name,
        )

    @cached_property
    def _key(self) -> str:
        m = self.model
        model = [
            np.asarray(a, float).tolist()
            for a in (m.priors, m.means, m.covariances, m.A, m.b, m.attractor, m.P)
        ]
        blob = json.dumps(
            [to_dict(self.config), model, dataclasses.asdict(self.envelope), self.robot_path, self.robot_xml],
            sort_keys=True,
            default=str,
        )
        return hashlib.sha1(blob.encode()).hexdigest()

    def key(self) -> str:
        """A digest of everything that shapes the prepared scene and controller (the cache key)."""
        return self._key


@dataclass
class Prepared:
    """Per-process cache entry: compiled scene, home posture, packed controller inputs.

    ``target`` (3,) the attractor [m]; ``seds`` the packed model (:meth:`SedsModel.packed`);
    ``params`` / ``controls`` per :class:`AvoidanceMode`; ``rows`` the packed obstacle rows (box,
    table); ``points`` body ids of the extra control points.

    Whole-arm protection (``[control] whole_arm``): ``spheres`` the links' covering spheres
    (:func:`pipeline.controller.wholearm.arm_spheres` of the scene's collision geoms); ``arm_params`` the
    packed :class:`~pipeline.controller.wholearm.WholeArmParams`; ``arm_rows`` (2, width) the obstacle rows
    of the link barriers (row 0 the box, filled per tick; row 1 the table with its Γ centred on the
    table top); ``joint_ids`` (7,) int64; ``scale_after`` the whole q̇ is scaled to the speed limits
    after the QP (the ``qp_limits = false`` ablation); ``geom_link`` (G,) the link name (body of
    the geom) of each of ``scene.moving_geoms``; ``posture_index`` the chosen IK seed (-1: the
    fixed seed's solution).
    """

    scene: Scene
    q_home: np.ndarray
    target: np.ndarray
    seds: np.ndarray
    params: dict[AvoidanceMode, np.ndarray]
    controls: dict[AvoidanceMode, ControlParams]
    rows: np.ndarray
    points: np.ndarray
    envelope: BoxEnvelope
    whole_arm: bool
    spheres: ArmSpheres
    arm_params: np.ndarray
    arm_rows: np.ndarray
    joint_ids: np.ndarray
    scale_after: bool
    geom_link: tuple[str, ...] = ()
    posture_index: int = -1
    ball_radius: float | None = None

    def tick_buffers(self, mode: AvoidanceMode, boxes: np.ndarray, n_points: int) -> TickBuffers:
        """Fresh :class:`~pipeline.controller.tick.TickBuffers` of a trial in ``mode``: the box
        estimates ``boxes`` (nb, B_LEN) (the caller's array), a copy of the obstacle rows, a zero
        output and ``n_points`` extra control points."""
        n = n_points
        return TickBuffers(
            boxes,
            self.seds,
            self.params[mode],
            self.rows.copy(),
            np.zeros(O_LEN),
            np.zeros((n, 3)),
            np.zeros((n, 3, 7)),
        )

    def arm_arrays(self, d: Any) -> ArmArrays:
        """Fresh :class:`~pipeline.controller.tick.ArmArrays` of :func:`~pipeline.controller.tick.arm_tick`
        on the MuJoCo data ``d`` of this scene: a copy of the arm's rows, a new workspace and
        info (:data:`~pipeline.controller.wholearm.INFO`)."""
        K, L = self.arm_rows.shape[0], self.spheres.links.shape[0]
        info = np.zeros(WI_LEN)
        ws, iws = wholearm_workspace(self.spheres, K, 7)
        sp = self.spheres
        return ArmArrays(
            d.xanchor, d.xaxis, self.joint_ids, d.xpos, d.xmat, sp.spheres, sp.links, self.arm_rows.copy(),
            self.arm_params, info, np.zeros((K, L)), ws, iws,
        )  # fmt: skip


_CACHE: dict[str, Prepared] = {}


def _solve_home(scene: Scene, target: np.ndarray, q_seed: np.ndarray) -> np.ndarray:
    """Joint positions (7,) that put the end-effector at ``target`` (DLS IK from ``q_seed``)."""
    m = scene.model
    d = mujoco.MjData(m)
    q = q_seed.copy()
    J = np.zeros((3, m.nv))
    lo, hi = scene.q_range[:, 0], scene.q_range[:, 1]
    for _ in range(300):
        d.qpos[scene.qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        e = target - d.site_xpos[scene.site]
        if np.linalg.norm(e) < 1e-7:
            break
        mujoco.mj_jacSite(m, d, J, None, scene.site)
        Jq = J[:, scene.dadr]
        dq = Jq.T @ np.linalg.solve(Jq @ Jq.T + 1e-4 * np.eye(3), e) + 0.05 * (
            np.eye(len(q)) - np.linalg.pinv(Jq) @ Jq
        ) @ (q_seed - q)
        q = np.clip(q + dq, lo + 1e-3, hi - 1e-3)
    if np.linalg.norm(e) > 1e-4:
        raise DataError(
            f"the target {np.round(target, 4).tolist()} is out of reach of the robot (IK residual {np.linalg.norm(e):.3f} m)"
        )
    return q


def _control_points(ctx: TrialContext, scene: Scene) -> np.ndarray:
    """Body ids of the ``[control] points`` (each must be moved by the controlled chain)."""
    m = scene.model
    points = []
    joints = ctx.config.robot.joints
    assert joints is not None
    root = int(m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joints[0])])
    for name in ctx.config.control.points:
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        k = b
        while k > 0 and k != root:
            k = int(m.body_parentid[k])
        if b < 0 or k != root:
            raise DataError(
                f"{ctx.robot_path or 'robot MJCF'}: no moving body named {name!r} for [control] points"
            )
        points.append(b)
    return np.asarray(points, dtype=np.int64)


def _obstacle(eta: Any, half_axes: Any, powers: Any, center: Any, cfg: DodgeConfig) -> ObstacleParams:
    """An obstacle of the tick: scale ``eta`` (a number or per axis) times ``half_axes`` [m], the
    ``powers`` as floats, ``center`` [m], and the avoidance's ρ and σ."""
    scale = np.asarray(eta) * np.asarray(half_axes)
    av = cfg.avoidance
    return ObstacleParams(tuple(scale.tolist()), tuple(float(v) for v in powers), center, av.rho, av.sigma)  # type: ignore[arg-type]


def _control_params(
    mode: AvoidanceMode, cfg: DodgeConfig, env: BoxEnvelope, q_home: np.ndarray
) -> ControlParams:
    av = cfg.avoidance
    return ControlParams(
        scale_after=not cfg.control.qp_limits,
        mode=mode,
        box=dataclasses.replace(
            _obstacle(av.eta, env.half_axes, env.powers, env.offset, cfg),
            kind=KIND_CODES[env.kind],
            half_length=env.half_length,
        ),
        table=_obstacle(
            av.table_eta, av.table_half_axes, av.table_powers, (0.0, 0.0, av.table_clearance), cfg
        ),
        tail_effect=av.tail_effect,
        ik_damping=cfg.control.ik_damping,
        null_gain=cfg.control.null_gain,
        qdot_max=tuple(math.radians(v) for v in cfg.robot.speed_limits_deg or ()),
        speed_margin=cfg.control.speed_margin,
        q_rest=tuple(q_home.tolist()),
        cbf_alpha=av.cbf_alpha,
        table_on=av.table,
        box_quat=env.quat,
        slide=av.slide,
        speed_gain=av.speed_gain,
        max_ds_speed=cfg.control.max_ds_speed,
        points_gamma=cfg.control.points_gamma,
    )


def _build_scene(ctx: TrialContext, n_boxes: int = 1, ball: bool = False) -> Any:
    """The trial scene of ``ctx``'s robot, box and physics settings with ``n_boxes`` boxes (``ball``:
    the first object is the ``[ball]`` instead)."""
    cfg, rc = ctx.config, ctx.config.robot
    assert rc.joints is not None and rc.site is not None
    return build_scene(
        robot_xml=ctx.robot_xml,
        robot_path=ctx.robot_path,
        joints=rc.joints,
        site=rc.site,
        kp=rc.kp,
        kv=rc.kv,
        box_size=ctx.envelope.size or cfg.box.size,
        box_kind="capsule" if ctx.envelope.kind == "capsule" else "box",
        box_mass=cfg.box.mass,
        friction=cfg.box.friction,
        timestep=cfg.physics.timestep,
        n_boxes=n_boxes,
        ball=(cfg.ball.radius, cfg.ball.mass, cfg.ball.friction) if ball else None,
    )


def _motion(n_boxes: int, n_static: int, ball: float | None = None) -> tuple[float, ...]:
    """The motion models of the arm's obstacle rows (:class:`~pipeline.controller.wholearm.WholeArmParams`):
    the objects at constant velocity (a thrown ball, the first object: ballistic, resting with its
    centre at ``ball`` [m]), the static rows (the table) none."""
    first = MOTION_LINEAR if ball is None else float(ball)
    return (first,) + (MOTION_LINEAR,) * (n_boxes - 1) + (MOTION_NONE,) * n_static


def _with_ball(prep: Prepared, ctx: TrialContext) -> Prepared:
    """``prep`` with the thrown ball as its object (:mod:`pipeline.sim.thrown`): the scene with the
    ball instead of the box (every robot id stays) and the ball's envelope in every mode's
    parameters and obstacle rows: a sphere of half axes ``[ball] eta * radius``, powers 2,
    reference at its centre (the ellipsoid fitted to a ball's cloud is that sphere)."""
    cfg = ctx.config
    r = cfg.ball.radius
    scene = _build_scene(ctx, 1, ball=True)
    ball = _obstacle(cfg.ball.eta, (r, r, r), (2.0, 2.0, 2.0), (0.0, 0.0, 0.0), cfg)
    controls = {
        m: dataclasses.replace(cp, box=ball, box_quat=(1.0, 0.0, 0.0, 0.0), speed_gain=cfg.ball.speed_gain)
        for m, cp in prep.controls.items()
    }
    c0 = next(iter(controls.values()))
    rows = pack_rows(c0)
    arm_rows = np.ascontiguousarray(np.vstack([rows[:1], prep.arm_rows[1:]]))
    return dataclasses.replace(
        prep,
        scene=scene,
        controls=controls,
        params={m: pack_params(cp) for m, cp in controls.items()},
        rows=rows,
        arm_rows=arm_rows,
        arm_params=with_motion(prep.arm_params, _motion(1, arm_rows.shape[0] - 1, float(r))),
        envelope=BoxEnvelope((r, r, r), (2.0, 2.0, 2.0), (0.0, 0.0, 0.0), reference="centre"),
        ball_radius=float(r),
    )


def _with_boxes(prep: Prepared, ctx: TrialContext, n_boxes: int) -> Prepared:
    """``prep`` with a scene of ``n_boxes`` boxes (appended after the robot and the table, so every
    robot id stays) and obstacle rows: the boxes, then the table."""
    scene = _build_scene(ctx, n_boxes)
    rows = np.ascontiguousarray(np.vstack([prep.rows[:1]] * n_boxes + [prep.rows[1:]]))
    nt = prep.arm_rows.shape[0] - 1  # 1: the table row
    arm_rows = np.ascontiguousarray(np.vstack([prep.arm_rows[:1]] * n_boxes + [prep.arm_rows[1 : 1 + nt]]))
    return dataclasses.replace(
        prep,
        scene=scene,
        rows=rows,
        arm_rows=arm_rows,
        arm_params=with_motion(prep.arm_params, _motion(n_boxes, nt)),
    )


def prepare(
    ctx: TrialContext,
    modes: Iterable[AvoidanceMode | str] = tuple(AvoidanceMode),
    n_boxes: int = 1,
    ball: bool = False,
) -> Prepared:
    """Build (or fetch from the per-process cache) the scene and packed controller inputs, and
    compile (or load) the trial loop's kernels once per process. ``n_boxes`` > 1: the scene with
    that many boxes (the rest shared with the one-box entry); ``ball``: the thrown ball instead of
    the box (:func:`_with_ball`)."""
    key = ctx.key()
    if ball:
        kb = f"{key}/ball"
        if kb not in _CACHE:
            _CACHE[kb] = _with_ball(prepare(ctx, modes), ctx)
        return _CACHE[kb]
    if n_boxes > 1:
        kb = f"{key}/{n_boxes}"
        if kb not in _CACHE:
            _CACHE[kb] = _with_boxes(prepare(ctx, modes), ctx, n_boxes)
        return _CACHE[kb]
    if key in _CACHE:
        return _CACHE[key]
    cfg = ctx.config
    rc = cfg.robot
    assert rc.joints is not None and rc.site is not None and rc.speed_limits_deg is not None
    scene = _build_scene(ctx)
    points = _control_points(ctx, scene)
    target = np.asarray(ctx.model.attractor, dtype=float)
    cc = cfg.control
    where = ctx.robot_path or "robot MJCF"
    spheres = arm_spheres(scene.model, rc.joints, spacing=cc.sphere_spacing, where=where)
    seed = None if rc.q_seed is None else np.asarray(rc.q_seed, float)
    posture_index = -1
    if cc.posture == "auto":
        pr = choose_posture(
            scene.model,
            rc.joints,
            rc.site,
            target,
            q_range=scene.q_range,
            q_seed=seed,
            n_seeds=cc.posture_seeds,
            table_z=0.0,
            spheres=spheres,
            where=where,
        )
        q_home, posture_index = pr.q, pr.index
    else:
        if seed is None:
            raise ConfigError(f"{where}: [control] posture = 'seed' needs [robot] q_seed")
        q_home = _solve_home(scene, target, seed)
    qdmax = np.radians(np.asarray(rc.speed_limits_deg, float))
    wp = WholeArmParams(
        qdot_max=tuple((qdmax * (1.0 if cc.qp_limits else 1e3)).tolist()),
        q_min=tuple(scene.q_range[:, 0].tolist()),
        q_max=tuple(scene.q_range[:, 1].tolist()),
        alpha=cc.barrier_alpha,
        gamma_on=cc.gamma_on,
        gamma_barrier=cc.barrier_gamma,
        posture_weight=cc.ik_damping**2,
        limit_tau=cc.limit_tau,
        limit_margin=cc.limit_margin,
        speed_margin=cc.speed_margin,
        minkowski=cc.minkowski,
        predict_speed=cc.predict_speed,
        predict_horizon=cc.predict_horizon,
        predict_samples=cc.predict_samples,
        predict_lead=cc.predict_lead,
        predict_gain=cc.predict_gain,
        predict_reach=cc.predict_reach,
        predict_accel=cc.predict_accel,
        accel_step=cc.accel_limit * round(1.0 / (cc.rate * cfg.physics.timestep)) * cfg.physics.timestep,
    )
    controls = {
        AvoidanceMode.parse(m): _control_params(AvoidanceMode.parse(m), cfg, ctx.envelope, q_home)
        for m in modes
    }
    rows = pack_rows(next(iter(controls.values())))
    c0 = next(iter(controls.values()))
    table_top = c0.table.row(
        (0.0, 0.0, 0.0), c0.tail_effect, c0.extraction_time
    )  # Γ centred on the table top
    arm_rows = np.stack([rows[0], table_top]) if c0.table_on else rows[:1].copy()
    m = scene.model
    prep = Prepared(
        scene=scene,
        q_home=q_home,
        target=target,
        seds=ctx.model.packed(),
        params={mode: pack_params(cp) for mode, cp in controls.items()},
        controls=controls,
        rows=rows,
        points=points,
        envelope=ctx.envelope,
        whole_arm=cc.whole_arm,
        spheres=spheres,
        arm_params=pack_wholearm(dataclasses.replace(wp, motion=_motion(1, arm_rows.shape[0] - 1))),
        arm_rows=np.ascontiguousarray(arm_rows),
        joint_ids=np.asarray(spheres.joints, dtype=np.int64),
        scale_after=not cc.qp_limits,
        geom_link=tuple(
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) or str(g)
            for g in scene.moving_geoms
        ),
        posture_index=posture_index,
    )
    _CACHE[key] = prep
    _warmup(prep)
    return prep


_WARM = False


def _warmup(prep: Prepared) -> None:
    """Compile (or load from numba's cache) every kernel of the trial loop once per process,
    before worker processes are forked, so that workers do not each compile them."""
    global _WARM
    if _WARM:
        return
    sc = prep.scene
    m = sc.model
    d = mujoco.MjData(m)
    d.qpos[sc.qadr] = prep.q_home
    mujoco.mj_forward(m, d)
    J = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, J, None, sc.site)
    box = np.zeros(B_LEN)
    box[3] = 1.0
    est = np.zeros(B_LEN)
    predict_state(box, 0.001, est)
    predict_motion(box, 0.001, 0.04, 0.02, 0.0, est)  # a thrown ball's motion model
    ds = slice(int(sc.dadr[0]), int(sc.dadr[0]) + 7) if np.all(np.diff(sc.dadr) == 1) else sc.dadr
    qs = slice(int(sc.qadr[0]), int(sc.qadr[0]) + 7) if np.all(np.diff(sc.qadr) == 1) else sc.qadr
    arm = tuple(prep.arm_arrays(d))
    for mode in prep.params:
        buffers = tuple(prep.tick_buffers(mode, est.reshape(1, -1), len(prep.points)))
        arm_tick(d.site_xpos[sc.site], J[:, ds], d.qpos[qs], buffers, arm)
        boxes_tick(d.site_xpos[sc.site], J[:, ds], d.qpos[qs], buffers)
    q = prep.q_home.copy()
    advance_reference(
        q, np.zeros(7), 0.001, np.ascontiguousarray(sc.q_range[:, 0]), np.ascontiguousarray(sc.q_range[:, 1])
    )
    arm_contact(
        np.zeros((1, 2), dtype=np.int32), sc.moving_mask, sc.box_geom, sc.table_geom, np.zeros(m.ngeom, bool)
    )
    obstacle_contact(
        np.zeros((1, 2), dtype=np.int32), sc.moving_mask, sc.obstacle_mask, np.zeros(m.ngeom, bool)
    )
    bs = BoxSensing(dataclasses.replace(DodgeConfig().sensing, latency=0.0), np.random.default_rng(0))
    for i in range(12):
        bs.observe(i * 0.005, np.zeros(3), box[3:7].copy())
    _WARM = True
