"""The embedded default task: HalfCheetah (gymnasium v5 physics on MJX) driven by a family of
open-loop gait controllers, and simulated users whose preference is a gait property, not the reward.

Gaits: per actuator j (back thigh, shin, foot, front thigh, shin, foot)
    a_j(t) = clip(amp · sin(2π f t dt + φ_leg + j_in_leg · π/3) + bias_j, −1, 1),
with the front leg phase-shifted by `offset` from the back leg. Six named families (gallop, bound,
trot, reverse, nose-up, shuffle) with per-episode jitter of their parameters give visibly different
gaits: different speeds (forward and backward), pitch, torso height and effort.

Users score a segment by a linear utility over standardised features
    φ = [forward velocity, −pitch (nose up), torso height, −effort]
and answer query pairs with Bradley–Terry noise (data/users.py).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ple_jax.data.d4rl import load_d4rl, save_d4rl
from ple_jax.data.episodes import Episodes, from_arrays
from ple_jax.data.users import SimulatedUser, linear_user, stack_users
from ple_jax.envs import make_env
from ple_jax.types import Array

FAMILIES = {
    # name: (frequency Hz, amplitude, front-leg phase offset, bias back thigh, bias front thigh)
    "gallop": (2.0, 0.9, np.pi / 2, 0.0, 0.0),
    "bound": (2.5, 0.9, 0.0, 0.0, 0.0),
    "trot": (1.2, 0.6, np.pi, 0.0, 0.0),
    "reverse": (2.0, 0.9, -np.pi / 2, 0.0, 0.0),
    "nose-up": (2.0, 0.7, np.pi / 2, 0.6, -0.6),
    "shuffle": (3.5, 0.35, np.pi / 2, -0.3, 0.3),
}

FEATURES = ("forward velocity", "nose up", "torso height", "low effort")
USERS = {
    # name: (weights over FEATURES, what they would say)
    "sprinter": ((1.0, 0.0, 0.0, 0.0), "as fast forward as possible"),
    "moonwalker": ((-1.0, 0.0, 0.0, 0.0), "going backwards"),
    "stargazer": ((0.0, 1.0, 0.0, 0.0), "head held high"),
    "stilts": ((0.0, 0.0, 1.0, 0.0), "body up off the ground"),
    "lazy": ((0.0, 0.0, 0.0, 1.0), "as little effort as possible"),
}


@struct.dataclass
class GaitParams:
    """[E] per-episode controller parameters."""

    freq: Array
    amp: Array
    offset: Array
    bias_back: Array
    bias_front: Array


def sample_gaits(seed: int, episodes_per_family: int) -> tuple[GaitParams, np.ndarray]:
    rng = np.random.default_rng(seed)
    base = np.array(list(FAMILIES.values()), np.float64)  # [G, 5]
    family = np.repeat(np.arange(len(FAMILIES)), episodes_per_family)
    p = base[family]
    jitter = rng.normal(0, 1, p.shape) * np.array([0.15, 0.05, 0.2, 0.05, 0.05])
    p = p + jitter
    return GaitParams(*(jnp.asarray(p[:, i], jnp.float32) for i in range(5))), family


def gait_action(g: GaitParams, t: Array, dt: float) -> Array:
    """[E] gaits at step t -> actions [E, 6]."""
    phase = 2 * jnp.pi * g.freq * t * dt
    legs = []
    for leg_offset, bias in ((0.0, g.bias_back), (g.offset, g.bias_front)):
        for j in range(3):
            b = bias if j == 0 else 0.0
            legs.append(g.amp * jnp.sin(phase + leg_offset + j * jnp.pi / 3) + b)
    return jnp.clip(jnp.stack(legs, -1), -1.0, 1.0)


def generate(seed: int = 0, episodes_per_family: int = 8, length: int = 200) -> tuple[Episodes, np.ndarray, dict]:
    """Roll the gait family out in MJX -> (Episodes [E, L, 17 / 6], family [E], qpos/qvel)."""
    env = make_env("halfcheetah")
    gaits, family = sample_gaits(seed, episodes_per_family)
    e = int(family.shape[0])
    keys = jax.random.split(jax.random.PRNGKey(seed), e)

    @jax.jit
    def run(keys, gaits):
        states = jax.vmap(env.reset)(keys)

        def body(states, t):
            a = gait_action(gaits, t, env.dt)
            nxt = jax.vmap(env.step)(states, a)
            return nxt, (states.obs, a, nxt.reward, states.pipeline_state.qpos, states.pipeline_state.qvel)

        _, out = jax.lax.scan(body, states, jnp.arange(length))
        return jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), out)

    obs, act, rew, qpos, qvel = (np.asarray(x) for x in run(keys, gaits))
    return from_arrays(obs, act, rew), family, {"qpos": qpos, "qvel": qvel}


def load_or_generate(cache_dir: str | Path, seed: int = 0, episodes_per_family: int = 8, length: int = 200) -> tuple[Episodes, np.ndarray]:
    """Cached D4RL-layout HDF5 under cache_dir, keyed by the generator's arguments."""
    spec = {"task": "halfcheetah-gaits", "seed": seed, "episodes_per_family": episodes_per_family, "length": length, "families": list(FAMILIES)}
    tag = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]
    path = Path(cache_dir) / f"gaits-{tag}.hdf5"
    family = np.repeat(np.arange(len(FAMILIES)), episodes_per_family)
    if path.is_file():
        data, _ = load_d4rl(path)
        return data.episodes, family
    episodes, family, q = generate(seed, episodes_per_family, length)
    e = episodes.num_episodes
    save_d4rl(path, episodes, terminated=np.zeros(e, bool), timed_out=np.ones(e, bool), qpos=q["qpos"], qvel=q["qvel"])
    return episodes, family


def raw_features(obs: Array, act: Array) -> Array:
    """obs [..., T, 17], act [..., T, 6] -> [..., 4] = [mean v_x, −mean pitch, mean height, −mean Σa²]."""
    return jnp.stack([obs[..., 8].mean(-1), -obs[..., 1].mean(-1), obs[..., 0].mean(-1), -(act**2).sum(-1).mean(-1)], -1)


def feature_scaler(episodes: Episodes, horizon: int):
    """Standardise features by their spread over all segments of the dataset, so one temperature fits all."""
    obs, act = np.asarray(episodes.observations), np.asarray(episodes.actions)
    starts = np.arange(0, episodes.max_length - horizon + 1, horizon)
    seg = lambda x: np.stack([x[:, s : s + horizon] for s in starts], 1)  # [E, n, H, ·]
    phi = np.asarray(raw_features(jnp.asarray(seg(obs)), jnp.asarray(seg(act)))).reshape(-1, len(FEATURES))
    mu, sd = jnp.asarray(phi.mean(0)), jnp.asarray(phi.std(0) + 1e-6)
    return lambda o, a: (raw_features(o, a) - mu) / sd


def make_users(temperature: float = 0.1) -> tuple[list[str], SimulatedUser]:
    names = list(USERS)
    return names, stack_users([linear_user(USERS[n][0], temperature) for n in names])
