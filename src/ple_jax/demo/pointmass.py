"""The default demo task: a planar point mass on MJX (envs/pointmass.py) steered by six closed-loop
controller families — straight runs east, west and north at different speeds, a south-east dash, and
circles clockwise and anticlockwise — so trajectories differ in heading, speed and turning.

Controller (velocity tracking, action in [−1, 1]):  a = clip(K (v_ref − v), −1, 1), where v_ref has the
family's speed and, for circles, the current heading turned by ω·dt (heading h₀ while at rest).
Users prefer a heading or a speed — properties of the motion, not a reward.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from ple_jax.demo.common import DemoTask
from ple_jax.envs.pointmass import PointMassEnv
from ple_jax.tasks.pointmass import velocity_features
from ple_jax.types import Array

FAMILIES = {
    # name: (initial heading rad, speed, turn rate rad/s)
    "east-fast": (0.0, 0.9, 0.0),
    "west-slow": (np.pi, 0.35, 0.0),
    "north": (np.pi / 2, 0.6, 0.0),
    "south-east": (-np.pi / 4, 0.6, 0.0),
    "circle-ccw": (np.pi / 2, 0.5, 1.2),
    "circle-cw": (-np.pi / 2, 0.5, -1.2),
}
GAIN = 3.0
FEATURES = ("eastward", "northward", "speed", "anticlockwise turning")
# Users whose criterion the unadapted planner does not already meet (it heads west slowly from rest), chosen from
# the reach of z (each family's mean z executed, before any adapted planner ran on "southbound" or "speedster"):
# docs/RESULTS.md, §1. Not here: "head west" and "move slowly" (met by ε(∅) already) and "turn
# anticlockwise" (no z makes this planner circle from rest).
USERS = {
    "eastbound": ((1.0, 0.0, 0.0, 0.0), "head east"),
    "northbound": ((0.0, 1.0, 0.0, 0.0), "head north"),
    "southbound": ((0.0, -1.0, 0.0, 0.0), "head south"),
    "speedster": ((0.0, 0.0, 1.0, 0.0), "move fast"),
}


@struct.dataclass
class Controllers:
    """[E] heading h₀, speed, turn rate ω."""

    heading: Array
    speed: Array
    turn: Array


def sample_controllers(seed: int, per_family: int) -> tuple[Controllers, np.ndarray]:
    rng = np.random.default_rng(seed)
    family = np.repeat(np.arange(len(FAMILIES)), per_family)
    spec = np.array(list(FAMILIES.values()))[family]
    jit = rng.normal(0, 1, spec.shape) * np.array([0.15, 0.05, 0.1])
    p = (spec + jit).astype(np.float32)
    return Controllers(jnp.asarray(p[:, 0]), jnp.asarray(p[:, 1]), jnp.asarray(p[:, 2])), family


def controller(c: Controllers, obs: Array, t: Array, dt: float) -> Array:
    v = obs[:, 2:4]
    speed = jnp.linalg.norm(v, axis=-1)
    h0 = jnp.stack([jnp.cos(c.heading), jnp.sin(c.heading)], -1)
    h = jnp.where((speed > 0.1)[:, None], v / jnp.maximum(speed, 1e-6)[:, None], h0)
    ang = c.turn * dt
    rot = jnp.stack([h[:, 0] * jnp.cos(ang) - h[:, 1] * jnp.sin(ang), h[:, 0] * jnp.sin(ang) + h[:, 1] * jnp.cos(ang)], -1)
    return jnp.clip(GAIN * (c.speed[:, None] * rot - v), -1.0, 1.0)


def raw_features(obs: Array, act: Array) -> Array:
    """obs [..., T, 4] -> [..., 4] = [mean v_x, mean v_y, mean speed, mean heading change per step]
    (the task's gait features, ple_jax.tasks.pointmass; actions are not read)."""
    return velocity_features(obs)


TASK = DemoTask("pointmass", PointMassEnv, FAMILIES, sample_controllers, controller, raw_features, FEATURES, USERS)
