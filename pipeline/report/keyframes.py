"""MuJoCo keyframes of a trial, rendered offscreen (``MUJOCO_GL=egl``, or ``osmesa``; CPU is fine).

When the offscreen context cannot be created in this process (no EGL), the report retries once in a
child process with ``MUJOCO_GL=osmesa`` (:func:`render_in_subprocess`, which runs
``pipeline keyframes``).

The scene is rebuilt with the simulation's own builder, given by the caller
(:class:`~pipeline.report.hooks.SimHooks`), then each keyframe sets the recorded joint angles
``q`` and the true box pose and renders. Box size and robot are those of the run's scene
(``run.json``'s ``scene``, :mod:`pipeline.report.scene`): the default arm unless it names a
built-in arm or an MJCF file that exists.
"""

from __future__ import annotations

import base64
import io
import json
import os
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.artifacts import save_json
from pipeline.errors import PipelineError
from pipeline.report.hooks import SceneBuilder, SimHooks
from pipeline.report.scene import RunScene, run_scene
from pipeline.runs import RunFolder, load_trial_arrays


class KeyframeUnavailable(PipelineError):
    """Rendering is not possible here (no GL backend, no scene builder); the report shows why."""


def _gl_backend() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")


def keyframe_indices(arrays: Mapping[str, np.ndarray], n: int) -> list[int]:
    """``n`` sample indices: the start, the closest approach, the end, and even spacing between."""
    T = arrays["t"].size
    if "clearance" in arrays and arrays["clearance"].shape == (T,):
        k = int(np.argmin(arrays["clearance"]))
    else:
        k = int(np.argmin(np.linalg.norm(arrays["ee"] - arrays["box_position"], axis=1)))
    idx = sorted(set(np.linspace(0, T - 1, n).round().astype(int).tolist()) | {k})
    while len(idx) > n:  # drop the evenly spaced frame nearest to the closest approach
        idx.remove(min((i for i in idx if i != k), key=lambda i: abs(i - k)))
    return idx


class KeyframeRenderer:
    """One rebuilt scene and one offscreen renderer, reused for every trial of a report."""

    def __init__(
        self,
        scene: RunScene | None,
        width: int = 320,
        height: int = 240,
        *,
        build_scene: SceneBuilder | None = None,
    ) -> None:
        if build_scene is None:
            raise KeyframeUnavailable("no scene builder was given to the report (pipeline.compose gives it)")
        _gl_backend()
        import mujoco

        kwargs: dict[str, Any] = {}
        if scene is not None:  # else the default box and robot
            kwargs = {"box_size": scene.box_size, **scene.robot_args()}
        try:
            self.scene = build_scene(**kwargs)
        except Exception as e:
            raise KeyframeUnavailable(f"cannot rebuild the scene ({' '.join(str(e).split())})") from None
        m = self.scene.model
        m.vis.headlight.ambient[:] = 0.35
        m.vis.headlight.diffuse[:] = 0.7
        m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), width)
        m.vis.global_.offheight = max(int(m.vis.global_.offheight), height)
        self._mj = mujoco
        self.data = mujoco.MjData(m)
        try:
            self.renderer = mujoco.Renderer(m, height, width)
        except Exception as e:
            raise KeyframeUnavailable(
                f"no offscreen OpenGL (MUJOCO_GL={os.environ.get('MUJOCO_GL')}; try egl or osmesa): "
                f"{' '.join(str(e).split())}"
            ) from None

    def render(self, arrays: Mapping[str, np.ndarray], n: int = 4) -> list[tuple[float, bytes]]:
        """PNG images ``[(t, png), ...]`` of ``n`` keyframes of one trial."""
        from PIL import Image

        mujoco, scene, d = self._mj, self.scene, self.data
        q = arrays["q"]
        if q.shape[1] != scene.qadr.size:
            raise KeyframeUnavailable(f"the trial has {q.shape[1]} joints, the scene {scene.qadr.size}")
        cam = mujoco.MjvCamera()
        cam.lookat[:] = np.mean(arrays["ee"], axis=0) + np.array([-0.1, 0.0, 0.0])
        cam.distance = 1.7
        cam.azimuth = -150.0
        cam.elevation = -22.0
        frames = []
        for k in keyframe_indices(arrays, n):
            d.qpos[scene.qadr] = q[k]
            d.qpos[scene.box_qadr : scene.box_qadr + 3] = arrays["box_position"][k]
            quat = arrays["box_orientation"][k]
            d.qpos[scene.box_qadr + 3 : scene.box_qadr + 7] = quat / np.linalg.norm(quat)
            mujoco.mj_forward(scene.model, d)
            self.renderer.update_scene(d, camera=cam)
            img = self.renderer.render()
            buf = io.BytesIO()
            Image.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG", optimize=True)
            frames.append((float(arrays["t"][k]), buf.getvalue()))
        return frames

    def close(self) -> None:
        self.renderer.close()


def render_keyframes(
    arrays: Mapping[str, np.ndarray],
    scene: RunScene | None,
    *,
    build_scene: SceneBuilder | None,
    n: int = 4,
    width: int = 320,
    height: int = 240,
) -> list[tuple[float, bytes]]:
    """PNG images ``[(t, png), ...]`` of ``n`` keyframes; :class:`KeyframeUnavailable` when impossible."""
    r = KeyframeRenderer(scene, width, height, build_scene=build_scene)
    try:
        return r.render(arrays, n)
    finally:
        r.close()


def write_keyframes(
    npz_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    hooks: SimHooks | None,
    n: int = 4,
    width: int = 320,
    height: int = 240,
) -> list[Path]:
    """Render ``n`` keyframes of the trial ``RUN_DIR/trials/NNN.npz`` to ``out_dir/NN.png`` and
    list them in ``out_dir/frames.json`` (``{"frames": [{"t": s, "file": "NN.png"}, ...]}``).

    The run's ``run.json`` is read beside ``trials/`` for its scene; ``hooks``: the simulation's
    scene builder (and the scene of an older ``run.json``). Returns the PNG paths.
    """
    npz = Path(npz_path)
    folder = RunFolder.of_trial(npz)
    frames = render_keyframes(
        load_trial_arrays(npz),
        run_scene(folder.read_header(), str(folder.run_json), hooks),
        build_scene=hooks.build_scene if hooks is not None else None,
        n=n,
        width=width,
        height=height,
    )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, (_t, png) in enumerate(frames):
        paths.append(out / f"{i:02d}.png")
        paths[-1].write_bytes(png)
    save_json(
        out / "frames.json",
        {"frames": [{"t": t, "file": p.name} for (t, _), p in zip(frames, paths, strict=True)]},
    )
    return paths


def render_in_subprocess(
    npz_path: Path,
    *,
    command: Sequence[str],
    gl: str = "osmesa",
    n: int = 4,
    width: int = 320,
    height: int = 240,
    timeout: float = 120,
) -> list[tuple[float, bytes]]:
    """:func:`write_keyframes` in a fresh process with ``MUJOCO_GL=gl``: ``command`` is its argv
    prefix (``pipeline keyframes``, :class:`~pipeline.report.hooks.SimHooks`).

    MuJoCo fixes its OpenGL backend when it is first imported, so the fallback from EGL to OSMesa
    needs a new process. Raises :class:`KeyframeUnavailable` with the child's last error line
    when it fails.
    """
    if not command:
        raise KeyframeUnavailable("no command to render keyframes in a child process was given")
    with tempfile.TemporaryDirectory(prefix="keyframes-") as tmp:
        cmd = [
            *command,
            str(npz_path),
            "-o",
            tmp,
            "--count",
            str(n),
            "--width",
            str(width),
            "--height",
            str(height),
        ]
        try:
            res = subprocess.run(
                cmd, env={**os.environ, "MUJOCO_GL": gl}, capture_output=True, text=True, timeout=timeout
            )
        except subprocess.TimeoutExpired:
            raise KeyframeUnavailable(f"MUJOCO_GL={gl}: rendering timed out after {timeout:.0f} s") from None
        if res.returncode != 0:
            last = (res.stderr.strip().splitlines() or ["no output"])[-1]
            raise KeyframeUnavailable(f"MUJOCO_GL={gl}: {last.removeprefix('error: ')}")
        listing = json.loads((Path(tmp) / "frames.json").read_text(encoding="utf-8"))
        return [(float(f["t"]), (Path(tmp) / f["file"]).read_bytes()) for f in listing["frames"]]


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")
