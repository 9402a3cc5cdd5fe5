"""What a demo task is: an MJX env, a family of parametric controllers, gait features and simulated
users over them; and the task-independent parts: roll the family out (cached as D4RL-layout HDF5),
standardise features, build the users."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.data.d4rl import load_d4rl, save_d4rl
from ple_jax.data.episodes import Episodes, from_arrays
from ple_jax.data.users import SimulatedUser, linear_user, stack_users
from ple_jax.types import Array


@dataclasses.dataclass(frozen=True)
class DemoTask:
    """name · make_env() -> Brax Env · families {name: spec} · sample_controllers(seed, per_family)
    -> (params pytree [E], family [E]) · controller(params, obs [E, S], t, dt) -> actions [E, A] ·
    raw_features(obs [..., T, S], act [..., T, A]) -> [..., F] · features (F names) ·
    users {name: (weights [F], what they would say)}."""

    name: str
    make_env: Callable[[], Any]
    families: dict
    sample_controllers: Callable[[int, int], tuple[Any, np.ndarray]]
    controller: Callable[[Any, Array, Array, float], Array]
    raw_features: Callable[[Array, Array], Array]
    features: tuple[str, ...]
    users: dict


def generate(task: DemoTask, seed: int, episodes_per_family: int, length: int) -> tuple[Episodes, np.ndarray, dict]:
    """Roll the controller family out in MJX -> (Episodes, family [E], {'qpos', 'qvel'})."""
    env = task.make_env()
    params, family = task.sample_controllers(seed, episodes_per_family)
    keys = jax.random.split(jax.random.PRNGKey(seed), int(family.shape[0]))

    @jax.jit
    def run(keys, params):
        states = jax.vmap(env.reset)(keys)

        def body(states, t):
            a = task.controller(params, states.obs, t, env.dt)
            nxt = jax.vmap(env.step)(states, a)
            return nxt, (states.obs, a, nxt.reward, states.pipeline_state.qpos, states.pipeline_state.qvel)

        _, out = jax.lax.scan(body, states, jnp.arange(length))
        return jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), out)

    obs, act, rew, qpos, qvel = (np.asarray(x) for x in run(keys, params))
    return from_arrays(obs, act, rew), family, {"qpos": qpos, "qvel": qvel}


def load_or_generate(task: DemoTask, cache_dir: str | Path, seed: int, episodes_per_family: int, length: int) -> tuple[Episodes, np.ndarray]:
    """Cached D4RL-layout HDF5 under cache_dir, keyed by the task and the generator's arguments."""
    spec = {"task": task.name, "seed": seed, "episodes_per_family": episodes_per_family, "length": length,
            "families": json.loads(json.dumps(task.families, default=str))}
    tag = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]
    path = Path(cache_dir) / f"{task.name}-{tag}.hdf5"
    family = np.repeat(np.arange(len(task.families)), episodes_per_family)
    if path.is_file():
        data, _ = load_d4rl(path)
        return data.episodes, family
    episodes, family, q = generate(task, seed, episodes_per_family, length)
    e = episodes.num_episodes
    save_d4rl(path, episodes, terminated=np.zeros(e, bool), timed_out=np.ones(e, bool), qpos=q["qpos"], qvel=q["qvel"])
    return episodes, family


def feature_scaler(task: DemoTask, episodes: Episodes, horizon: int) -> Callable[[Array, Array], Array]:
    """Standardise features by their spread over all segments of the dataset, so one temperature fits all."""
    obs, act = np.asarray(episodes.observations), np.asarray(episodes.actions)
    starts = np.arange(0, episodes.max_length - horizon + 1, horizon)
    seg = lambda x: np.stack([x[:, s : s + horizon] for s in starts], 1)  # [E, n, H, ·]
    phi = np.asarray(task.raw_features(jnp.asarray(seg(obs)), jnp.asarray(seg(act)))).reshape(-1, len(task.features))
    mu, sd = jnp.asarray(phi.mean(0)), jnp.asarray(phi.std(0) + 1e-6)
    return lambda o, a: (task.raw_features(o, a) - mu) / sd


def make_users(task: DemoTask, temperature: float) -> tuple[list[str], SimulatedUser]:
    names = list(task.users)
    return names, stack_users([linear_user(task.users[n][0], temperature) for n in names])
