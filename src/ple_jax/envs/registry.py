"""Task registry: `make_env(name, **kwargs) -> LocomotionEnv` for 'hopper', 'walker2d', 'halfcheetah'.

kwargs are gymnasium's v5 keyword arguments (forward_reward_weight, ctrl_cost_weight, healthy_reward,
terminate_when_unhealthy, healthy_z_range, healthy_angle_range, healthy_state_range, reset_noise_scale,
frame_skip) plus episode_length (gymnasium's max_episode_steps, default 1000).
"""

from __future__ import annotations

import dataclasses

from ple_jax.envs.locomotion import LocomotionEnv
from ple_jax.envs.tasks import HALFCHEETAH, HOPPER, WALKER2D, LocomotionTask

TASKS: dict[str, LocomotionTask] = {"hopper": HOPPER, "walker2d": WALKER2D, "halfcheetah": HALFCHEETAH}
ALIASES: dict[str, str] = {"half_cheetah": "halfcheetah"}
_FIXED = ("name", "xml_file")  # set by the task name, not by keywords


def task_config(name: str, **kwargs) -> LocomotionTask:
    """The LocomotionTask of `name` with gymnasium-style keyword overrides."""
    key = ALIASES.get(name.lower(), name.lower())
    if key not in TASKS:
        known = sorted(TASKS) + sorted(ALIASES)
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(known)}")
    fields = {f.name for f in dataclasses.fields(LocomotionTask)} - set(_FIXED)
    unknown = sorted(set(kwargs) - fields)
    if unknown:
        raise ValueError(f"{key}: unknown keyword(s) {unknown}; accepted: {sorted(fields)}")
    return TASKS[key].replace(**kwargs)


def make_env(name: str, **kwargs) -> LocomotionEnv:
    """The MJX env of task `name` ('hopper', 'walker2d', 'halfcheetah' or 'half_cheetah')."""
    return LocomotionEnv(task_config(name, **kwargs))
