"""Trajectories as drawable geometry, on the CPU: MuJoCo forward kinematics (`mujoco.mj_kinematics`, no
GPU, no OpenGL) turns joint positions into the world pose of every capsule of the planar body, projected
onto the plane the motion lives in.

    task         view  plane   qpos from observations (obs = [qpos[1:], qvel], gymnasium's default)
    pointmass    top   x, y    qpos = obs[:2]   (also ple_jax.data.toy's point mass: obs = [x, y, v_x, v_y])
    hopper       side  x, z    qpos[1:] = obs[:5],  x integrated from v_x = obs[5]
    walker2d     side  x, z    qpos[1:] = obs[:8],  x integrated from v_x = obs[8]
    halfcheetah  side  x, z    qpos[1:] = obs[:8],  x integrated from v_x = obs[8]

A trajectory is sent to the page as JSON: `segments [T, G, 4]` (x1, y1, x2, y2 of each capsule's axis in
the view plane, metres; a sphere has both ends equal), the geoms' radii and colours, the root's x per frame
(the side view's camera follows it) and the time step.
"""

from __future__ import annotations

import threading

import mujoco
import numpy as np

from ple_jax.errors import require
from ple_jax.tasks import get_task, task_names

TASKS = task_names()
LEFT, BODY, RIGHT, MASS = "#3b6fd8", "#333333", "#d8663b", "#22aa77"


class BodyRenderer:
    """Forward kinematics of one task's body; safe to share between threads (MjData per thread)."""

    def __init__(self, task: str):
        require(task in TASKS, f"task must be one of {TASKS}, got {task!r}")
        self.task = task
        self._record = get_task(task)
        self.model, self.dt = self._record.mj_model()
        self.nq = int(self.model.nq)
        self.view = self._record.view
        self.plane = (0, 1) if self.view == "top" else (0, 2)
        m = self.model
        self.geom_ids = [i for i in range(m.ngeom) if m.geom_type[i] != mujoco.mjtGeom.mjGEOM_PLANE]
        self._local = threading.local()

    def _data(self) -> mujoco.MjData:
        d = getattr(self._local, "data", None)
        if d is None:
            d = self._local.data = mujoco.MjData(self.model)
        return d

    @property
    def obs_dim(self) -> int:
        return self._record.obs_dim

    def geoms(self) -> list[dict]:
        out = []
        for i in self.geom_ids:
            name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, i) or f"geom{i}"
            if self.view == "top":
                color = MASS
            elif "left" in name or name.startswith(self._record.front_geoms):  # the near side (halfcheetah: its front leg)
                color = LEFT
            elif name.startswith(("torso", "head")):
                color = BODY
            else:
                color = RIGHT
            out.append({"name": name, "radius": float(self.model.geom_size[i, 0]), "color": color})
        return out

    def qpos_from_observations(self, obs: np.ndarray, x0: float = 0.0) -> np.ndarray:
        """obs [T, S] -> qpos [T, nq] (the root's x integrated from its velocity, starting at x0)."""
        obs = np.asarray(obs, np.float64)
        require(obs.ndim == 2 and obs.shape[1] == self.obs_dim, f"{self.task}: observations must be [T, {self.obs_dim}], got {obs.shape}")
        if self.view == "top":  # qpos = (x, y) = obs[:2]
            return obs[:, :2].copy()
        vx = obs[:, self.nq - 1]
        x = x0 + np.concatenate([[0.0], np.cumsum(vx[:-1]) * self.dt])
        return np.concatenate([x[:, None], obs[:, : self.nq - 1]], axis=1)

    def segments(self, qpos: np.ndarray) -> np.ndarray:
        """qpos [T, nq] -> [T, G, 4]: each geom's axis end points projected onto the view plane."""
        qpos = np.asarray(qpos, np.float64)
        require(qpos.ndim == 2 and qpos.shape[1] == self.nq, f"{self.task}: qpos must be [T, {self.nq}], got {qpos.shape}")
        d, m = self._data(), self.model
        a, b = self.plane
        ids = np.asarray(self.geom_ids)
        half = m.geom_size[ids, 1] * (m.geom_type[ids] == mujoco.mjtGeom.mjGEOM_CAPSULE)  # spheres: no axis
        out = np.empty((qpos.shape[0], ids.size, 4))
        for t, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            c = d.geom_xpos[ids]
            axis = d.geom_xmat[ids].reshape(-1, 3, 3)[:, :, 2] * half[:, None]  # local z axis, world frame
            p1, p2 = c - axis, c + axis
            out[t] = np.stack([p1[:, a], p1[:, b], p2[:, a], p2[:, b]], -1)
        return out

    def trajectory(self, qpos: np.ndarray, observations: np.ndarray | None = None, actions: np.ndarray | None = None) -> dict:
        """The JSON the page draws (and simulated people read: raw observations/actions when given)."""
        qpos = np.asarray(qpos, np.float64)
        doc = {
            "view": self.view,
            "dt": self.dt,
            "geoms": self.geoms(),
            "segments": np.round(self.segments(qpos), 4).tolist(),
            "follow": np.round(qpos[:, 0], 4).tolist() if self.view == "side" else None,
        }
        if observations is not None:
            doc["observations"] = np.asarray(observations, np.float64).round(5).tolist()
        if actions is not None:
            doc["actions"] = np.asarray(actions, np.float64).round(5).tolist()
        return doc


__all__ = ["BodyRenderer", "TASKS"]
