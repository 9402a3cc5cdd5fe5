"""Gymnasium v5 locomotion tasks as typed configs and pure functions of (qpos, qvel).

The math here is a line-by-line port of gymnasium 1.x `hopper_v5.py`, `walker2d_v5.py` and
`half_cheetah_v5.py` (default keyword arguments). It only reads joint positions and velocities, so the
same functions score MJX states inside jit and gymnasium's float64 states in tests.

Shapes: nq joint positions, nv joint velocities, A actions, O = nq - 1 + nv observations; every function
accepts extra leading batch axes ([..., nq] etc.).

    task         nq nv  A  O  frame_skip  dt     integrator
    hopper        6  6  3 11  4           0.008  RK4 (timestep 0.002)
    walker2d      9  9  6 17  4           0.008  RK4 (timestep 0.002)
    halfcheetah   9  9  6 17  5           0.05   Euler (timestep 0.01)
"""

from __future__ import annotations

import os
from typing import Literal

import jax
import jax.numpy as jnp
from flax import struct

Array = jax.Array

INF = float("inf")


@struct.dataclass
class LocomotionTask:
    """One gymnasium v5 task and its keyword arguments (gymnasium's names and defaults).

    healthy_z_range None means the task has no health at all (HalfCheetah: no healthy_reward, never
    terminates); healthy_state_range None skips that one check (Walker2d).
    Continuous weights are pytree leaves, so a sweep over them can be vmapped; the rest is static.
    """

    name: str = struct.field(pytree_node=False)
    xml_file: str = struct.field(pytree_node=False)
    frame_skip: int = struct.field(pytree_node=False)
    forward_reward_weight: float = 1.0
    ctrl_cost_weight: float = 1e-3
    healthy_reward: float = 1.0
    reset_noise_scale: float = 5e-3
    healthy_z_range: tuple[float, float] | None = struct.field(pytree_node=False, default=None)
    healthy_angle_range: tuple[float, float] | None = struct.field(pytree_node=False, default=None)
    healthy_state_range: tuple[float, float] | None = struct.field(pytree_node=False, default=None)
    terminate_when_unhealthy: bool = struct.field(pytree_node=False, default=True)
    # gymnasium clips qvel to [-10, 10] in the observation of Hopper-v5 and Walker2d-v5 only.
    obs_qvel_clip: float | None = struct.field(pytree_node=False, default=None)
    qvel_noise: Literal["uniform", "normal"] = struct.field(pytree_node=False, default="uniform")
    episode_length: int = struct.field(pytree_node=False, default=1000)
    # Cap on MJX's line-search iterations (the XMLs leave MuJoCo's 50; None keeps it). MJX runs its line
    # search as a fixed-length scan whose finished iterations are no-ops, but under vmap every one of the 50
    # executes; 8 gives the same trajectories (bitwise for Hopper and Walker2d; HalfCheetah to float32 rounding
    # in 4 of 19 200 steps) at 3.5-4.2x the batched step speed (locomotion.py, "Line search").
    ls_iterations: int | None = struct.field(pytree_node=False, default=8)

    @property
    def has_health(self) -> bool:
        """Whether the task has a healthy reward and health-based termination (Hopper, Walker2d)."""
        return self.healthy_z_range is not None

    @property
    def xml_path(self) -> str:
        """The XML shipped inside the installed gymnasium package (not copied into ple_jax)."""
        return gymnasium_asset(self.xml_file)


HOPPER = LocomotionTask(
    name="hopper",
    xml_file="hopper.xml",
    frame_skip=4,
    healthy_z_range=(0.7, INF),
    healthy_angle_range=(-0.2, 0.2),
    healthy_state_range=(-100.0, 100.0),
    obs_qvel_clip=10.0,
)
WALKER2D = LocomotionTask(
    name="walker2d",
    xml_file="walker2d_v5.xml",
    frame_skip=4,
    healthy_z_range=(0.8, 2.0),
    healthy_angle_range=(-1.0, 1.0),
    obs_qvel_clip=10.0,
)
HALFCHEETAH = LocomotionTask(
    name="halfcheetah",
    xml_file="half_cheetah.xml",
    frame_skip=5,
    ctrl_cost_weight=0.1,
    reset_noise_scale=0.1,
    qvel_noise="normal",
)


def gymnasium_asset(xml_file: str) -> str:
    """Absolute path of `gymnasium/envs/mujoco/assets/<xml_file>` in the installed gymnasium."""
    import gymnasium  # local: importing gymnasium is only needed to find the file

    path = os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", xml_file)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"gymnasium does not ship {xml_file!r} (looked at {path})")
    return path


def observation(task: LocomotionTask, qpos: Array, qvel: Array) -> Array:
    """[..., nq], [..., nv] -> [..., nq - 1 + nv]: qpos without x, then (clipped) qvel."""
    qvel = jnp.asarray(qvel)
    if task.obs_qvel_clip is not None:
        qvel = jnp.clip(qvel, -task.obs_qvel_clip, task.obs_qvel_clip)
    return jnp.concatenate([jnp.asarray(qpos)[..., 1:], qvel], axis=-1)


def _inside(x: Array, bounds: tuple[float, float]) -> Array:
    low, high = bounds
    return (low < x) & (x < high)  # open interval, as gymnasium's `min < x < max`


def is_healthy(task: LocomotionTask, qpos: Array, qvel: Array) -> Array:
    """[..., nq], [..., nv] -> bool [...].

    z = qpos[1] and angle = qpos[2] in open ranges; Hopper also needs every element of
    state_vector()[2:] = (qpos[2:], unclipped qvel) inside healthy_state_range.
    """
    qpos, qvel = jnp.asarray(qpos), jnp.asarray(qvel)
    if not task.has_health:
        return jnp.ones(qpos.shape[:-1], bool)
    healthy = _inside(qpos[..., 1], task.healthy_z_range) & _inside(qpos[..., 2], task.healthy_angle_range)
    if task.healthy_state_range is not None:
        state = jnp.concatenate([qpos[..., 2:], qvel], axis=-1)
        healthy &= jnp.all(_inside(state, task.healthy_state_range), axis=-1)
    return healthy


def step_terms(
    task: LocomotionTask,
    qpos_before: Array,
    qpos: Array,
    qvel: Array,
    action: Array,
    dt: float,
) -> tuple[Array, Array, dict[str, Array]]:
    """Reward, termination and gymnasium's info terms of one env step.

    Args:
      qpos_before: [..., nq] positions before the step (only x = qpos_before[..., 0] is read).
      qpos, qvel: [..., nq], [..., nv] state after the step.
      action: [..., A] the action as given (the cost uses it unclipped, as gymnasium does;
        MuJoCo clamps the control to ctrlrange [-1, 1]).
      dt: seconds per env step (timestep * frame_skip).

    Returns:
      reward [...], terminated bool [...], metrics {x_position, x_velocity, reward_forward,
      reward_ctrl[, reward_survive]} each [...]. x_velocity = (x_after - x_before) / dt.
    """
    qpos, action = jnp.asarray(qpos), jnp.asarray(action)
    x_position = qpos[..., 0]
    x_velocity = (x_position - jnp.asarray(qpos_before)[..., 0]) / dt
    reward_forward = task.forward_reward_weight * x_velocity
    reward_ctrl = -task.ctrl_cost_weight * jnp.sum(jnp.square(action), axis=-1)
    metrics = {
        "x_position": x_position,
        "x_velocity": x_velocity,
        "reward_forward": reward_forward,
        "reward_ctrl": reward_ctrl,
    }
    reward = reward_forward + reward_ctrl
    if task.has_health:
        healthy = is_healthy(task, qpos, qvel)
        reward_survive = healthy * jnp.asarray(task.healthy_reward, reward.dtype)
        metrics["reward_survive"] = reward_survive
        reward = reward_forward + reward_survive + reward_ctrl
        terminated = ~healthy if task.terminate_when_unhealthy else jnp.zeros_like(healthy)
    else:
        terminated = jnp.zeros(reward.shape, bool)
    return reward, terminated, metrics


def sample_initial_state(
    task: LocomotionTask, init_qpos: Array, init_qvel: Array, key: Array
) -> tuple[Array, Array]:
    """gymnasium's reset_model: ([nq], [nv]) drawn around the model's qpos0 and zero velocity.

    qpos = init_qpos + U(-s, s); qvel = init_qvel + U(-s, s) (Hopper, Walker2d) or + s * N(0, 1)
    (HalfCheetah), with s = reset_noise_scale.
    """
    key_q, key_v = jax.random.split(key)
    s = task.reset_noise_scale
    init_qpos, init_qvel = jnp.asarray(init_qpos), jnp.asarray(init_qvel)
    qpos = init_qpos + jax.random.uniform(key_q, init_qpos.shape, init_qpos.dtype, -s, s)
    if task.qvel_noise == "normal":
        qvel = init_qvel + s * jax.random.normal(key_v, init_qvel.shape, init_qvel.dtype)
    else:
        qvel = init_qvel + jax.random.uniform(key_v, init_qvel.shape, init_qvel.dtype, -s, s)
    return qpos, qvel
