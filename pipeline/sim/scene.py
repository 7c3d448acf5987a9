"""The dodge scene: a robot arm on a table and a box launched over the table at it.

Frames and facts (docs/simulation.md): the robot base frame is the world frame, the table top is
the plane ``z = 0``. The box (a free body, low friction so that it actually reaches the arm) has
its body frame at its geometric centre; its Γ reference point is on the table under the centre
(body offset ``(0, 0, -h/2)``).

Collision bits (contype / conaffinity): robot geoms 2 / 0, box 1 / 3, table 1 / 3. So the box
collides with the robot and the table, the robot with the table (its base stands just above it),
and the robot never with itself. ``Scene.moving_geoms`` are the geoms of bodies moved by a joint
of the controlled chain: a contact of one of them with the box or the table fails a trial.

:func:`build_scene` takes the robot as an MJCF string or file and the names of its joints and
end-effector site; it removes the robot's own actuators and adds a joint servo per named joint
(a position actuator with gain ``kp`` and a velocity actuator with gain ``kv``: torque
``kp (q_ref - q) + kv (qdot_ref - qdot)``, the joint PD a position-controlled arm runs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numba
import numpy as np

from pipeline.errors import DataError
from pipeline.geometry.body_frame import CAPSULE_QUAT
from pipeline.robots.geometry import is_collision_geom, moving_bodies

__all__ = [
    "Scene",
    "arm_contact",
    "build_scene",
    "launch_box",
    "obstacle_contact",
    "yaw_quaternion",
]


@dataclass(frozen=True)
class Scene:
    """A compiled scene and the indices the controller needs.

    ``qadr`` / ``dadr``: qpos / qvel addresses of the controlled joints (7,); ``site``: end-effector
    site id; ``box_body``, ``box_geom``, ``box_qadr`` (7 qpos of the free joint), ``box_dadr`` (6);
    ``table_geom``; ``moving_geoms``: collision geom ids of moving robot links; ``moving_mask``: (ngeom,)
    bool; ``act_pos`` / ``act_vel``: actuator ids of the position / velocity servos (7,);
    ``box_size``: full box dimensions (3,) [m]; ``q_range``: (7, 2) joint ranges [rad]; ``boxes``
    (body, geom, qpos address, qvel address) of every box, the first being ``box_*``;
    ``obstacle_mask`` (ngeom,) bool: the boxes' geoms and the table.
    """

    model: mujoco.MjModel
    qadr: np.ndarray
    dadr: np.ndarray
    site: int
    box_body: int
    box_geom: int
    box_qadr: int
    box_dadr: int
    table_geom: int
    moving_geoms: np.ndarray
    moving_mask: np.ndarray
    act_pos: np.ndarray
    act_vel: np.ndarray
    box_size: np.ndarray
    q_range: np.ndarray
    joint_names: tuple[str, ...]
    site_name: str
    boxes: tuple[tuple[int, int, int, int], ...] = ()
    obstacle_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def geom_body_names(self, geoms: np.ndarray) -> list[str]:
        """Names of the bodies the given geoms belong to (sorted, unique)."""
        m = self.model
        return sorted(
            {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) or "" for g in geoms}
        )


def yaw_quaternion(yaw: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by ``yaw`` [rad] about the world z axis."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _robot_spec(robot_xml: str | None, robot_path: str | Path | None) -> tuple[mujoco.MjSpec, str]:
    if robot_path is not None:
        p = Path(robot_path)
        where = str(p)
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise DataError(f"{p}: no such robot MJCF file") from None
        except (OSError, UnicodeDecodeError) as e:
            raise DataError(f"{p}: cannot read robot MJCF ({e})") from None
        try:
            spec = mujoco.MjSpec.from_file(str(p))
        except Exception as e:  # mujoco raises ValueError with the parser message
            raise DataError(f"{p}: not a valid MJCF model ({' '.join(str(e).split())})") from None
        del text
        return spec, where
    if robot_xml is None:
        from pipeline.sim.robot import lwr4_mjcf

        robot_xml = lwr4_mjcf()
    try:
        return mujoco.MjSpec.from_string(robot_xml), "robot MJCF"
    except Exception as e:
        raise DataError(f"robot MJCF: not a valid MJCF model ({' '.join(str(e).split())})") from None


def _check_robot(
    spec: mujoco.MjSpec,
    where: str,
    joints: tuple[str, ...],
    site: str,
    kp: tuple[float, ...],
    kv: tuple[float, ...],
) -> None:
    """Raise :class:`DataError` naming the file when a joint or the site is missing, a joint is
    not a 1-DoF hinge/slide, or the gains do not match the joints."""
    missing = [j for j in joints if spec.joint(j) is None]
    if missing:
        names = [j.name for j in spec.joints if j.name]
        raise DataError(
            f"{where}: no joint named {', '.join(map(repr, missing))} (joints in the file: "
            f"{', '.join(names) or 'none'}); name the robot's joints in [robot] joints of the dodge config"
        )
    for j in joints:
        if spec.joint(j).type not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            raise DataError(f"{where}: joint {j!r} is not a hinge or slide joint")
    if spec.site(site) is None:
        names = [s.name for s in spec.sites if s.name]
        raise DataError(
            f"{where}: no end-effector site named {site!r} (sites in the file: {', '.join(names) or 'none'})"
        )
    if len(kp) != len(joints) or len(kv) != len(joints):
        raise DataError(f"{where}: kp and kv need one gain per joint ({len(joints)})")


def _strip_robot(spec: mujoco.MjSpec) -> None:
    """Drop the robot's own actuators, sensors and keyframes; the robot's collision geoms collide
    with box and table only (contype 2, conaffinity 0); visual geoms (contype = conaffinity = 0)
    stay visual."""
    for a in list(spec.actuators):
        spec.delete(a)
    for s in list(spec.sensors):
        spec.delete(s)
    for k in list(spec.keys):
        spec.delete(k)
    for g in spec.geoms:
        if g.contype == 0 and g.conaffinity == 0:
            continue  # a visual geom (MuJoCo's rule, pipeline.robots.is_collision_geom) stays visual
        g.contype = 2
        g.conaffinity = 0


def _box_name(k: int) -> str:
    """Body name of box ``k`` (``box``, ``box1``, …); its geom is ``<name>_geom``, its joint ``<name>_free``."""
    return "box" if k == 0 else f"box{k}"


#: the slid object's kinds: a box geom, or a capsule geom lying on the table (a pole)
BOX_KINDS = ("box", "capsule")


def _object_geom(bg: mujoco.MjsGeom, kind: str, box_size: tuple[float, float, float]) -> None:
    """Shape the slid object's geom: a box of full dimensions ``box_size`` [m], or (``"capsule"``)
    a capsule lying along the body's y axis with ``box_size = (2r, 2(h + r), 2r)`` (radius r, half
    length h of its axis segment; the body frame of :mod:`pipeline.geometry.body_frame`)."""
    if kind == "capsule":
        r = box_size[0] / 2
        bg.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        bg.size = [r, max(box_size[1] / 2 - r, 0.0), 0.0]
        bg.quat = list(CAPSULE_QUAT)  # the capsule's axis (geom z) along the body's y
    else:
        bg.type = mujoco.mjtGeom.mjGEOM_BOX
        bg.size = [box_size[0] / 2, box_size[1] / 2, box_size[2] / 2]


def _add_table_and_box(
    spec: mujoco.MjSpec,
    box_size: tuple[float, float, float],
    box_mass: float,
    friction: float,
    n_boxes: int = 1,
    box_kind: str = "box",
) -> None:
    wb = spec.worldbody
    table = wb.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = [1.2, 1.2, 0.02]
    table.pos = [0.4, 0.0, -0.02]
    table.contype = 1
    table.conaffinity = 3
    table.friction = [friction, 0.005, 0.0001]
    table.rgba = [0.55, 0.45, 0.35, 1.0]

    for k in range(n_boxes):
        box = wb.add_body()
        box.name = _box_name(k)
        box.pos = [1.0, 1.0 - 0.5 * k, box_size[2] / 2]
        box.add_freejoint().name = f"{box.name}_free"
        bg = box.add_geom()
        bg.name = f"{box.name}_geom"
        _object_geom(bg, box_kind, box_size)
        bg.mass = box_mass
        bg.contype = 1
        bg.conaffinity = 3
        bg.friction = [friction, 0.005, 0.0001]
        bg.rgba = [0.2, 0.4, 0.85, 1.0] if k == 0 else [0.85, 0.45, 0.2, 1.0]


def _ball_instead_of_box(spec: mujoco.MjSpec, radius: float, mass: float, friction: float) -> None:
    """Make the first object a ball (a thrown object, :mod:`pipeline.sim.thrown`): its geom a sphere
    of ``radius`` [m] and ``mass`` [kg] with sliding ``friction``; the names stay the box's, so every
    box address of the :class:`Scene` is the ball's."""
    g = spec.geom(f"{_box_name(0)}_geom")
    g.type = mujoco.mjtGeom.mjGEOM_SPHERE
    g.size = [radius, 0.0, 0.0]
    g.mass = mass
    g.friction = [friction, 0.005, 0.0001]
    g.rgba = [0.9, 0.75, 0.1, 1.0]
    spec.body(_box_name(0)).pos = [1.0, 1.0, radius]


def _add_servos(
    spec: mujoco.MjSpec, joints: tuple[str, ...], kp: tuple[float, ...], kv: tuple[float, ...]
) -> None:
    """A position servo (gain kp) and a velocity servo (gain kv) per joint."""
    for prefix, gains in (("pos", kp), ("vel", kv)):
        for j, gain in zip(joints, gains, strict=True):
            a = spec.add_actuator()
            a.name = f"{prefix}_{j}"
            a.target = j
            a.trntype = mujoco.mjtTrn.mjTRN_JOINT
            if prefix == "pos":
                a.set_to_position(kp=float(gain))
            else:
                a.set_to_velocity(kv=float(gain))


def _moving_geoms(m: mujoco.MjModel, first_joint: int, box_geom: int, table_geom: int) -> np.ndarray:
    """Collision geoms of the bodies moved by the controlled chain
    (:func:`~pipeline.robots.geometry.moving_bodies`), the box and the table left out (visual geoms
    too: :func:`~pipeline.robots.geometry.is_collision_geom`)."""
    moving_body = moving_bodies(m, first_joint)
    return np.array(
        [
            g
            for g in range(m.ngeom)
            if moving_body[m.geom_bodyid[g]] and g not in (box_geom, table_geom) and is_collision_geom(m, g)
        ],
        dtype=np.int64,
    )


def _index(
    m: mujoco.MjModel,
    joints: tuple[str, ...],
    site: str,
    box_size: tuple[float, float, float],
    n_boxes: int = 1,
) -> Scene:
    """The :class:`Scene` of a compiled model: addresses and ids the controller needs."""
    obj = mujoco.mjtObj
    jid = [mujoco.mj_name2id(m, obj.mjOBJ_JOINT, j) for j in joints]
    box_geom = mujoco.mj_name2id(m, obj.mjOBJ_GEOM, "box_geom")
    box_joint = mujoco.mj_name2id(m, obj.mjOBJ_JOINT, "box_free")
    table_geom = mujoco.mj_name2id(m, obj.mjOBJ_GEOM, "table")
    moving_geoms = _moving_geoms(m, jid[0], box_geom, table_geom)
    mask = np.zeros(m.ngeom, dtype=bool)
    mask[moving_geoms] = True
    boxes = []
    obst = np.zeros(m.ngeom, dtype=bool)
    obst[table_geom] = True
    for k in range(n_boxes):
        nm = _box_name(k)
        bj = mujoco.mj_name2id(m, obj.mjOBJ_JOINT, f"{nm}_free")
        bgk = mujoco.mj_name2id(m, obj.mjOBJ_GEOM, f"{nm}_geom")
        obst[bgk] = True
        boxes.append(
            (mujoco.mj_name2id(m, obj.mjOBJ_BODY, nm), bgk, int(m.jnt_qposadr[bj]), int(m.jnt_dofadr[bj]))
        )
    q_range = np.array([m.jnt_range[i] for i in jid], dtype=float)
    for k, i in enumerate(jid):
        if not m.jnt_limited[i]:
            q_range[k] = (-math.pi, math.pi) if m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE else (-1.0, 1.0)
    return Scene(
        model=m,
        qadr=np.array([m.jnt_qposadr[i] for i in jid], dtype=np.int64),
        dadr=np.array([m.jnt_dofadr[i] for i in jid], dtype=np.int64),
        site=mujoco.mj_name2id(m, obj.mjOBJ_SITE, site),
        box_body=mujoco.mj_name2id(m, obj.mjOBJ_BODY, "box"),
        box_geom=box_geom,
        box_qadr=int(m.jnt_qposadr[box_joint]),
        box_dadr=int(m.jnt_dofadr[box_joint]),
        table_geom=table_geom,
        moving_geoms=moving_geoms,
        moving_mask=mask,
        act_pos=np.array(
            [mujoco.mj_name2id(m, obj.mjOBJ_ACTUATOR, f"pos_{j}") for j in joints], dtype=np.int64
        ),
        act_vel=np.array(
            [mujoco.mj_name2id(m, obj.mjOBJ_ACTUATOR, f"vel_{j}") for j in joints], dtype=np.int64
        ),
        box_size=np.asarray(box_size, dtype=float),
        q_range=q_range,
        joint_names=tuple(joints),
        site_name=site,
        boxes=tuple(boxes),
        obstacle_mask=obst,
    )


def build_scene(
    *,
    robot_xml: str | None = None,
    robot_path: str | Path | None = None,
    joints: tuple[str, ...] = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7"),
    site: str = "ee",
    kp: tuple[float, ...] = (3000, 3000, 2000, 2000, 800, 800, 300),
    kv: tuple[float, ...] = (120, 120, 80, 80, 30, 30, 10),
    box_size: tuple[float, float, float] = (0.11, 0.33, 0.23),
    box_mass: float = 0.5,
    friction: float = 0.03,
    timestep: float = 0.001,
    n_boxes: int = 1,
    box_kind: str = "box",
    ball: tuple[float, float, float] | None = None,
) -> Scene:
    """Compile robot + table + box into one model; check the named joints and site exist.
    ``ball``: (radius [m], mass [kg], friction): the first object is that ball instead of a box.

    ``box_kind``: ``"box"`` (default; a box geom of full dimensions ``box_size``) or ``"capsule"``
    (a pole lying on the table along the body's y axis, radius ``box_size[0] / 2`` and length
    ``box_size[1]``: the object of a capsule envelope, :class:`~pipeline.geometry.body_frame.BoxEnvelope`
    ``size``); the body origin is ``box_size[2] / 2`` above the table either way.

    Raises :class:`DataError` naming the robot file when a joint or the site is missing or a
    joint is not a 1-DoF hinge/slide.
    """
    spec, where = _robot_spec(robot_xml, robot_path)
    _check_robot(spec, where, joints, site, kp, kv)
    _strip_robot(spec)
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, -9.81]
    if box_kind not in BOX_KINDS:
        raise DataError(f"unknown slid object kind {box_kind!r} (expected one of {', '.join(BOX_KINDS)})")
    _add_table_and_box(spec, box_size, box_mass, friction, n_boxes, box_kind)
    if ball is not None:
        _ball_instead_of_box(spec, *ball)
        box_size = (2.0 * ball[0],) * 3  # resting centre height = the radius
    _add_servos(spec, joints, kp, kv)
    try:
        m = spec.compile()
    except Exception as e:
        raise DataError(f"{where}: the scene does not compile ({' '.join(str(e).split())})") from None
    return _index(m, joints, site, box_size, n_boxes)


def launch_box(
    scene: Scene,
    d: mujoco.MjData,
    position_xy: np.ndarray,
    yaw: float,
    velocity_xy: np.ndarray,
    spin: float,
    box: int = 0,
) -> None:
    """Put box ``box`` flat on the table at ``position_xy`` [m] with ``yaw`` [rad], moving with
    ``velocity_xy`` [m/s] and spinning at ``spin`` [rad/s] about the vertical."""
    a, v = (scene.box_qadr, scene.box_dadr) if box == 0 else scene.boxes[box][2:4]
    d.qpos[a : a + 3] = (position_xy[0], position_xy[1], scene.box_size[2] / 2 + 1e-4)
    d.qpos[a + 3 : a + 7] = yaw_quaternion(yaw)
    d.qvel[v : v + 3] = (velocity_xy[0], velocity_xy[1], 0.0)
    d.qvel[v + 3 : v + 6] = (0.0, 0.0, spin)  # local frame; local z = world z for a flat box


@numba.njit(cache=True)
def arm_contact(
    geoms: np.ndarray, mask: np.ndarray, box: int, table: int, hit: np.ndarray
) -> bool:  # pragma: no cover - compiled
    """Flag in ``hit`` (ngeom,) the moving robot geoms (``mask``) touching the box or the table among
    the contact pairs ``geoms`` (ncon, 2); True when there is one."""
    found = False
    for i in range(geoms.shape[0]):
        g1, g2 = geoms[i, 0], geoms[i, 1]
        if mask[g1] and (g2 == box or g2 == table):
            hit[g1] = True
            found = True
        elif mask[g2] and (g1 == box or g1 == table):
            hit[g2] = True
            found = True
    return found


@numba.njit(cache=True)
def obstacle_contact(
    geoms: np.ndarray, mask: np.ndarray, obstacle: np.ndarray, hit: np.ndarray
) -> bool:  # pragma: no cover - compiled
    """:func:`arm_contact` with any of several obstacles: ``obstacle`` (ngeom,) bool marks the boxes
    and the table (``Scene.obstacle_mask``)."""
    found = False
    for i in range(geoms.shape[0]):
        g1, g2 = geoms[i, 0], geoms[i, 1]
        if mask[g1] and obstacle[g2]:
            hit[g1] = True
            found = True
        elif mask[g2] and obstacle[g1]:
            hit[g2] = True
            found = True
    return found
