"""Episode returns of a policy, on the device: one episode per env slot, from fresh initial states.

    evaluate = make_episode_returns(make_env("hopper"), make_policy_fn(net, deterministic=False), 16)
    stats = jax.jit(evaluate)(snap.params, key)     # EpisodeStats: returns [N], lengths [N]

Each of the N slots runs up to `episode_length` steps under `FreshAutoResetWrapper`; a slot's return and
length count its first episode only (what D4RL and brax's evaluator report); the loop stops once every
slot's first episode has ended. Pure and jittable; vmap it over stacked params to score several
snapshots in one program.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import Env

from ple_jax.behavior.snapshots import PolicyFn, PolicyParams
from ple_jax.envs import FreshAutoResetWrapper

Array = jax.Array


class EpisodeStats(NamedTuple):
    returns: Array  # [N] undiscounted return of each slot's first episode
    lengths: Array  # int32 [N] its length in env steps (episode_length where it never ended)


def make_episode_returns(env: Env, act: PolicyFn, num_episodes: int, episode_length: int = 1000):
    """`evaluate(params, key) -> EpisodeStats` for `act` (make_policy_fn) on `env` (a brax Env)."""
    wrapped = FreshAutoResetWrapper(env, episode_length)

    def evaluate(params: PolicyParams, key: Array) -> EpisodeStats:
        reset_key, act_key = jax.random.split(key)
        state = jax.vmap(wrapped.reset)(jax.random.split(reset_key, num_episodes))
        zeros = jnp.zeros((num_episodes,), jnp.float32)

        def running(carry):
            t, _, _, _, alive = carry
            return (t < episode_length) & jnp.any(alive > 0)

        def step(carry):
            t, state, ret, length, alive = carry
            action = act(params, state.obs, jax.random.fold_in(act_key, t))  # [N, A]
            state = jax.vmap(wrapped.step)(state, action)
            ret = ret + alive * state.reward
            length = length + alive.astype(jnp.int32)
            alive = alive * (1.0 - (state.done > 0))
            return t + 1, state, ret, length, alive

        init = (jnp.zeros((), jnp.int32), state, zeros, jnp.zeros((num_episodes,), jnp.int32), jnp.ones((num_episodes,), jnp.float32))
        _, _, ret, length, _ = jax.lax.while_loop(running, step, init)
        return EpisodeStats(ret, length)

    return evaluate
