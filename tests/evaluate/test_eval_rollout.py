"""The vectorised rollout (users × episodes in one lax.scan) against a step-by-step Python loop of the
same agent, termination masks, NaN counting, and the results JSON round trip."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.config import SampleConfig
from ple_jax.data.scores import ScoreReference
from ple_jax.evaluate import diffusion_agent, make_evaluate, ple_eps_builder, ple_states, policy_agent
from ple_jax.data.users import linear_user, mean_observation, stack_users
from ple_jax.evaluate.criteria import user_utility_criteria
from ple_jax.evaluate.plots import plot_score_vs_queries, score_table
from ple_jax.evaluate.results import load_results, write_results
from ple_jax.evaluate.rollout import action_bounds
from ple_jax.evaluate.sweep import EvalConfig, evaluation_keys, results_from_run, run_evaluation

U, B = 2, 3


@pytest.fixture(scope="module")
def setup(toy_env, tiny_planner):
    planner, params, schedule, norm = tiny_planner
    agent = diffusion_agent(planner, params, schedule, SampleConfig(n_steps=4), norm, ple_eps_builder(planner), replan_every=2, name="ple")
    z = jax.random.uniform(jax.random.PRNGKey(1), (2, U, planner.cfg.d_e))
    states = ple_states(z[0], z[1], u=0.02, v=jnp.array([0.5, 1.5]))
    keys, reset_keys = evaluation_keys((7,), B, jnp.arange(U))
    evaluate = jax.jit(make_evaluate(toy_env, toy_env.episode_length))
    tr = evaluate(agent, states, keys, reset_keys)
    return agent, states, keys, reset_keys, evaluate, jax.device_get(tr)


def python_loop(env, agent, state, key, reset_key, n_steps):
    """One episode, one env step and one agent call at a time (the agent sees a batch of 1)."""
    act = jax.jit(agent.act)
    step = jax.jit(env.step)
    low, high = action_bounds(env)
    s = jax.jit(env.reset)(reset_key)
    carry = agent.init(agent.params, state, s.obs[None])
    alive, actions, rewards, alives = True, [], [], []
    for t in range(n_steps):
        a, carry = act(agent.params, state, carry, s.obs[None], jnp.int32(t), key[None])
        a = np.asarray(a[0])
        a = np.clip(a, low, high) if np.isfinite(a).all() else np.zeros_like(a)
        nxt = step(s, jnp.asarray(a))
        actions.append(a)
        rewards.append(float(nxt.reward) if alive else 0.0)
        alives.append(alive)
        if alive:
            s = nxt
            alive = not bool(nxt.done)
    return np.array(actions), np.array(rewards), np.array(alives)


def test_vectorised_rollout_equals_python_loop(setup, toy_env):
    agent, states, keys, reset_keys, _, tr = setup
    for u in range(U):
        state_u = jax.tree_util.tree_map(lambda x: x[u], states)
        for b in range(B):
            a, r, alive = python_loop(toy_env, agent, state_u, keys[u, b], reset_keys[b], toy_env.episode_length)
            np.testing.assert_allclose(tr.actions[u, b], a, rtol=1e-4, atol=1e-4, err_msg=f"user {u} episode {b}")
            np.testing.assert_allclose(tr.rewards[u, b], r, rtol=1e-4, atol=1e-4)
            np.testing.assert_array_equal(tr.alive[u, b], alive)
    np.testing.assert_array_equal(tr.lengths, tr.alive.sum(-1))
    np.testing.assert_allclose(tr.returns, tr.rewards.sum(-1), rtol=1e-5)
    # the masks were exercised: episodes terminated at different steps inside the window
    assert (tr.lengths < toy_env.episode_length).any() and len(np.unique(tr.lengths)) > 2, tr.lengths
    # the users' plans differ (their own PLE pair and guidance), starts are shared
    assert np.abs(tr.actions[0] - tr.actions[1]).max() > 1e-3
    np.testing.assert_array_equal(tr.obs[0, :, 0], tr.obs[1, :, 0])


def test_diverged_planner_nan_actions_counted_not_crashing(setup):
    agent, states, keys, reset_keys, evaluate, _ = setup
    bad = agent.replace(params=jax.tree_util.tree_map(lambda x: np.full(x.shape, np.nan, x.dtype), agent.params))
    tr = jax.device_get(evaluate(bad, states, keys, reset_keys))  # same compiled program
    np.testing.assert_array_equal(tr.nan_actions, tr.lengths)  # every alive step's action was NaN
    assert (tr.actions == 0).all() and np.isfinite(tr.returns).all()


def test_policy_nan_count_criteria_results_round_trip_and_plot(toy_env, tmp_path):
    """NaN for obs x > 0: counted exactly (alive steps only), applied as 0; the per-user criteria hook
    scores fully-alive 4-step segments; the sweep finishes and its results JSON reads back equal, with
    the statistics of the returns; a score-vs-N_query plot reads such files."""

    def act(obs, key):
        a = jnp.clip(jnp.array([[1.0, -1.0]]) * (0.3 - obs[:, :1]) * 3.0, -1, 1)
        return jnp.where(obs[:, :1] > 0, jnp.nan, a)

    agent = policy_agent(act, name="halfnan")
    cfg = EvalConfig(episodes=3, seeds=(0, 1), chunk_episodes=4, keep_episodes=4, progress=False)
    user = stack_users([linear_user([-2.0])])  # prefers small x (the segment mean of obs[0])
    criteria = user_utility_criteria(user, mean_observation([0]), horizon=4, feature_names=["x"])
    run = run_evaluation(toy_env, agent, None, cfg, n_users=1, criteria=criteria)
    tr = run.trajectories
    seg_x = tr.obs[..., 0].reshape(1, 4, 6, 4).mean(-1)  # [U, rows, windows]
    full = tr.alive.reshape(1, 4, 6, 4).all(-1)
    want = np.array([[(-2.0 * seg_x[0, r][full[0, r]]).mean() if full[0, r].any() else np.nan for r in range(4)]])
    np.testing.assert_allclose(run.criteria["utility"].reshape(1, -1)[:, :4], want, rtol=1e-5)
    assert np.isfinite(want).all() and (~full).any()  # some segments were cut by termination
    expected = (tr.alive & (tr.obs[..., 0] > 0)).sum(-1)  # first chunk's 4 rows
    np.testing.assert_array_equal(run.nan_actions.reshape(1, -1)[:, :4], expected)
    assert expected.sum() > 0 and (tr.actions[tr.obs[..., 0] > 0] == 0).all()
    ref = ScoreReference(random=-20.0, expert=0.0, source="custom")
    doc = results_from_run(run, ["u0"], "toy", "policy", ref, cfg, config={"note": "test"})
    path = write_results(tmp_path / "r.json", doc)
    back = load_results(path)
    assert back == doc
    cell = back["users"]["u0"]
    r = run.returns[0]
    assert np.array(cell["returns"]).shape == (2, 3)
    np.testing.assert_allclose(cell["return_mean"], r.mean(), rtol=1e-6)
    np.testing.assert_allclose(cell["return_se"], r.std(ddof=1) / np.sqrt(6), rtol=1e-6)
    np.testing.assert_allclose(cell["normalized"], 100 * (r + 20) / 20, rtol=1e-5)
    assert cell["nan_actions_total"] == int(run.nan_actions.sum()) == back["summary"]["nan_actions_total"]
    assert back["seeds"] == [0, 1] and back["episodes_per_seed"] == 3 and back["reference"]["source"] == "custom"
    np.testing.assert_allclose(cell["criteria"]["utility"]["mean"], np.nanmean(run.criteria["utility"]), rtol=1e-5)
    docs = [dict(doc, method="policy", n_query=n, summary=dict(doc["summary"], normalized_mean=m)) for n, m in ((10, 20.0), (50, 40.0))]
    docs.append(dict(doc, method="unadapted", n_query=None))
    assert score_table(docs)["policy"] == [(10, 20.0, doc["summary"]["normalized_se"]), (50, 40.0, doc["summary"]["normalized_se"])]
    for i, d in enumerate(docs):
        write_results(tmp_path / f"d{i}.json", d)
    png = plot_score_vs_queries([tmp_path / f"d{i}.json" for i in range(3)], tmp_path / "score.png")
    assert png.stat().st_size > 1000


def test_chunking_and_batch_composition_do_not_change_results(toy_env):
    """A cell's numbers depend only on (seed, episode, user id): another chunking, fewer episodes or
    another order of the users in the batch give the same returns (one compiled program: 2 rows × 3 users)."""

    def act(gain, obs, key):
        return jnp.clip(gain * (toy_env.goal - obs[:, :2]) - obs[:, 2:] + 0.3 * jax.random.normal(key, (obs.shape[0], 2)), -1, 1)

    agent = policy_agent(act, stateful=True)
    gains = jnp.array([0.5, 2.0, 4.0])
    full = run_evaluation(toy_env, agent, gains, EvalConfig(episodes=4, seeds=(3,), chunk_episodes=2, progress=False))
    order = np.array([2, 0, 1])
    part = run_evaluation(toy_env, agent, gains[order], EvalConfig(episodes=2, seeds=(3,), progress=False), user_ids=order)
    np.testing.assert_allclose(part.returns, full.returns[order, :, :2], rtol=1e-5)
    assert np.abs(np.diff(full.returns[:, 0], axis=0)).min() > 1e-3  # users really differ


def test_unset_chunking_takes_as_many_rows_as_the_memory_budget_holds(toy_env):
    """chunk_episodes 0: all rows in one call when they fit; under a budget that holds fewer, XLA's memory analysis
    picks fewer rows per call (padded last call), and the returns equal the all-at-once run's."""

    def act(gain, obs, key):
        return jnp.clip(gain * (toy_env.goal - obs[:, :2]) - obs[:, 2:] + 0.3 * jax.random.normal(key, (obs.shape[0], 2)), -1, 1)

    agent = policy_agent(act, stateful=True)
    gains = jnp.array([0.5, 2.0, 4.0])
    cfg = EvalConfig(episodes=24, seeds=(1,), progress=False)
    whole = run_evaluation(toy_env, agent, gains, cfg)
    assert whole.chunk_episodes == 24 and whole.memory.n_calls == 1
    need = whole.memory.bytes_per_call
    if need is None:
        pytest.skip("this backend gives no memory analysis")
    tight = run_evaluation(toy_env, agent, gains, cfg.replace(memory_budget_bytes=int(0.6 * need)))
    assert 1 <= tight.chunk_episodes < 24 and tight.memory.n_calls >= 2
    assert tight.memory.bytes_per_call <= 0.6 * need
    np.testing.assert_allclose(tight.returns, whole.returns, rtol=1e-5)
