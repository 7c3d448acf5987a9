"""Thrown objects, the counterfactual threat and the physical limit (pipeline.sim.thrown, .threat)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.controller.controller import ObstacleFilter, tracker_config
from pipeline.controller.tracking import predict_motion, predict_state
from pipeline.runs import TrialSummary, threat_stats
from pipeline.sim.config import DodgeConfig
from pipeline.sim.scene import build_scene
from pipeline.sim.sensing import tracker_sensor
from pipeline.sim.spec import TrialSpec
from pipeline.sim.threat import stopping_time
from pipeline.sim.thrown import arc_min_height, ballistic_launch

REPO = Path(__file__).resolve().parents[1]
G = np.array([0.0, 0.0, -9.81])


def test_dodge_toml_mirrors_the_defaults() -> None:
    assert load_config(DodgeConfig, REPO / "configs" / "dodge.toml") == DodgeConfig()
    sc = DodgeConfig().preset("thrown")
    assert sc.object == "ball" and sc.speed == (2.0, 6.0)


def _fly(scene, p0: np.ndarray, v0: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The ball's centre and velocity after ``steps`` MuJoCo steps from ``p0``, ``v0``."""
    m = scene.model
    d = mujoco.MjData(m)
    a, v = scene.box_qadr, scene.box_dadr
    d.qpos[a : a + 3] = p0
    d.qpos[a + 3 : a + 7] = (1.0, 0.0, 0.0, 0.0)
    d.qvel[v : v + 3] = v0
    for _ in range(steps):
        mujoco.mj_step(m, d)
    return d.qpos[a : a + 3].copy(), d.qvel[v : v + 3].copy()


def test_ballistic_launch_passes_through_its_meeting_point_in_mujoco() -> None:
    cfg = DodgeConfig()
    b = cfg.ball
    scene = build_scene(ball=(b.radius, b.mass, b.friction))
    h = scene.model.opt.timestep
    assert scene.model.geom_type[scene.box_geom] == mujoco.mjtGeom.mjGEOM_SPHERE
    meet = np.array([0.3, 0.9, 0.5])  # in free air, away from the arm
    for v_meet, T in ((np.array([0.0, 4.0, -1.5]), 0.3), (np.array([1.0, -2.5, -3.0]), 0.45)):
        n = round(T / h)
        p0, v0 = ballistic_launch(meet, v_meet, n * h, h)
        assert arc_min_height(p0, v0, n * h) > b.radius  # the arc stays off the table
        p, v = _fly(scene, p0, v0, n)
        assert np.linalg.norm(p - meet) < 1e-3  # within a mm of the meeting point
        assert np.linalg.norm(v - v_meet) < 1e-3
        # the continuous arc's launch misses by g h T / 2 under MuJoCo's step: the correction matters
        pc, vc = ballistic_launch(meet, v_meet, n * h, 0.0)
        miss = np.linalg.norm(_fly(scene, pc, vc, n)[0] - meet)
        assert miss > 0.5 * 9.81 * h * n * h * 0.9


def _ballistic_truth(t: np.ndarray, p0: np.ndarray, v0: np.ndarray) -> np.ndarray:
    return p0 + v0 * t[:, None] + 0.5 * G * t[:, None] ** 2


def _track_errors(gravity: bool, seed: int) -> np.ndarray:
    """Errors (n, 3) [m] of the controller's estimate (filter + lag compensation to each 1 ms
    control time) of a thrown ball against its true centre, default sensing noise."""
    cfg = DodgeConfig()
    tc = tracker_config(cfg.sensing)
    r = cfg.ball.radius
    if gravity:
        tc = dataclasses.replace(tc, ground_height=r)
    filt = ObstacleFilter(tc)
    sensor = tracker_sensor(cfg.sensing, np.random.default_rng(seed))
    p0, v0 = np.array([0.5, -1.2, 0.4]), np.array([0.0, 4.5, 2.5])
    t = np.arange(0.0, 0.45, 0.001)
    truth = _ballistic_truth(t, p0, v0)
    assert truth[:, 2].min() > r + 0.05  # in flight throughout
    q = np.array([1.0, 0.0, 0.0, 0.0])
    est = np.zeros(13)
    err = []
    for k, tk in enumerate(t):
        for fr in sensor.observe(float(tk), truth[k], q):
            filt.update(fr.t_capture, fr.position, fr.orientation)
        if filt.time < 0 or tk < 0.1:  # after the filter's first 0.1 s (the velocity prior converging)
            continue
        if gravity:
            predict_motion(filt.state, tk - filt.time, r, tc.flight_margin, tc.slide_decel, est)
        else:
            predict_state(filt.state, tk - filt.time, est)
        err.append(est[:3] - truth[k])
    return np.array(err)


def test_gravity_filter_tracks_a_thrown_ball_within_5_mm() -> None:
    with_g = np.vstack([_track_errors(True, s) for s in range(3)])
    without = np.vstack([_track_errors(False, s) for s in range(3)])
    assert float(np.sqrt(np.mean(np.sum(with_g**2, axis=1)))) <= 0.005  # RMS at 240 Hz, default noise
    # the constant-velocity model lags a falling ball (its estimate stays above it); gravity removes it
    assert abs(float(with_g[:, 2].mean())) < 2e-4
    assert float(without[:, 2].mean()) > 5e-4


def test_motion_model_is_constant_velocity_without_a_ground_height() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        s = rng.standard_normal(13)
        s[3:7] /= np.linalg.norm(s[3:7])
        a, b = np.zeros(13), np.zeros(13)
        predict_state(s, 0.004, a)
        predict_motion(s, 0.004, math.nan, 0.02, 1.0, b)
        assert np.array_equal(a, b)
    # in flight: gravity; on the table with a slide deceleration: the horizontal speed drops
    s = np.zeros(13)
    s[3], s[2], s[7] = 1.0, 0.5, 1.0
    out = np.zeros(13)
    predict_motion(s, 0.01, 0.04, 0.02, 0.3, out)
    assert out[9] == pytest.approx(-9.81 * 0.01) and out[2] == pytest.approx(0.5 - 0.5 * 9.81 * 1e-4)
    s[2] = 0.04
    predict_motion(s, 0.01, 0.04, 0.02, 0.3, out)
    assert out[7] == pytest.approx(1.0 - 0.003) and out[9] == 0.0


def test_stopping_time_bound() -> None:
    assert stopping_time(0.0, 1.0, 1.0) == 0.0
    assert stopping_time(0.5, 10.0, 1.0) == pytest.approx(1.0)  # accelerating all the way
    assert stopping_time(2.0, 1.0, 1.0) == pytest.approx(2.5)  # 0.5 m to reach 1 m/s in 1 s, then 1.5 s
    assert stopping_time(1.0, 0.0, 1.0) == math.inf


@pytest.fixture(scope="module")
def ctx():  # type: ignore[no-untyped-def]
    from pipeline.sim.commands import load_inputs

    return load_inputs()


def _ball_spec(ctx, meet: np.ndarray, v_meet: np.ndarray, T: float, mode: str = "none") -> TrialSpec:  # type: ignore[no-untyped-def]
    h = ctx.config.physics.timestep
    p0, v0 = ballistic_launch(meet, v_meet, T, h)
    return TrialSpec(
        index=0,
        seed=0,
        avoidance=mode,
        box_speed=float(np.linalg.norm(v_meet)),
        box_spin_deg=0.0,
        heading_deg=math.degrees(math.atan2(v_meet[1], v_meet[0])),
        launch_distance=float(np.linalg.norm((meet - p0)[:2])),
        aim_dx=0.0,
        aim_dy=0.0,
        yaw_deg=0.0,
        duration=T + 0.3,
        max_duration=T + 0.6,
        aim=(float(meet[0]), float(meet[1])),
        object="ball",
        launch_position=tuple(p0),
        launch_velocity=tuple(v0),
        meet_point=tuple(meet),
    )


def test_threat_flag_of_a_ball_at_the_arm_and_one_aimed_away(ctx) -> None:  # type: ignore[no-untyped-def]
    from pipeline.sim.trial import prepare, simulate_trial

    flange = prepare(ctx).target
    at = simulate_trial(_ball_spec(ctx, flange, np.array([0.0, 4.0, -1.0]), 0.3), ctx).summary
    assert at["threatened"] is True and at["threat"]["link"] is not None
    assert at["success"] is False  # the none mode holds still: it is hit
    assert at["threat"]["need"] > 0 and at["threat"]["had"] > 0
    away = simulate_trial(_ball_spec(ctx, np.array([-0.7, 0.0, 0.6]), np.array([0.0, 4.0, -1.0]), 0.3), ctx)
    assert away.summary["threatened"] is False and away.summary["threat"]["time"] is None
    assert away.summary["success"] is True
    # the same throw at the arm in the dynamic mode: the threat is the counterfactual, still there
    dyn = simulate_trial(_ball_spec(ctx, flange, np.array([0.0, 4.0, -1.0]), 0.3, "dynamic"), ctx).summary
    assert dyn["threatened"] is True
    # the counterfactual is the throw's, not the bounce's: the none arm that was hit and the
    # dodging one are judged against the same free flight (equal up to the integrator's O(dt))
    assert dyn["success"] is True
    a, b = at["threat"], dyn["threat"]
    assert a["link"] == b["link"]
    assert a["depth"] == pytest.approx(b["depth"], abs=2e-3)
    assert a["margin"] == pytest.approx(b["margin"], abs=5e-3)
    # and deeper than the recorded path of the hit arm allowed: the bounce stopped the ball
    assert a["depth"] > -at["min_clearance"] + 0.01


def test_threat_flag_of_a_box(ctx) -> None:  # type: ignore[no-untyped-def]
    from pipeline.sim.campaign import sample_trials
    from pipeline.sim.trial import simulate_trial

    spec = sample_trials(ctx.config, 1, 0, "dynamic")[0]
    assert simulate_trial(spec, ctx).summary["threatened"] is True
    away = dataclasses.replace(spec, aim=(-0.8, 0.0))  # the box's line passes behind the base
    res = simulate_trial(away, ctx).summary
    assert res["threatened"] is False and res["success"] is True


def test_reach_says_when_no_meeting_point_qualifies(ctx) -> None:  # type: ignore[no-untyped-def]
    from pipeline.sim.reach import sample_reach

    notes: list[str] = []
    sample_reach(ctx.config, ctx.model, 4, 0, notes=notes)
    assert notes == []  # the bundled reaches pass low enough for the box
    low = dataclasses.replace(ctx.config, reach=dataclasses.replace(ctx.config.reach, meet_height=-1.0))
    sample_reach(low, ctx.model, 4, 0, notes=notes)
    assert len(notes) == 1 and "4 of 4 reach trials have no point" in notes[0]
    notes.clear()
    sample_reach(low, ctx.model, 4, 0, preset="thrown", notes=notes)
    assert notes == []  # a thrown ball reaches any height


def _summary(i: int, success: bool, threatened: bool | None, margin: float | None = None) -> TrialSummary:
    info = {"index": i, "avoidance": "dynamic", "success": success, "min_clearance": 0.01}
    if threatened is not None:
        info |= {"threatened": threatened, "threat": {"margin": margin}}
    return TrialSummary.from_json(info)


def test_threat_stats_and_the_gate() -> None:
    from pipeline.report.metrics import ModeFigures, StatProfile

    trials = [_summary(0, True, True, 0.2), _summary(1, False, True, -0.1), _summary(2, True, False)]
    ts = threat_stats(trials)
    assert ts is not None and (ts.threatened, ts.trials, ts.successes) == (2, 3, 1)
    assert (ts.feasible, ts.feasible_successes) == (1, 1)
    assert threat_stats([_summary(0, True, None)]) is None
    prof = StatProfile(
        "p", 0.05, {}, {"dynamic": ModeFigures(100, 95, 0.05, 0.01, threatened=95, threatened_successes=93)}
    )

    def mode(trials: int, successes: int, threatened: int, dodged: int) -> dict:
        return {
            "avoidance": "dynamic",
            "trials": trials,
            "successes": successes,
            "min_clearance": {"mean": 0.05, "std": 0.01},
            "threatened": {"count": threatened, "trials": trials, "successes": dodged},
        }

    ok = prof.rows({"modes": {"dynamic": mode(100, 95, 96, 94)}})
    assert [r["status"] for r in ok] == ["ok", "ok"]
    # the threat rate fell below the baseline's Wilson interval: no comparison
    refused = prof.rows({"modes": {"dynamic": mode(100, 95, 60, 58)}})
    assert [r["status"] for r in refused] == ["refused"]
    # dodges are counted among the threatened: unthreatened successes do not hide failed dodges
    bad = prof.rows({"modes": {"dynamic": mode(100, 90, 95, 80)}})
    assert bad[0]["status"] == "regressed" and bad[0]["value"] == pytest.approx(80 / 95)


def test_reach_meets_any_link_the_object_can_reach(ctx) -> None:  # type: ignore[no-untyped-def]
    from functools import partial

    from pipeline.sim.reach import sample_reach
    from pipeline.sim.threat import nominal_link_spheres
    from pipeline.sim.trial import prepare

    prep = prepare(ctx)
    links = partial(nominal_link_spheres, prep, ctx.config.sensing)
    plans = sample_reach(ctx.config, ctx.model, 12, 0, preset="thrown", links=links)
    met = {p["meet_link"] for p in plans}
    assert len(met) >= 3 and met <= set(prep.spheres.link_names) | {"link1"}  # not only the flange
    # a sliding box with meet = "arm": only spheres whose bottom is below the box top + meet_height
    cfg = ctx.config
    arm = dataclasses.replace(cfg, scenario=dataclasses.replace(cfg.scenario, meet="arm"))
    notes: list[str] = []
    box_plans = sample_reach(arm, ctx.model, 6, 0, links=links, notes=notes)
    z_max = cfg.box.size[2] + cfg.reach.meet_height
    for p in box_plans:
        if "meet_point" in p:
            assert p["meet_point"][2] - 0.1 <= z_max  # sphere centre at most a link radius above


def test_zonotope_speed_is_the_largest_point_speed() -> None:
    from pipeline.sim.threat import _SIGNS, _zonotope_radius

    rng = np.random.default_rng(1)
    M = rng.standard_normal((3, 7))
    v = _zonotope_radius(M)
    # no joint-rate vector in the box moves the point faster, and a vertex reaches it
    s = rng.uniform(-1.0, 1.0, (5000, 7))
    assert np.max(np.linalg.norm(s @ M.T, axis=1)) <= v + 1e-12
    assert np.isclose(v, np.max(np.linalg.norm(_SIGNS @ M.T, axis=1)))
    assert v <= np.linalg.norm(M, axis=0).sum() + 1e-12  # never above the sum of the column norms
    assert len({tuple(r) for r in _SIGNS}) == 128


def test_report_puts_the_threat_rate_beside_the_successes_and_warns_below_70_percent() -> None:
    from pipeline.report.sections import threat_cells, threat_warnings

    def mode(count: int) -> dict:
        return {
            "threatened": {
                "count": count,
                "trials": 20,
                "fraction": count / 20,
                "ci95": [0.5, 0.9],
                "successes": count - 1,
                "feasible": count - 2,
                "feasible_successes": count - 3,
            }
        }

    cells = threat_cells(mode(13))
    assert cells[0].startswith("13 / 20 = 65 %") and cells[1] == "12 / 13" and cells[2] == "10 / 11"
    assert threat_cells({}) == ["–", "–", "–"]
    warned = threat_warnings({"dynamic": mode(13), "none": mode(15)})  # 65 % and 75 %
    assert len(warned) == 1 and "dynamic" in str(warned[0]) and "65 %" in str(warned[0])
    assert "do not record" in str(threat_warnings({"old": {}})[0])
