"""Was the arm threatened? The counterfactual of a trial and the physical limit of its dodge.

A dodge rate means something only over trials in which the object would have hit the arm had the
arm not dodged. :func:`assess_threat` answers that for one finished trial: the object's *true*
recorded path (every physics step, every object; a thrown ball's path after it first touched
the arm replaced by its free flight, :func:`free_flight`, so that a failed dodge is judged
against the throw and not against its bounce off the arm) swept against the arm's *nominal* motion, the
motion of the ``none`` mode without any object — for the hold task the arm at rest at its home
posture, for the reach task the joint path the controller follows when it sees no obstacle
(:func:`nominal_joint_path`, the same compiled tick in the ``none`` mode with an ideal servo).
The trial is ``threatened`` when a moving link's collision geometry comes within
``[threat] margin`` (default 0: contact) of an object: signed distances by MuJoCo's
``mj_geomDistance`` on a private ``MjData``, only at the steps where the bounding spheres come
close (a vectorised pre-filter), so that a trial pays a few ms for it.

The physical limit (:func:`limit_bound`) of a threatened trial: the link must have moved by at
least the deepest penetration ``δ`` of the nominal arm into the object (moving a body by ``s``
changes its distance to another by at most ``s``) by the time ``t_deep`` of that penetration,
starting from the nominal motion when the object is first seen (its launch plus the tracker's
latency). The point that must move is the nearest point of the geom's *core* to the object — a
sphere's centre, a capsule's axis segment (:func:`core_point`): a round geom's distance is its
core's less its radius, so a joint turning a capsule about its end cap's centre (the LWR's link 2
about the shoulder, where both joint 1's and joint 2's axes meet) moves its surface points but
not its surface there, and cannot get it out of an object passing over that cap. With that
point's speed bounded by ``V = max_s |Σ_i J_i (q̇max_i + |q̇nom_i|) s_i|``
and its acceleration by ``A = max_s |Σ_i J_i q̈max_i s_i|`` over the sign vectors ``s ∈ {−1, 1}⁷``
(the exact largest point speed over the box of joint rates: the farthest vertex of its zonotope;
``J_i`` the columns of the point's position Jacobian at the nominal posture; ``q̈max`` =
``[control] accel_limit`` when the controller has one, else ``[threat] joint_accel_deg``), the
time it needs is at least
``t_need = sqrt(2 δ / A)`` when ``δ ≤ V² / (2A)``, else ``δ / V + V / (2A)``; the time it had is
``t_had = t_deep − t_seen``. ``margin = t_had − t_need``: a dodge is *feasible* (not ruled out)
when it is ≥ 0. Every link geom the nominal arm pushes into an object must be out of it at every
step it would be in (each step its own ``δ``, ``t`` and core point, the joints at their limits
for it alone): the trial's margin is the smallest of these, and that geom's link is the one
reported. A joint whose rotation maps the link's geom onto itself does not move the geom at
all, however fast its points go (:func:`own_roll_joint`: the base column about joint 1, the LWR's
and iiwa's roll links 3, 5, 7 about their own joints, a sphere about an axis through its centre):
its column is dropped from ``J`` (exact in every posture, that joint's axis being fixed in the
link's frame); a link with no joint left to move it cannot dodge (``need`` =
:data:`NEED_CAP`). It is a lower bound in the local-Jacobian sense (the Jacobian at the nominal
posture, not along the escape), i.e. an optimistic test of feasibility.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from pipeline.avoidance.modes import AvoidanceMode

__all__ = [
    "ThreatResult",
    "assess_threat",
    "core_point",
    "free_flight",
    "limit_bound",
    "nominal_joint_path",
    "nominal_link_spheres",
    "stopping_time",
]

#: [s] the longest ``need`` recorded: no joint is left that moves the link (a column turning about
#: its own axis moves its surface points, not its surface), the time is unbounded
NEED_CAP = 1000.0
#: [m] extra slack of the bounding-sphere pre-filter (covers a link's motion between samples)
_SLACK = 0.02


@dataclass(frozen=True)
class ThreatResult:
    """The counterfactual of one trial (``trial/1`` ``threatened`` and ``threat``).

    ``threatened``: the nominal arm came within ``margin`` of an object; ``clearance`` [m] the
    smallest signed distance of the nominal arm to any object (capped at the pre-filter's reach:
    a large value means "far"); ``time`` [s] the first step at or below the margin (None: not
    threatened); ``link`` the binding link (body name): of the links the nominal arm pushes into an
    object, the one with the smallest margin; ``depth`` [m] its deepest penetration, ``t_deep`` [s]
    when; ``need``, ``had``, ``margin`` [s] of :func:`limit_bound` for it (None when not
    threatened)."""

    threatened: bool
    clearance: float
    time: float | None = None
    link: str | None = None
    depth: float | None = None
    t_deep: float | None = None
    need: float | None = None
    had: float | None = None
    margin: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "clearance": self.clearance,
            "time": self.time,
            "link": self.link,
            "depth": self.depth,
            "t_deep": self.t_deep,
            "need": self.need,
            "had": self.had,
            "margin": self.margin,
        }


def stopping_time(distance: float, speed: float, accel: float) -> float:
    """Least time [s] to cover ``distance`` [m] from rest with speed ≤ ``speed`` [m/s] and
    acceleration ≤ ``accel`` [m/s²] (accelerate, then cruise): ``sqrt(2 d / a)`` while
    ``d ≤ v² / (2a)``, else ``d / v + v / (2a)``; inf when ``speed`` or ``accel`` is 0."""
    if distance <= 0:
        return 0.0
    if speed <= 0 or accel <= 0:
        return math.inf
    if distance <= speed * speed / (2.0 * accel):
        return math.sqrt(2.0 * distance / accel)
    return distance / speed + speed / (2.0 * accel)


def nominal_joint_path(
    prep: Any, ctx: Any, spec: Any, times: np.ndarray, obstacles: tuple[str, ...]
) -> np.ndarray:
    """The arm's nominal joint path (T, 7) [rad] at ``times`` (T,) [s], increasing from 0.

    Hold: the home posture throughout. Reach: from the start posture, the controller of
    :class:`~pipeline.controller.controller.Controller` in the ``none`` mode (the SEDS field, speed cap,
    whole-arm bounds; no obstacle seen) with an ideal servo (``q = q_ref``), ticked at the spacing
    of ``times`` (the trial's record spacing; its Euler steps stay within a few mm of the 1 kHz
    loop at the capped 0.3 m/s)."""
    times = np.asarray(times, float)
    if spec.task != "reach":
        return np.broadcast_to(prep.q_home, (len(times), 7)).copy()
    from pipeline.controller.controller import Controller
    from pipeline.sim.reach import start_posture

    dt = float(times[1] - times[0]) if len(times) > 1 else 1e-3
    ctrl = Controller(prep, AvoidanceMode.NONE, ctx.config.sensing, dt, obstacles)
    q = start_posture(prep.scene, np.asarray(spec.start), prep.q_home)
    out = np.empty((len(times), 7))
    for k, t in enumerate(times):
        out[k] = q
        ctrl.tick(float(t), q)
        assert ctrl.q_ref is not None
        q = ctrl.q_ref.copy()
    return out


def nominal_link_spheres(
    prep: Any, sensing: Any, start: np.ndarray, dt: float = 0.01, horizon: float = 30.0, tol: float = 0.002
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
    """The arm's covering spheres along the nominal reach from ``start`` (3,) [m]: times (K,) [s]
    every ``dt``, centres (K, S, 3) [m, world], radii (S,) [m] and link names (S,) of
    :class:`~pipeline.controller.wholearm.ArmSpheres`; the motion of :func:`nominal_joint_path` (the
    ``none`` mode's controller with an ideal servo) until the flange is within ``tol`` of the
    target or ``horizon`` has passed."""
    from pipeline.controller.controller import Controller
    from pipeline.sim.reach import start_posture

    sc = prep.scene
    m = sc.model
    ctrl = Controller(prep, AvoidanceMode.NONE, sensing, dt, ("box",))
    q = start_posture(sc, np.asarray(start, float), prep.q_home)
    sp = prep.spheres.spheres
    body = sp[:, 0].astype(np.int64)
    d = mujoco.MjData(m)
    out, times = [], []
    for k in range(round(horizon / dt) + 1):
        d.qpos[sc.qadr] = q
        mujoco.mj_kinematics(m, d)
        out.append(d.xpos[body] + np.einsum("sij,sj->si", d.xmat[body].reshape(-1, 3, 3), sp[:, 2:5]))
        times.append(k * dt)
        if np.linalg.norm(d.site_xpos[sc.site] - prep.target) <= tol:
            break
        ctrl.tick(k * dt, q)
        assert ctrl.q_ref is not None
        q = ctrl.q_ref.copy()
    names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b)) or str(b) for b in body)
    return np.array(times), np.array(out), sp[:, 5].copy(), names


def free_flight(
    poses: np.ndarray, touched: np.ndarray, flying: np.ndarray, dt: float, gravity: float, floor: float
) -> np.ndarray:
    """The objects' true paths ``poses`` (S, nb, 7) with every flying object's path after it first
    touched the arm (``touched`` (nb,) its step, < 0: never) replaced by its free flight: from the
    pose at that step on with the velocity of the step before (no contact force acted yet) under
    ``gravity`` [m/s², signed, along z] until its centre comes down to ``floor`` [m] (where it then
    stays; a ball's bounce or roll after landing is not modelled). Without this, the arm that was
    hit would have deflected the object, and the counterfactual of a failed trial would see the
    object's bounce off the moving arm instead of the path that threatened the nominal one.
    ``flying`` (nb,) bool marks the objects this applies to (a thrown ball; a box sliding on the
    table keeps its recorded path). A new array; ``poses`` is not changed."""
    out = np.array(poses, dtype=float, copy=True)
    S = out.shape[0]
    for b in range(out.shape[1]):
        c = int(touched[b])
        if not flying[b] or c < 1 or c >= S - 1:
            continue
        v = (out[c, b, :3] - out[c - 1, b, :3]) / dt
        tau = np.arange(1, S - c) * dt
        path = out[c, b, :3][None, :] + v[None, :] * tau[:, None]
        path[:, 2] += 0.5 * gravity * tau**2
        down = np.flatnonzero(path[:, 2] < floor)
        if down.size:  # landed: it stays where it came down
            path[down[0] :] = path[down[0]]
            path[down[0] :, 2] = floor
        out[c + 1 :, b, :3] = path
        out[c + 1 :, b, 3:] = out[c, b, 3:]
    return out


def _joint_speeds(q: np.ndarray, dt: float) -> np.ndarray:
    """|q̇| (T, 7) [rad/s] of a sampled path by finite differences."""
    if len(q) < 2:
        return np.zeros_like(q)
    return np.abs(np.gradient(q, dt, axis=0))


#: every sign vector of 7 joints (128, 7): the vertices of the joint-rate box
_SIGNS = np.array(np.meshgrid(*[[-1.0, 1.0]] * 7, indexing="ij")).reshape(7, -1).T


def _zonotope_radius(M: np.ndarray) -> float:
    """The largest ``|M s|`` over ``s`` in the unit box [−1, 1]⁷: the fastest the point can move
    when each joint ``i`` may go at most at the rate that scales column ``i`` of ``M`` (3, 7)
    (the box's image is a zonotope, its farthest point a vertex)."""
    return float(np.max(np.linalg.norm(_SIGNS @ M.T, axis=1)))


def own_roll_joint(scene: Any, d: Any, geom: int, tol: float = 1e-6) -> int | None:
    """The index (into the controlled joints) of the joint that turns ``geom``'s body directly (no
    joint between them) when that rotation maps the geom onto itself: a sphere centred on the
    joint's axis, or a capsule / cylinder whose axis is the joint's axis (``d``: kinematics of the
    posture; ``tol`` [m, rad]). The joint's axis is then fixed in the body's frame, so the geom is
    invariant under it in every posture: that joint cannot move the geom at all (a column turning
    about its own axis). None otherwise."""
    m = scene.model
    b = int(m.geom_bodyid[geom])
    while m.body_jntnum[b] == 0 and b > 0:  # a body welded to its parent turns with its joint
        b = int(m.body_parentid[b])
    if m.body_jntnum[b] != 1:
        return None
    j = int(m.body_jntadr[b])
    qadr = [int(a) for a in scene.qadr]
    if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or int(m.jnt_qposadr[j]) not in qadr:
        return None
    axis, anchor = d.xaxis[j], d.xanchor[j]
    if np.linalg.norm(np.cross(d.geom_xpos[geom] - anchor, axis)) > tol:
        return None
    kind = int(m.geom_type[geom])
    if kind != mujoco.mjtGeom.mjGEOM_SPHERE:
        if kind not in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
            return None
        if np.linalg.norm(np.cross(d.geom_xmat[geom].reshape(3, 3)[:, 2], axis)) > tol:
            return None
    return qadr.index(int(m.jnt_qposadr[j]))


def core_point(m: Any, d: Any, geom: int, point: np.ndarray) -> np.ndarray:
    """The point of ``geom``'s core nearest to ``point`` (3,) [m, world] on its surface: a sphere's
    centre, the nearest point of a capsule's axis segment; ``point`` itself for any other kind.
    A round geom is its core grown by its radius, so its signed distance to an object is the
    core's distance less the radius, and that distance grows by at most how far the core's nearest
    point moves (not the surface point: a capsule turning about its end cap's centre moves its
    surface points and not its surface)."""
    kind = int(m.geom_type[geom])
    c = d.geom_xpos[geom]
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return c.copy()
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        axis = d.geom_xmat[geom].reshape(3, 3)[:, 2]
        h = float(m.geom_size[geom, 1])
        s = float(np.clip(np.dot(np.asarray(point, float) - c, axis), -h, h))
        return c + s * axis
    return np.asarray(point, float).copy()


def limit_bound(
    scene: Any,
    q: np.ndarray,
    qdot_nominal: np.ndarray,
    point: np.ndarray,
    body: int,
    depth: float,
    qdot_max: np.ndarray,
    qddot_max: float,
    geom: int | None = None,
    data: Any = None,
) -> float:
    """Least time [s] (module docstring) for the point ``point`` (3,) [m, world] of ``body`` at
    joint posture ``q`` (7,) to move ``depth`` [m]: joint speeds ≤ ``qdot_max`` (7,) [rad/s] plus the
    nominal ``qdot_nominal`` (7,), accelerations ≤ ``qddot_max`` [rad/s²]. ``geom``: the link's
    geom the point lies on: the speed is that of its core's nearest point (:func:`core_point`), and
    a joint that leaves it invariant (:func:`own_roll_joint`) does not count (the time is capped
    at :data:`NEED_CAP` when no joint is left that moves it). ``data``: an ``MjData`` whose
    kinematics (``mj_kinematics``, ``mj_comPos``) are already those of ``q`` (a caller bounding
    many points of one posture); None: a private one."""
    m = scene.model
    d = data
    if d is None:
        d = mujoco.MjData(m)
        d.qpos[scene.qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
    if geom is not None:
        point = core_point(m, d, int(geom), point)
    jp = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jp, None, np.asarray(point, float), int(body))
    Jp = jp[:, scene.dadr].copy()
    if geom is not None and (still := own_roll_joint(scene, d, int(geom))) is not None:
        Jp[:, still] = 0.0  # its rotation maps the geom onto itself
    v = _zonotope_radius(Jp * (np.asarray(qdot_max, float) + np.abs(qdot_nominal))[None, :])
    a = _zonotope_radius(Jp * float(qddot_max))
    return min(stopping_time(depth, v, a), NEED_CAP)


class _Sweep:
    """The signed distances of :func:`assess_threat`: the nominal arm (postures ``q_rec`` every
    ``every`` steps; ``static``: one posture) against the objects' ``poses``; it keeps the smallest
    signed distance (:attr:`best` [m]) and every sample at or below ``margin`` (:attr:`hits`)."""

    def __init__(
        self,
        m: Any,
        sc: Any,
        poses: np.ndarray,
        q_rec: np.ndarray,
        every: int,
        static: bool,
        margin: float,
        cut: float,
        moving: np.ndarray,
        geoms: list[int],
        qadrs: list[int],
    ) -> None:
        self.m, self.sc, self.poses, self.q_rec, self.every = m, sc, poses, q_rec, every
        self.static, self.margin, self.cut, self.moving = static, margin, cut, moving
        self.geoms, self.qadrs = geoms, qadrs
        self.d = mujoco.MjData(m)
        self.fromto = np.zeros(6)
        self._moving = [int(g) for g in moving]
        # the objects' poses (7 qpos entries each) in one index
        self._pose_index = np.array([np.arange(a, a + 7) for a in qadrs], dtype=np.int64).reshape(
            len(qadrs), 7
        )
        if static:  # the one posture, set once (nothing else writes this MjData's arm)
            self.d.qpos[sc.qadr] = q_rec[0]
        self.best = math.inf
        #: every sample at which the nominal arm's geom is within ``margin`` of an object:
        #: (signed distance, geom, step, object, point on the link)
        self.hits: list[tuple[float, int, int, int, np.ndarray]] = []

    def _posture(self, s: int) -> np.ndarray:
        """The nominal posture at step ``s`` (linear between the record samples)."""
        q_rec, every = self.q_rec, self.every
        if self.static:
            return q_rec[0]
        k0 = min(s // every, len(q_rec) - 1)
        k1 = min(k0 + 1, len(q_rec) - 1)
        w = (s - k0 * every) / every if k1 > k0 else 0.0
        return (1.0 - w) * q_rec[k0] + w * q_rec[k1]

    def at(self, s: int, b: int, gaps: np.ndarray) -> float:
        """Smallest signed distance [m] at step ``s`` of object ``b`` to the moving geoms whose
        pre-filter gap ``gaps`` (G,) is within the cut."""
        m, d = self.m, self.d
        if not self.static:
            d.qpos[self.sc.qadr] = self._posture(s)
        d.qpos[self._pose_index] = self.poses[s]
        mujoco.mj_kinematics(m, d)
        low = math.inf
        geom, distmax, fromto, moving = self.geoms[b], self.cut + 0.05, self.fromto, self._moving
        for gi in (gaps <= self.cut).nonzero()[0].tolist():
            g = moving[gi]
            dist = mujoco.mj_geomDistance(m, d, g, geom, distmax, fromto)
            low = min(low, dist)
            if dist <= self.margin:
                self.hits.append((float(dist), g, s, b, fromto[:3].copy()))
        self.best = min(self.best, low)
        return low

    def object(self, b: int, idx: np.ndarray, gap: np.ndarray, dt: float) -> None:
        """Sweep object ``b`` over the steps ``idx`` (its launched steps; ``gap`` (n, G) [m] the
        pre-filter's bounding-sphere gaps): coarse to fine, every ``every``-th step near the arm
        first, the steps between two samples only where a sample is within ``margin + (object
        speed + 2 m/s) x spacing`` (a Lipschitz bound: nothing between can come closer)."""
        near = np.flatnonzero(np.min(gap, axis=1) <= self.cut)
        if near.size == 0:
            return
        every = self.every
        vel = np.linalg.norm(np.diff(self.poses[:, b, :3], axis=0), axis=1) / dt
        v_max = (float(np.max(vel)) if vel.size else 0.0) + 2.0
        on_grid = idx[near] % every == 0
        reach = self.margin + v_max * every * dt
        fine = np.zeros(self.poses.shape[0] + every, dtype=bool)  # the steps within a sample of a close one
        for j in near[on_grid].tolist():
            s0 = int(idx[j])
            if self.at(s0, b, gap[j]) <= reach:
                fine[max(s0 - every + 1, 0) : s0 + every] = True
        between = near[~on_grid]
        for j in between[fine[idx[between]]].tolist():  # in step order (idx increases)
            self.at(int(idx[j]), b, gap[j])


def assess_threat(
    prep: Any,
    ctx: Any,
    spec: Any,
    poses: np.ndarray,
    launch: np.ndarray,
    dt: float,
    record_dt: float,
    obstacles: tuple[str, ...],
) -> ThreatResult:
    """The counterfactual of a trial (module docstring): ``poses`` (S, nb, 7) the objects' true
    poses (position [m], quaternion w x y z) at every physics step ``dt`` [s] from 0; ``launch``
    (nb,) [s] each object's launch time (steps before it are not swept; the object is first seen
    the tracker's latency later); ``record_dt`` [s] the spacing of the nominal joint path."""
    cfg = ctx.config
    tc = cfg.threat
    sc = prep.scene
    m = sc.model
    S, nb = poses.shape[0], poses.shape[1]
    if S == 0:
        return ThreatResult(False, math.inf)
    t_steps = np.arange(S) * dt
    every = max(1, round(record_dt / dt))
    t_rec = t_steps[::every]
    q_rec = nominal_joint_path(prep, ctx, spec, t_rec, obstacles)
    qd_rec = _joint_speeds(q_rec, record_dt)
    moving = np.asarray(sc.moving_geoms, dtype=np.int64)
    geoms = [sc.box_geom if k == 0 else sc.boxes[k][1] for k in range(nb)]
    qadrs = [sc.box_qadr if k == 0 else sc.boxes[k][2] for k in range(nb)]
    d = mujoco.MjData(m)  # the pre-filter's kinematics
    rb = m.geom_rbound
    reach_cut = tc.margin + _SLACK
    # the nominal arm's geom centres at the record samples (the pre-filter's reference)
    static = spec.task != "reach"
    n_rec = 1 if static else len(t_rec)
    centres = np.empty((n_rec, len(moving), 3))
    for k in range(n_rec):
        d.qpos[sc.qadr] = q_rec[k]
        mujoco.mj_kinematics(m, d)
        centres[k] = d.geom_xpos[moving]
    move = 0.0 if static else 2.0 * every * dt  # [m] a link at <= 2 m/s between two samples
    rec_of_step = np.minimum(np.arange(S) // every, len(t_rec) - 1)
    sw = _Sweep(m, sc, poses, q_rec, every, static, tc.margin, reach_cut, moving, geoms, qadrs)
    for b in range(nb):
        idx = np.flatnonzero(t_steps >= launch[b] - 1e-12)
        if idx.size == 0:
            continue
        C = centres[0 if static else rec_of_step[idx]]  # (n, G, 3) or (G, 3)
        gap = np.linalg.norm(poses[idx, b, None, :3] - C, axis=-1) - rb[moving][None, :] - rb[geoms[b]]
        sw.object(b, idx, gap - move, dt)
    best = sw.best
    if not sw.hits:
        return ThreatResult(False, float(best) if math.isfinite(best) else reach_cut + 0.05)
    first_hit = float(min(h[2] for h in sw.hits) * dt)
    # every geom the nominal arm pushes into an object must be out of it at every step it would
    # be in (a link of two geoms: both; the shallow entry as well as the deepest point); the
    # tightest step binds
    qdmax = np.radians(np.asarray(cfg.robot.speed_limits_deg, float)) * cfg.control.speed_margin
    # the arm's acceleration limit: the controller's own where it has one, else [threat]'s assumption
    accel = cfg.control.accel_limit if cfg.control.accel_limit > 0 else math.radians(tc.joint_accel_deg)
    bound: tuple[float, float, float, float, float, int] | None = None  # margin, need, had, depth, t, body
    dk = mujoco.MjData(m)  # the bound's kinematics, one posture at a time
    posed = -1
    rec_of = (lambda step: 0) if static else (lambda step: int(rec_of_step[step]))  # hold: one posture
    for dist, geom, step, b, pt in sorted(sw.hits, key=lambda h: rec_of(h[2])):
        body = int(m.geom_bodyid[geom])
        depth = max(tc.margin - dist, 0.0)
        t_deep = float(t_steps[step])
        kr = rec_of(step)
        if kr != posed:
            dk.qpos[sc.qadr] = q_rec[kr]
            mujoco.mj_kinematics(m, dk)
            mujoco.mj_comPos(m, dk)
            posed = kr
        need = limit_bound(sc, q_rec[kr], qd_rec[kr], pt, body, depth, qdmax, accel, geom, data=dk)
        had = t_deep - (float(launch[b]) + cfg.sensing.latency)
        if bound is None or had - need < bound[0]:
            bound = (had - need, need, had, depth, t_deep, body)
    assert bound is not None
    margin, need, had, depth, t_deep, body = bound
    link = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, body) or str(body)
    return ThreatResult(
        True,
        float(best),
        time=first_hit,
        link=link,
        depth=float(depth),
        t_deep=t_deep,
        need=float(need),
        had=float(had),
        margin=float(margin),
    )
