"""The embedded demo's planar point mass (ple_jax.envs.pointmass): obs [4] = (x, y, v_x, v_y), action [2],
no reward (no score reference), seen from the top."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ple_jax.tasks.record import SimulatedPerson, Task
from ple_jax.types import Array


def velocity_features(obs: Array) -> Array:
    """obs [..., T, 4] -> [..., 4] = [mean v_x, mean v_y, mean speed, mean heading change per step]."""
    v = obs[..., 2:4]
    cross = v[..., :-1, 0] * v[..., 1:, 1] - v[..., :-1, 1] * v[..., 1:, 0]
    norm = jnp.linalg.norm(v[..., :-1, :], axis=-1) * jnp.linalg.norm(v[..., 1:, :], axis=-1)
    turning = (cross / jnp.maximum(norm, 1e-3)).mean(-1)
    return jnp.stack([v[..., 0].mean(-1), v[..., 1].mean(-1), jnp.linalg.norm(v, axis=-1).mean(-1), turning], -1)


def _env(**kwargs):
    # local: MuJoCo and MJX load only when an env is built
    from ple_jax.envs.pointmass import PointMassEnv

    return PointMassEnv(**kwargs)


def _model() -> tuple[Any, float]:
    # local: MuJoCo loads only when a body is drawn
    import mujoco

    from ple_jax.envs.pointmass import XML, PointMassEnv

    m = mujoco.MjModel.from_xml_string(XML)
    return m, float(m.opt.timestep) * PointMassEnv.frame_skip


_PEOPLE = {
    "eastbound": ((1.0, 0.0, 0.0, 0.0), "head east"),
    "westbound": ((-1.0, 0.0, 0.0, 0.0), "head west"),
    "northbound": ((0.0, 1.0, 0.0, 0.0), "head north"),
    "dawdler": ((0.0, 0.0, -1.0, 0.0), "move slowly"),
    "spinner": ((0.0, 0.0, 0.0, 1.0), "turn anticlockwise"),
}

TASK = Task(
    name="pointmass",
    obs_dim=4,
    act_dim=2,
    env_factory=_env,
    mj_model=_model,
    view="top",
    gait_features=velocity_features,
    gait_feature_names=("eastward", "northward", "speed", "anticlockwise turning"),
    people=tuple(SimulatedPerson(n, crit[0].upper() + crit[1:] + ".", w) for n, (w, crit) in _PEOPLE.items()),
)
