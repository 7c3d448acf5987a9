"""Forward kinematics of an arm's flange from its joint positions: what the session recorder and
the teaching recorder turn ``joint_states`` into (``flange/pose``)."""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from pipeline.errors import ConfigError

__all__ = ["FlangeKinematics"]


class FlangeKinematics:
    """Forward kinematics of an arm's flange site: joint positions [rad] in ``joints`` order ->
    the site's position [m] and orientation (quaternion w x y z) in the model's world frame (the
    arm's base frame). Its own ``MjData``; not thread safe (one caller at a time)."""

    def __init__(self, model: mujoco.MjModel, joints: Sequence[str], site: str, where: str = "robot") -> None:
        self.model = model
        self.joints = tuple(joints)
        self.site_name = site
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if sid < 0:
            raise ConfigError(f"{where}: the model has no site {site!r}")
        adr = []
        for n in self.joints:
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
            if j < 0:
                raise ConfigError(f"{where}: the model has no joint {n!r}")
            adr.append(int(model.jnt_qposadr[j]))
        self.site = int(sid)
        self.qadr = np.array(adr, dtype=np.int64)
        self.data = mujoco.MjData(model)
        self._quat = np.zeros(4)

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flange position (3,) [m] and orientation (4,) w x y z at joint positions ``q`` (n,) [rad]."""
        d = self.data
        d.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, d)
        mujoco.mju_mat2Quat(self._quat, d.site_xmat[self.site])
        return d.site_xpos[self.site].copy(), self._quat.copy()

    def positions(self, Q: np.ndarray) -> np.ndarray:
        """Flange positions (T, 3) [m] of joint positions ``Q`` (T, n) [rad]."""
        return np.array([self.pose(q)[0] for q in np.atleast_2d(Q)]).reshape(-1, 3)
