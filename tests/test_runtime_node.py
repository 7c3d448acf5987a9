"""pipeline.runtime.node: the loop, the watchdogs, the limits, the fuzz; faults injected through a transport."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from pipeline.controller.api import JointCommand, JointState, TrackerFrame
from pipeline.errors import ConfigError
from pipeline.runtime import messages as m
from pipeline.runtime.node import (
    JointLimits,
    Node,
    NodeConfig,
    brake_step,
    brake_time,
    enforce_limits,
)
from pipeline.runtime.transport import MemoryTransport

NAMES = tuple(f"j{i}" for i in range(7))
STOCK = get_typestore(Stores.ROS2_JAZZY)
DT = 0.001
LIMITS = JointLimits(
    lower=np.full(7, -3.0), upper=np.full(7, 3.0), velocity=np.full(7, 2.0), acceleration=np.full(7, 10.0)
)


class ConstantVelocity:
    """A ControllerLike that moves every joint at ``velocity`` from where it starts (a test double)."""

    def __init__(self, velocity: np.ndarray, obstacles: tuple[str, ...] = ("box",)) -> None:
        self.velocity = np.asarray(velocity, dtype=float)
        self._obstacles = obstacles
        self.reference: np.ndarray | None = None
        self.last_stamp: float | None = None
        self.frames: list[TrackerFrame] = []
        self.targets: list[np.ndarray] = []
        self.ticks = 0

    @property
    def joints(self) -> tuple[str, ...]:
        return NAMES

    @property
    def obstacles(self) -> tuple[str, ...]:
        return self._obstacles

    def tracker_frame(self, frame: TrackerFrame) -> None:
        self.frames.append(frame)

    def set_target(self, position: np.ndarray) -> None:
        self.targets.append(position)

    def command(self, state: JointState) -> JointCommand:
        self.ticks += 1
        if self.reference is None or self.last_stamp is None:
            self.reference = state.position.copy()
        else:
            self.reference = self.reference + self.velocity * (state.stamp - self.last_stamp)
        self.last_stamp = state.stamp
        return JointCommand(state.stamp, self.reference.copy(), self.velocity.copy())

    def status(self) -> dict[str, float | int | str]:
        return {"mode": "constant", "ticks": self.ticks}


class Rig:
    """A node on an in-process bus with a driver, a tracker and a command listener beside it."""

    def __init__(
        self, controller=None, config: NodeConfig | None = None, domain: int = 0, limits=LIMITS
    ) -> None:
        self.controller = controller or ConstantVelocity(np.full(7, 0.5))
        self.bus = MemoryTransport(domain=domain)
        self.commands: list[JointCommand] = []
        self.status: list[dict] = []
        self.lines: list[str] = []
        self.bus.subscribe(
            "joint_command",
            m.JOINT_STATE,
            lambda rx: self.commands.append(m.decode_command(rx.payload, NAMES)),
        )
        self.bus.subscribe(
            "dodge/status", m.DIAGNOSTIC_ARRAY, lambda rx: self.status.append(m.decode_status(rx.payload))
        )
        self.node = Node(
            self.controller, MemoryTransport(domain=domain), limits, config, ready=self.lines.append
        )
        self.state_pub = self.bus.publisher("joint_states", m.JOINT_STATE)
        self.pose_pub = self.bus.publisher("obstacles/box/pose", m.POSE_STAMPED)
        self.target_pub = self.bus.publisher("target", m.POSE_STAMPED)
        self.t = 0.0
        self.q = np.zeros(7)

    def state(self, stamp: float | None = None, velocity=None) -> None:
        self.t = self.t + DT if stamp is None else stamp
        v = np.zeros(7) if velocity is None else velocity
        self.state_pub.publish(m.encode_joint_state(JointState(self.t, self.q.copy(), v), NAMES))

    def frame(self, stamp: float | None = None) -> None:
        s = self.t if stamp is None else stamp
        self.pose_pub.publish(
            m.encode_tracker_frame(TrackerFrame("box", s, np.array([0.5, 0, 0.2]), np.array([1.0, 0, 0, 0])))
        )

    def run(self, n: int, frames: bool = True, follow: bool = True) -> None:
        """``n`` ticks at 1 kHz, a frame every 4th tick; the 'robot' follows its commands."""
        for i in range(n):
            if frames and i % 4 == 0:
                self.frame(self.t + DT)
            self.state()
            if follow and self.commands:
                self.q = self.commands[-1].position.copy()


@pytest.fixture
def rig(request):
    r = Rig(domain=int(abs(hash(request.node.name)) % 10_000) + 1)
    yield r
    r.node.close()
    r.bus.close()


# ------------------------------------------------------------------------------ pure maths


def test_brake_step_is_a_synchronised_stop_within_the_limits():
    acc = np.array([10.0, 5.0, 20.0, 1.0, 10.0, 10.0, 10.0])
    v0 = np.array([1.0, -1.0, 2.0, 0.1, 0.0, 0.5, -0.3])
    q0 = np.linspace(-1, 1, 7)
    big_t = brake_time(v0, acc)
    assert big_t == pytest.approx(0.2)  # joint 1: 1 rad/s at 5 rad/s²
    q, v, steps = q0, v0, 0
    while np.any(v):
        q1, v1 = brake_step(q, v, DT, acc)
        assert np.all(np.abs(v1 - v) <= acc * DT * (1 + 1e-9))
        assert np.all(np.abs(v1) <= np.abs(v)) and np.all(v1 * v0 >= 0)  # never reverses
        nz = v0 != 0
        np.testing.assert_allclose(v1[nz] / v0[nz], (v1[nz] / v0[nz])[0], rtol=1e-9, atol=1e-12)  # one scale
        q, v, steps = q1, v1, steps + 1
        assert steps < 1000
    assert steps == pytest.approx(big_t / DT, abs=1)
    np.testing.assert_allclose(q, q0 + v0 * big_t / 2, atol=1e-9)  # area under the ramp
    q2, v2 = brake_step(q, v, DT, acc)
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(v2, np.zeros(7))


def test_brake_step_finishes_inside_a_long_step():
    q, v = brake_step(np.zeros(2), np.array([1.0, -2.0]), 10.0, np.array([10.0, 10.0]))
    np.testing.assert_allclose(q, [1.0 * 0.2 / 2, -2.0 * 0.2 / 2])  # both stop together at T = 0.2 s
    np.testing.assert_array_equal(v, [0.0, 0.0])


def test_enforce_limits_clamps_each_kind():
    last = JointCommand(0.0, np.zeros(7), np.zeros(7))
    q, v, kinds = enforce_limits(np.zeros(7), np.full(7, 5.0), LIMITS, last, DT)
    assert kinds == ("velocity", "acceleration")
    np.testing.assert_allclose(v, 10.0 * DT)
    q, v, kinds = enforce_limits(np.full(7, 0.1), np.zeros(7), LIMITS, last, DT)
    assert kinds == ("step",)
    np.testing.assert_allclose(q, 2.0 * DT)
    q, v, kinds = enforce_limits(np.full(7, 3.5), np.full(7, 1.0), LIMITS)
    assert kinds == ("velocity",) or kinds == ("position",)
    assert "position" in kinds and np.all(q == 3.0) and np.all(v == 0.0)
    q, v, kinds = enforce_limits(np.full(7, 0.001), np.full(7, 0.005), LIMITS, last, DT)
    assert kinds == ()


def test_enforce_limits_keeps_every_limit_and_leaves_a_legal_command_alone():
    """Random commands (half of them far outside): the clamped one keeps every limit, each kind is
    named exactly when a clamp of that kind moved a value, and a command inside the limits comes
    back unchanged."""
    rng = np.random.default_rng(7)
    lo, hi, vmax, amax = LIMITS.lower, LIMITS.upper, LIMITS.velocity, LIMITS.acceleration
    tol = 1e-12
    for i in range(2000):
        last = JointCommand(0.0, rng.uniform(lo, hi), rng.uniform(-vmax, vmax))
        wild = i % 2 == 0
        q = last.position + rng.normal(0, 0.05 if wild else 1e-4, 7) * (vmax * DT if not wild else 1.0)
        v = last.velocity + rng.normal(0, 5.0 if wild else 1e-3, 7) * (amax * DT if not wild else 1.0)
        qc, vc, kinds = enforce_limits(q, v, LIMITS, last, DT)
        assert np.all(qc >= lo - tol) and np.all(qc <= hi + tol)
        assert np.all(np.abs(vc) <= vmax + tol)
        # the position clamp may zero a velocity (never grow one): the acceleration bound then
        # holds for the velocity before that zeroing
        kept = vc != 0.0
        assert np.all(np.abs(vc - last.velocity)[kept] <= amax[kept] * DT + 1e-9)
        inside_range = np.all((q >= lo) & (q <= hi))
        if inside_range:
            assert np.all(np.abs(qc - last.position) <= vmax * DT + 1e-9)
        legal = (
            inside_range
            and np.all(np.abs(v) <= vmax)
            and np.all(np.abs(v - last.velocity) <= amax * DT)
            and np.all(np.abs(q - last.position) <= vmax * DT)
        )
        if legal:
            assert kinds == ()
            np.testing.assert_array_equal(qc, q)
            np.testing.assert_array_equal(vc, v)
        else:
            assert kinds, (q, v)


def test_limits_and_config_are_checked():
    with pytest.raises(ConfigError, match="velocity must be positive"):
        JointLimits(np.zeros(7) - 1, np.ones(7), np.zeros(7), np.ones(7))
    with pytest.raises(ConfigError, match="lower bound"):
        JointLimits(np.ones(7), np.zeros(7), np.ones(7), np.ones(7))
    with pytest.raises(ConfigError, match="shape"):
        JointLimits(np.zeros(7), np.ones(7), np.ones(6), np.ones(7))
    with pytest.raises(ConfigError, match=r"node.state_timeout \[s\] must be"):
        NodeConfig(state_timeout=0.0)
    with pytest.raises(ConfigError, match="must not exceed node.stop_timeout"):
        NodeConfig(tracker_timeout=1.0, stop_timeout=0.5)
    with pytest.raises(ConfigError, match="joint limits for 6 joints"):
        Node(
            ConstantVelocity(np.zeros(7)),
            MemoryTransport(domain=99),
            JointLimits(*(np.ones(6) * s for s in (-1, 1, 1, 1))),
        )


def test_limits_from_a_built_in_arm():
    from pipeline.robots.arm import load_arm

    arm = load_arm("lwr4")
    limits = JointLimits.from_arm(arm, np.arange(1.0, 8.0))
    np.testing.assert_array_equal(limits.lower, arm.q_range[:, 0])
    np.testing.assert_array_equal(limits.upper, arm.q_range[:, 1])
    np.testing.assert_array_equal(limits.velocity, arm.speed_limits)
    np.testing.assert_array_equal(limits.acceleration, np.arange(1.0, 8.0))
    assert JointLimits.from_arm(arm, 10.0).acceleration.tolist() == [10.0] * 7


# ------------------------------------------------------------------------------ the loop


def test_every_joint_state_gets_one_command(rig):
    assert rig.lines and rig.lines[0].startswith("node ready: transport memory")
    assert (
        "/joint_states" in rig.lines[0]
        and "/obstacles/box/pose" in rig.lines[0]
        and "/joint_command" in rig.lines[0]
    )
    rig.run(200)
    assert len(rig.commands) == 200
    assert [c.stamp for c in rig.commands] == pytest.approx([(i + 1) * DT for i in range(200)])
    assert rig.node.counts["states"] == 200 and rig.node.counts["frames"] == 50
    assert len(rig.controller.frames) == 50
    # the controller's command goes out, ramped up from rest within the acceleration limit first
    v = np.array([c.velocity for c in rig.commands])
    np.testing.assert_allclose(v[0], 10.0 * DT)
    np.testing.assert_allclose(v[-1], 0.5)
    assert np.all(np.abs(np.diff(v, axis=0)) <= 10.0 * DT + 1e-12)
    assert rig.node.violations["acceleration"] == 49
    s = rig.node.summary()
    assert s["latency"]["state_to_command_us"]["n"] == 200
    assert s["latency"]["capture_to_command_ms"]["n"] == 50
    assert (
        0 <= s["latency"]["capture_to_command_ms"]["max"] <= 1.0 + 1e-6
    )  # frames 1 tick before their command
    assert s["latency"]["compute_us"]["n"] == 200 and s["latency"]["period_error_us"]["n"] == 199


def test_target_goes_to_the_controller(rig):
    rig.target_pub.publish(m.encode_target(np.array([0.4, 0.1, 0.3]), 1.0))
    rig.target_pub.publish(m.encode_target(np.array([0.5, 0.1, 0.3]), 1.0))  # same stamp: accepted
    rig.target_pub.publish(m.encode_target(np.array([0.6, 0.1, 0.3]), 0.5))  # older: dropped
    assert [t[0] for t in rig.controller.targets] == [0.4, 0.5]
    assert rig.node.drops == {"out_of_order": 1}


def test_tracker_silence_brakes_to_rest_and_frames_resume():
    cfg = NodeConfig(tracker_timeout=0.02, stop_timeout=0.05)
    rig = Rig(config=cfg, domain=501)
    try:
        rig.run(300)  # running at 0.5 rad/s
        np.testing.assert_allclose(rig.commands[-1].velocity, 0.5)
        n0, violations = len(rig.commands), sum(rig.node.violations.values())
        rig.run(400, frames=False)  # tracker silent for 0.4 s
        v = np.array([c.velocity for c in rig.commands[n0:]])
        assert np.all(np.abs(np.diff(v, axis=0)) <= 10.0 * DT + 1e-12)  # within the acceleration limit
        braking = np.flatnonzero(v[:, 0] < 0.5 - 1e-9)
        assert braking[0] == pytest.approx(50, abs=5)  # starts once the newest frame is stop_timeout old
        assert np.all(v[-100:] == 0.0)  # at rest: 0.5 rad/s / 10 rad/s² = 50 ms after it started
        assert rig.node.mode == "brake" and rig.node.counts["tracker_stops"] == 1
        st = rig.node.publish_status()
        assert st["watchdog"] == "tracker_silent" and st["level"] == "WARN"
        assert rig.status[-1]["values"]["watchdog"] == "tracker_silent"
        assert sum(rig.node.violations.values()) == violations  # the brake itself respects the limits
        n1 = len(rig.commands)
        rig.run(200)  # frames return
        assert rig.node.mode == "run"
        v = np.array([c.velocity for c in rig.commands[n1:]])
        assert v[0, 0] > 0 and np.all(np.abs(np.diff(v, axis=0)) <= 10.0 * DT + 1e-12)
        np.testing.assert_allclose(v[-1], 0.5)
    finally:
        rig.node.close()


def test_tracker_stale_status_before_the_brake():
    cfg = NodeConfig(tracker_timeout=0.02, stop_timeout=0.2)
    rig = Rig(config=cfg, domain=502)
    try:
        rig.run(100)
        rig.run(40, frames=False)
        st = rig.node.publish_status()
        assert st["watchdog"] == "tracker_stale" and rig.node.mode == "run"
        assert float(rig.status[-1]["values"]["tracker_age_s"]) == pytest.approx(
            0.043, abs=1e-6
        )  # newest frame at 0.097 s, state at 0.140 s
    finally:
        rig.node.close()


def test_state_timeout_holds_and_resumes():
    cfg = NodeConfig(state_timeout=0.1)
    rig = Rig(config=cfg, domain=503)
    stop = threading.Event()
    loop = threading.Thread(target=rig.node.run_until_stopped, args=(stop,), daemon=True)
    try:
        loop.start()
        rig.run(200)
        assert rig.node.mode == "run"
        n0 = len(rig.commands)
        timeouts, resumed = (
            rig.node.counts["state_timeouts"],
            rig.node.counts["state_resumed"],
        )  # 0 unless starved
        deadline = time.monotonic() + 2.0
        while rig.node.mode != "state_timeout" and time.monotonic() < deadline:
            time.sleep(0.005)
        assert rig.node.mode == "state_timeout"
        assert len(rig.commands) == n0 + 1  # exactly one hold command, then silence
        hold = rig.commands[-1]
        np.testing.assert_array_equal(hold.velocity, np.zeros(7))
        np.testing.assert_array_equal(hold.position, rig.commands[-2].position)
        time.sleep(0.3)
        assert len(rig.commands) == n0 + 1
        deadline = time.monotonic() + 2.0
        while (
            not (rig.status and rig.status[-1]["values"]["watchdog"] == "state_timeout")
            and time.monotonic() < deadline
        ):
            time.sleep(0.01)
        assert rig.status[-1]["level"] == "ERROR" and rig.status[-1]["values"]["watchdog"] == "state_timeout"
        rig.run(100)  # states return: the command ramps up from zero velocity
        assert rig.node.mode == "run" and rig.node.counts["state_resumed"] == resumed + 1
        assert rig.node.counts["state_timeouts"] == timeouts + 1
        v = np.array([c.velocity[0] for c in rig.commands[n0:]])
        assert np.all(np.abs(np.diff(v)) <= 10.0 * DT + 1e-12)
    finally:
        stop.set()
        loop.join(5.0)
    assert not loop.is_alive()


def test_status_at_its_rate_and_stop_brakes_to_rest():
    rig = Rig(config=NodeConfig(status_rate=20.0, state_timeout=1.0), domain=504)  # no spurious timeouts
    stop = threading.Event()
    result: dict = {}
    loop = threading.Thread(target=lambda: result.update(rig.node.run_until_stopped(stop)), daemon=True)
    loop.start()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:
        rig.run(5)
        time.sleep(0.004)
    n_status = len(rig.status)
    assert 8 <= n_status <= 13  # 20 Hz for 0.5 s
    assert rig.status[-1]["level"] == "OK" and rig.status[-1]["values"]["mode"] == "run"
    assert "state_to_command_us.p99" in rig.status[-1]["values"]
    assert rig.status[-1]["values"]["controller.mode"] == "constant"
    stop.set()
    n0 = len(rig.commands)
    deadline = time.monotonic() + 3.0
    while loop.is_alive() and time.monotonic() < deadline:
        rig.run(1)
        time.sleep(0.001)
    loop.join(5.0)
    assert not loop.is_alive()
    v = np.array([c.velocity for c in rig.commands[n0:]])
    assert np.all(v[-1] == 0.0) and np.all(np.abs(np.diff(v, axis=0)) <= 10.0 * DT + 1e-12)
    assert result["mode"] == "stopped" and rig.status[-1]["values"]["mode"] == "stopped"
    n_after = len(rig.commands)
    rig.run(10)
    assert len(rig.commands) == n_after  # closed: no more answers


def test_limit_violations_are_clamped_and_counted():
    rig = Rig(controller=ConstantVelocity(np.full(7, 5.0)), domain=505)  # faster than the 2 rad/s limit
    try:
        rig.run(500)
        v = np.array([c.velocity for c in rig.commands])
        assert np.all(np.abs(v) <= 2.0 + 1e-12)
        assert np.all(np.abs(np.diff(v, axis=0)) <= 10.0 * DT + 1e-12)
        steps = np.diff([c.position for c in rig.commands], axis=0)
        assert np.all(np.abs(steps) <= 2.0 * DT + 1e-9)
        viol = rig.node.violations
        assert viol["velocity"] == 500 and 199 <= viol["acceleration"] <= 200 and viol["step"] >= 490
        st = rig.node.publish_status()
        assert st["violations.velocity"] == 500 and st["level"] == "WARN"
    finally:
        rig.node.close()


def test_a_controller_that_raises_brakes_the_arm(caplog):
    class Broken(ConstantVelocity):
        def command(self, state):
            if self.ticks >= 100:
                raise RuntimeError("bug")
            return super().command(state)

    rig = Rig(controller=Broken(np.full(7, 0.5)), domain=506)
    try:
        with caplog.at_level(logging.CRITICAL, logger="pipeline.runtime.node"):
            rig.run(300)
        assert len(rig.commands) == 300
        assert np.all(rig.commands[-1].velocity == 0.0)
        assert rig.node.counts["controller_errors"] == 200
    finally:
        rig.node.close()


def test_one_corrupt_stamp_neither_locks_nor_moves_the_clock():
    rig = Rig(domain=508)
    try:
        rig.run(20)
        rig.state(stamp=rig.t + 1000.0)  # a garbage stamp far ahead
        rig.t -= 1000.0
        rig.run(20)
        assert rig.node.drops == {"stamp_jump": 1}
        assert len(rig.commands) == 40 and rig.node.counts["clock_resyncs"] == 0
    finally:
        rig.node.close()


def test_a_clock_reset_is_followed_after_clock_resync_states():
    rig = Rig(domain=509)
    try:
        rig.run(50)
        rig.t = 0.0  # the driver restarted its clock
        rig.run(30)
        assert rig.node.drops_by_topic["joint_states"] == {"out_of_order": 9}
        assert rig.node.drops_by_topic["obstacles/box/pose"] == {
            "out_of_order": 3
        }  # old-clock frames, until the resync
        assert rig.node.counts["clock_resyncs"] == 1
        assert len(rig.commands) == 50 + 21
        assert rig.commands[-1].stamp == pytest.approx(0.030)
        assert rig.node.mode == "run"
    finally:
        rig.node.close()


def test_frames_on_another_clock_are_refused_and_the_arm_brakes():
    rig = Rig(config=NodeConfig(tracker_timeout=0.02, stop_timeout=0.05), domain=510)
    try:
        rig.run(100)
        for _ in range(200):  # a tracker stamping on, say, the wall clock: far ahead of the robot's
            rig.frame(stamp=rig.t + 1.7e9)
            rig.state()
        assert rig.node.drops == {"future_stamp": 200}
        assert rig.node.mode == "brake" and np.all(rig.commands[-1].velocity == 0.0)
    finally:
        rig.node.close()


def test_a_failing_transport_is_counted_not_raised(caplog):
    class Failing(MemoryTransport):
        def publisher(self, topic, msgtype, *, depth=10):
            pub = super().publisher(topic, msgtype, depth=depth)
            if topic == "joint_command":

                def fail(payload):
                    raise OSError("link down")

                pub.publish = fail  # type: ignore[method-assign]
            return pub

    bus = MemoryTransport(domain=511)
    node = Node(ConstantVelocity(np.zeros(7)), Failing(domain=511), LIMITS)
    try:
        pub = bus.publisher("joint_states", m.JOINT_STATE)
        with caplog.at_level(logging.WARNING):
            for k in range(5):
                pub.publish(
                    m.encode_joint_state(JointState(0.001 * (k + 1), np.zeros(7), np.zeros(7)), NAMES)
                )
        assert node.counts["publish_errors"] == 5 and node.counts["states"] == 5
        assert sum("publishing joint_command failed" in r.message for r in caplog.records) == 1
        assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    finally:
        node.close()
        bus.close()


# ------------------------------------------------------------------------------------ fuzz


def test_fuzz_10000_messages_counted_per_reason_without_a_crash(caplog):
    rng = np.random.default_rng(2012)
    rig = Rig(controller=ConstantVelocity(np.zeros(7)), domain=507)
    wrong = MemoryTransport(domain=507)
    wrong_state = wrong.publisher("joint_states", m.POSE_STAMPED)  # declares another type on the topic
    wrong_pose = wrong.publisher("obstacles/box/pose", m.JOINT_STATE)
    expected: Counter[str] = Counter()
    good_states = good_frames = 0
    rig.run(10)  # a valid start
    good_states += 10
    good_frames += 3
    stamp = last_good = rig.t

    def valid_state(s):
        return m.encode_joint_state(JointState(s, np.zeros(7), np.zeros(7)), NAMES)

    def valid_pose(s):
        return m.encode_tracker_frame(TrackerFrame("box", s, np.zeros(3), np.array([1.0, 0, 0, 0])))

    kinds = [
        "truncated",
        "random",
        "nonfinite",
        "wrong_names",
        "wrong_type",
        "out_of_order",
        "wrong_length",
        "valid",
    ]
    with caplog.at_level(logging.ERROR):
        for _ in range(10_000):
            kind = kinds[int(rng.integers(0, len(kinds)))]
            to_pose = bool(rng.integers(0, 2))
            stamp += DT
            if kind == "truncated":
                data = (valid_pose if to_pose else valid_state)(stamp)
                (rig.pose_pub if to_pose else rig.state_pub).publish(data[: int(rng.integers(0, len(data)))])
                expected["truncated"] += 1
            elif kind == "random":
                data = rng.bytes(int(rng.integers(0, 400)))
                (rig.pose_pub if to_pose else rig.state_pub).publish(data)
                if len(data) < 4:
                    expected["truncated"] += 1
                elif data[:2] in (b"\x00\x00", b"\x00\x01"):
                    expected["any"] += 1  # a valid header by chance: some reason, whichever
                else:
                    expected["malformed"] += 1
            elif kind == "nonfinite":
                if to_pose:
                    p = np.zeros(3)
                    p[int(rng.integers(0, 3))] = [np.nan, np.inf, -np.inf][int(rng.integers(0, 3))]
                    data = _raw_pose(stamp, p, (0, 0, 0, 1))
                    rig.pose_pub.publish(data)
                else:
                    q = np.zeros(7)
                    q[int(rng.integers(0, 7))] = np.nan
                    rig.state_pub.publish(_raw_state(stamp, NAMES, q, np.zeros(7)))
                expected["nonfinite"] += 1
            elif kind == "wrong_names":
                names = list(NAMES)
                names[int(rng.integers(0, 7))] = "intruder"
                rig.state_pub.publish(_raw_state(stamp, names, np.zeros(7), np.zeros(7)))
                expected["wrong_names"] += 1
            elif kind == "wrong_length":
                k = int(rng.integers(0, 7))
                rig.state_pub.publish(_raw_state(stamp, NAMES, np.zeros(7), np.zeros(k)))
                expected["wrong_length"] += 1
            elif kind == "wrong_type":
                if to_pose:
                    wrong_pose.publish(valid_state(stamp))
                else:
                    wrong_state.publish(valid_pose(stamp))
                expected["wrong_type"] += 1
            elif kind == "out_of_order":
                older = stamp - DT * float(rng.integers(50, 5000))
                if to_pose:
                    rig.pose_pub.publish(valid_pose(min(older, max(rig.node.frame_stamp.values()))))
                else:
                    rig.state_pub.publish(valid_state(min(older, rig.node.last_state.stamp)))
                expected["out_of_order"] += 1
            else:
                if to_pose:
                    rig.pose_pub.publish(valid_pose(stamp))
                    if stamp > last_good + NodeConfig().clock_tolerance:  # ahead of the robot's clock
                        expected["future_stamp"] += 1
                    else:
                        good_frames += 1
                else:
                    rig.state_pub.publish(valid_state(stamp))
                    good_states += 1
                    last_good = stamp
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]  # no callback raised
    drops = Counter(rig.node.drops)
    anything = expected.pop("any", 0)
    for reason, n in expected.items():
        assert reason in drops
        assert n <= drops[reason] <= n + anything, (reason, n, drops[reason])
    assert sum(drops.values()) == sum(expected.values()) + anything
    assert rig.node.counts["states"] == good_states
    assert rig.node.counts["frames"] == good_frames
    assert len(rig.commands) == good_states  # one command per valid state, none for the rest
    assert sum(rig.node.violations.values()) == 0
    rig.t = stamp
    rig.run(5)  # still answering
    assert len(rig.commands) == good_states + 5
    rig.node.close()
    wrong.close()


def _raw_state(stamp, names, position, velocity) -> bytes:
    t = STOCK.types
    sec, nanosec = m.stamp_to_time(stamp)
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=""
        ),
        name=list(names),
        position=np.asarray(position, dtype=float),
        velocity=np.asarray(velocity, dtype=float),
        effort=np.zeros(0),
    )
    return bytes(STOCK.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def _raw_pose(stamp, p, xyzw) -> bytes:
    t = STOCK.types
    sec, nanosec = m.stamp_to_time(stamp)
    msg = t["geometry_msgs/msg/PoseStamped"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=""
        ),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=t["geometry_msgs/msg/Quaternion"](x=xyzw[0], y=xyzw[1], z=xyzw[2], w=xyzw[3]),
        ),
    )
    return bytes(STOCK.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def test_a_stale_joint_state_is_dropped_not_answered(rig, caplog):
    """A joint state whose source timestamp is older than ``max_state_age`` when its callback runs
    (a node that fell behind) is dropped as ``stale``; one without a source timestamp, or fresh,
    is answered; ``max_state_age = 0`` answers everything."""
    from pipeline.runtime.transport import Received

    rig.run(5)
    n = len(rig.commands)

    def deliver(node, stamp: float, age: float | None) -> None:
        payload = m.encode_joint_state(JointState(stamp, rig.q.copy(), np.zeros(7)), NAMES)
        src = None if age is None else time.time_ns() - int(age * 1e9)
        node._on_state(Received(payload, time.monotonic(), m.JOINT_STATE, m.type_hash(m.JOINT_STATE), src, 1))

    t = rig.t
    with caplog.at_level(logging.WARNING, logger="pipeline.runtime.node"):
        deliver(rig.node, t + DT, 0.5)  # half a second in a queue
        deliver(rig.node, t + 1.5 * DT, 0.5)
    assert len(rig.commands) == n and rig.node.drops["stale"] == 2
    warned = [r.getMessage() for r in caplog.records if "stale" in r.getMessage()]
    assert len(warned) == 1 and "synchronise the clocks" in warned[0]  # said once, not per state
    deliver(rig.node, t + 2 * DT, 0.001)
    deliver(rig.node, t + 3 * DT, None)
    assert len(rig.commands) == n + 2
    assert [c.stamp for c in rig.commands[-2:]] == [t + 2 * DT, t + 3 * DT]
    off = Node(
        ConstantVelocity(np.zeros(7)), MemoryTransport(domain=9876), LIMITS, NodeConfig(max_state_age=0.0)
    )
    try:
        deliver(off, 1.0, 5.0)
        assert off.counts["commands"] == 1 and off.drops["stale"] == 0
    finally:
        off.close()
