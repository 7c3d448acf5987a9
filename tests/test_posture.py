"""The controller's choice of home posture (pipeline.sim.posture) on the LWR and a third-party-like arm."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pipeline.controller.wholearm import arm_spheres
from pipeline.errors import DataError
from pipeline.sim.posture import Region, _box_sdist, _link_minima, choose_posture
from pipeline.sim.robot import lwr4_mjcf

LWR_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
LWR_SEED = np.array([0.0, 0.6, 0.0, 1.6, 0.0, 1.0, 0.0])
TARGET = np.array([0.5500653972029819, -8.515881617131234e-05, 0.18060345116690107])  # the shipped model's x*

# An arm written independently of pipeline.sim.robot: other names, link lengths of a KUKA iiwa 14
# (0.36 / 0.42 / 0.40 / 0.126 m), joint 4 bending the other way, collision spheres, boxes,
# cylinders, an ellipsoid and a mesh, a visual-only geom.
#: (body, position in its parent [m], joint axis, joint range +-[deg], geoms): each link is a
#: child of the one before it; the joints are a1..a7.
OTHER_LINKS = (
    ("L1", "0 0 0.1575", "0 0 1", 170, '<geom type="sphere" size="0.09" pos="0 0 0.05"/>'
     '<geom type="sphere" size="0.09" pos="0 -0.02 0.16"/>'),
    ("L2", "0 0 0.2025", "0 1 0", 120, '<geom type="sphere" size="0.09"/>'
     '<geom type="cylinder" size="0.075 0.09" pos="0 0 0.12"/>'),
    ("L3", "0 0 0.2045", "0 0 1", 170, '<geom type="sphere" size="0.08" pos="0 0 0.02"/>'
     '<geom type="box" size="0.06 0.06 0.07" pos="0 0.02 0.13"/>'
     '<geom type="box" size="0.2 0.2 0.2" pos="0 0 0.1" contype="0" conaffinity="0" group="2"/>'),
    ("L4", "0 0 0.2155", "0 -1 0", 120, '<geom type="sphere" size="0.08"/>'
     '<geom type="ellipsoid" size="0.06 0.07 0.1" pos="0 0 0.1"/>'),
    ("L5", "0 0 0.1845", "0 0 1", 170, '<geom type="capsule" size="0.06" fromto="0 0 0.02 0 0 0.16"/>'),
    ("L6", "0 0 0.2155", "0 1 0", 120, '<geom type="mesh" mesh="wrist"/>'),
    ("L7", "0 0 0.081", "0 0 1", 175, '<geom type="cylinder" size="0.045 0.02" pos="0 0 0.02"/>'
     '<site name="tool" pos="0 0 0.045"/>'),
)  # fmt: skip


def _chain(links: tuple[tuple[str, str, str, int, str], ...]) -> str:
    """The ``links`` as MJCF bodies, each nested in the one before it."""
    xml = ""
    for i, (name, pos, axis, limit, geoms) in reversed(list(enumerate(links, 1))):
        joint = f'<joint name="a{i}" type="hinge" axis="{axis}" range="-{limit} {limit}"/>'
        xml = f'<body name="{name}" pos="{pos}">{joint}{geoms}{xml}</body>'
    return xml


OTHER_ARM = f"""
<mujoco model="other_arm">
  <compiler angle="degree"/>
  <asset><mesh name="wrist" vertex="-0.05 -0.05 0  0.05 -0.05 0  0.05 0.05 0  -0.05 0.05 0  0 0 0.09  0.01 0.02 -0.04"/></asset>
  <worldbody>
    <body name="base">
      <geom type="cylinder" size="0.1 0.075" pos="0 0 0.075"/>
      {_chain(OTHER_LINKS)}
    </body>
  </worldbody>
</mujoco>
"""
OTHER_JOINTS = tuple(f"a{i}" for i in range(1, 8))


@pytest.fixture(scope="module")
def lwr():
    return mujoco.MjModel.from_xml_string(lwr4_mjcf())


@pytest.fixture(scope="module")
def other():
    return mujoco.MjModel.from_xml_string(OTHER_ARM)


def _site_pos(m, joints, site, q):
    d = mujoco.MjData(m)
    for name, v in zip(joints, q, strict=True):
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = v
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)].copy()


def _check_solution(m, joints, site, target, res):
    # reaches x* (checked by MuJoCo's own forward kinematics) and respects the MJCF's ranges
    assert np.linalg.norm(_site_pos(m, joints, site, res.q) - target) < 1e-3
    rng = np.array([m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in joints])
    assert np.all(res.q >= rng[:, 0]) and np.all(res.q <= rng[:, 1])


def test_box_signed_distance():
    lo, hi = np.zeros(3), np.array([1.0, 2.0, 3.0])
    P = np.array([[0.5, 1.0, 1.5], [2.0, 1.0, 1.5], [2.0, 3.0, 1.5], [0.1, 1.0, 1.5]])
    np.testing.assert_allclose(_box_sdist(P, lo, hi), [-0.5, 1.0, np.sqrt(2.0), -0.1])


@pytest.mark.parametrize("target", [TARGET, np.array([0.45, 0.2, 0.25]), np.array([0.6, -0.25, 0.15])])
def test_lwr_posture_reaches_and_beats_the_hand_picked_seed(lwr, target):
    res = choose_posture(lwr, LWR_JOINTS, "ee", target, q_seed=LWR_SEED)
    _check_solution(lwr, LWR_JOINTS, "ee", target, res)
    seed_only = choose_posture(lwr, LWR_JOINTS, "ee", target, q_seed=LWR_SEED, n_seeds=0)
    _check_solution(lwr, LWR_JOINTS, "ee", target, seed_only)
    assert res.n_solutions >= 10
    # the smallest link clearance is not below the seed's (within the 5 mm tie of the comparison)
    assert res.clearance >= seed_only.clearance - 0.005, (res.clearance, seed_only.clearance)
    # and link by link (sorted), the first difference beyond the tie favours the chosen posture
    links = arm_spheres(lwr, LWR_JOINTS).links
    a = np.sort(np.minimum(_link_minima(res.clearances, links), 0.3))
    b = np.sort(np.minimum(_link_minima(seed_only.clearances, links), 0.3))
    diff = a - b
    big = np.nonzero(np.abs(diff) > 0.005)[0]
    assert len(big) == 0 or diff[big[0]] > 0
    # deterministic
    again = choose_posture(lwr, LWR_JOINTS, "ee", target, q_seed=LWR_SEED)
    np.testing.assert_array_equal(again.q, res.q)


def test_other_arm_posture_from_its_mjcf_only(other):
    """Nothing LWR-specific: joints, site and ranges from the file; the LWR's seed hint does not
    even reach the target on this arm (its elbow bends the other way), the chooser still does, and
    its clearance is close to the best of a 4x denser, differently seeded search."""
    with pytest.raises(DataError, match="out of reach"):
        choose_posture(other, OTHER_JOINTS, "tool", TARGET, q_seed=LWR_SEED, n_seeds=0)
    res = choose_posture(other, OTHER_JOINTS, "tool", TARGET, q_seed=LWR_SEED)
    _check_solution(other, OTHER_JOINTS, "tool", TARGET, res)
    dense = choose_posture(other, OTHER_JOINTS, "tool", TARGET, n_seeds=128, seed=1)
    assert res.clearance >= dense.clearance - 0.02, (res.clearance, dense.clearance)
    # a narrower range given by the caller is respected
    q_range = np.tile([-1.9, 1.9], (7, 1))
    narrow = choose_posture(other, OTHER_JOINTS, "tool", TARGET, q_range=q_range)
    _check_solution(other, OTHER_JOINTS, "tool", TARGET, narrow)
    assert np.all(np.abs(narrow.q) <= 1.9)


def test_region_changes_the_choice(lwr):
    """A region on the other side of the target pushes the links the other way: the chosen
    posture's clearance to that region is at least that of the default choice."""
    far = Region(half_xy=(0.3, 0.3), center_xy=(TARGET[0], TARGET[1] + 0.35))
    res_far = choose_posture(lwr, LWR_JOINTS, "ee", TARGET, region=far)
    res_def = choose_posture(lwr, LWR_JOINTS, "ee", TARGET)
    _check_solution(lwr, LWR_JOINTS, "ee", TARGET, res_far)
    from pipeline.controller.wholearm import sphere_centres
    from pipeline.sim.posture import posture_clearances

    A = arm_spheres(lwr, LWR_JOINTS)
    d = mujoco.MjData(lwr)
    out = []
    for r in (res_far, res_def):
        d.qpos[:] = r.q
        mujoco.mj_kinematics(lwr, d)
        X = np.zeros((len(A.spheres), 3))
        sphere_centres(d.xpos, d.xmat, A.spheres, X)
        out.append(np.nanmin(posture_clearances(X, A.spheres, TARGET, region=far)))
    assert out[0] >= out[1] - 0.005


def test_posture_errors(lwr):
    with pytest.raises(DataError, match="out of reach"):
        choose_posture(lwr, LWR_JOINTS, "ee", np.array([3.0, 0.0, 0.2]), n_seeds=4)
    with pytest.raises(DataError, match="no site named 'tip'"):
        choose_posture(lwr, LWR_JOINTS, "tip", TARGET)
    with pytest.raises(DataError, match="no joint named"):
        choose_posture(lwr, ("joint1", "j2"), "ee", TARGET)
