"""The run's resolved scene: written by the simulation into run.json, read by the report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.artifacts import load_json
from pipeline.avoidance.modes import AvoidanceMode
from pipeline.compose import map_envelope, resolve_scene, sim_hooks
from pipeline.config import to_dict
from pipeline.errors import DataError
from pipeline.report.figures import COLORS, mode_color
from pipeline.report.obstacle import box_geometry
from pipeline.report.scene import RunScene, run_scene, scene_mapper
from pipeline.runs import RunHeader
from pipeline.sim.commands import default_shape_path
from pipeline.sim.commands import run_scene as sim_scene
from pipeline.sim.config import DodgeConfig
from pipeline.sim.envelope import box_envelope

MODES = (AvoidanceMode.DYNAMIC, AvoidanceMode.NONE)


def _scene(cfg: DodgeConfig | None = None) -> dict:
    cfg = cfg or DodgeConfig()
    env = box_envelope(load_json(default_shape_path()), cfg)
    return sim_scene(cfg, env, modes=MODES, robot_name="iiwa14", robot_path=None)


def test_the_scene_is_what_the_controller_evaluates() -> None:
    cfg = DodgeConfig()
    scene = RunScene.from_json(_scene(cfg), "run.json")
    env = box_envelope(load_json(default_shape_path()), cfg)
    assert scene.envelope.half_axes == env.half_axes
    assert np.array_equal(scene.envelope.offset, env.offset)
    assert np.array_equal(scene.envelope.eta, cfg.avoidance.eta)
    assert scene.box_size == cfg.box.size and np.array_equal(
        scene.envelope.half, np.asarray(cfg.box.size) / 2
    )
    assert scene.modes == ("dynamic", "none") and scene.reference == env.reference
    assert (
        scene.table.eta == cfg.avoidance.table_eta
        and scene.table.position[2] == cfg.avoidance.table_clearance
    )
    assert scene.robot_args().keys() == {"robot_xml"}  # the built-in arm's MJCF
    # the simulation's mapping of an older run.json is the same function
    old = map_envelope(to_dict(cfg), load_json(default_shape_path()), "run.json", "shape")
    assert old is not None and old.half_axes == scene.envelope.half_axes and old.by == scene.envelope.by


def test_the_report_reads_the_scene_not_the_config() -> None:
    scene = _scene()
    scene["envelope"]["eta"] = [1.0, 1.25, 1.5]
    run_info = {"config": {"unknown": {"box": {"size": [9, 9, 9]}}}, "scene": scene}
    geo = box_geometry(run_info, where="run.json", mapper=scene_mapper(run_info, "run.json", None))
    assert np.array_equal(geo.eta, [1.0, 1.25, 1.5]) and np.array_equal(
        geo.half, np.asarray(scene["box"]["size"]) / 2
    )
    assert "pipeline.sim" in geo.source
    assert scene_mapper({"config": {}}, "run.json", None) is None  # no scene, no hooks: the report's rules


def test_an_older_run_json_gets_its_scene_from_the_simulation(tmp_path: Path) -> None:
    old = {"config": to_dict(DodgeConfig()), "robot": "builtin:kuka_lwr4", "avoidance": "cbf"}
    scene = run_scene(old, "run.json", sim_hooks())
    assert scene is not None and scene.robot_builtin == "lwr4" and scene.modes == ("cbf",)
    assert resolve_scene({"config": {"no_such_table": {}}}, "run.json") is None
    assert run_scene(old, "run.json", None) is None


def test_a_bad_scene_names_the_file_and_the_field() -> None:
    scene = _scene()
    scene["envelope"]["half_axes"] = [0.1, "x", 0.2]
    with pytest.raises(DataError, match=r"run\.json: scene field 'half_axes'"):
        run_scene({"scene": scene}, "run.json", None)
    with pytest.raises(DataError, match="'scene' must be an object"):
        run_scene({"scene": [1]}, "run.json", None)


def test_run_json_carries_the_scene_and_resume_ignores_it() -> None:
    header = RunHeader(
        avoidance="dynamic", seed=0, trials=3, config={"a": 1}, params={"preset": "paper", "scene": {"s": 1}}
    )
    doc = header.to_json()
    assert doc["scene"] == {"s": 1} and "scene" not in doc["params"]
    assert header.differences({**doc, "scene": {"s": 2}}) == []
    assert "scene" not in RunHeader(avoidance="none", seed=0, trials=1, config={}).to_json()


def test_each_mode_has_one_colour() -> None:
    assert set(COLORS) == set(AvoidanceMode)
    assert len(set(COLORS.values())) == len(AvoidanceMode)
    for m in AvoidanceMode:
        assert mode_color(m) == mode_color(m.label) == COLORS[m]
    assert mode_color("oracle", 3) == mode_color("other", 3)  # a label that is no mode's: by position
