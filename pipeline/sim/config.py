"""Settings of the dodge trials (``configs/dodge.toml`` mirrors these defaults exactly).

Units: m, s, kg; angles in degrees where the name says ``_deg``. The default scenario is the
paper's (Khansari-Zadeh & Billard 2012, Sec. IV): the box slid at the arm from about 0.5 m with a
peak linear speed of 0.6–1.5 m/s and an angular speed of 40–120 deg/s, trials 0.8–1.3 s; the
``hard`` preset goes up to 2.5 m/s and 240 deg/s. Box envelope: η = (3.5, 2.0, 1.5), ρ = 2,
σ = 30, κ = 0; table η = 1.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import ClassVar

from pipeline.config import bounded, check_bounds, require
from pipeline.geometry.paper import ANCHORS, DEFAULT_ANCHOR, DEFAULT_MAX_POWER, PAPER_BOX_SIZE, PAPER_ETA

__all__ = [
    "AvoidanceConfig",
    "BallConfig",
    "BoxConfig",
    "ControlConfig",
    "DodgeConfig",
    "PhysicsConfig",
    "Presets",
    "ReachConfig",
    "RobotConfig",
    "Scenario",
    "SensingConfig",
    "ThreatConfig",
]


def _range(name: str, r: tuple[float, float], lo: float = 0.0, hi: float = math.inf) -> None:
    """``r`` is a finite range [low, high] within [lo, hi]."""
    require(all(math.isfinite(v) for v in r), f"{name} must be finite, got {list(r)}")
    require(r[0] >= lo, f"{name} must be >= {lo:g}, got {list(r)}")
    require(r[0] <= r[1], f"{name} must be [low, high] with low <= high, got {list(r)}")
    require(r[1] <= hi, f"{name} must be within [{lo:g}, {hi:g}], got {list(r)}")


@dataclass(frozen=True)
class Scenario:
    """How the box is launched (sampled uniformly in each range per trial).

    ``speed`` [m/s]: peak (launch) linear speed; ``spin_deg`` [deg/s]: angular speed about the
    vertical, random sign; ``distance`` [m]: launch distance from the aim point; ``aim_offset``
    [m]: half-ranges (x, y) of the aim point around the target; ``heading_spread_deg`` [deg]: the
    direction of travel is within this angle of the ±y axis (the line then misses the robot base);
    ``duration`` [s]: the trial runs at least this long, then until the box has passed or stopped,
    at most ``max_duration``; ``side``: launch from ``both`` sides, only ``left`` (+y) or ``right``.
    ``boxes``: boxes per trial (1 or 2); each further box is sampled like the first, from either
    side whatever ``side`` says, launched ``box_delay`` [s] (a range) after the first.

    Thrown objects (``object = "ball"``, the ``thrown`` preset; :mod:`pipeline.sim.thrown`): the
    ball (``[ball]``) flies a ballistic arc through a meeting point, ``speed`` [m/s] is its speed
    there, its direction there is within ``heading_spread_deg`` of ±y in the table plane and
    ``elevation_deg`` [deg] (a range; negative: descending) above it, ``distance`` [m] the
    horizontal distance from its launch point, ``spin_deg`` its spin about the vertical;
    ``duration`` [s] the time the trial runs at least past the meeting; ``meet``: the meeting
    point is the flange (``"flange"``) or a point on any moving link (``"arm"``, at the home
    posture; the reach task: a point of the nominal flange path).
    """

    speed: tuple[float, float] = (0.6, 1.5)
    spin_deg: tuple[float, float] = (40.0, 120.0)
    distance: tuple[float, float] = (0.45, 0.55)
    aim_offset: tuple[float, float] = bounded((0.04, 0.04), ge=0, unit="m")
    heading_spread_deg: float = bounded(35.0, ge=0, le=60, unit="deg")
    duration: tuple[float, float] = (0.8, 1.3)
    max_duration: float = 2.5
    side: str = "both"
    boxes: int = 1
    box_delay: tuple[float, float] = (0.0, 0.3)
    object: str = "box"
    elevation_deg: tuple[float, float] = bounded((-30.0, 10.0), ge=-80, le=80, unit="deg")
    meet: str = "flange"

    def __post_init__(self) -> None:
        check_bounds(self, "scenario")
        require(self.object in ("box", "ball"), f"scenario.object must be box or ball, got {self.object!r}")
        require(self.meet in ("flange", "arm"), f"scenario.meet must be flange or arm, got {self.meet!r}")
        require(
            self.elevation_deg[0] <= self.elevation_deg[1],
            f"scenario.elevation_deg must be [low, high], got {list(self.elevation_deg)}",
        )
        require(
            self.object == "box" or self.boxes == 1, "scenario.object = 'ball' throws one ball (boxes = 1)"
        )
        require(self.boxes in (1, 2), f"scenario.boxes must be 1 or 2, got {self.boxes}")
        _range("scenario.box_delay", self.box_delay)
        _range("scenario.speed", self.speed)
        _range("scenario.spin_deg", self.spin_deg)
        _range("scenario.distance", self.distance)
        require(self.distance[0] > 0.2, f"scenario.distance must be > 0.2 m, got {list(self.distance)}")
        _range("scenario.duration", self.duration)
        require(self.duration[0] > 0, "scenario.duration must be > 0")
        require(
            self.max_duration >= self.duration[1],
            f"scenario.max_duration ({self.max_duration}) must be >= the longest duration ({self.duration[1]})",
        )
        require(
            self.side in ("both", "left", "right"),
            f"scenario.side must be both, left or right, got {self.side!r}",
        )


@dataclass(frozen=True)
class Presets:
    """Named scenarios for ``--preset`` (``two_boxes`` is ``--preset two-boxes``)."""

    hard: Scenario = Scenario(speed=(1.0, 2.5), spin_deg=(60.0, 240.0))
    two_boxes: Scenario = Scenario(boxes=2)
    thrown: Scenario = Scenario(
        object="ball",
        speed=(2.0, 6.0),
        spin_deg=(0.0, 360.0),
        distance=(1.0, 1.5),
        aim_offset=(0.0, 0.0),
        heading_spread_deg=35.0,
        duration=(0.3, 0.5),
        max_duration=2.5,
        elevation_deg=(-30.0, 10.0),
        meet="arm",
    )


@dataclass(frozen=True)
class ReachConfig:
    """The reach task (``pipeline simulate --task reach``, :mod:`pipeline.sim.reach`).

    ``start_offset`` [m]: the start is a recorded demo start plus a uniform offset in a ball of
    this radius; ``meet_fraction``: the meeting point is drawn uniformly in arc length on this
    part of the nominal path (fractions of its length); ``meet_height`` [m]: and where the flange
    is at most this high above the box top (the box must be able to hit it); ``tolerance`` [m]:
    reached = the flange within this distance of the target at the end; ``dodge_time`` [s]: the
    trial's cap is the nominal time to reach (or the meeting time) plus this or the nominal time
    to reach, whichever is longer; ``rest_clearance`` [m]: the box waiting
    at its launch point keeps at least this horizontal distance from the path before the
    meeting; ``base_clearance`` [m]: the box's line keeps this far from the robot's base axis;
    ``leave_table``: the box is fast enough to slide off the table's far edge before friction
    stops it (the lower end of the speed range is raised when needed; docs/simulation.md says
    why: a box lying still on the table, even 1.5 m away, keeps the arm from settling at its
    target through the filtered spin estimate's noise).
    """

    start_offset: float = bounded(0.03, ge=0, le=0.2, unit="m")
    meet_fraction: tuple[float, float] = (1.0 / 3.0, 1.0)
    meet_height: float = bounded(0.02, finite=True, unit="m")
    tolerance: float = bounded(0.02, gt=0, le=0.2, unit="m")
    dodge_time: float = bounded(10.0, gt=0, le=60, unit="s")
    rest_clearance: float = bounded(0.4, ge=0, unit="m")
    base_clearance: float = bounded(0.35, ge=0, unit="m")
    leave_table: bool = True

    def __post_init__(self) -> None:
        check_bounds(self, "reach")
        _range("reach.meet_fraction", self.meet_fraction, hi=1.0)


@dataclass(frozen=True)
class BoxConfig:
    """The box: full dimensions (x, y, z) [m], mass [kg], sliding friction (box and table)."""

    size: tuple[float, float, float] = bounded(PAPER_BOX_SIZE, gt=0, finite=True, unit="m")
    mass: float = bounded(0.5, gt=0, finite=True, unit="kg")
    friction: float = bounded(0.03, ge=0, le=2)

    def __post_init__(self) -> None:
        check_bounds(self, "box")


@dataclass(frozen=True)
class BallConfig:
    """The thrown ball (``scenario.object = "ball"``): ``radius`` [m], ``mass`` [kg], ``eta`` the
    safety factor of its spherical Γ envelope (half axes ``eta * radius``, powers 2, reference at
    its centre: the ellipsoid of the ball's own cloud), sliding ``friction`` against the table,
    ``speed_gain`` [s/m] its envelope scaled by ``1 + speed_gain |v|`` (the box's
    ``avoidance.speed_gain``, for the ball: a thrown object is fast)."""

    radius: float = bounded(0.04, gt=0, le=0.3, unit="m")
    mass: float = bounded(0.15, gt=0, finite=True, unit="kg")
    eta: float = bounded(2.5, ge=1, finite=True)
    friction: float = bounded(0.3, ge=0, le=2)
    speed_gain: float = bounded(0.0, ge=0, finite=True, unit="s/m")

    def __post_init__(self) -> None:
        check_bounds(self, "ball")


@dataclass(frozen=True)
class ThreatConfig:
    """The counterfactual threat and the physical limit of a dodge (:mod:`pipeline.sim.threat`):
    ``margin`` [m] the nominal arm counts as hit when a moving link comes this close to an object
    (0: contact); ``joint_accel_deg`` [deg/s²] the joint acceleration bound of the limit's
    stopping-time bound (every joint) when the controller has none (``[control] accel_limit`` =
    0); with one, the bound uses the controller's limit."""

    margin: float = bounded(0.0, ge=0, le=0.2, unit="m")
    joint_accel_deg: float = bounded(1500.0, gt=0, finite=True, unit="deg/s²")

    def __post_init__(self) -> None:
        check_bounds(self, "threat")


@dataclass(frozen=True)
class SensingConfig:
    """The optical tracker (:mod:`pipeline.sim.sensing`) and its Kalman filter (:mod:`pipeline.controller.tracking`).

    ``rate`` [Hz]; ``latency`` [s] capture-to-arrival delay plus up to ``latency_jitter`` [s];
    ``position_noise`` [m] σ per axis; ``orientation_noise_deg`` [deg] σ per axis of the error
    rotation vector; ``dropout``: probability a frame is lost; ``accel_psd`` [m²/s³] and
    ``angular_accel_psd`` [rad²/s³]: the filter's process noise; ``oracle``: the controller sees
    the true box state; ``predict``: extrapolate the estimate to the control time (lag compensation).

    An object at rest is taken at rest: when its frames of the last ``rest_window`` [s] (spanning
    at least ``rest_min_span`` [s]) all lie within ``rest_tolerance`` [m] of their mean and within
    ``rest_angle_deg`` [deg] of the newest orientation, the controller uses the filter's pose with zero twist (the filter's velocity
    estimate of a resting object is noise, and the modulation multiplies its angular part by the
    lever arm: without this a box resting 1 m away kept the arm centimetres off its target).
    ``rest_window = 0`` turns it off. An object whose newest frame is older than ``hold_after``
    [s] (a tracker that lost it) is held at the pose predicted for that moment, at rest: the
    estimate is not extrapolated on for ever along a velocity nobody confirms. Its envelope then
    grows by what it may have travelled since: ``max(|v|, lost_speed)`` [m/s] (``|v|`` its
    predicted speed at the hold) times the time since the hold, at most ``lost_growth_max`` [m]
    (the shape model's inflation by a sphere of that radius; back to its size with the next frame).
    """

    rate: float = bounded(240.0, ge=1, le=10000, unit="Hz")
    latency: float = bounded(0.008, ge=0, le=0.5, unit="s")
    latency_jitter: float = bounded(0.001, ge=0, le=0.5, unit="s")
    position_noise: float = bounded(0.0005, ge=0, unit="m")
    orientation_noise_deg: float = bounded(0.5, ge=0, unit="deg")
    dropout: float = bounded(0.0, ge=0, lt=1)
    accel_psd: float = bounded(10.0, gt=0, unit="m²/s³")
    angular_accel_psd: float = bounded(1000.0, gt=0, unit="rad²/s³")
    oracle: bool = False
    predict: bool = True
    rest_window: float = bounded(0.25, ge=0, le=10, unit="s")
    rest_tolerance: float = bounded(0.005, ge=0, le=1, unit="m")
    rest_angle_deg: float = bounded(5.0, ge=0, le=180, unit="deg")
    rest_min_span: float = bounded(0.025, ge=0, le=10, unit="s")
    hold_after: float = bounded(0.1, gt=0, le=60, unit="s")
    lost_speed: float = bounded(0.5, ge=0, le=100, unit="m/s")
    lost_growth_max: float = bounded(0.3, ge=0, le=10, unit="m")

    def __post_init__(self) -> None:
        check_bounds(self, "sensing")


@dataclass(frozen=True)
class AvoidanceConfig:
    """Envelopes and modulation parameters (Algorithm 1).

    Box: ``eta`` (3,) >= 1, reactivity ``rho`` > 0, velocity decay ``sigma`` > 0, ``tail_effect``
    (κ = 1); ``max_power``: cap on the envelope's powers (0 = none; see docs: high powers react
    late). Table: half axes, powers, ``table_eta``, ``table_clearance`` [m]: the table's Γ
    reference point raised by this much (the radius of the end-effector's own body, so that the
    controlled point's envelope keeps the flange, not only its centre, off the table); ``cbf_alpha`` [1/s] of the CBF peer; ``slide``:
    tangential slide of the modulation at boundary equilibria (0 = the paper's field; see
    docs/avoidance.md); ``speed_gain`` [s/m]: the box envelope's half axes are scaled by
    ``1 + speed_gain |v_box|`` (a larger margin for a box faster than the arm; 0 = the paper);
    ``anchor``: ``"base"`` re-anchors an envelope fitted about the box centre the paper's way
    (reference point on the table, z half axis = its top above the table), ``"as-fitted"`` keeps it.
    """

    eta: tuple[float, float, float] = bounded(PAPER_ETA, ge=1, finite=True)
    rho: float = bounded(2.0, gt=0, finite=True)
    sigma: float = bounded(30.0, gt=0, finite=True)
    tail_effect: bool = False
    max_power: int = DEFAULT_MAX_POWER
    table_half_axes: tuple[float, float, float] = bounded((3.0, 3.0, 0.01), gt=0, unit="m")
    table_powers: tuple[int, int, int] = (6, 6, 4)
    table_eta: float = bounded(1.3, ge=1, finite=True)
    table_clearance: float = bounded(0.05, ge=0, le=0.5, unit="m")
    table: bool = True
    cbf_alpha: float = bounded(10.0, gt=0, finite=True, unit="1/s")
    slide: float = bounded(0.1, ge=0, finite=True)
    speed_gain: float = bounded(0.0, ge=0, finite=True, unit="s/m")
    anchor: str = DEFAULT_ANCHOR

    def __post_init__(self) -> None:
        check_bounds(self, "avoidance")
        require(
            self.max_power == 0 or (self.max_power >= 2 and self.max_power % 2 == 0),
            f"avoidance.max_power must be 0 or an even integer >= 2, got {self.max_power}",
        )
        require(
            all(p >= 2 and p % 2 == 0 for p in self.table_powers),
            f"avoidance.table_powers must be even integers >= 2, got {list(self.table_powers)}",
        )
        require(
            self.anchor in ANCHORS,
            f"avoidance.anchor must be 'base' or 'as-fitted', got {self.anchor!r}",
        )


@dataclass(frozen=True)
class ControlConfig:
    """The Cartesian controller: ``rate`` [Hz], DLS damping ``ik_damping`` [m], null-space posture
    gain ``null_gain`` [1/s], ``speed_margin``: fraction of the joint speed limits the command may use,
    ``max_ds_speed`` [m/s]: cap on the speed of the original DS ``f(x)`` (direction kept; 0 = none);
    ``points``: names of robot bodies whose origins are extra control points (wrist, forearm; empty:
    the end-effector only, as the paper), joining the IK while their Γ of the box < ``points_gamma``.

    Whole-arm protection (:mod:`pipeline.controller.wholearm`): ``whole_arm`` keeps every moving link's
    covering spheres off every obstacle by one QP per tick (the flange keeps the paper's modulated
    velocity as its task; False: the paper's end-effector-only controller); ``barrier_alpha``
    [1/s] barrier gain α, ``barrier_gamma`` the level Γ_b the barrier keeps, ``gamma_on`` link rows
    while Γ_r < this, ``limit_tau`` [s] / ``limit_margin`` [rad] of the position limits as velocity
    bounds, ``sphere_spacing`` capsule/cylinder sphere spacing in radii, ``minkowski`` the
    ellipsoid inflation factor; ``qp_limits``: joint speed and position limits as QP bounds (False:
    the whole q̇ scaled afterwards, the ablation). Fast objects (the module docstring of
    :mod:`pipeline.controller.wholearm`, "Fast objects"): an object at least ``predict_speed``
    [m/s] fast gets predictive link rows: its path (a ball's under gravity) over
    ``predict_horizon`` [s] in ``predict_samples`` samples; each link escapes from the closest
    approach ``predict_lead`` [s] before it at the rate ``predict_gain`` / (time left), asking at
    most ``predict_reach`` of the normal speed its joints allow (``predict_speed`` = inf: off,
    the reactive rows only); ``predict_accel`` [rad/s²] the joint acceleration with which the
    escape's side is timed from the link's speed now (26.18 = 1500 deg/s²: a reversal costs the
    time to stop; 0: every side timed from rest, the speed now ignored). ``accel_limit`` [rad/s²]: each joint rate changes by at most this
    times the control period per tick (a bound of the whole-arm QP; 0: none, the rates may step,
    as validated so far; a deployed arm's limit makes the simulation validate what it can do).
    ``posture``: ``auto`` the home posture chosen by
    :func:`pipeline.sim.posture.choose_posture` from ``posture_seeds`` IK seeds (``[robot] q_seed``
    a hint), ``seed`` the IK solution nearest ``q_seed`` (the ablation)."""

    rate: float = bounded(1000.0, ge=50, le=10000, unit="Hz")
    ik_damping: float = bounded(0.05, gt=0, unit="m")
    null_gain: float = bounded(2.0, ge=0, unit="1/s")
    speed_margin: float = bounded(1.0, gt=0, le=1.5)
    max_ds_speed: float = bounded(0.3, ge=0, finite=True, unit="m/s")
    points: tuple[str, ...] = ()
    points_gamma: float = bounded(3.0, gt=1)
    whole_arm: bool = True
    barrier_alpha: float = bounded(10.0, gt=0, unit="1/s")
    barrier_gamma: float = bounded(1.01, ge=1)
    gamma_on: float = 25.0
    limit_tau: float = bounded(0.1, gt=0, unit="s")
    limit_margin: float = bounded(0.02, ge=0, unit="rad")
    sphere_spacing: float = bounded(0.5, gt=0)
    minkowski: bool = True
    qp_limits: bool = True
    predict_speed: float = bounded(2.0, ge=0, unit="m/s")
    predict_horizon: float = bounded(1.0, gt=0, le=5, unit="s")
    predict_samples: int = bounded(64, ge=2, le=128)
    predict_lead: float = bounded(0.05, ge=0, unit="s")
    predict_gain: float = bounded(2.0, gt=0)
    predict_reach: float = bounded(0.9, gt=0, le=1)
    predict_accel: float = bounded(26.18, ge=0, unit="rad/s²", note="(0: the speed now ignored)")
    accel_limit: float = bounded(0.0, ge=0, unit="rad/s²", note="(0: none)")
    posture: str = "auto"
    posture_seeds: int = bounded(32, ge=1)

    def __post_init__(self) -> None:
        check_bounds(self, "control")
        require(
            self.accel_limit == 0.0 or (self.whole_arm and self.qp_limits),
            "control.accel_limit is a bound of the whole-arm QP: it needs whole_arm = true and qp_limits = true",
        )
        require(
            len(self.points) <= 2, f"control.points: at most 2 extra control points, got {len(self.points)}"
        )
        require(self.gamma_on > self.barrier_gamma, "control.gamma_on must be > control.barrier_gamma")
        require(
            self.posture in ("auto", "seed"),
            f"control.posture must be 'auto' or 'seed', got {self.posture!r}",
        )


@dataclass(frozen=True)
class RobotConfig:
    """The arm: names of its 7 controlled joints and end-effector site, joint speed limits
    [deg/s], servo gains ``kp`` [N m/rad] and ``kv`` [N m s/rad], IK seed hint [rad].

    ``joints``, ``site``, ``speed_limits_deg`` and ``q_seed`` may be left out (None): a built-in arm
    (``--robot lwr4|iiwa14|panda``, LWR 4+ without ``--robot``) fills them from its spec; an arm
    file needs ``joints``, ``site`` and ``speed_limits_deg`` (:func:`pipeline.sim.commands.load_inputs`
    refuses it otherwise); ``q_seed`` is only a hint for the posture choice."""

    joints: tuple[str, ...] | None = None
    site: str | None = None
    speed_limits_deg: tuple[float, ...] | None = bounded(None, gt=0, unit="deg/s")
    kp: tuple[float, ...] = bounded(
        (3000.0, 3000.0, 2000.0, 2000.0, 800.0, 800.0, 300.0), gt=0, unit="N m/rad"
    )
    kv: tuple[float, ...] = bounded((120.0, 120.0, 80.0, 80.0, 30.0, 30.0, 10.0), ge=0, unit="N m s/rad")
    q_seed: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        n = 7
        if self.joints is not None:
            require(len(self.joints) == n, f"robot joints must name 7 joints, got {len(self.joints)}")
            require(len(set(self.joints)) == n, "robot joints must be distinct")
        for name in ("speed_limits_deg", "kp", "kv", "q_seed"):
            v = getattr(self, name)
            require(
                v is None or len(v) == n, f"robot {name} needs {n} values (one per joint), got {len(v or ())}"
            )
        check_bounds(self, "robot")


@dataclass(frozen=True)
class PhysicsConfig:
    """``timestep`` [s] (<= 1 ms), ``record_every``: store one sample per this many steps."""

    timestep: float = bounded(0.001, gt=0, le=0.001, unit="s")
    record_every: int = bounded(4, ge=1)

    def __post_init__(self) -> None:
        check_bounds(self, "physics")


@dataclass(frozen=True)
class DodgeConfig:
    """All settings of ``pipeline simulate`` (and of ``pipeline serve``'s controller). The same file
    may hold a ``[node]`` table, the deployed node's watchdogs
    (:class:`pipeline.runtime.node.NodeConfig`), which ``pipeline serve`` reads and the simulation
    ignores."""

    OTHER_TABLES: ClassVar[tuple[str, ...]] = ("node",)

    scenario: Scenario = field(default_factory=Scenario)
    presets: Presets = field(default_factory=Presets)
    box: BoxConfig = field(default_factory=BoxConfig)
    sensing: SensingConfig = field(default_factory=SensingConfig)
    avoidance: AvoidanceConfig = field(default_factory=AvoidanceConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    reach: ReachConfig = field(default_factory=ReachConfig)
    ball: BallConfig = field(default_factory=BallConfig)
    threat: ThreatConfig = field(default_factory=ThreatConfig)

    def __post_init__(self) -> None:
        steps = 1.0 / (self.control.rate * self.physics.timestep)
        require(
            abs(steps - round(steps)) < 1e-6 and round(steps) >= 1,
            f"control period 1/{self.control.rate:g} s must be a multiple of the physics timestep {self.physics.timestep:g} s",
        )

    def preset(self, name: str | None) -> Scenario:
        """The scenario of preset ``name`` (None or "paper": the default scenario)."""
        if name in (None, "", "paper", "default"):
            return self.scenario
        names = [f.name.replace("_", "-") for f in fields(Presets)]
        require(name in names, f"unknown preset {name!r}; valid: paper, {', '.join(names)}")
        return getattr(self.presets, str(name).replace("-", "_"))
