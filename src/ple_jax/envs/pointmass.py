"""A planar point mass on MJX (the embedded demo's default physics): two slide joints with damping,
two motors, Euler at 0.02 s × 5 frames. obs = [x, y, v_x, v_y] [4], action [2] in [−1, 1], reward 0,
never terminates. Compiles in seconds on a CPU, which is what the embedded default needs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
from brax.envs.base import Env, State
from mujoco import mjx

XML = """
<mujoco model="pointmass">
  <option timestep="0.02" integrator="Euler"/>
  <worldbody>
    <body name="mass">
      <joint name="x" type="slide" axis="1 0 0" damping="1.0"/>
      <joint name="y" type="slide" axis="0 1 0" damping="1.0"/>
      <geom type="sphere" size="0.05" mass="0.5" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="x" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="y" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


class PointMassEnv(Env):
    frame_skip = 5
    episode_length = 1000

    def __init__(self, reset_noise: float = 0.1):
        self.mj_model = mujoco.MjModel.from_xml_string(XML)
        self.mjx_model = mjx.put_model(self.mj_model)
        self.reset_noise = reset_noise

    @property
    def dt(self) -> float:
        return float(self.mj_model.opt.timestep) * self.frame_skip

    @property
    def observation_size(self) -> int:
        return 4

    obs_size = observation_size

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> State:
        qpos = jax.random.uniform(rng, (2,), minval=-self.reset_noise, maxval=self.reset_noise)
        data = mjx.make_data(self.mjx_model).replace(qpos=qpos, qvel=jnp.zeros(2))
        obs = jnp.concatenate([data.qpos, data.qvel])
        zero = jnp.zeros(())
        return State(pipeline_state=data, obs=obs, reward=zero, done=zero, metrics={}, info={})

    def step(self, state: State, action: jax.Array) -> State:
        data = state.pipeline_state.replace(ctrl=jnp.clip(action, -1.0, 1.0))
        data, _ = jax.lax.scan(lambda d, _: (mjx.step(self.mjx_model, d), None), data, None, length=self.frame_skip)
        obs = jnp.concatenate([data.qpos, data.qvel])
        return state.replace(pipeline_state=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()))
