"""The live view's scene, built from plain data: an arm's collision geometry, Γ-envelopes, frames.

Pure functions (no threads, no sockets): :mod:`pipeline.runtime.live` calls them off the control
path and logs what they return on Foxglove channels.

Frames (Foxglove's 3D panel resolves them through ``foxglove.FrameTransforms``):

- ``world``: the arm's base frame (the MJCF world frame); the table and the target live in it;
- one frame per robot body, named as the body in the MJCF (``link1``, …): each collision geom is
  one entity in its body's frame, posed by the geom's ``geom_pos``/``geom_quat``;
- ``obstacle/<name>``: the Γ frame of a tracked obstacle (its reference point ``c`` and rotation
  ``R``): the η-scaled envelope surface is a triangle mesh in it, fixed, so only the transform moves.

Units: metres, unit quaternions; MuJoCo's are ``w x y z``, Foxglove's ``x y z w`` (converted here).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)

from pipeline.errors import DataError
from pipeline.robots.geometry import is_collision_geom

__all__ = [
    "WORLD",
    "GeomView",
    "ObstacleView",
    "decimate_mesh",
    "envelope_mesh",
    "geom_entity",
    "model_geoms",
    "obstacle_frame",
    "robot_bodies",
]

#: the root frame of every transform (the arm's base frame)
WORLD = "world"
#: faces kept of a mesh geom before it is decimated (vertex clustering)
MAX_MESH_FACES = 2000

_ROBOT_RGBA = (0.62, 0.66, 0.72, 1.0)
_TABLE_RGBA = (0.55, 0.45, 0.35, 1.0)
_BOX_RGBA = (0.85, 0.33, 0.10, 0.9)
_ENVELOPE_RGBA = (0.95, 0.60, 0.10, 0.25)

_G = mujoco.mjtGeom


def obstacle_frame(name: str) -> str:
    """Frame id of obstacle ``name``'s Γ frame."""
    return f"obstacle/{name}"


def timestamp(ns: int) -> Timestamp:
    """A Foxglove timestamp of ``ns`` nanoseconds since the epoch."""
    return Timestamp(int(ns // 1_000_000_000), int(ns % 1_000_000_000))


def color(rgba: Sequence[float]) -> Color:
    r, g, b, a = (float(v) for v in rgba)
    return Color(r=r, g=g, b=b, a=a)


def pose(pos: Sequence[float] | np.ndarray, quat_wxyz: Sequence[float] | np.ndarray) -> Pose:
    """A Foxglove pose from a position [m] and a MuJoCo quaternion ``w x y z``."""
    p = [float(v) for v in pos]
    w, x, y, z = (float(v) for v in quat_wxyz)
    return Pose(position=Vector3(x=p[0], y=p[1], z=p[2]), orientation=Quaternion(x=x, y=y, z=z, w=w))


def points(xyz: np.ndarray) -> list[Point3]:
    return [Point3(x=x, y=y, z=z) for x, y, z in np.asarray(xyz, dtype=float).tolist()]


# --------------------------------------------------------------------------- geometry of a model


@dataclass(frozen=True)
class GeomView:
    """One collision geom to draw: MuJoCo ``kind`` (``mjtGeom``), ``size`` (``geom_size``) [m],
    ``pos`` (3,) [m] and ``quat`` (4,) ``w x y z`` in the frame ``frame`` (its body), ``rgba``;
    meshes: ``vertices`` (V, 3) [m] and ``faces`` (F, 3) in the geom frame (decimated)."""

    geom: int
    name: str
    frame: str
    kind: int
    size: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    rgba: tuple[float, float, float, float]
    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int, prefix: str) -> str:
    return mujoco.mj_id2name(model, obj, i) or f"{prefix}{i}"


def robot_bodies(model: mujoco.MjModel) -> np.ndarray:
    """(nbody,) bool: the bodies of the arm(s): every subtree under the world body that holds a
    hinge or slide joint (free bodies such as thrown boxes and static bodies are not robots)."""
    top = np.zeros(model.nbody, dtype=np.int64)
    for b in range(1, model.nbody):
        k = b
        while int(model.body_parentid[k]) != 0:
            k = int(model.body_parentid[k])
        top[b] = k
    articulated = set()
    for j in range(model.njnt):
        if int(model.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            articulated.add(int(top[model.jnt_bodyid[j]]))
    mask = np.array([b > 0 and int(top[b]) in articulated for b in range(model.nbody)])
    if not mask.any():
        raise DataError("the model has no articulated body (no hinge or slide joint): no arm to show")
    return mask


def decimate_mesh(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering decimation: merge the vertices in each cell of a cubic grid (coarser until
    at most ``max_faces`` faces remain), drop collapsed and repeated faces. Returns (V', 3), (F', 3)."""
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(faces, dtype=np.int64)
    if len(F) <= max_faces:
        return V, F
    extent = float(np.max(np.ptp(V, axis=0))) or 1.0
    cells = max(2, int(np.sqrt(max_faces)))
    while True:
        h = extent / cells
        key = np.floor((V - V.min(axis=0)) / h).astype(np.int64)
        _, inverse = np.unique(key, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        n = int(inverse.max()) + 1
        newV = np.zeros((n, 3))
        np.add.at(newV, inverse, V)
        newV /= np.bincount(inverse, minlength=n)[:, None]
        nf = inverse[F]
        keep = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])
        nf = nf[keep]
        if len(nf):
            _, first = np.unique(np.sort(nf, axis=1), axis=0, return_index=True)
            nf = nf[np.sort(first)]
        if len(nf) <= max_faces or cells <= 2:
            return newV, nf
        cells = max(2, int(cells / 1.4))


def model_geoms(
    model: mujoco.MjModel, *, max_faces: int = MAX_MESH_FACES
) -> tuple[list[GeomView], list[GeomView]]:
    """The collision geoms of the robot bodies (:func:`robot_bodies`) and the static collision geoms
    of the world body (the table; planes and height fields are left out), as (robot, world).

    Visual-only geoms (``contype = conaffinity = 0``) are skipped; meshes carry their vertices and
    faces (decimated to ``max_faces``). Raises :class:`DataError` when the robot has no geom."""
    robot = robot_bodies(model)
    out_robot: list[GeomView] = []
    out_world: list[GeomView] = []
    drawable = {int(_G.mjGEOM_BOX), int(_G.mjGEOM_SPHERE), int(_G.mjGEOM_ELLIPSOID)}
    drawable |= {int(_G.mjGEOM_CYLINDER), int(_G.mjGEOM_CAPSULE), int(_G.mjGEOM_MESH)}
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        kind = int(model.geom_type[g])
        if not is_collision_geom(model, g) or kind not in drawable or not (robot[b] or b == 0):
            continue
        verts = np.zeros((0, 3))
        faces = np.zeros((0, 3), dtype=np.int64)
        if kind == int(_G.mjGEOM_MESH):
            m = int(model.geom_dataid[g])
            va, vn = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            fa, fn = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
            verts, faces = decimate_mesh(
                np.array(model.mesh_vert[va : va + vn], dtype=float),
                np.array(model.mesh_face[fa : fa + fn], dtype=np.int64),
                max_faces,
            )
        rgba = tuple(float(v) for v in model.geom_rgba[g])
        view = GeomView(
            geom=g,
            name=_name(model, mujoco.mjtObj.mjOBJ_GEOM, g, "geom"),
            frame=WORLD if b == 0 else _name(model, mujoco.mjtObj.mjOBJ_BODY, b, "body"),
            kind=kind,
            size=np.array(model.geom_size[g], dtype=float),
            pos=np.array(model.geom_pos[g], dtype=float),
            quat=np.array(model.geom_quat[g], dtype=float),
            rgba=rgba if rgba[3] > 0 else (_ROBOT_RGBA if b else _TABLE_RGBA),  # type: ignore[arg-type]
            vertices=verts,
            faces=faces,
        )
        (out_robot if b else out_world).append(view)
    if not out_robot:
        raise DataError("the robot bodies have no collision geom (contype = conaffinity = 0 everywhere)")
    return out_robot, out_world


def geom_entity(view: GeomView, ts: Timestamp, prefix: str = "geom") -> SceneEntity:
    """One scene entity for one geom (a capsule is a cylinder and two spheres)."""
    s = view.size
    c = color(view.rgba)
    p = pose(view.pos, view.quat)
    kw: dict[str, Any] = {}
    k = view.kind
    if k == int(_G.mjGEOM_BOX):
        kw["cubes"] = [CubePrimitive(pose=p, size=Vector3(x=2 * s[0], y=2 * s[1], z=2 * s[2]), color=c)]
    elif k == int(_G.mjGEOM_SPHERE):
        kw["spheres"] = [SpherePrimitive(pose=p, size=Vector3(x=2 * s[0], y=2 * s[0], z=2 * s[0]), color=c)]
    elif k == int(_G.mjGEOM_ELLIPSOID):
        kw["spheres"] = [SpherePrimitive(pose=p, size=Vector3(x=2 * s[0], y=2 * s[1], z=2 * s[2]), color=c)]
    elif k in (int(_G.mjGEOM_CYLINDER), int(_G.mjGEOM_CAPSULE)):
        d = 2 * s[0]
        kw["cylinders"] = [
            CylinderPrimitive(
                pose=p, size=Vector3(x=d, y=d, z=2 * s[1]), bottom_scale=1.0, top_scale=1.0, color=c
            )
        ]
        if k == int(_G.mjGEOM_CAPSULE):
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, view.quat)
            axis = R.reshape(3, 3)[:, 2] * s[1]
            kw["spheres"] = [
                SpherePrimitive(
                    pose=pose(view.pos + sgn * axis, view.quat), size=Vector3(x=d, y=d, z=d), color=c
                )
                for sgn in (-1.0, 1.0)
            ]
    elif k == int(_G.mjGEOM_MESH):
        kw["triangles"] = [
            TriangleListPrimitive(
                pose=p, points=points(view.vertices), color=c, indices=view.faces.reshape(-1).tolist()
            )
        ]
    else:  # model_geoms never yields another kind
        raise DataError(f"geom {view.name!r}: type {k} cannot be drawn")
    return SceneEntity(timestamp=ts, frame_id=view.frame, id=f"{prefix}/{view.name}", frame_locked=True, **kw)


# --------------------------------------------------------------------------- Γ-envelopes


@dataclass(frozen=True)
class ObstacleView:
    """A tracked obstacle to draw: ``name``; its Γ-function's half axes ``a`` (3,) [m], even powers
    ``p`` (3,) and safety factors ``eta`` (3,) (``Γ(x̃) = Σ (x̃_i/(η_i a_i))^{p_i}``, x̃ in its Γ
    frame); ``size`` (3,) [m]: full edge lengths of the box itself (centred in the Γ frame) or None."""

    name: str
    half_axes: tuple[float, float, float]
    powers: tuple[int, int, int] = (2, 2, 2)
    eta: tuple[float, float, float] = (1.0, 1.0, 1.0)
    size: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        a, p, e = (np.asarray(v, dtype=float) for v in (self.half_axes, self.powers, self.eta))
        if a.shape != (3,) or p.shape != (3,) or e.shape != (3,):
            raise DataError(f"obstacle {self.name!r}: half_axes, powers and eta need 3 values each")
        if not (np.all(a > 0) and np.all(e >= 1) and np.all(p >= 2) and np.all(p % 2 == 0)):
            raise DataError(
                f"obstacle {self.name!r}: need half axes > 0 [m], η >= 1 and even powers >= 2, "
                f"got a={a.tolist()}, η={e.tolist()}, p={p.tolist()}"
            )

    @classmethod
    def from_obstacle(cls, name: str, obstacle: Any, size: Sequence[float] | None = None) -> ObstacleView:
        """The view of a 3D :class:`pipeline.avoidance.obstacle.Obstacle` (its shape's half axes and
        powers, its per-axis η); ``size``: the box's edge lengths [m], if it is to be drawn."""
        a = tuple(float(v) for v in obstacle.shape.half_axes)
        p = tuple(int(v) for v in obstacle.shape.powers)
        e = tuple(float(v) for v in np.broadcast_to(np.asarray(obstacle.eta, dtype=float), (3,)))
        return cls(name, a, p, e, None if size is None else tuple(float(v) for v in size))  # type: ignore[arg-type]

    def as_dict(self) -> dict[str, Any]:
        """JSON of the envelope (``half_axes``, ``powers``, ``eta``, ``size``): the form
        :class:`~pipeline.runtime.session.SessionRecorder` keeps in its metadata."""
        return {
            "half_axes": [float(v) for v in self.half_axes],
            "powers": [int(v) for v in self.powers],
            "eta": [float(v) for v in self.eta],
            "size": None if self.size is None else [float(v) for v in self.size],
        }


def envelope_mesh(
    half_axes: Sequence[float],
    powers: Sequence[float],
    eta: Sequence[float] = (1.0, 1.0, 1.0),
    *,
    n_lat: int = 24,
    n_lon: int = 48,
) -> tuple[np.ndarray, np.ndarray]:
    """The surface ``Γ = 1`` of the η-scaled superquadric as a closed triangle mesh in its Γ frame.

    Signed-power parametrisation on a (θ, φ) grid, θ ∈ [-π/2, π/2] (``n_lat`` + 1 rings, the poles
    included), φ ∈ [-π, π) (``n_lon`` meridians)::

        u = (cos θ cos φ, cos θ sin φ, sin θ),   x_i = η_i a_i sgn(u_i) |u_i|^(2/p_i)

    so ``Σ (x_i/(η_i a_i))^{p_i} = Σ u_i² = 1`` exactly. Returns vertices (V, 3) [m] and faces
    (F, 3) (vertex indices, outward counter-clockwise)."""
    ea = np.asarray(eta, dtype=float) * np.asarray(half_axes, dtype=float)
    e = 2.0 / np.asarray(powers, dtype=float)
    th = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    ph = np.linspace(-np.pi, np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    u = np.stack([np.cos(T) * np.cos(P), np.cos(T) * np.sin(P), np.sin(T)], axis=-1).reshape(-1, 3)
    V = ea * np.sign(u) * np.abs(u) ** e
    i = np.arange(n_lat)[:, None]
    j = np.arange(n_lon)[None, :]
    a = i * n_lon + j
    b = i * n_lon + (j + 1) % n_lon
    c = a + n_lon
    d = b + n_lon
    F = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return V, F.astype(np.int64)


def obstacle_entities(
    obstacles: Sequence[ObstacleView], ts: Timestamp, *, n_lat: int = 24, n_lon: int = 48
) -> list[SceneEntity]:
    """Per obstacle: one entity ``obstacle/<name>`` (the box, when its size is known) and one
    ``envelope/<name>`` (the Γ = 1 surface, translucent), both in the obstacle's Γ frame."""
    out = []
    for ob in obstacles:
        frame = obstacle_frame(ob.name)
        if ob.size is not None:
            sx, sy, sz = (float(v) for v in ob.size)
            cube = CubePrimitive(
                pose=pose((0, 0, 0), (1, 0, 0, 0)), size=Vector3(x=sx, y=sy, z=sz), color=color(_BOX_RGBA)
            )
            out.append(
                SceneEntity(
                    timestamp=ts, frame_id=frame, id=f"obstacle/{ob.name}", frame_locked=True, cubes=[cube]
                )
            )
        V, F = envelope_mesh(ob.half_axes, ob.powers, ob.eta, n_lat=n_lat, n_lon=n_lon)
        tri = TriangleListPrimitive(
            pose=pose((0, 0, 0), (1, 0, 0, 0)),
            points=points(V),
            color=color(_ENVELOPE_RGBA),
            indices=F.reshape(-1).tolist(),
        )
        out.append(
            SceneEntity(
                timestamp=ts, frame_id=frame, id=f"envelope/{ob.name}", frame_locked=True, triangles=[tri]
            )
        )
    return out


# --------------------------------------------------------------------------- per-frame messages


def frame_transforms(
    ts: Timestamp, frames: Sequence[str], pos: np.ndarray, quat_wxyz: np.ndarray
) -> FrameTransforms:
    """``world`` -> each frame in ``frames`` at ``pos`` (n, 3) [m], ``quat_wxyz`` (n, 4)."""
    P = np.asarray(pos, dtype=float).tolist()
    Q = np.asarray(quat_wxyz, dtype=float).tolist()
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=ts,
                parent_frame_id=WORLD,
                child_frame_id=f,
                translation=Vector3(x=p[0], y=p[1], z=p[2]),
                rotation=Quaternion(x=q[1], y=q[2], z=q[3], w=q[0]),
            )
            for f, p, q in zip(frames, P, Q, strict=True)
        ]
    )


def _arrow(start: np.ndarray, vec: np.ndarray, scale: float, rgba: Sequence[float]) -> ArrowPrimitive | None:
    """An arrow from ``start`` along ``vec`` [m/s] drawn ``scale`` [s] long (None for a zero vector)."""
    n = float(np.linalg.norm(vec))
    if not np.isfinite(n) or n < 1e-9:
        return None
    length = n * scale
    # rotate the arrow's +x axis onto vec: the quaternion of the shortest arc
    d = np.asarray(vec, dtype=float) / n
    w = 1.0 + d[0]
    if w < 1e-9:
        q = np.array([0.0, 0.0, 0.0, 1.0])  # 180° about z
    else:
        q = np.array([w, 0.0, -d[2], d[1]])
        q /= np.linalg.norm(q)
    head = min(0.3 * length, 0.03)
    return ArrowPrimitive(
        pose=pose(start, q),
        shaft_length=max(length - head, 1e-4),
        shaft_diameter=0.006,
        head_length=head,
        head_diameter=0.016,
        color=color(rgba),
    )


def motion_update(
    ts: Timestamp,
    *,
    trail: np.ndarray,
    target: np.ndarray | None,
    flange: np.ndarray | None,
    v_command: np.ndarray | None,
    v_modulated: np.ndarray | None,
    arrow_scale: float = 0.25,
) -> SceneUpdate:
    """The moving scene in ``world``: the flange's trail (line strip over ``trail`` (n, 3) [m]), the
    target (sphere), the commanded (blue) and the modulated (green) velocity at the flange as
    arrows ``arrow_scale`` [s] × speed long."""
    entities = []
    if len(trail) >= 2:
        line = LinePrimitive(
            type=LinePrimitiveLineType.LineStrip,
            pose=pose((0, 0, 0), (1, 0, 0, 0)),
            thickness=2.0,
            scale_invariant=True,
            points=points(trail),
            color=color((0.1, 0.4, 0.9, 1.0)),
        )
        entities.append(SceneEntity(timestamp=ts, frame_id=WORLD, id="trail", lines=[line]))
    if target is not None:
        sph = SpherePrimitive(
            pose=pose(target, (1, 0, 0, 0)),
            size=Vector3(x=0.03, y=0.03, z=0.03),
            color=color((0.9, 0.1, 0.6, 1.0)),
        )
        entities.append(SceneEntity(timestamp=ts, frame_id=WORLD, id="target", spheres=[sph]))
    if flange is not None:
        for name, v, rgba in (
            ("v_command", v_command, (0.2, 0.3, 1.0, 1.0)),
            ("v_modulated", v_modulated, (0.1, 0.8, 0.2, 1.0)),
        ):
            a = None if v is None else _arrow(flange, v, arrow_scale, rgba)
            entities.append(SceneEntity(timestamp=ts, frame_id=WORLD, id=name, arrows=[a] if a else []))
    return SceneUpdate(entities=entities)
