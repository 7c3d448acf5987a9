"""Thrown objects: a ball on a ballistic arc through a chosen meeting point (the ``thrown`` preset).

Trial ``i`` of a ``scenario.object = "ball"`` scenario (docs/simulation.md, "Thrown objects"):

1. **Meeting point.** Hold task, ``meet = "arm"``: a point of the arm at its home posture, a
   moving link drawn uniformly, then one of its covering spheres' centres
   (:func:`arm_meeting_points`; ``meet = "flange"``: the flange). Reach task: a point of the
   nominal flange path (:func:`pipeline.sim.reach.choose_meeting` with no height limit: a ball
   reaches any height).
2. **Velocity there.** Speed uniform in ``scenario.speed`` [m/s], direction from ±y within
   ``heading_spread_deg`` in the table plane and ``elevation_deg`` above it.
3. **Launch.** Flight time ``T = D / v_h`` (``D`` uniform in ``scenario.distance``, ``v_h`` the
   horizontal speed), rounded to whole physics steps; :func:`ballistic_launch` solves for the
   launch position and velocity so that the centre passes through the meeting point after
   ``T`` under gravity — for MuJoCo's semi-implicit Euler step exactly (``p_N = p_0 + v_0 T +
   g T (T + h) / 2``), so the simulated ball passes within float rounding of it. A draw whose arc
   would touch the table (centre below ``radius + 2 cm``) or start outside ±2.5 m is redrawn.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from pipeline.controller.tracking import GRAVITY

__all__ = ["arc_min_height", "arm_meeting_points", "ballistic_launch", "sample_throw"]

#: [m] the arc keeps the ball's centre this far above its resting height before the meeting
_TABLE_GAP = 0.02
#: [m] the launch point lies within this of the base in x, y and below this height
_BOUND = 2.5


def ballistic_launch(
    meet: np.ndarray, v_meet: np.ndarray, flight_time: float, timestep: float = 0.0, g: float = GRAVITY
) -> tuple[np.ndarray, np.ndarray]:
    """Launch position (3,) [m] and velocity (3,) [m/s] of a ball whose centre is at ``meet`` (3,)
    [m] with velocity ``v_meet`` (3,) [m/s] ``flight_time`` [s] later under gravity ``g`` [m/s²]
    along −z. ``timestep`` [s] > 0: exact for the semi-implicit Euler integration of that step
    (``flight_time`` a whole number of steps), 0: the continuous arc."""
    gv = np.array([0.0, 0.0, -g])
    T = float(flight_time)
    v0 = np.asarray(v_meet, float) - gv * T
    p0 = np.asarray(meet, float) - v0 * T - 0.5 * gv * T * (T + timestep)
    return p0, v0


def arc_min_height(p0: np.ndarray, v0: np.ndarray, flight_time: float, g: float = GRAVITY) -> float:
    """Lowest height [m] of the centre on the arc from ``p0`` with ``v0`` over ``[0, flight_time]``."""
    ts = [0.0, float(flight_time)]
    t_top = v0[2] / g
    if 0.0 < t_top < flight_time:
        ts.append(t_top)
    return float(min(p0[2] + v0[2] * t - 0.5 * g * t * t for t in ts))


def arm_meeting_points(prep: Any) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """The candidate meeting points on the arm at its home posture: the centres (S, 3) [m, world]
    of the links' covering spheres (:class:`~pipeline.controller.wholearm.ArmSpheres`), each sphere's
    link name and link index (S,)."""
    sc = prep.scene
    m = sc.model
    d = mujoco.MjData(m)
    d.qpos[sc.qadr] = prep.q_home
    mujoco.mj_kinematics(m, d)
    sp = prep.spheres.spheres
    body = sp[:, 0].astype(np.int64)
    centres = d.xpos[body] + np.einsum("sij,sj->si", d.xmat[body].reshape(-1, 3, 3), sp[:, 2:5])
    names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b)) or str(b) for b in body)
    return centres, names, sp[:, 1].astype(np.int64)


def _choose_arm_point(rng: np.random.Generator, points: Any) -> tuple[np.ndarray, str]:
    """A link uniformly, then one of its sphere centres uniformly."""
    centres, names, links = points
    ids = np.unique(links)
    li = ids[rng.integers(len(ids))]
    rows = np.flatnonzero(links == li)
    j = int(rows[rng.integers(len(rows))])
    return centres[j].copy(), names[j]


def sample_throw(
    rng: np.random.Generator,
    sc: Any,
    meet: np.ndarray,
    radius: float,
    timestep: float,
    max_flight: float = math.inf,
    tries: int = 32,
) -> dict[str, Any]:
    """The throw through ``meet`` (3,) [m] (module docstring, steps 2–3): the spec fields
    ``box_speed`` (speed at the meeting) [m/s], ``box_spin_deg``, ``heading_deg``,
    ``launch_distance`` (horizontal) [m], ``aim`` (the meeting point's x, y), ``yaw_deg``,
    ``launch_position`` / ``launch_velocity``, ``meet_point`` and ``flight`` [s]. ``max_flight``
    [s]: the flight is shortened to at most this (a reach's meeting time)."""
    best: dict[str, Any] | None = None
    best_h = -math.inf
    spin = float(rng.uniform(*sc.spin_deg) * rng.choice([-1.0, 1.0]))
    yaw = float(rng.uniform(0.0, 180.0))
    for _ in range(tries):
        speed = float(rng.uniform(*sc.speed))
        side = sc.side if sc.side != "both" else ("left" if rng.random() < 0.5 else "right")
        heading = (-90.0 if side == "left" else 90.0) + rng.uniform(
            -sc.heading_spread_deg, sc.heading_spread_deg
        )
        el = math.radians(rng.uniform(*sc.elevation_deg))
        h = math.radians(heading)
        v_meet = speed * np.array([math.cos(el) * math.cos(h), math.cos(el) * math.sin(h), math.sin(el)])
        dist = float(rng.uniform(*sc.distance))
        T = min(dist / max(speed * math.cos(el), 1e-6), max_flight)
        n = max(1, round(T / timestep))
        T = n * timestep
        p0, v0 = ballistic_launch(meet, v_meet, T, timestep)
        low = arc_min_height(p0, v0, T) - (radius + _TABLE_GAP)
        inside = max(abs(p0[0]), abs(p0[1]), p0[2]) <= _BOUND
        plan = {
            "box_speed": speed,
            "box_spin_deg": spin,
            "heading_deg": float(heading),
            "launch_distance": float(math.hypot(*(meet[:2] - p0[:2]))),
            "aim": (float(meet[0]), float(meet[1])),
            "yaw_deg": yaw,
            "launch_position": tuple(float(v) for v in p0),
            "launch_velocity": tuple(float(v) for v in v0),
            "meet_point": tuple(float(v) for v in meet),
            "flight": T,
        }
        if low >= 0 and inside:
            return plan
        score = min(low, _BOUND - max(abs(p0[0]), abs(p0[1]), p0[2]))
        if score > best_h:
            best, best_h = plan, score
    assert best is not None
    return best


def sample_thrown_hold(
    config: Any, sc: Any, seed: int, i: int, points: Any | None, target: np.ndarray, timestep: float
) -> dict[str, Any]:
    """The spec fields of hold trial ``i`` with a thrown ball (launched at t = 0, meeting at its
    flight time; the trial runs at least ``scenario.duration`` past it)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, i, 17]))
    if sc.meet == "arm" and points is not None:
        meet, link = _choose_arm_point(rng, points)
    else:
        meet, link = np.asarray(target, float).copy(), None
    plan = sample_throw(rng, sc, meet, config.ball.radius, timestep)
    T = plan.pop("flight")
    return {
        **plan,
        "aim_dx": 0.0,
        "aim_dy": 0.0,
        "duration": float(T + rng.uniform(*sc.duration)),
        "max_duration": float(max(sc.max_duration, T + sc.duration[1])),
        "object": "ball",
        "meet_link": link,
    }
