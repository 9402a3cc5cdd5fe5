"""Episodes with a fresh initial state each time, for `lax.scan` over steps and `vmap` over envs.

Brax's AutoResetWrapper stores the first reset state and copies it back on every `done`, so all episodes
of a slot start identically. `FreshAutoResetWrapper` instead keeps a key in `state.info` and, where an
episode ends, replaces the state by `env.reset(fold_in(key, episode))`, episode = 1, 2, ... (episode 0
is `fold_in(key, 0)`), and truncates at `episode_length` steps as gymnasium's TimeLimit does.

    env = FreshAutoResetWrapper(make_env("hopper"))
    states = jax.vmap(env.reset)(jax.random.split(key, B))          # [B, ...]
    def body(state, _):
        action = policy(state.obs)                                     # [B, A]
        state, tr = jax.vmap(lambda s, a: step_transition(env, s, a))(state, action)
        return state, tr
    _, transitions = jax.lax.scan(body, states, None, length=T)        # Transition of [T, B, ...]

state.info keys: reset_key (the slot's key), episode int32 [] (episodes finished so far), steps int32 []
(steps into the current episode), truncation float [] (1 where the last step hit the time limit while
the env had not terminated, Brax's convention), final_obs [O] (observation reached by the last step,
before any reset). state.done = terminated or truncated; state.reward and state.metrics describe the last
transition; state.obs and state.pipeline_state are already the next episode's where done.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

Array = jax.Array


def _select(pred: Array, on_true, on_false):
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), on_true, on_false)


class FreshAutoResetWrapper(Wrapper):
    """Time limit + auto-reset that draws a new initial state per episode (pure, jittable, vmappable)."""

    def __init__(self, env: Env, episode_length: int | None = None):
        super().__init__(env)
        self.episode_length = int(getattr(env, "episode_length", 1000) if episode_length is None else episode_length)

    def begin(self, state: State, rng: Array) -> State:
        """Attach episode bookkeeping to an env state (from `env.reset` or `env.reset_to`)."""
        info = dict(state.info)
        info.update(
            reset_key=rng,
            episode=jnp.zeros((), jnp.int32),
            steps=jnp.zeros((), jnp.int32),
            truncation=jnp.zeros_like(state.done),
            final_obs=state.obs,
        )
        return state.replace(info=info)

    def reset(self, rng: Array) -> State:
        return self.begin(self.env.reset(jax.random.fold_in(rng, 0)), rng)

    def step(self, state: State, action: Array) -> State:
        info = state.info
        nxt = self.env.step(state, action)
        steps = info["steps"] + 1
        timeout = steps >= self.episode_length
        truncation = jnp.where(timeout, 1 - nxt.done, jnp.zeros_like(nxt.done))
        done = jnp.where(timeout, jnp.ones_like(nxt.done), nxt.done)
        ended = done > 0
        episode = info["episode"] + ended.astype(jnp.int32)
        fresh = self.env.reset(jax.random.fold_in(info["reset_key"], episode))
        new_info = dict(nxt.info)
        new_info.update(
            episode=episode,
            steps=jnp.where(ended, 0, steps),
            truncation=truncation,
            final_obs=nxt.obs,
        )
        return nxt.replace(
            pipeline_state=_select(ended, fresh.pipeline_state, nxt.pipeline_state),
            obs=jnp.where(ended, fresh.obs, nxt.obs),
            done=done,
            info=new_info,
        )


class Transition(NamedTuple):
    """One step of a dataset, D4RL-style; shapes for one env (scan/vmap add leading axes)."""

    obs: Array  # [O] observation the action was taken in
    action: Array  # [A]
    reward: Array  # []
    next_obs: Array  # [O] observation the action led to (before any auto-reset)
    terminated: Array  # bool [] env-level termination (D4RL `terminals`)
    truncated: Array  # bool [] time limit reached without termination (D4RL `timeouts`)
    qpos: Array  # [nq] joint positions the action was taken in (D4RL `infos/qpos`)
    qvel: Array  # [nv] joint velocities the action was taken in (D4RL `infos/qvel`)


def step_transition(env: FreshAutoResetWrapper, state: State, action: Array) -> tuple[State, Transition]:
    """`env.step` that also returns the Transition it made (needs an MJX pipeline_state)."""
    nxt = env.step(state, action)
    truncated = nxt.info["truncation"] > 0
    transition = Transition(
        obs=state.obs,
        action=action,
        reward=nxt.reward,
        next_obs=nxt.info["final_obs"],
        terminated=(nxt.done > 0) & ~truncated,
        truncated=truncated,
        qpos=state.pipeline_state.qpos,
        qvel=state.pipeline_state.qvel,
    )
    return nxt, transition
