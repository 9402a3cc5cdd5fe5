"""IQL on a two-state chain with a known better action (bootstrapping needed), two users with opposite
answers in one vmapped run; the deterministic actor on a one-step bandit; transitions; errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.baselines.iql import (
    IQLConfig,
    Transitions,
    episodes_to_transitions,
    expectile_loss,
    gaussian_log_prob,
    iql_act_fn,
    iql_actions,
    iql_q,
    iql_value,
    train_iql,
    train_iql_users,
    transition_rewards,
)
from ple_jax.data.episodes import from_arrays
from ple_jax.errors import PleInputError

CFG = IQLConfig(hidden=(32, 32), batch_size=64, chunk_size=500, actor_lr=1e-3, critic_lr=1e-3, value_lr=1e-3)
K = 200
S0, S1 = np.array([1.0, 0.0], np.float32), np.array([0.0, 1.0], np.float32)


def chain(far_reward: float = 0.0, near_reward: float = 0.2, seed: int = 0) -> Transitions:
    """s0 --(a ≈ +0.5, r = far_reward)--> s1 --(any a, r = 1, terminal);  s0 --(a ≈ −0.5, r = near_reward, terminal).

    With γ = 0.99, Q(s0, +) = far_reward + 0.99 and Q(s0, −) = near_reward: '+' is better unless
    near_reward > far_reward + 0.99. Half the s0 data takes each action (mixed-quality data).
    """
    rng = np.random.default_rng(seed)
    tile = lambda s: np.tile(s, (K, 1))
    obs = np.concatenate([tile(S0), tile(S0), tile(S1)])
    act = np.concatenate([0.5 + 0.1 * rng.normal(size=(K, 1)), -0.5 + 0.1 * rng.normal(size=(K, 1)), rng.uniform(-1, 1, (K, 1))])
    rew = np.concatenate([np.full(K, far_reward), np.full(K, near_reward), np.ones(K)])
    nxt = np.concatenate([tile(S1), tile(S0), tile(S1)])
    mask = np.concatenate([np.ones(K), np.zeros(K), np.zeros(K)])
    return Transitions(*(jnp.asarray(x, jnp.float32) for x in (obs, act, rew, nxt, mask)))


@pytest.fixture(scope="module")
def agents():
    data = chain()
    # user 0: the far reward through s1 is better; user 1: the immediate reward 2 beats 0 + 0.99
    rewards = jnp.stack([chain().rewards, chain(near_reward=2.0).rewards])
    history = {}
    state = train_iql_users(CFG, data, rewards, jax.random.split(jax.random.PRNGKey(0), 2), 3000, history=history)
    return state, history


def user(state, u):
    return jax.tree_util.tree_map(lambda x: x[u], state)


def test_finds_the_better_action_per_user(agents):
    state, history = agents
    assert history["iql/critic_loss"].shape == (6, 2)
    s0 = jnp.asarray(S0)[None]
    a0 = float(iql_act_fn(user(state, 0))(s0, jax.random.PRNGKey(1))[0, 0])
    a1 = float(iql_act_fn(user(state, 1))(s0, jax.random.PRNGKey(1))[0, 0])
    assert a0 > 0.25, a0  # AWR with β = 3 and τ = 0.7 predicts ≈ +0.41 (data at ±0.5)
    assert a1 < -0.25, a1  # predicted ≈ −0.45


def test_values_match_the_expectile_fixed_point(agents):
    """Q(s0, +) = 0.99, Q(s0, −) = 0.2, V(s1) = 1, V(s0) = 0.2 + 0.7·(0.99 − 0.2) = 0.753 for user 0."""
    state, _ = agents
    u0 = user(state, 0)
    q = iql_q(u0, jnp.stack([jnp.asarray(S0)] * 2), jnp.array([[0.5], [-0.5]]))
    np.testing.assert_allclose(np.asarray(q), [0.99, 0.2], atol=0.05)
    v = iql_value(u0, jnp.stack([jnp.asarray(S0), jnp.asarray(S1)]))
    np.testing.assert_allclose(np.asarray(v), [0.753, 1.0], atol=0.06)
    q1 = iql_q(user(state, 1), jnp.stack([jnp.asarray(S0)] * 2), jnp.array([[0.5], [-0.5]]))
    np.testing.assert_allclose(np.asarray(q1), [0.99, 2.0], atol=0.07)


def test_act_fn_shapes_and_sampling(agents):
    state, _ = agents
    u0 = user(state, 0)
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(5, 2)), jnp.float32)
    act = iql_act_fn(u0)(obs, jax.random.PRNGKey(0))
    assert act.shape == (5, 1) and act.dtype == jnp.float32
    assert bool((jnp.abs(act) <= 1).all())
    sampled = iql_act_fn(u0, deterministic=False)(obs, jax.random.PRNGKey(0))
    assert sampled.shape == (5, 1) and bool((jnp.abs(sampled) <= 1).all()) and not np.allclose(sampled, act)
    # U users at once: vmap over the state's leading axis
    both = jax.vmap(lambda st, o: iql_actions(st, o))(state, jnp.stack([obs, obs]))
    assert both.shape == (2, 5, 1)
    np.testing.assert_allclose(np.asarray(both[0]), np.asarray(act), rtol=1e-6)


def test_deterministic_actor_on_a_bandit():
    """One step, two actions per state: the better one flips with the state. Deterministic AWR regression."""
    rng = np.random.default_rng(1)
    n = 400
    s = rng.integers(0, 2, n)
    good = rng.random(n) < 0.5
    a = np.where(good, 1, -1) * np.where(s == 0, 0.6, -0.6) + 0.05 * rng.normal(size=n)
    obs = np.eye(2, dtype=np.float32)[s]
    data = Transitions(jnp.asarray(obs), jnp.asarray(a[:, None], jnp.float32), jnp.asarray(good, jnp.float32),
                       jnp.asarray(obs), jnp.zeros(n))
    cfg = CFG.replace(policy="deterministic")
    state = train_iql(cfg, data, jax.random.PRNGKey(2), 2000)
    act = np.asarray(iql_act_fn(state)(jnp.eye(2), None))[:, 0]
    assert act[0] > 0.3 and act[1] < -0.3, act


def test_episodes_to_transitions_follows_qlearning_dataset():
    obs = np.arange(2 * 4 * 1, dtype=np.float32).reshape(2, 4, 1)
    act = np.full((2, 4, 1), 2.0, np.float32)
    rew = np.arange(8, dtype=np.float32).reshape(2, 4)
    ep = from_arrays(obs, act, rew, lengths=[4, 3])
    # episode 0 timed out (last step dropped), episode 1 terminated (last step kept, mask 0)
    tr = episodes_to_transitions(ep, terminated=[False, True])
    assert tr.observations[:, 0].tolist() == [0, 1, 2, 4, 5, 6]
    assert tr.next_observations[:, 0].tolist() == [1, 2, 3, 5, 6, 6]
    assert tr.masks.tolist() == [1, 1, 1, 1, 1, 0]
    assert tr.rewards.tolist() == [0, 1, 2, 4, 5, 6]
    assert float(tr.actions.max()) == pytest.approx(1 - 1e-5)
    per_user = transition_rewards(ep, jnp.stack([ep.rewards, -ep.rewards]), terminated=[False, True])
    np.testing.assert_array_equal(np.asarray(per_user), np.stack([tr.rewards, -tr.rewards]))


def test_loss_pieces_known_values():
    np.testing.assert_allclose(np.asarray(expectile_loss(jnp.array([2.0, -2.0]), 0.7)), [2.8, 1.2], rtol=1e-6)
    lp = gaussian_log_prob(jnp.zeros(2), jnp.log(jnp.array([1.0, 2.0])), jnp.array([1.0, 2.0]))
    assert float(lp) == pytest.approx(-0.5 - 0.5 - np.log(2.0) - np.log(2 * np.pi), rel=1e-6)


@pytest.mark.parametrize(
    "cfg, match",
    [
        (IQLConfig(expectile=1.5), "expectile"),
        (IQLConfig(policy="tanh"), "policy"),
        (IQLConfig(hidden=()), "hidden"),
        (IQLConfig(discount=1.2), "discount"),
        (IQLConfig(tau=0.0), "tau"),
    ],
)
def test_bad_config_is_refused(cfg, match):
    with pytest.raises(PleInputError, match=match):
        cfg.validate()


def test_bad_transitions_are_refused():
    data = chain()
    with pytest.raises(PleInputError, match="chunk_size"):
        train_iql(CFG, data, jax.random.PRNGKey(0), 700)
    with pytest.raises(PleInputError, match="next_observations"):
        train_iql(CFG, data.replace(next_observations=data.next_observations[:, :1]), jax.random.PRNGKey(0), 500)
    with pytest.raises(PleInputError, match="rewards"):
        train_iql(CFG, data.replace(rewards=data.rewards.at[0].set(jnp.nan)), jax.random.PRNGKey(0), 500)
    with pytest.raises(PleInputError, match="U, N"):
        train_iql_users(CFG, data, data.rewards, jax.random.split(jax.random.PRNGKey(0), 1), 500)
    with pytest.raises(PleInputError, match="terminated"):
        episodes_to_transitions(from_arrays(np.zeros((2, 3, 1)), np.zeros((2, 3, 1))), terminated=[True])


def test_pt_iql_pipeline_wiring(monkeypatch):
    """PTIQLMethod.adapt (the one PT+IQL pipeline): PT per user -> relabel -> PT's normalisation -> IQL on shared
    transitions with each user's rewards, user keys fold_in(fold_in(key, id), 0) (PT) and (…, 1) (IQL). The
    trainers are stubbed (each is tested above and in test_preference_transformer.py); this checks what flows
    between them."""
    import types

    from ple_jax.baselines import iql as iql_mod
    from ple_jax.baselines import preference_transformer as pt
    from ple_jax.baselines.base import BaselineData
    from ple_jax.baselines.methods import PTIQLMethod
    from ple_jax.data.labels import WinnerLoser

    obs = np.arange(2 * 5 * 1, dtype=np.float32).reshape(2, 5, 1)
    ep = from_arrays(obs, np.zeros((2, 5, 1)), lengths=[5, 4])
    planted = jnp.asarray(np.random.default_rng(0).normal(size=(3, 2, 5)), jnp.float32) * ep.mask
    seen = {}

    def fake_train_pt_users(cfg, pairs, keys, progress=False):
        seen["pt_keys"], seen["pairs"] = keys, pairs
        return types.SimpleNamespace(variables=jnp.zeros(3)), {"pt/loss": np.zeros((1, 3))}

    def fake_relabel(params, episodes, window=None, chunk=256, progress=False):
        return planted

    def fake_train_iql_users(cfg, transitions, rewards, keys, n_steps, progress=False, history=None):
        seen.update(transitions=transitions, rewards=rewards, iql_keys=keys, n_steps=n_steps)
        history["iql/critic_loss"] = np.zeros((1, 3))
        return types.SimpleNamespace(actor=jnp.zeros(3))

    monkeypatch.setattr(pt, "train_pt_users", fake_train_pt_users)
    monkeypatch.setattr(pt, "pt_relabel_users", fake_relabel)
    monkeypatch.setattr(iql_mod, "train_iql_users", fake_train_iql_users)
    wl = WinnerLoser(*(jnp.zeros((3, 2), jnp.int32) for _ in range(4)), valid=jnp.ones((3, 2), bool))
    pre = types.SimpleNamespace(trainer=types.SimpleNamespace(model_cfg=types.SimpleNamespace(horizon=2)))
    key = jax.random.PRNGKey(7)
    ids = np.asarray([11, 5, 42], np.int32)
    method = PTIQLMethod(pt=pt.PTConfig(n_steps=2, chunk_size=2), iql=CFG, iql_steps=500, progress=False)
    out = method.adapt(pre, BaselineData(None, ep, np.asarray([True, False])), wl, key, user_ids=ids)
    assert seen["n_steps"] == 500 and seen["pairs"].obs_1.shape == (3, 2, 2, 1)
    assert set(out.metrics) == {"pt/loss", "iql/critic_loss", "time/chunk_s"} and out.metrics["time/chunk_s"].shape == (3, 3)
    want = pt.normalize_rewards(planted, ep.mask, 1000, 0.5)
    # episode 0 terminated: 5 transitions (last with mask 0); episode 1 timed out: 3 transitions
    assert seen["transitions"].masks.tolist() == [1, 1, 1, 1, 0, 1, 1, 1]
    np.testing.assert_allclose(np.asarray(seen["rewards"]),
                               np.asarray(want)[:, [0, 0, 0, 0, 0, 1, 1, 1], [0, 1, 2, 3, 4, 0, 1, 2]], rtol=1e-6)
    user = lambda i, part: np.asarray(jax.random.fold_in(jax.random.fold_in(key, i), part))
    np.testing.assert_array_equal(np.asarray(seen["pt_keys"]), np.stack([user(i, 0) for i in ids]))
    np.testing.assert_array_equal(np.asarray(seen["iql_keys"]), np.stack([user(i, 1) for i in ids]))


def test_pt_iql_user_result_does_not_depend_on_the_number_of_users(toy):
    """User i's PT + IQL result (its IQL actor, critic and value) is the same adapted alone or among 8 users:
    every key of a user is drawn from its own id, never from its row or the batch size (tiny configs)."""
    from ple_jax.baselines.methods import PTIQLMethod
    from ple_jax.baselines.preference_transformer import PTConfig
    from ple_jax.data.labels import PreferenceLabels, to_winner_loser, user_ids

    pre, data, _, _, _ = toy
    rng = np.random.default_rng(3)
    lengths = np.asarray(data.episodes.lengths)
    h = pre.trainer.model_cfg.horizon
    labels = []
    for _ in range(8):
        e1, e2 = rng.integers(0, len(lengths), 6), rng.integers(0, len(lengths), 6)
        s1, s2 = rng.integers(0, lengths[e1] - h + 1), rng.integers(0, lengths[e2] - h + 1)
        labels.append(PreferenceLabels(*(jnp.asarray(a) for a in (e1, s1, e2, s2)), label=jnp.asarray(rng.integers(0, 2, 6).astype(np.float32))))
    pairs = to_winner_loser(labels)
    ids = user_ids([f"person{i}" for i in range(8)])
    method = PTIQLMethod(pt=PTConfig(embd_dim=8, n_head=1, pref_attn_dim=8, dropout=0.0, batch_size=4, n_steps=2, chunk_size=2),
                         iql=IQLConfig(hidden=(8,), batch_size=8, chunk_size=2), iql_steps=2, relabel_chunk=64, progress=False)
    key = jax.random.PRNGKey(5)
    many = method.adapt(pre, data, pairs, key, user_ids=ids).iql
    i = 5
    alone = method.adapt(pre, data, jax.tree_util.tree_map(lambda a: a[i : i + 1], pairs), key, user_ids=ids[i : i + 1]).iql
    for part in ("actor", "critic", "value"):
        jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(np.asarray(a[0]), np.asarray(b[i]), rtol=1e-5, atol=1e-6),
                               getattr(alone, part), getattr(many, part))
