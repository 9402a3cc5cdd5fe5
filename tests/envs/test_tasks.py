"""Registry, sizes and the pure obs / health / reward / reset math against gymnasium (no MJX compile)."""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env

from ple_jax.envs import (
    LocomotionEnv,
    is_healthy,
    make_env,
    observation,
    sample_initial_state,
    step_terms,
    task_config,
)
from ple_jax.tasks import get_task

GYM_IDS = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "halfcheetah": "HalfCheetah-v5"}
SIZES = {"hopper": (11, 3), "walker2d": (17, 6), "halfcheetah": (17, 6)}


@pytest.fixture(scope="module", params=sorted(GYM_IDS))
def pair(request):
    name = request.param
    gym_env = gymnasium.make(GYM_IDS[name])
    yield name, make_env(name), gym_env
    gym_env.close()


def test_sizes_and_constants_match_gymnasium(pair):
    name, env, gym_env = pair
    u = gym_env.unwrapped
    assert isinstance(env, Env) and env.backend == "mjx"
    assert (env.obs_size, env.action_size) == SIZES[name]
    assert env.observation_size == env.obs_size == gym_env.observation_space.shape[0]
    assert env.action_size == gym_env.action_space.shape[0]
    assert env.dt == pytest.approx(u.dt) and env.task.frame_skip == u.frame_skip
    assert env.episode_length == gym_env.spec.max_episode_steps == 1000
    np.testing.assert_array_equal(env.init_qpos, u.init_qpos.astype(np.float32))
    np.testing.assert_array_equal(env.init_qvel, u.init_qvel.astype(np.float32))
    assert env.mj_model.opt.integrator == u.model.opt.integrator  # same XML, not copied
    assert env.task.xml_path.startswith(gymnasium.__path__[0])


def test_registry_names_aliases_and_overrides():
    assert get_task("half_cheetah").make_env().task == make_env("halfcheetah").task
    env = make_env("hopper", ctrl_cost_weight=0.5, episode_length=200)
    assert env.task.ctrl_cost_weight == 0.5 and env.episode_length == 200
    assert task_config("walker2d").healthy_z_range == (0.8, 2.0)
    with pytest.raises(ValueError, match="known: halfcheetah, hopper, walker2d"):
        make_env("ant")
    with pytest.raises(ValueError, match="unknown keyword"):
        make_env("hopper", ctrl_cost=1.0)


def test_line_search_cap_is_the_only_solver_change(pair):
    # gymnasium's model options except MJX's line-search cap (8; the trajectories it gives are compared with the
    # cap of 50 in benchmarks/mjx_linesearch.py); ls_iterations=None keeps the XML's value
    name, env, gym_env = pair
    opt, gym_opt = env.mj_model.opt, gym_env.unwrapped.model.opt
    for field in ("timestep", "solver", "iterations", "tolerance", "ls_tolerance", "cone", "integrator", "jacobian"):
        assert getattr(opt, field) == getattr(gym_opt, field), field
    assert gym_opt.ls_iterations == 50 and opt.ls_iterations == env.mjx_model.opt.ls_iterations == 8
    assert make_env(name, ls_iterations=None).mjx_model.opt.ls_iterations == 50
    with pytest.raises(ValueError, match="ls_iterations must be >= 1"):
        make_env(name, ls_iterations=0)


def _random_states(name: str, u, n: int, rng: np.random.Generator):
    """[n, nq], [n, nv] states spread so that each health check passes and fails somewhere."""
    qpos = u.init_qpos + rng.uniform(-1.0, 1.0, (n, u.model.nq)) * np.array([3.0, 0.6, 1.2] + [1.0] * (u.model.nq - 3))
    qvel = rng.normal(0.0, 5.0, (n, u.model.nv))
    qvel[: n // 4] *= 30.0  # |qvel| > 10 (clipped in hopper/walker obs) and > 100 (hopper unhealthy)
    return qpos, qvel


def test_observation_and_health_match_gymnasium(pair):
    name, env, gym_env = pair
    u = gym_env.unwrapped
    qpos, qvel = _random_states(name, u, 400, np.random.default_rng(1))
    gym_obs, gym_healthy = [], []
    for q, v in zip(qpos, qvel):
        u.set_state(q, v)
        gym_obs.append(u._get_obs())
        gym_healthy.append(u.is_healthy if env.task.has_health else True)
    obs = observation(env.task, qpos, qvel)  # batched [400, O]
    assert obs.shape == (400, env.obs_size)
    np.testing.assert_allclose(obs, np.asarray(gym_obs), rtol=1e-6, atol=1e-6)
    healthy = np.asarray(is_healthy(env.task, qpos, qvel))
    np.testing.assert_array_equal(healthy, np.asarray(gym_healthy))
    if env.task.has_health:
        assert 0.1 < healthy.mean() < 0.9  # both branches exercised


def test_step_terms_match_gymnasium(pair):
    """Reward, terminated and info terms from gymnasium's own (before, after) states, float32."""
    name, env, gym_env = pair
    u = gym_env.unwrapped
    rng = np.random.default_rng(2)
    before, after_q, after_v, actions, rewards, terms, infos = [], [], [], [], [], [], []
    gym_env.reset(seed=3)
    for t in range(300):
        q0 = u.data.qpos.copy()
        a = rng.uniform(-1.5, 1.5, env.action_size)  # partly outside ctrlrange: the cost sees it unclipped
        _, r, term, trunc, info = gym_env.step(a)
        before.append(q0), after_q.append(u.data.qpos.copy()), after_v.append(u.data.qvel.copy())
        actions.append(a), rewards.append(r), terms.append(term), infos.append(info)
        if term or trunc:
            gym_env.reset()
    reward, terminated, metrics = step_terms(
        env.task, np.asarray(before), np.asarray(after_q), np.asarray(after_v), np.asarray(actions), env.dt
    )
    np.testing.assert_allclose(reward, rewards, atol=1e-4)  # float32 (x_after - x_before) / dt
    np.testing.assert_array_equal(terminated, terms)
    assert np.any(terms) == env.task.has_health
    assert set(metrics) == set(infos[0]) - {"z_distance_from_origin"}
    for key, value in metrics.items():
        np.testing.assert_allclose(value, [i[key] for i in infos], atol=1e-4, err_msg=key)


def test_reset_noise_matches_gymnasium_distribution(pair):
    """Uniform ±s on qpos and qvel (Hopper, Walker2d); HalfCheetah's qvel is s·N(0, 1)."""
    name, env, gym_env = pair
    s = env.task.reset_noise_scale
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    qpos, qvel = jax.jit(jax.vmap(lambda k: sample_initial_state(env.task, env.init_qpos, env.init_qvel, k)))(keys)
    dq, dv = np.asarray(qpos - env.init_qpos), np.asarray(qvel - env.init_qvel)
    gym_dv = []
    for i in range(1000):
        gym_env.reset(seed=i)
        gym_dv.append(gym_env.unwrapped.data.qvel - gym_env.unwrapped.init_qvel)
    gym_dv = np.asarray(gym_dv)
    assert np.abs(dq).max() <= s and np.std(dq) == pytest.approx(s / np.sqrt(3), rel=0.03)
    if env.task.qvel_noise == "normal":
        assert np.std(dv) == pytest.approx(s, rel=0.03) and np.abs(dv).max() > 2 * s
        assert np.abs(gym_dv).max() > 2 * s
    else:
        assert np.abs(dv).max() <= s and np.std(dv) == pytest.approx(s / np.sqrt(3), rel=0.03)
        assert np.abs(gym_dv).max() <= s
    assert np.std(dv) == pytest.approx(np.std(gym_dv), rel=0.08)
    # Different keys, different states; the same key, the same state.
    assert len(np.unique(np.concatenate([qpos, qvel], axis=1), axis=0)) == len(keys)
    again = sample_initial_state(env.task, env.init_qpos, env.init_qvel, keys[5])
    np.testing.assert_array_equal(again[0], qpos[5])


def test_reset_state_is_gymnasium_like(pair):
    name, env, _ = pair
    state = jax.jit(env.reset)(jax.random.PRNGKey(3))
    data = state.pipeline_state
    assert state.obs.shape == (env.obs_size,) and state.obs.dtype == jnp.float32
    np.testing.assert_array_equal(state.obs, observation(env.task, data.qpos, data.qvel))
    assert float(state.reward) == 0.0 and float(state.done) == 0.0
    assert float(data.time) == 0.0 and not np.any(np.asarray(data.qacc_warmstart))  # as mj_resetData
    assert float(state.metrics["x_position"]) == float(data.qpos[0])
    assert ("reward_survive" in state.metrics) == env.task.has_health
    assert isinstance(env, LocomotionEnv)
