"""The node's safety behaviour with the real controller, faults injected through the transport.

The plant (MuJoCo) drives the node (the real :class:`~pipeline.runtime.node.Node` around the real
controller) over the in-process bus, as a robot driver and a tracker would: in the middle of a
dodge the tracker goes silent. The node must brake the arm to rest within its acceleration limit
soon after ``stop_timeout``, and every command it sent must keep the joint limits.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.avoidance.modes import AvoidanceMode
from pipeline.runtime.node import Node, NodeConfig
from pipeline.runtime.transport import MemoryTransport
from pipeline.sil import protocol
from pipeline.sil.host import HostedController, node_limits
from pipeline.sil.remote import RemoteController
from pipeline.sim.campaign import sample_trials
from pipeline.sim.commands import load_inputs
from pipeline.sim.trial import Plant, build_controller, prepare

ACCEL = 40.0  # [rad/s²] a plausible arm's joint acceleration limit


@pytest.fixture(scope="module")
def ctx():  # type: ignore[no-untyped-def]
    return load_inputs()


def test_tracker_lost_mid_dodge_brakes_to_rest_within_limits(ctx) -> None:  # type: ignore[no-untyped-def]
    prep = prepare(ctx)
    spec = sample_trials(ctx.config, 1, 0, AvoidanceMode.DYNAMIC)[0]
    cfg = NodeConfig(state_timeout=10.0, tracker_timeout=0.05, stop_timeout=0.1, unseen_is_silent=False)
    node_side, plant_side = MemoryTransport(domain=11), MemoryTransport(domain=11)
    tele = node_side.publisher(protocol.TOPIC_TELEMETRY, protocol.FLOAT_ARRAY)
    ack = node_side.publisher(protocol.TOPIC_FRAME_ACK, protocol.FLOAT_ARRAY)
    ctrl = HostedController(build_controller(ctx, AvoidanceMode.DYNAMIC), tele.publish, ack.publish)
    limits = node_limits(ctx, ACCEL)
    node = Node(ctrl, node_side, limits, cfg)
    remote = RemoteController(plant_side, tuple(prep.scene.joint_names), ("box",), lockstep=True, timeout=2.0)
    plant = Plant(spec, ctx.config, prep)
    t_cut = 0.25  # the box is about half way to the arm: the arm is dodging
    cmds = []
    for step in range(int(1.2 / plant.dt)):
        for fr in plant.begin_step(step):
            if fr.stamp < t_cut:
                remote.tracker_frame(fr)
        if plant.control_due():
            c = remote.command(plant.joint_state())
            cmds.append((c.stamp, c.position.copy(), c.velocity.copy()))
            plant.apply(c)
        plant.end_step()
    t = np.array([c[0] for c in cmds])
    q = np.array([c[1] for c in cmds])
    v = np.array([c[2] for c in cmds])
    moving_before = np.abs(v[(t > 0.1) & (t < t_cut)]).max()
    assert moving_before > 0.05  # it was dodging when the tracker went silent
    # the last frame was captured just before t_cut; the node brakes once it is stop_timeout old
    rest = np.flatnonzero(np.all(v == 0.0, axis=1) & (t > t_cut))
    assert rest.size, "never came to rest"
    t_rest = t[rest[0]]
    print(
        f"at rest {1e3 * (t_rest - t_cut - cfg.stop_timeout):.0f} ms after stop_timeout; peak speed before {moving_before:.2f} rad/s"
    )
    assert t_rest <= t_cut + cfg.stop_timeout + 0.15, t_rest
    assert np.all(v[t >= t_rest] == 0.0)  # and stays at rest while the tracker is silent
    assert node.counts["tracker_stops"] == 1 and node.mode == "brake"
    # every command sent keeps the limits (the node clamps the controller's velocity steps)
    dt = np.diff(t)
    acc = np.abs(np.diff(v, axis=0)) / dt[:, None]
    assert acc.max() <= ACCEL * (1 + 1e-9) + 1e-9
    assert np.all(np.abs(v) <= limits.velocity * (1 + 1e-9))
    assert np.all((q >= limits.lower - 1e-12) & (q <= limits.upper + 1e-12))
