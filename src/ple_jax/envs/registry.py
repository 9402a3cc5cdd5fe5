"""Physics configs by name: `make_env(name, **kwargs) -> LocomotionEnv` for 'hopper', 'walker2d', 'halfcheetah'.

kwargs are gymnasium's v5 keyword arguments (forward_reward_weight, ctrl_cost_weight, healthy_reward,
terminate_when_unhealthy, healthy_z_range, healthy_angle_range, healthy_state_range, reset_noise_scale,
frame_skip) plus episode_length (gymnasium's max_episode_steps, default 1000). Task names, aliases and
everything else about a task live in ple_jax.tasks (`get_task("half_cheetah").make_env()`).
"""

from __future__ import annotations

import dataclasses

from ple_jax.envs.locomotion import LocomotionEnv
from ple_jax.envs.tasks import HALFCHEETAH, HOPPER, WALKER2D, LocomotionTask

PHYSICS: dict[str, LocomotionTask] = {t.name: t for t in (HOPPER, WALKER2D, HALFCHEETAH)}
_FIXED = ("name", "xml_file")  # set by the config's name, not by keywords


def task_config(name: str, **kwargs) -> LocomotionTask:
    """The LocomotionTask named `name` with gymnasium-style keyword overrides."""
    if name not in PHYSICS:
        raise ValueError(f"unknown physics config {name!r}; known: {', '.join(sorted(PHYSICS))} "
                         "(task aliases are resolved by ple_jax.tasks.get_task)")
    fields = {f.name for f in dataclasses.fields(LocomotionTask)} - set(_FIXED)
    unknown = sorted(set(kwargs) - fields)
    if unknown:
        raise ValueError(f"{name}: unknown keyword(s) {unknown}; accepted: {sorted(fields)}")
    return PHYSICS[name].replace(**kwargs)


def make_env(name: str, **kwargs) -> LocomotionEnv:
    """The MJX env of physics config `name` ('hopper', 'walker2d', 'halfcheetah')."""
    return LocomotionEnv(task_config(name, **kwargs))
