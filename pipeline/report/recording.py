"""Rerun recordings of trials: ``record_trial(npz, json, rrd)`` writes one ``.rrd`` file.

No viewer is spawned and no socket is opened: a :class:`rerun.RecordingStream` of its own (not
the global one) is saved to a temporary file beside ``rrd_path``, flushed, and renamed into place.
Open a recording with ``rerun PATH.rrd``.

Entities (timeline ``time``, seconds from the trial's start)::

    world/table                 static box (table top at z = 0)
    world/target                the controller's target (the trial's ``target``, else the first EE sample)
    world/box                   Transform3D of the box body over time
    world/box/geometry          the box (static, in the box frame)
    world/box/envelope          Γ = 1 of the envelope with η applied (static mesh, box frame)
    world/box_est               filtered box position
    world/ee                    end-effector position; world/ee_path the whole path (static)
    world/robot                 link chain (body origins) when the caller gives the simulation's
                                scene builder (:class:`~pipeline.report.hooks.SimHooks`)
    plots/box_speed, plots/box_angular_speed, plots/ee_speed, plots/clearance, plots/contact
    trial                       the trial's JSON (static text)
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.artifacts import atomic_path
from pipeline.errors import DataError, PipelineError
from pipeline.report.figures import box_speeds, envelope_surface
from pipeline.report.hooks import SceneBuilder, SimHooks
from pipeline.report.obstacle import box_geometry
from pipeline.report.scene import scene_mapper
from pipeline.robots import BUILTIN_ROBOTS, builtin_robot
from pipeline.runs import RunFolder, TrialSummary, load_trial_arrays, notable_trials

ROBOT_RATE_HZ = 100.0


def _grid_mesh(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n*m, 3) and triangles of a (n, m, 3) surface grid."""
    n, m, _ = S.shape
    idx = np.arange(n * m).reshape(n, m)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return S.reshape(-1, 3), tri.astype(np.uint32)


_SCENES: dict[tuple[int, str | None], Any] = {}


def _scene(build_scene: SceneBuilder, robot: str | None) -> Any:
    """The scene of the run's ``robot`` (an MJCF path, ``builtin:NAME`` of a built-in arm, or None:
    the default robot), built once per process."""
    key = (id(build_scene), robot)
    if key not in _SCENES:
        if len(_SCENES) >= 4:
            _SCENES.pop(next(iter(_SCENES)))
        if robot and robot.startswith("builtin:"):  # kuka_lwr4 (the default arm's label) or NAME
            name = robot.removeprefix("builtin:")
            xml = builtin_robot(name).mjcf if name in BUILTIN_ROBOTS else None
            _SCENES[key] = build_scene(robot_xml=xml) if xml else build_scene()
        else:
            _SCENES[key] = build_scene(robot_path=robot) if robot else build_scene()
    return _SCENES[key]


def robot_chain(
    q: np.ndarray, run_info: Mapping[str, Any], build_scene: SceneBuilder | None
) -> tuple[np.ndarray, list[str]] | None:
    """Origins (T, B, 3) of the robot's moving bodies and its end-effector site for joint angles
    q (T, n), by forward kinematics of the simulation's scene; None without a scene builder or
    when the scene cannot be rebuilt.

    The robot is the run's ``robot``: an MJCF file that exists, a built-in arm (``builtin:NAME``),
    else the default.
    """
    if build_scene is None:
        return None
    import mujoco

    robot = run_info.get("robot")
    known = isinstance(robot, str) and (Path(robot).is_file() or robot.startswith("builtin:"))
    try:
        scene = _scene(build_scene, robot if known else None)
    except (PipelineError, ValueError):  # the run's robot MJCF no longer compiles: no robot drawn
        return None
    m = scene.model
    if q.shape[1] != scene.qadr.size:
        return None
    qadr = set(scene.qadr.tolist())
    bodies = sorted({int(m.jnt_bodyid[j]) for j in range(m.njnt) if int(m.jnt_qposadr[j]) in qadr})
    chain = [int(m.body_parentid[bodies[0]]), *bodies]
    d = mujoco.MjData(m)
    out = np.empty((q.shape[0], len(chain) + 1, 3))
    for k in range(q.shape[0]):  # forward kinematics only, at ROBOT_RATE_HZ: cheap
        d.qpos[scene.qadr] = q[k]
        mujoco.mj_kinematics(m, d)
        out[k, : len(chain)] = d.xpos[chain]
        out[k, -1] = d.site_xpos[scene.site]
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}" for b in chain]
    return out, [*names, scene.site_name]


def record_trial(
    npz_path: str | Path,
    json_path: str | Path,
    rrd_path: str | Path,
    *,
    run_info: Mapping[str, Any] | None = None,
    hooks: SimHooks | None = None,
) -> Path:
    """Write the rerun recording of one trial to ``rrd_path`` (atomically); return the path.

    ``run_info`` is the run's ``run.json`` (read from ``npz_path/../../run.json`` when omitted
    and present) for the box size, envelope and safety factor; ``hooks``: the simulation's scene
    builder (draws the robot) and envelope mapping. Raises :class:`DataError` on a bad trial file.
    """
    import rerun as rr

    npz_path, json_path, rrd_path = Path(npz_path), Path(json_path), Path(rrd_path)
    info = dict(TrialSummary.load(json_path).info)
    arrays = load_trial_arrays(npz_path)
    folder = RunFolder.of_trial(npz_path)
    if run_info is None:
        run_info = folder.read_header()
    where = str(folder.run_json)
    geo = box_geometry(run_info, where=where, mapper=scene_mapper(run_info, where, hooks))
    t = arrays["t"] - arrays["t"][0]
    idx = info.get("index", npz_path.stem)
    rec = rr.RecordingStream("dodge_pipeline", recording_id=f"trial-{idx}-{info.get('avoidance', '')}")
    with atomic_path(rrd_path, suffix=".rrd") as tmp:
        rec.save(tmp)
        try:
            _log_static(rr, rec, info, geo, arrays)
            _log_series(rr, rec, arrays, rr.TimeColumn("time", duration=t))
            chain = robot_chain(arrays["q"][:: _stride(t)], run_info, hooks.build_scene if hooks else None)
            if chain is not None:
                pts, _names = chain
                for k, tk in enumerate(t[:: _stride(t)]):
                    rec.set_time("time", duration=float(tk))
                    rec.log("world/robot", rr.LineStrips3D([pts[k]], colors=[(230, 120, 30)], radii=0.02))
            rec.flush()
        finally:
            rec.disconnect()
    return rrd_path


def _log_series(rr: Any, rec: Any, arrays: Mapping[str, np.ndarray], times: Any) -> None:
    """The box and end-effector over time, and the plots (speeds, clearance, contact)."""
    q_box = arrays["box_orientation"] / np.linalg.norm(arrays["box_orientation"], axis=1, keepdims=True)
    rec.send_columns(
        "world/box",
        indexes=[times],
        columns=rr.Transform3D.columns(translation=arrays["box_position"], quaternion=q_box[:, [1, 2, 3, 0]]),
    )
    rec.send_columns(
        "world/box_est", indexes=[times], columns=rr.Points3D.columns(positions=arrays["box_position_est"])
    )
    rec.send_columns("world/ee", indexes=[times], columns=rr.Points3D.columns(positions=arrays["ee"]))
    v, w = box_speeds(arrays)
    ee_speed = np.linalg.norm(np.gradient(arrays["ee"], arrays["t"], axis=0), axis=1)
    series = {
        "plots/box_speed": v,
        "plots/box_angular_speed": np.rad2deg(w),
        "plots/ee_speed": ee_speed,
        "plots/contact": arrays["contact"].astype(float),
    }
    if "clearance" in arrays and arrays["clearance"].shape == arrays["t"].shape:
        series["plots/clearance"] = arrays["clearance"].astype(float)
    for path, values in series.items():
        rec.send_columns(path, indexes=[times], columns=rr.Scalars.columns(scalars=values))


def _stride(t: np.ndarray) -> int:
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    return max(1, round(1.0 / (ROBOT_RATE_HZ * dt)))


def _log_static(
    rr: Any, rec: Any, info: Mapping[str, Any], geo: Any, arrays: Mapping[str, np.ndarray]
) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(
        "world/table",
        rr.Boxes3D(centers=[[0.5, 0.0, -0.01]], half_sizes=[[0.8, 0.8, 0.01]], colors=[(150, 130, 110)]),
        static=True,
    )
    target = arrays["target"] if arrays.get("target", np.zeros(0)).shape == (3,) else arrays["ee"][0]
    rec.log("world/target", rr.Points3D([target], radii=0.01, colors=[(200, 30, 30)]), static=True)
    rec.log(
        "world/box/geometry",
        rr.Boxes3D(half_sizes=[geo.half], colors=[(40, 80, 200)], fill_mode="solid"),
        static=True,
    )
    S = envelope_surface(geo.shape, geo.eta, (32, 16)) + geo.offset
    verts, tri = _grid_mesh(S)
    rec.log(
        "world/box/envelope",
        rr.Mesh3D(vertex_positions=verts, triangle_indices=tri, albedo_factor=(120, 180, 230, 60)),
        static=True,
    )
    rec.log(
        "world/ee_path", rr.LineStrips3D([arrays["ee"]], colors=[(220, 40, 40)], radii=0.003), static=True
    )
    text = json.dumps(
        {k: v for k, v in info.items() if k not in ("params",)} | {"params": info.get("params")}, indent=2
    )
    rec.log("trial", rr.TextDocument(text), static=True)


def record_run(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    *,
    hooks: SimHooks | None = None,
    indices: Sequence[int] | None = None,
    notable: int | None = None,
    skip_current: bool = False,
) -> list[Path]:
    """Record trials of one run folder to ``out_dir`` (default ``RUN_DIR/recordings``).

    Which: ``indices`` (each must be a finished trial), else the ``notable`` most interesting
    ones (:func:`pipeline.runs.notable_trials`: failures and the closest dodges), else every
    trial. ``skip_current``: keep a recording that is newer than its trial's files. Returns the
    recordings written (or kept).
    """
    folder = RunFolder(run_dir)
    out = Path(out_dir) if out_dir is not None else folder.recordings_dir
    trials = folder.trials()
    if not trials:
        raise DataError(f"{folder.path}: no trials/NNN.npz to record")
    if indices is not None:
        by_index = {t.index: t for t in trials}
        missing = [i for i in indices if i not in by_index]
        if missing:
            raise DataError(
                f"{folder.path}: no trial {missing[0]} (it has {len(trials)} trials, "
                f"{trials[0].index}..{trials[-1].index})"
            )
        trials = [by_index[i] for i in dict.fromkeys(indices)]
    elif notable is not None:
        trials = notable_trials(trials, notable)
    run_info = folder.read_header()
    paths = []
    for t in trials:
        rrd = out / f"{t.npz_path.stem}.rrd"
        if skip_current and rrd.is_file() and rrd.stat().st_mtime_ns >= t.npz_path.stat().st_mtime_ns:
            paths.append(rrd)
            continue
        paths.append(
            record_trial(t.npz_path, folder.trial_json(t.index), rrd, run_info=run_info, hooks=hooks)
        )
    return paths
