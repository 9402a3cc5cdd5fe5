"""FreshAutoResetWrapper and step_transition on a toy Brax env (milliseconds to compile)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper
from flax import struct

from ple_jax.envs import FreshAutoResetWrapper, Transition, step_transition


@struct.dataclass
class ToyData:
    qpos: jax.Array  # [1]
    qvel: jax.Array  # [1]


class ToyEnv(Env):
    """x' = x + a; starts at x ~ U(0, 1); terminates when x > threshold. obs = [x, v]."""

    def __init__(self, threshold: float = 1e9):
        self.threshold = threshold

    def reset(self, rng):
        x = jax.random.uniform(rng, (1,))
        data = ToyData(qpos=x, qvel=jnp.zeros(1))
        return State(data, jnp.concatenate([x, data.qvel]), jnp.zeros(()), jnp.zeros(()), {"x": x[0]})

    def step(self, state, action):
        x = state.pipeline_state.qpos + action
        data = ToyData(qpos=x, qvel=action)
        done = (x[0] > self.threshold).astype(jnp.float32)
        return state.replace(pipeline_state=data, obs=jnp.concatenate([x, action]), reward=x[0], done=done, metrics={"x": x[0]})

    @property
    def observation_size(self):
        return 2

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "toy"


def _rollout(env, state, actions):
    """[T, 1] actions -> (final state, Transition [T, ...], episode [T])."""

    def body(state, a):
        state, tr = step_transition(env, state, a)
        return state, (tr, state.info["episode"], state.info["steps"])

    return jax.lax.scan(body, state, actions)


def test_time_limit_truncates_and_resets_fresh():
    env = FreshAutoResetWrapper(ToyEnv(), episode_length=5)
    key = jax.random.PRNGKey(0)
    state = env.reset(key)
    _, (tr, episode, steps) = jax.jit(_rollout, static_argnums=0)(env, state, jnp.full((17, 1), 0.1))
    assert isinstance(tr, Transition)
    ends = np.nonzero(np.asarray(tr.truncated))[0]
    np.testing.assert_array_equal(ends, [4, 9, 14])
    assert not tr.terminated.any()
    np.testing.assert_array_equal(episode, np.cumsum(tr.truncated))
    np.testing.assert_array_equal(steps, [1, 2, 3, 4, 0] * 3 + [1, 2])
    # Episode k starts from env.reset(fold_in(key, k)): all different, not a copy of the first.
    starts = np.asarray(tr.qpos[np.r_[0, ends + 1], 0])
    expected = [float(ToyEnv().reset(jax.random.fold_in(key, k)).pipeline_state.qpos[0]) for k in range(4)]
    np.testing.assert_allclose(starts, expected, rtol=1e-6)
    assert len(np.unique(starts)) == 4
    # next_obs is the observation the last step reached, obs of the next step the reset one.
    np.testing.assert_allclose(tr.next_obs[4, 0], tr.qpos[4, 0] + 0.1, rtol=1e-6)
    np.testing.assert_allclose(tr.obs[5, 0], starts[1], rtol=1e-6)


def test_termination_wins_over_truncation_at_the_limit():
    env = FreshAutoResetWrapper(ToyEnv(threshold=1.0), episode_length=3)
    state = env.reset(jax.random.PRNGKey(1))
    start = float(state.pipeline_state.qpos[0])
    # Steps of (1 - start) / 2.5 leave x below 1 after two steps and above it after the third.
    step = (1.0 - start) / 2.5
    _, (tr, _, _) = _rollout(env, state, jnp.full((3, 1), step))
    np.testing.assert_array_equal(tr.terminated, [False, False, True])
    np.testing.assert_array_equal(tr.truncated, [False, False, False])


def test_brax_auto_reset_reuses_the_first_state_ours_does_not():
    toy = ToyEnv(threshold=0.5)
    brax_env = AutoResetWrapper(EpisodeWrapper(toy, episode_length=1000, action_repeat=1))
    ours = FreshAutoResetWrapper(toy)
    key = jax.random.PRNGKey(2)
    actions = jnp.full((12, 1), 0.3)

    def brax_body(state, a):
        state = brax_env.step(state, a)
        return state, (state.pipeline_state.qpos[0], state.done > 0)

    _, (brax_x, brax_done) = jax.lax.scan(brax_body, brax_env.reset(key), actions)
    _, (tr, _, _) = _rollout(ours, ours.reset(key), actions)
    brax_starts = np.asarray(brax_x)[np.asarray(brax_done)]  # the state each reset put back
    done = np.asarray(tr.terminated)[:-1]
    our_starts = np.asarray(tr.qpos[1:, 0])[done]
    assert len(brax_starts) >= 3 and len(our_starts) >= 3
    assert len(np.unique(brax_starts)) == 1
    assert len(np.unique(our_starts)) == len(our_starts)


def test_vmap_jit_equals_unbatched_loop():
    env = FreshAutoResetWrapper(ToyEnv(threshold=1.2), episode_length=4)
    keys = jax.random.split(jax.random.PRNGKey(3), 6)
    actions = jax.random.uniform(jax.random.PRNGKey(4), (6, 9, 1), maxval=0.5)
    run = lambda k, a: _rollout(env, env.reset(k), a)[1]
    batched = jax.tree.map(np.asarray, jax.jit(jax.vmap(run))(keys, actions))
    run_one = jax.jit(run)
    for i in range(6):
        single = run_one(keys[i], actions[i])
        jax.tree.map(lambda b, s: np.testing.assert_allclose(b[i], s, rtol=1e-6), batched, single)
    # Slots are independent: each slot's episodes come from its own key.
    assert len(np.unique(np.asarray(batched[0].qpos[:, 0, 0]))) == 6
