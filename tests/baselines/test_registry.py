"""The method registry: every method of the comparison adapts the same toy users through one
interface and returns a state whose every leaf has a leading user axis; costs are what they claim."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.baselines import METHOD_NAMES, METHODS, Method, adapt, get_method
from ple_jax.baselines.registry import as_pairs
from ple_jax.errors import PleInputError
from ple_jax.models.planner import count_params


@pytest.mark.parametrize("name", METHOD_NAMES)
def test_registry_adapts_every_method_with_a_user_axis(adapted, toy, name):
    pre = toy[0]
    entry = adapted[name]
    if isinstance(entry, Exception):
        pytest.fail(f"{name} could not be built: {entry}")
    method, state = entry
    assert method.name == name and isinstance(method, Method)
    # updates per user, from the method's own config (tests/baselines/conftest.py), and its timing from the chunk times
    assert method.n_updates == {"ple": 20, "diffuser": 0, "guided": 40, "dpo": 200, "lora": 200, "pt_iql": 20}[name]
    timed = {"total_s", "first_chunk_s", "steady_s_per_step"} if name not in ("diffuser", "pt_iql") else set()
    assert set(method.timing(state)) == timed
    leaves = jax.tree_util.tree_leaves(state)
    assert leaves and all(x.shape[0] == 2 for x in leaves), {x.shape for x in leaves}
    acting = jax.tree_util.tree_leaves(method.eval_state(state))
    assert all(x.shape[0] == 2 for x in acting)
    assert all(bool(np.isfinite(np.asarray(x)).all()) for x in acting if jnp.issubdtype(x.dtype, jnp.floating))
    t = np.asarray(state.metrics["time/chunk_s"])
    assert t.shape[0] == 2 and (t >= 0).all()
    cost = method.cost(state)
    assert set(cost) >= {"trainable_params_per_user", "bytes_per_user"}
    d_e, unet = pre.trainer.model_cfg.d_e, count_params(pre.params["unet"])
    expected = {"ple": 2 * d_e, "diffuser": 0, "dpo": unet}
    if name in expected:
        assert cost["trainable_params_per_user"] == expected[name]
    if name in ("ple", "dpo", "lora", "guided"):
        assert cost["bytes_per_user"] == 4 * cost["trainable_params_per_user"]  # float32, all of it kept per user


def test_one_call_entry_takes_label_dicts_and_episodes(toy, configs):
    """adapt(name, pre, {user: labels}, key, data=Episodes) = the method's adapt on the WinnerLoser with the
    users' stable ids (data.labels.user_ids of the names); a user's z is the same without the other user."""
    from ple_jax.data.labels import user_ids

    pre, data, pairs, labels, _ = toy
    cfg = configs["ple"]
    state = adapt("ple", pre, labels, jax.random.PRNGKey(1), data=data.episodes, **cfg)
    method = METHODS["ple"](**cfg)
    by_name = method.adapt(pre, data, pairs, jax.random.PRNGKey(1), user_ids=user_ids(list(labels)))
    np.testing.assert_allclose(np.asarray(state.z_w), np.asarray(by_name.z_w), atol=1e-6)
    assert as_pairs(labels).valid.shape == pairs.valid.shape
    alone = adapt("ple", pre, {"user1": labels["user1"]}, jax.random.PRNGKey(1), data=data, **cfg)
    np.testing.assert_allclose(np.asarray(alone.z_w[0]), np.asarray(state.z_w[1]), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(alone.z_l[0]), np.asarray(state.z_l[1]), rtol=0, atol=1e-6)


def test_bad_method_names_and_labels_are_refused(toy):
    pre, data, pairs, labels, _ = toy
    with pytest.raises(PleInputError, match="unknown method 'rlhf'"):
        get_method("rlhf")
    ties = {k: v.replace(label=jnp.full_like(v.label, 0.5)) for k, v in labels.items()}
    with pytest.raises(PleInputError, match="no decided pair"):
        adapt("diffuser", pre, ties, jax.random.PRNGKey(0), data=data)
    assert set(METHODS) == set(METHOD_NAMES)


def test_every_agent_traces_through_the_vectorised_rollout(adapted, toy):
    """Each method's agent and eval_state go through evaluate.make_evaluate (users vmapped, episodes
    batched, MJX point mass): traced with jax.eval_shape, so nothing is compiled."""
    from ple_jax.evaluate.rollout import make_evaluate
    from ple_jax.evaluate.tasks import make_task_env

    pre = toy[0]
    env = make_task_env("pointmass")
    evaluate = make_evaluate(env, n_steps=2)
    keys = jax.random.split(jax.random.PRNGKey(0), 2 * 3).reshape(2, 3, -1)
    reset = jax.random.split(jax.random.PRNGKey(1), 3)
    for name in METHOD_NAMES:
        if isinstance(adapted[name], Exception):
            continue
        method, state = adapted[name]
        agent = method.agent(pre, state, 1)  # one signature for every method (a policy has nothing to replan)
        out = jax.eval_shape(evaluate, agent, method.eval_state(state), keys, reset)
        assert out.actions.shape == (2, 3, 2, 2) and out.returns.shape == (2, 3), (name, out.actions.shape)
