"""Teaching: joint states -> flange demos -> a ROS 2 bag that ``pipeline ingest`` reads.

The recorder is fed real joint states (a synthetic trajectory of the built-in LWR 4+, or the
scripted hand's DLS-IK trajectory over the in-process transport or zenoh on loopback); the bag
is read back by ingest's own reader and compared with an independent forward kinematics of the
states sent.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from pipeline.controller.api import JointState
from pipeline.errors import ConfigError, DataError
from pipeline.ingest.process import split_at_gaps
from pipeline.ingest.sources import read_source
from pipeline.runtime.transport import MemoryTransport
from pipeline.sil.teach import (
    Teacher,
    arm_kinematics,
    teach_plant,
    teaching_paths,
)

DT = 0.001
T0 = 1.7e9  # stamps on an epoch clock, as a driver's


def _fk_positions(model: mujoco.MjModel, joints: tuple[str, ...], site: str, Q: np.ndarray) -> np.ndarray:
    """Flange positions of ``Q`` (T, 7) by MuJoCo directly (independent of the recorder's code)."""
    d = mujoco.MjData(model)
    adr = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in joints]
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    out = np.empty((len(Q), 3))
    for k, q in enumerate(Q):
        d.qpos[adr] = q
        mujoco.mj_kinematics(model, d)
        out[k] = d.site_xpos[sid]
    return out


def _motion_script(
    moves: list[tuple[float, float, float]], rest: float = 1.5
) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (N,) and joint positions (N, 7): from a fixed posture, each ``(duration [s], joint-1
    swing [rad], joint-2 swing [rad])`` is a minimum-jerk move, ``rest`` [s] still before and after."""
    q = np.array([0.0, 0.5, 0.0, -1.4, 0.0, 1.0, 0.0])
    Q = [np.repeat(q[None], round(rest / DT), axis=0)]
    for dur, a, b in moves:
        s = np.arange(1, round(dur / DT) + 1) * DT / dur
        h = 10 * s**3 - 15 * s**4 + 6 * s**5
        step = np.zeros((len(s), 7))
        step[:, 0], step[:, 1] = a * h, b * h
        Q.append(q + step)
        q = Q[-1][-1].copy()
        Q.append(np.repeat(q[None], round(rest / DT), axis=0))
    Qa = np.concatenate(Q)
    return T0 + np.arange(len(Qa)) * DT, Qa


def _feed(teacher: Teacher, t: np.ndarray, Q: np.ndarray, controls: dict[int, str] | None = None) -> None:
    qd = np.gradient(Q, DT, axis=0)
    for k in range(len(t)):
        teacher.joint_state(JointState(float(t[k]), Q[k], qd[k]))
        if controls and k in controls:
            teacher.control(controls[k])


@pytest.fixture(scope="module")
def kin():  # type: ignore[no-untyped-def]
    return arm_kinematics()


def test_teacher_cuts_each_motion_and_the_bag_reads_back(kin, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    # three demos and a 0.15 s bump (a person nudging the arm), rests of 1.5 s between
    t, Q = _motion_script([(1.2, 0.5, 0.2), (0.15, 0.0, 0.03), (1.0, -0.6, 0.1), (1.5, 0.3, -0.3)])
    teacher = Teacher(kin)
    _feed(teacher, t, Q)
    summary = teacher.write(tmp_path / "bag")
    assert len(summary["demos"]) == 3
    assert summary["counts"]["bumps"] == 1
    demos = teacher.demos
    # each demo: the preroll before the detected onset, the postroll after the last motion
    for d in demos:
        assert d.t[0] >= d.onset - 0.2 - 1e-9 and d.onset - d.t[0] > 0.1
        assert d.t[-1] <= d.last_move + 0.1 + 1e-9
        assert np.all(np.diff(d.t) > 0)
    (stream,) = read_source(str(tmp_path / "bag"), None, None)  # the only pose topic: flange/pose
    assert stream.topic == "flange/pose" and stream.stamps == "header"
    slices = split_at_gaps(stream.t, 0.5)  # ingest's default split
    assert len(slices) == 3
    idx = np.round((stream.t + (demos[0].t[0] - T0)) / DT).astype(int)
    np.testing.assert_array_equal(idx, np.concatenate([np.round((d.t - T0) / DT).astype(int) for d in demos]))
    want = _fk_positions(kin.model, kin.joints, kin.site_name, Q[idx])
    np.testing.assert_allclose(stream.x, want, rtol=0, atol=1e-9)
    # the joint states of the demos are in the bag too, and the session's summary
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "bag"]) as r:
        topics = {c.topic: c.msgcount for c in r.connections}
        info = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages() if c.topic == "teach/info"]
    assert topics["joint_states"] == topics["flange/pose"] == len(stream.t)
    meta = json.loads(info[0].data)
    assert meta["site"] == kin.site_name and len(meta["demos"]) == 3


def test_control_topic_arms_the_recording(kin, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    # moves: 0 before any command (dropped once a command comes), 1 armed, 2 disarmed (a move
    # back), 3 armed then discarded, 4 armed and cut by stop while it moves
    moves = [(1.0, 0.4, 0.0), (1.0, -0.4, 0.2), (1.0, 0.4, -0.2), (1.0, -0.3, 0.0), (2.0, 0.5, 0.0)]
    t, Q = _motion_script(moves)
    n_rest, lens = round(1.5 / DT), [round(m[0] / DT) for m in moves]
    begin = [n_rest + sum(lens[:i]) + i * n_rest for i in range(len(moves))]  # first step of each move
    controls = {
        begin[1] - 700: "start",
        begin[2] - 200: "stop",
        begin[3] - 700: "start",
        begin[4] - 300: "discard",
        begin[4] + 1000: "stop",
        begin[4] + 1200: "nonsense",
    }
    teacher = Teacher(kin)
    _feed(teacher, t, Q, controls)
    demos = teacher.finish()
    assert len(demos) == 2 and all(d.armed for d in demos)
    # the first one is move 1; the second is move 4, ended by the stop half-way
    for d, i in zip(demos, (1, 4), strict=True):  # detected within 0.3 s, the preroll reaches back before
        assert 0 < d.onset - t[begin[i]] < 0.3 and d.t[0] < t[begin[i]] + 0.1
    assert demos[1].t[-1] == pytest.approx(t[begin[4] + 1000], abs=2 * DT)
    assert teacher.counts["discarded"] == 1 and teacher.counts["control.unknown"] == 1
    teacher.write(tmp_path / "bag")
    (stream,) = read_source(str(tmp_path / "bag"), None, None)
    assert len(split_at_gaps(stream.t, 0.5)) == 2


def test_what_the_teacher_refuses(kin, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match="must exceed gap"):
        Teacher(kin, rest=0.5, gap=0.5)
    with pytest.raises(ConfigError, match="threshold"):
        Teacher(kin, threshold=0.0)
    t, Q = _motion_script([(0.15, 0.0, 0.03)])  # a bump only
    teacher = Teacher(kin)
    _feed(teacher, t, Q)
    with pytest.raises(DataError, match="no demonstration recorded"):
        teacher.write(tmp_path / "empty")
    assert not (tmp_path / "empty").exists() and list(tmp_path.iterdir()) == []
    t, Q = _motion_script([(1.0, 0.4, 0.0)])
    teacher = Teacher(kin)
    _feed(teacher, t, Q)
    (tmp_path / "taken").mkdir()
    with pytest.raises(DataError, match="exists"):
        teacher.write(tmp_path / "taken")
    # joint states that stop for longer than the gap end the demo in progress
    t, Q = _motion_script([(2.0, 0.6, 0.0)])
    keep = (t < T0 + 2.2) | (t > T0 + 2.9)
    teacher = Teacher(kin)
    _feed(teacher, t[keep], Q[keep])
    assert teacher.counts["stream_gaps"] == 1
    assert len(teacher.finish()) == 2


@pytest.fixture(scope="module")
def ctx():  # type: ignore[no-untyped-def]
    from pipeline.sim.commands import load_inputs

    return load_inputs()


def test_scripted_hand_through_the_transport_into_ingest(ctx, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The plant replays 4 reaches (joint states through the in-process transport), the recorder
    writes one demo per reach, ``pipeline ingest`` reads 4 demos ending at the target and the
    flange path equals the forward kinematics of the joint states sent within 1e-9 m."""
    from pipeline.ingest.commands import run_ingest
    from pipeline.ingest.demos import load_demos
    from pipeline.ingest.synth import DEFAULT_TARGET, TEACH_STARTS
    from pipeline.sim.context import prepare

    paths = teaching_paths(TEACH_STARTS[:4])
    teacher = Teacher(arm_kinematics())
    teacher.attach(MemoryTransport(domain=41))
    sent = teach_plant(ctx, MemoryTransport(domain=41), paths, realtime=False, stamp0=T0, say=lambda _: None)
    teacher.detach()
    assert sent["ik_residual_max"] < 1e-6 and sent["demos"] == 4
    assert teacher.counts["states"] == sent["states"]
    summary = teacher.write(tmp_path / "taught")
    assert len(summary["demos"]) == 4 and summary["controlled"]
    # each recorded demo covers its replayed path
    for d, (a, b) in zip(teacher.demos, sent["spans"], strict=True):
        assert d.t[0] < a and d.t[-1] > b - 0.05
    (stream,) = read_source(str(tmp_path / "taught"), None, None)
    idx = np.round((stream.t + (teacher.demos[0].t[0] - T0)) / DT).astype(int)
    sc = prepare(ctx).scene
    want = _fk_positions(sc.model, sc.joint_names, sc.site_name, sent["q"][idx])
    np.testing.assert_allclose(stream.x, want, rtol=0, atol=1e-9)
    lines = run_ingest([str(tmp_path / "taught")], tmp_path / "demos.npz")
    assert "4 demos" in lines[0]
    demos = load_demos(tmp_path / "demos.npz")
    assert demos.n_demos == 4
    assert np.linalg.norm(demos.attractor - np.array(DEFAULT_TARGET)) < 0.002
    starts = np.array([x[0] for _, x, _ in demos.split()])
    np.testing.assert_allclose(starts, np.array(TEACH_STARTS[:4]), atol=0.005)


def test_hand_paths_from_a_recording(ctx) -> None:  # type: ignore[no-untyped-def]
    """The bundled ROS 1 demos as hand paths: six, in their timing, which the IK follows (demo 2
    passes within 0.4 m of the shoulder, where the LWR 4+'s elbow limit leaves the IK 2 mm off:
    refused too); a path beyond the arm's reach is refused."""
    from pipeline.sil.teach import HandPath, demo_paths, plan_teaching
    from pipeline.sim.context import prepare

    paths = demo_paths(Path(__file__).resolve().parents[1] / "data" / "demos_ros1.bag")
    assert len(paths) == 6 and all(1.5 < p.t[-1] < 5.0 for p in paths)
    prep = prepare(ctx)
    far = HandPath(np.array([0.0, 1.0]), np.array([[1.2, 0.0, 0.3], [0.55, 0.0, 0.18]]))
    with pytest.raises(DataError, match="out of the arm's reach"):
        plan_teaching(prep.scene, prep.q_home, [far])
    with pytest.raises(DataError, match="hand path 1: the arm cannot follow"):
        plan_teaching(prep.scene, prep.q_home, [paths[1]])
    plan = plan_teaching(prep.scene, prep.q_home, [paths[0], paths[3]], pause=1.0)
    assert len(plan.demos) == 2 and plan.residual.max() < 1e-6
    assert [c for _, c in plan.events] == ["start", "stop", "start", "stop"]


@pytest.mark.slow
def test_teach_fit_serve_loop_over_zenoh(ctx, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The whole loop on loopback: the scripted hand in another process over zenoh (wall clock),
    the bag, ``pipeline ingest``, ``pipeline fit`` (certified), then SIL lockstep reach trials with
    the taught model that give the in-process outcomes."""
    from pipeline.avoidance.modes import AvoidanceMode
    from pipeline.ingest.commands import run_ingest
    from pipeline.ingest.synth import TEACH_STARTS
    from pipeline.seds.commands import run_fit
    from pipeline.sil.campaign import SilRunner
    from pipeline.sil.teach import teach_sil
    from pipeline.sim.campaign import run_campaign, sample_trials
    from pipeline.sim.commands import load_inputs
    from pipeline.sim.trial import simulate_trial

    summary = teach_sil(ctx, tmp_path / "taught", teaching_paths(TEACH_STARTS[:5]), say=lambda _: None)
    assert len(summary["demos"]) == 5 and summary["plant"]["ok"]
    run_ingest([str(tmp_path / "taught")], tmp_path / "demos.npz")
    run_fit(tmp_path / "demos.npz", tmp_path / "model.json")
    model = json.loads((tmp_path / "model.json").read_text())
    assert model["certificate"]["max_eig_sym_PA"] < 0
    c2 = load_inputs(model=tmp_path / "model.json", task="reach")
    specs = sample_trials(c2.config, 3, 0, AvoidanceMode.DYNAMIC, task="reach", model=c2.model)
    metrics = run_campaign(
        tmp_path / "run", specs, c2, runner=SilRunner(c2, AvoidanceMode.DYNAMIC, transport="zenoh")
    )
    assert metrics["trials"] == 3
    for s in specs:
        head = json.loads((tmp_path / "run" / "trials" / f"{s.index:03d}.json").read_text())
        ref = simulate_trial(s, c2)
        assert head["success"] == ref.summary["success"] and head["end"] == ref.summary["end"]
    assert metrics["successes"] >= 2


def test_a_driver_with_more_joints_and_no_velocities(kin) -> None:  # type: ignore[no-untyped-def]
    """A Panda-like driver: the arm's joints shuffled among two finger joints, no velocities; the
    recorder picks the arm's joints by name (the node's strict decoder would drop them all)."""
    from pipeline.runtime.messages import JOINT_STATE, serialize, stamp_to_time, typestore

    T = typestore().types
    names = ["finger_1", *reversed(kin.joints), "finger_2"]
    t, Q = _motion_script([(1.0, 0.4, 0.0)])
    teacher = Teacher(kin)
    bus = MemoryTransport(domain=43)
    teacher.attach(MemoryTransport(domain=43))
    pub = bus.publisher("joint_states", JOINT_STATE)
    for k in range(len(t)):
        sec, ns = stamp_to_time(float(t[k]))
        msg = T[JOINT_STATE](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns), frame_id=""
            ),
            name=names,
            position=np.array([0.01, *Q[k][::-1], 0.02]),
            velocity=np.zeros(0),
            effort=np.zeros(0),
        )
        pub.publish(serialize(msg, JOINT_STATE))
    teacher.detach()
    assert teacher.counts["states"] == teacher.counts["states.subset"] == len(t)
    (demo,) = teacher.finish()
    idx = np.round((demo.t - T0) / DT).astype(int)
    np.testing.assert_allclose(
        demo.x, _fk_positions(kin.model, kin.joints, kin.site_name, Q[idx]), rtol=0, atol=1e-12
    )


def test_record_demos_is_what_pipeline_teach_runs(ctx, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """``record_demos`` (the proposed ``pipeline teach -o BAG``) against the scripted hand in a
    thread: it stops after the demos asked for, says one line per demo and writes the bag."""
    import threading

    from pipeline.sil.teach import record_demos

    lines: list[str] = []
    plant: list[threading.Thread] = []

    def start_plant(line: str) -> None:
        lines.append(line)
        th = threading.Thread(
            target=teach_plant,
            args=(ctx, {"kind": "memory", "domain": 44}, teaching_paths()[2:4]),
            kwargs={"realtime": False, "say": lambda _: None},
        )
        th.start()
        plant.append(th)

    summary = record_demos(
        tmp_path / "bag", {"kind": "memory", "domain": 44}, demos=2, idle=5.0, timeout=120.0,
        say=lines.append, ready=start_plant,
    )  # fmt: skip
    plant[0].join(timeout=60)
    assert len(summary["demos"]) == 2 and summary["controlled"]
    assert lines[0].startswith("teach ready: transport memory")
    assert sum(ln.startswith("demo ") for ln in lines) == 2 and lines[-1].startswith(
        f"wrote {tmp_path / 'bag'}"
    )
    (stream,) = read_source(str(tmp_path / "bag"), None, None)
    assert len(split_at_gaps(stream.t, 0.5)) == 2
