"""MJX locomotion tasks equal to gymnasium's v5 Hopper, Walker2d and HalfCheetah, behind Brax's Env API.

    env = make_env("hopper")                       # LocomotionEnv: obs_size 11, action_size 3, dt 0.008
    env = FreshAutoResetWrapper(env)               # fresh initial state per episode, 1000-step limit
    state = jax.vmap(env.reset)(keys)              # [B, ...]
    state, tr = jax.vmap(lambda s, a: step_transition(env, s, a))(state, actions)

Modules: tasks (configs and the pure obs/reward/health/reset math), locomotion (the MJX env),
wrappers (auto-reset, Transition), registry (make_env). Precision against gymnasium: see locomotion.
"""

from ple_jax.envs.locomotion import LocomotionEnv
from ple_jax.envs.registry import PHYSICS, make_env, task_config
from ple_jax.envs.tasks import (
    HALFCHEETAH,
    HOPPER,
    WALKER2D,
    LocomotionTask,
    is_healthy,
    observation,
    sample_initial_state,
    step_terms,
)
from ple_jax.envs.wrappers import FreshAutoResetWrapper, Transition, step_transition

__all__ = [
    "HALFCHEETAH",
    "HOPPER",
    "PHYSICS",
    "WALKER2D",
    "FreshAutoResetWrapper",
    "LocomotionEnv",
    "LocomotionTask",
    "Transition",
    "is_healthy",
    "make_env",
    "observation",
    "sample_initial_state",
    "step_terms",
    "step_transition",
    "task_config",
]
