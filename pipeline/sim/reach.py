"""The reach task: the arm follows the learned motion from a demo start while a box crosses its path.

``pipeline simulate --task reach`` (docs/simulation.md, "Reach task"). Trial ``i``:

1. **Start.** One of the model's recorded demo starts (``demo_starts`` of ``seds/1``, the
   training demos' first points), chosen uniformly, plus an offset uniform in a ball of radius
   ``reach.start_offset``; the arm rests there (joint posture by IK, :func:`start_posture`).
2. **Nominal path.** The model's obstacle-free rollout from that start as the controller
   executes it (:func:`nominal_paths`: forward Euler of ``f`` with the DS speed cap
   ``control.max_ds_speed``, the cap of the 1 kHz tick), until it is within ``tol`` of the
   attractor; its nominal time to reach is the first time within ``reach.tolerance``.
3. **Meeting point.** Drawn uniformly in arc length on the part ``reach.meet_fraction`` of the
   path (default: its last two-thirds) before it comes within ``reach.tolerance`` of the target,
   where the flange is at most ``reach.meet_height`` above the box top, so that the box can hit
   it (no such point: the lowest point of that part).
4. **Box.** Speed, spin, launch distance, yaw and aim offsets from the scenario (or preset) as
   in the hold task, the speed at least what it takes to slide off the table's far edge
   (``reach.leave_table``; a box lying still on the table keeps the filtered arm from settling,
   docs/simulation.md); its line goes through the meeting point's (x, y) (``TrialSpec.aim``) along
   ±y within the scenario's heading spread (:func:`choose_heading`: the line keeps
   ``reach.base_clearance`` from the robot's base, the box waiting at its launch point keeps
   ``reach.rest_clearance`` from the path before the meeting, the launch point is on the table).
   It is launched at ``launch_time = t_meet − τ`` where ``τ`` is its travel time over the launch
   distance under Coulomb friction (:func:`box_travel_time`, deceleration ``μ g``): the plain DS
   (the ``none`` mode) would meet it.
5. **End and success.** The trial runs at least until the meeting time, then until the box has
   passed or stopped *and* the flange is within ``reach.tolerance`` of the target, at most the
   nominal time to reach (or the meeting time, if later) plus ``reach.dodge_time`` or the nominal
   time to reach, whichever is longer. Success = no contact of a moving link with
   the box or the table and the flange within ``reach.tolerance`` of the target at the end; the
   time to reach is when it last entered that ball.

Everything here is a pure function of its arguments (random draws from the generator given).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from pipeline.errors import ConfigError, DataError
from pipeline.seds.model import SedsModel
from pipeline.sim.config import DodgeConfig, Scenario

__all__ = [
    "GRAVITY",
    "NOMINAL_DT",
    "box_travel_time",
    "choose_heading",
    "choose_link_meeting",
    "choose_meeting",
    "demo_starts",
    "meeting_qualifies",
    "nominal_paths",
    "reach_nominal",
    "reachable_starts",
    "sample_reach",
    "start_posture",
    "table_exit",
    "time_to_reach",
]

#: [s] step of the nominal rollout (the trial stores it at this spacing too).
NOMINAL_DT = 0.002
#: [m/s²] the scene's gravity (:mod:`pipeline.sim.scene`).
GRAVITY = 9.81
#: Centre (x, y) and half extent [m] of the square table top (:mod:`pipeline.sim.scene`).
TABLE_CENTRE = np.array([0.4, 0.0])
TABLE_HALF = 1.2
#: [m] a launch point keeps this far inside the table's edge; a leaving box slides this far past it.
_LAUNCH_MARGIN = 0.2
_EXIT_MARGIN = 0.15


def demo_starts(model: Any) -> np.ndarray:
    """The training demos' first points (M, d) [m] that a ``seds/1`` model records (its
    ``demo_starts`` field, validated by :class:`~pipeline.seds.model.SedsModel` on load).

    ``model`` a :class:`~pipeline.seds.model.SedsModel` or the model's JSON object. Raises
    :class:`ConfigError` when the model does not record them (files fitted before the field).
    """
    if isinstance(model, Mapping):
        model = SedsModel.from_json(model)
    if model.demo_starts is None:
        raise ConfigError("this model does not record its demo starts; refit it with pipeline fit")
    return np.asarray(model.demo_starts, dtype=float)


def nominal_paths(
    model: Any, starts: np.ndarray, *, max_speed: float, tol: float = 0.002, horizon: float = 30.0
) -> np.ndarray:
    """Obstacle-free rollouts (T, n, d) [m] of ``model`` from ``starts`` (n, d), step :data:`NOMINAL_DT`.

    ``x_{j+1} = x_j + dt c(f(x_j))`` with ``c`` the tick's speed cap (``|v| > max_speed`` scaled to
    ``max_speed``, direction kept; ``max_speed = 0``: none); all rollouts advance together until
    every one is within ``tol`` [m] of the attractor or ``horizon`` [s] has passed.
    """
    X = np.atleast_2d(np.asarray(starts, float)).copy()
    xs = np.asarray(model.attractor, float)
    n_max = round(horizon / NOMINAL_DT) + 1
    out = [X.copy()]
    for _ in range(n_max - 1):
        if np.all(np.linalg.norm(X - xs, axis=1) <= tol):
            break
        V = model.f(X)
        if max_speed > 0:
            s = np.linalg.norm(V, axis=1, keepdims=True)
            V = np.where(s > max_speed, V * (max_speed / np.maximum(s, 1e-300)), V)
        X = X + NOMINAL_DT * V
        out.append(X.copy())
    return np.stack(out)


def time_to_reach(path: np.ndarray, target: np.ndarray, tol: float, dt: float = NOMINAL_DT) -> float:
    """First time [s] the path (T, d) sampled every ``dt`` is within ``tol`` of ``target``; inf if never."""
    hit = np.flatnonzero(np.linalg.norm(path - np.asarray(target, float), axis=1) <= tol)
    return float(hit[0] * dt) if hit.size else math.inf


def box_travel_time(distance: float, speed: float, decel: float) -> float:
    """Time [s] a box launched at ``speed`` [m/s] and slowed by ``decel`` [m/s²] takes to cover
    ``distance`` [m] (``d = v τ − a τ²/2``); inf when it stops before."""
    if decel <= 0:
        return distance / speed
    disc = speed * speed - 2.0 * decel * distance
    if disc < 0:
        return math.inf
    return (speed - math.sqrt(disc)) / decel


def choose_meeting(
    path: np.ndarray,
    rng: np.random.Generator,
    fraction: tuple[float, float],
    z_max: float,
    target: np.ndarray | None = None,
    tol: float = 0.0,
) -> int:
    """Index of the meeting point on ``path`` (T, 3): uniform in arc length over the samples whose
    arc-length fraction is in ``fraction``, farther than ``tol`` [m] from ``target`` (the arm is
    still on its way) and at most ``z_max`` [m] high (none that low: the lowest of them, which
    :func:`meeting_qualifies` reports)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    part, ok = _meeting_part(path, fraction, z_max, target, tol)
    if part is None:
        return len(path) - 1
    if ok.size == 0:
        return int(part[np.argmin(path[part, 2])])
    w = np.concatenate([[0.0], seg])[ok]  # length of path that ends at each sample
    if w.sum() <= 0:
        return int(ok[rng.integers(ok.size)])
    return int(rng.choice(ok, p=w / w.sum()))


def _meeting_part(
    path: np.ndarray,
    fraction: tuple[float, float],
    z_max: float,
    target: np.ndarray | None,
    tol: float,
) -> tuple[np.ndarray | None, np.ndarray]:
    """The samples of :func:`choose_meeting`'s part of ``path`` and those of them at most ``z_max``
    high (None, empty: a path of no length)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    L = arc[-1]
    if L <= 0:
        return None, np.zeros(0, dtype=np.int64)
    frac = arc / L
    away = np.ones(len(path), bool) if target is None else np.linalg.norm(path - target, axis=1) > tol
    part = np.flatnonzero((frac >= fraction[0]) & (frac <= fraction[1]) & away)
    if part.size == 0:
        part = np.array([len(path) - 1])
    return part, part[path[part, 2] <= z_max]


def meeting_qualifies(
    path: np.ndarray,
    fraction: tuple[float, float],
    z_max: float,
    target: np.ndarray | None = None,
    tol: float = 0.0,
) -> bool:
    """Whether :func:`choose_meeting` finds a point the object can reach (at most ``z_max`` high on
    the drawn part of ``path``); False: it falls back to the part's lowest point."""
    part, ok = _meeting_part(path, fraction, z_max, target, tol)
    return part is not None and ok.size > 0


def _line_distance(point: np.ndarray, u: np.ndarray, q: np.ndarray) -> float:
    """Distance [m] of ``q`` (2,) from the line through ``point`` along unit ``u`` (2,)."""
    r = q - point
    return float(abs(r[0] * u[1] - r[1] * u[0]))


def choose_heading(
    rng: np.random.Generator,
    sc: Scenario,
    aim: np.ndarray,
    distance: float,
    before: np.ndarray,
    rest_clearance: float,
    base_clearance: float,
    tries: int = 24,
) -> float:
    """A heading [deg] for a box line through ``aim`` (2,): from ±y within ``sc.heading_spread_deg``
    (``sc.side``), the first draw whose line keeps ``base_clearance`` [m] from the base axis (0, 0),
    whose launch point ``aim − distance u`` is on the table and keeps ``rest_clearance`` [m] from
    the path ``before`` (K, 2) the meeting; else the draw with the largest worst margin."""
    best, best_margin = 0.0, -math.inf
    for _ in range(tries):
        side = sc.side if sc.side != "both" else ("left" if rng.random() < 0.5 else "right")
        base = -90.0 if side == "left" else 90.0
        heading = base + rng.uniform(-sc.heading_spread_deg, sc.heading_spread_deg)
        u = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
        launch = aim - distance * u
        rest = float(np.min(np.linalg.norm(before - launch, axis=1))) if before.size else math.inf
        margin = min(
            _line_distance(aim, u, np.zeros(2)) - base_clearance,
            rest - rest_clearance,
            TABLE_HALF - _LAUNCH_MARGIN - float(np.max(np.abs(launch - TABLE_CENTRE))),
        )
        if margin >= 0:
            return float(heading)
        if margin > best_margin:
            best, best_margin = float(heading), margin
    return best


def table_exit(point: np.ndarray, u: np.ndarray) -> float:
    """Distance [m] from ``point`` (2,) on the table along unit ``u`` (2,) to the table top's edge."""
    rel = np.asarray(point, float) - TABLE_CENTRE
    with np.errstate(divide="ignore"):
        steps = np.where(u > 0, (TABLE_HALF - rel) / u, np.where(u < 0, (-TABLE_HALF - rel) / u, np.inf))
    return float(max(np.min(steps), 0.0))


def _offset(rng: np.random.Generator, radius: float, d: int) -> np.ndarray:
    """A point uniform in the ball of ``radius`` in d dimensions."""
    v = rng.standard_normal(d)
    v /= max(float(np.linalg.norm(v)), 1e-12)
    return v * radius * rng.random() ** (1.0 / d)


def choose_link_meeting(
    rng: np.random.Generator,
    path: np.ndarray,
    links: tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]],
    fraction: tuple[float, float],
    z_max: float,
    target: np.ndarray,
    tol: float,
) -> tuple[int, np.ndarray, str] | None:
    """A meeting point on any moving link along the nominal motion: ``links`` = (times (K,) [s],
    sphere centres (K, S, 3) [m], radii (S,) [m], link names (S,)) of the arm's covering spheres
    along it (:func:`pipeline.sim.threat.nominal_link_spheres`); the candidates are the spheres
    at the samples on :func:`choose_meeting`'s part of the flange ``path`` whose lowest point is
    at most ``z_max`` [m] high; a link drawn uniformly among those with candidates, then one of its
    candidates. Returns (path index, sphere centre, link) or None when none qualifies."""
    times, C, radii, names = links
    part, _ = _meeting_part(path, fraction, math.inf, target, tol)
    if part is None or not len(times):
        return None
    idx = np.clip(np.round(times / NOMINAL_DT).astype(np.int64), 0, len(path) - 1)
    on = np.isin(idx, part)
    ok = on[:, None] & (C[:, :, 2] - radii[None, :] <= z_max)
    if not ok.any():
        return None
    cand_k, cand_s = np.nonzero(ok)
    link_of = np.array(names, dtype=object)[cand_s]
    ls = sorted(set(link_of))
    pick = ls[int(rng.integers(len(ls)))]
    rows = np.flatnonzero(link_of == pick)
    j = int(rows[rng.integers(len(rows))])
    k, sph = int(cand_k[j]), int(cand_s[j])
    return int(idx[k]), C[k, sph].copy(), str(pick)


def _reach_z_max(cfg: DodgeConfig, sc: Scenario) -> float:
    """How high [m] the scenario's object can meet the flange: a sliding box its top plus
    ``reach.meet_height``, a thrown ball anywhere."""
    return math.inf if sc.object == "ball" else cfg.box.size[2] + cfg.reach.meet_height


def _ball_plan(
    rng: np.random.Generator,
    cfg: DodgeConfig,
    sc: Scenario,
    path: np.ndarray,
    target: np.ndarray,
    meeting: tuple[int, np.ndarray, str] | None = None,
) -> dict[str, Any]:
    """The meeting point on the nominal ``path`` (or ``meeting``, on a link) and the throw through it
    (:mod:`pipeline.sim.thrown`), launched at ``t_meet − T`` (at most the meeting time: the flight
    is shortened to it)."""
    from pipeline.sim.thrown import sample_throw

    rc = cfg.reach
    if meeting is None:
        i_meet = choose_meeting(path, rng, rc.meet_fraction, math.inf, target, rc.tolerance)
        point = path[i_meet].copy()
    else:
        i_meet, point = meeting[0], np.asarray(meeting[1], float).copy()
    t_meet = i_meet * NOMINAL_DT
    dt = cfg.physics.timestep
    plan = sample_throw(rng, sc, point, cfg.ball.radius, dt, max_flight=max(t_meet, dt))
    T = plan.pop("flight")
    t_reach = time_to_reach(path, target, rc.tolerance)
    if not math.isfinite(t_reach):
        t_reach = (len(path) - 1) * NOMINAL_DT
    launch = round(max(t_meet - T, 0.0) / dt) * dt
    return {
        **plan,
        "aim_dx": 0.0,
        "aim_dy": 0.0,
        "launch_time": float(launch),
        "duration": float(launch + T),
        "max_duration": float(max(t_reach, t_meet) + max(rc.dodge_time, t_reach)),
        "object": "ball",
    }


def _box_plan(
    rng: np.random.Generator,
    cfg: DodgeConfig,
    sc: Scenario,
    path: np.ndarray,
    target: np.ndarray,
    meeting: tuple[int, np.ndarray, str] | None = None,
) -> dict[str, Any]:
    """The meeting point and the box's launch for one nominal ``path`` (T, 3) (module docstring);
    ``meeting`` (path index, point (3,) [m], link) a meeting point already chosen on a link
    (:func:`choose_link_meeting`; None: on the flange's path, :func:`choose_meeting`)."""
    rc = cfg.reach
    if sc.object == "ball":
        return _ball_plan(rng, cfg, sc, path, target, meeting)
    if meeting is None:
        i_meet = choose_meeting(
            path, rng, rc.meet_fraction, cfg.box.size[2] + rc.meet_height, target, rc.tolerance
        )
        aim = path[i_meet, :2].copy()
    else:
        i_meet, aim = meeting[0], meeting[1][:2].copy()
    t_meet = i_meet * NOMINAL_DT
    distance = float(rng.uniform(*sc.distance))
    decel = cfg.box.friction * GRAVITY
    speed = float(rng.uniform(*sc.speed))  # redrawn above the floor once the heading is known
    spin = float(rng.uniform(*sc.spin_deg) * rng.choice([-1.0, 1.0]))
    tau = box_travel_time(distance, speed, decel)
    if tau > t_meet:  # the box could not arrive in time from that far: start it nearer
        distance = max(speed * t_meet - 0.5 * decel * t_meet**2, 0.05)
        tau = box_travel_time(distance, speed, decel)
    heading = choose_heading(rng, sc, aim, distance, path[:i_meet, :2], rc.rest_clearance, rc.base_clearance)
    if rc.leave_table:
        u = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
        v_min = math.sqrt(2.0 * decel * (distance + table_exit(aim, u) + _EXIT_MARGIN))
        if speed < v_min:
            speed = float(min(v_min, sc.speed[1]) + (sc.speed[1] - min(v_min, sc.speed[1])) * rng.random())
        tau = box_travel_time(distance, speed, decel)
    t_reach = time_to_reach(path, target, rc.tolerance)
    if not math.isfinite(t_reach):
        t_reach = (len(path) - 1) * NOMINAL_DT
    return {
        "box_speed": speed,
        "box_spin_deg": spin,
        "heading_deg": heading,
        "launch_distance": distance,
        "aim": (float(aim[0]), float(aim[1])),
        "aim_dx": float(rng.uniform(-sc.aim_offset[0], sc.aim_offset[0])),
        "aim_dy": float(rng.uniform(-sc.aim_offset[1], sc.aim_offset[1])),
        "yaw_deg": float(rng.uniform(0.0, 180.0)),
        "launch_time": float(max(t_meet - tau, 0.0)),
        "duration": float(t_meet),
        # a dodge may take as long again as the plain reach (slowly taught motions come back slowly)
        "max_duration": float(max(t_reach, t_meet) + max(rc.dodge_time, t_reach)),
    }


def sample_reach(
    config: DodgeConfig,
    model: Any,
    n: int,
    seed: int,
    preset: str | None = None,
    starts: np.ndarray | None = None,
    notes: list[str] | None = None,
    links: Any = None,
) -> list[dict[str, Any]]:
    """The reach fields of ``n`` trials' :class:`~pipeline.sim.campaign.TrialSpec` (``start``, the
    box and its timing, ``duration``, ``max_duration``); trial ``i`` depends only on
    ``(config, model, starts, seed, i)``. ``starts`` (M, 3) the demo starts to draw from (None:
    all of :func:`demo_starts`, which raises :class:`ConfigError` when the model records none).
    ``notes``: when some trials' nominal paths have no point the object can reach (a sliding box:
    none low enough, :func:`meeting_qualifies`), one line saying how many is appended to it (their
    meeting point is then the lowest point of the drawn part). ``links``: with ``scenario.meet =
    "arm"``, a function of a start (3,) giving the arm's covering spheres along its nominal motion
    (:func:`pipeline.sim.threat.nominal_link_spheres`): the meeting point is then on any link
    (:func:`choose_link_meeting`; None, or no link point qualifies: on the flange's path)."""
    S = demo_starts(model) if starts is None else np.atleast_2d(np.asarray(starts, float))
    sc = config.preset(preset)
    rngs = [np.random.default_rng(np.random.SeedSequence([seed, i, 13])) for i in range(n)]
    starts = np.array(
        [S[r.integers(len(S))] + _offset(r, config.reach.start_offset, S.shape[1]) for r in rngs]
    )
    if n == 0:
        return []
    target = np.asarray(model.attractor, float)
    paths = nominal_paths(model, starts, max_speed=config.control.max_ds_speed)
    out = []
    unqualified = []
    rc = config.reach
    for i, r in enumerate(rngs):
        path = _trim(paths[:, i], target)
        meeting = None
        if sc.meet == "arm" and links is not None:
            meeting = choose_link_meeting(
                r, path, links(starts[i]), rc.meet_fraction, _reach_z_max(config, sc), target, rc.tolerance
            )
            if meeting is None:
                unqualified.append(i)
        elif not meeting_qualifies(path, rc.meet_fraction, _reach_z_max(config, sc), target, rc.tolerance):
            unqualified.append(i)
        plan = _box_plan(r, config, sc, path, target, meeting)
        if meeting is not None:
            plan["meet_link"] = meeting[2]
            plan.setdefault("meet_point", tuple(float(v) for v in meeting[1]))
        out.append({"start": tuple(float(v) for v in starts[i]), **plan})
    if unqualified and notes is not None:
        notes.append(
            f"warning: {len(unqualified)} of {n} reach trials have no point of their nominal path that "
            f"the {sc.object} can reach (flange at most {_reach_z_max(config, sc):.3f} m high on "
            f"{rc.meet_fraction[0]:.2f}-{rc.meet_fraction[1]:.2f} of the path); they meet at its lowest "
            f"point (trials {', '.join(map(str, unqualified[:10]))}{', ...' if len(unqualified) > 10 else ''})"
        )
    return out


def _trim(path: np.ndarray, target: np.ndarray, tol: float = 0.002) -> np.ndarray:
    """``path`` (T, d) up to its first sample within ``tol`` of ``target`` (batched rollouts run on
    until the slowest one arrives)."""
    hit = np.flatnonzero(np.linalg.norm(path - target, axis=1) <= tol)
    return path[: hit[0] + 1] if hit.size else path


def start_posture(scene: Any, start: np.ndarray, q_home: np.ndarray) -> np.ndarray:
    """Joint posture (7,) [rad] putting the flange at ``start`` [m]: damped least-squares IK from
    the home posture with the null space pulled towards it (the posture family the controller's
    own null-space term keeps; the same solver as the home posture). Raises :class:`DataError`
    when the start is out of reach."""
    from pipeline.sim.context import _solve_home

    try:
        return _solve_home(scene, np.asarray(start, float), np.asarray(q_home, float))
    except DataError as e:
        raise DataError(f"reach start: {e}") from None


def reachable_starts(scene: Any, starts: np.ndarray, q_home: np.ndarray, radius: float) -> np.ndarray:
    """Which ``starts`` (M, 3) the arm can start from (M,) bool: the start and the six points
    ``radius`` [m] from it along ±x, ±y, ±z all have an IK posture (:func:`start_posture`)."""
    probes = np.vstack([np.zeros(3), radius * np.eye(3), -radius * np.eye(3)])
    ok = np.ones(len(starts), dtype=bool)
    for i, s in enumerate(np.atleast_2d(np.asarray(starts, float))):
        for p in probes:
            try:
                start_posture(scene, s + p, q_home)
            except DataError:
                ok[i] = False
                break
    return ok


def reach_nominal(ctx: Any, start: Any) -> np.ndarray:
    """The nominal path (T, 3) [m] of a reach trial from ``start``, as :func:`sample_reach` planned it,
    sampled at the trial's record spacing (``physics.record_every`` steps), ending within 2 mm of the
    target; a :class:`~pipeline.sim.context.TrialContext` ``ctx`` gives model and config."""
    cfg = ctx.config
    path = _trim(
        nominal_paths(ctx.model, np.asarray(start, float)[None], max_speed=cfg.control.max_ds_speed)[:, 0],
        np.asarray(ctx.model.attractor, float),
    )
    every = max(1, round(cfg.physics.record_every * cfg.physics.timestep / NOMINAL_DT))
    return np.ascontiguousarray(path[::every])
