"""An embedded demo task (`--config.task halfcheetah-gaits`): HalfCheetah (gymnasium v5 physics on MJX) driven by a family of
closed-loop gait controllers, and simulated users whose preference is a property of the gait, not the reward.

Controller of family g (PD tracking of a rhythmic joint target, actions in [−1, 1]):
    a = clip(K_p (q*_g + amp_g · sin(2π f_g t dt + φ_j) − q) − K_d q̇, −1, 1)
with q the six joint angles (obs[2:8]) and q̇ their velocities (obs[11:17]). Six families of target
posture, rhythm and stiffness, with per-episode jitter, give visibly different stances and gaits:
crouched or tall, nose up or down, stiff or loose. Because the action is a function of the state,
the planner can reproduce a family in closed loop. (A first version used open-loop sinusoids: their
phase is not in the state, and the learned planners kept the cheetah nearly still in closed loop.)

Users score a segment by a linear utility over standardised features
    φ = [nose up (−pitch), torso height, back-leg spread, low effort (−Σa²)]
and answer query pairs with Bradley–Terry noise (data/users.py).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from ple_jax.demo.common import DemoTask
from ple_jax.envs import make_env
from ple_jax.types import Array

# joint order: back thigh, back shin, back foot, front thigh, front shin, front foot
FAMILIES = {
    # name: (target posture q* [6], rhythm amplitude, frequency Hz, stiffness K_p)
    "stand": ((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.1, 1.0, 0.9),
    "crouch": ((0.9, -0.7, 0.6, -0.9, 0.8, 0.4), 0.1, 1.0, 0.9),
    "nose-up": ((-0.5, 0.6, 0.3, 0.6, -0.8, -0.3), 0.15, 1.5, 0.9),
    "nose-down": ((0.9, 0.2, -0.3, -0.9, -1.0, 0.3), 0.15, 1.5, 0.9),
    "prance": ((0.2, -0.3, 0.2, -0.2, 0.3, 0.0), 0.5, 2.5, 1.2),
    "sway": ((0.4, 0.4, 0.4, 0.3, 0.3, 0.3), 0.4, 1.0, 0.45),
}
PHASES = np.array([0.0, np.pi / 3, 2 * np.pi / 3, np.pi, 4 * np.pi / 3, 5 * np.pi / 3])
K_D = 0.02  # measured: K_p ≈ 3 chatters at the actuator limits at this 0.05 s control step

FEATURES = ("nose up", "torso height", "back-leg spread", "low effort")
USERS = {
    # name: (weights over FEATURES, what they would say)
    "stargazer": ((1.0, 0.0, 0.0, 0.0), "head held high"),
    "diver": ((-1.0, 0.0, 0.0, 0.0), "nose down to the ground"),
    "stilts": ((0.0, 1.0, 0.0, 0.0), "body up off the ground"),
    "splits": ((0.0, 0.0, 1.0, 0.0), "back leg back, front leg forward"),
    "lazy": ((0.0, 0.0, 0.0, 1.0), "as little effort as possible"),
}


@struct.dataclass
class GaitParams:
    """[E] per-episode controller parameters: target [E, 6], amp, freq, kp [E]."""

    target: Array
    amp: Array
    freq: Array
    kp: Array


def sample_gaits(seed: int, episodes_per_family: int) -> tuple[GaitParams, np.ndarray]:
    rng = np.random.default_rng(seed)
    family = np.repeat(np.arange(len(FAMILIES)), episodes_per_family)
    spec = list(FAMILIES.values())
    target = np.array([spec[g][0] for g in family]) + rng.normal(0, 0.08, (family.size, 6))
    amp = np.array([spec[g][1] for g in family]) * rng.uniform(0.8, 1.2, family.size)
    freq = np.array([spec[g][2] for g in family]) * rng.uniform(0.8, 1.2, family.size)
    kp = np.array([spec[g][3] for g in family]) * rng.uniform(0.9, 1.1, family.size)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return GaitParams(f32(target), f32(amp), f32(freq), f32(kp)), family


def gait_action(g: GaitParams, obs: Array, t: Array, dt: float) -> Array:
    """[E] gaits, observations [E, 17] at step t -> actions [E, 6]."""
    q, qd = obs[:, 2:8], obs[:, 11:17]
    ref = g.target + g.amp[:, None] * jnp.sin(2 * jnp.pi * g.freq[:, None] * t * dt + PHASES)
    return jnp.clip(g.kp[:, None] * (ref - q) - K_D * qd, -1.0, 1.0)


def raw_features(obs: Array, act: Array) -> Array:
    """obs [..., T, 17], act [..., T, 6] -> [..., 4] = [−mean pitch, mean height, mean (bthigh − fthigh), −mean Σa²]."""
    return jnp.stack(
        [-obs[..., 1].mean(-1), obs[..., 0].mean(-1), (obs[..., 2] - obs[..., 5]).mean(-1), -(act**2).sum(-1).mean(-1)], -1
    )


TASK = DemoTask("halfcheetah-gaits", lambda: make_env("halfcheetah"), FAMILIES, sample_gaits, gait_action, raw_features, FEATURES, USERS)
