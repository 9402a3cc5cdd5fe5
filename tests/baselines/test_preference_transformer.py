"""Preference Transformer: learns a planted per-step reward from scripted labels; relabelling; errors.

One vmapped training run (two users with opposite preferences) is shared by the module: each XLA:CPU
compile costs seconds on the 2-core CI machine.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.baselines.preference_transformer import (
    PTConfig,
    make_pairs,
    normalize_rewards,
    pairs_from_labels,
    pairs_from_winner_loser,
    pt_outputs,
    pt_relabel_users,
    pt_rewards,
    pt_schedule,
    train_pt,
    train_pt_users,
)
from ple_jax.data.episodes import from_arrays
from ple_jax.data.labels import PreferenceLabels, to_winner_loser
from ple_jax.data.teacher import scripted_teacher
from ple_jax.errors import PleInputError

S, A, H = 3, 2, 4
N_TRAIN, N_TEST = 768, 256
W_TRUE = np.array([1.0, -0.5, 0.3])
CFG = PTConfig(obs_dim=S, act_dim=A, query_len=H, embd_dim=16, n_layer=1, n_head=2, pref_attn_dim=8, dropout=0.1,
               batch_size=64, n_steps=300, chunk_size=100, lr=1e-3)


def smooth_episodes(n=64, length=40, rho=0.9, seed=0):
    """AR(1) states and actions (smooth, like trajectories), reward w·s_t, lengths L/2..L."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, length, S + A), np.float32)
    z = rng.normal(size=(n, S + A))
    for t in range(length):
        z = rho * z + np.sqrt(1 - rho**2) * rng.normal(size=(n, S + A))
        x[:, t] = z
    obs, act = x[..., :S], x[..., S:]
    lengths = rng.integers(length // 2, length + 1, n)
    lengths[0] = length
    return from_arrays(obs, act, (obs @ W_TRUE).astype(np.float32), lengths=lengths)


KEYS = jax.random.split(jax.random.PRNGKey(0), 2)


def flip(labels: PreferenceLabels) -> PreferenceLabels:
    return labels.replace(label=1.0 - labels.label)


@pytest.fixture(scope="module")
def run():
    ep = smooth_episodes()
    labels = scripted_teacher(0, ep, N_TRAIN + N_TEST, H)
    train, test = labels.take(N_TRAIN), jax.tree_util.tree_map(lambda a: a[N_TRAIN:], labels)
    # user 0 prefers high reward, user 1 the opposite: one vmapped program trains both
    stack = lambda ps: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ps)
    pairs = stack([pairs_from_labels(ep, train, H), pairs_from_labels(ep, flip(train), H)])
    held_out = stack([pairs_from_labels(ep, test, H), pairs_from_labels(ep, flip(test), H)])
    params, history = train_pt_users(CFG, pairs, KEYS, eval_pairs=held_out)
    relabelled = np.asarray(pt_relabel_users(params, ep, chunk=512))
    return ep, params, history, pairs, held_out, relabelled


def test_ranks_held_out_pairs_of_both_users(run):
    _, params, history, _, held_out, _ = run
    assert history["pt/eval_accuracy"].shape == (3, 2) and history["pt/step"].tolist() == [100, 200, 300]
    assert (history["pt/eval_accuracy"][-1] >= 0.9).all(), history["pt/eval_accuracy"]
    assert (history["pt/loss"][-1] < history["pt/loss"][0]).all()
    # the same ranking recomputed through the public scoring function, user by user
    for u in range(2):
        user = params.replace(variables=jax.tree_util.tree_map(lambda x: x[u], params.variables))
        ones = jnp.ones((N_TEST, H), bool)
        s1 = pt_outputs(user, held_out.obs_1[u], held_out.act_1[u], ones).score
        s2 = pt_outputs(user, held_out.obs_2[u], held_out.act_2[u], ones).score
        acc = np.mean(np.asarray(s1 > s2) == np.asarray(held_out.label[u] > 0.5))
        assert acc == pytest.approx(history["pt/eval_accuracy"][-1, u], abs=1e-6)
        # per-step rewards over any leading shape (same compiled program: [2, 128] -> [256] rows)
        r = pt_rewards(user, held_out.obs_1[u].reshape(2, -1, H, S), held_out.act_1[u].reshape(2, -1, H, A))
        assert r.shape == (2, N_TEST // 2, H) and r.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(r).reshape(N_TEST, H), np.asarray(pt_outputs(user, held_out.obs_1[u], held_out.act_1[u], ones).rewards), rtol=1e-6)


def test_relabelled_rewards_follow_each_users_reward(run):
    ep, _, _, _, _, r = run
    mask = np.asarray(ep.mask)
    true = np.asarray(ep.rewards)[mask]
    assert r.shape == (2,) + mask.shape and r.dtype == np.float32
    assert (r[:, ~mask] == 0).all()
    assert np.corrcoef(r[0][mask], true)[0, 1] > 0.7
    assert np.corrcoef(r[1][mask], true)[0, 1] < -0.7


def test_relabel_uses_the_window_ending_at_each_step(run):
    """PT's 'last' mode: step t's reward is r̂ at the last token of steps [t − H + 1, t], left-padded near the start."""
    ep, params, _, _, _, r = run
    user = params.replace(variables=jax.tree_util.tree_map(lambda x: x[1], params.variables))
    obs, act, lengths = np.asarray(ep.observations), np.asarray(ep.actions), np.asarray(ep.lengths)
    rng = np.random.default_rng(5)
    e = rng.integers(0, ep.num_episodes, N_TEST)
    t = rng.integers(0, lengths[e])
    t[:8] = np.arange(8) % H  # make sure padded windows (t < H − 1) are in
    pos = t[:, None] - H + 1 + np.arange(H)
    mask = pos >= 0
    idx = np.maximum(pos, 0)
    wo = obs[e[:, None], idx] * mask[..., None]
    wa = act[e[:, None], idx] * mask[..., None]
    out = pt_outputs(user, jnp.asarray(wo), jnp.asarray(wa), jnp.asarray(mask))
    np.testing.assert_allclose(np.asarray(out.rewards[:, -1]), r[1, e, t], rtol=1e-4, atol=1e-5)
    w = np.asarray(out.weights)
    np.testing.assert_allclose(w.sum(-1), 1.0, rtol=1e-5)
    assert (w[~mask] == 0).all()


def test_single_user_equals_its_row_of_the_vmapped_run_and_loss_values(run):
    """train_pt on user 0's pairs with user 0's key reproduces row 0 of train_pt_users. Held-out losses
    with known values: swapping the segments and the label (1 − y) changes nothing; identical segments
    give CE = log 2 for any soft label. (Same compiled program for the three runs.)"""
    _, params, history, pairs, held_out, _ = run
    p0, e0 = (jax.tree_util.tree_map(lambda x: x[0], t) for t in (pairs, held_out))
    fit = lambda ev: train_pt(CFG, p0.obs_1, p0.act_1, p0.obs_2, p0.act_2, KEYS[0], label=p0.label, eval_pairs=ev)
    single, h = fit(e0)
    assert set(h) == set(history) and all(v.shape == (3,) for v in h.values())
    # same function up to float reassociation (vmapped matmuls); tiny parameters drift apart under Adam,
    # so compare what the model computes, not every weight
    # (drift measured after the RNG change of 2026-12-13: training loss 1.5e-3, held-out loss 8.3e-3 relative;
    # user 0's pairs trained with user 1's key: 4-16 % apart in training loss, 11-21 % in held-out loss)
    np.testing.assert_allclose(h["pt/loss"], history["pt/loss"][:, 0], rtol=1e-2)
    np.testing.assert_allclose(h["pt/eval_loss"], history["pt/eval_loss"][:, 0], rtol=3e-2)
    np.testing.assert_allclose(h["pt/eval_accuracy"], history["pt/eval_accuracy"][:, 0], atol=2 / N_TEST)
    assert single.cfg == params.cfg
    soft = jnp.linspace(0.0, 1.0, N_TEST)
    _, h_swapped = fit(make_pairs(e0.obs_2, e0.act_2, e0.obs_1, e0.act_1, 1.0 - e0.label))
    np.testing.assert_allclose(h_swapped["pt/eval_loss"], h["pt/eval_loss"], rtol=1e-5)
    _, h_same = fit(make_pairs(e0.obs_1, e0.act_1, e0.obs_1, e0.act_1, soft))
    np.testing.assert_allclose(h_same["pt/eval_loss"], np.log(2.0), rtol=1e-5)
    np.testing.assert_array_equal(h_same["pt/loss"], h["pt/loss"])  # same training, whatever is evaluated


def test_winner_loser_pairs_put_winner_first(run):
    ep = run[0]
    labels = scripted_teacher(1, ep, 5, H)  # same dataset shape as the fixture: the teacher's program is reused
    wl = to_winner_loser([labels, labels.take(3)])
    p = pairs_from_winner_loser(ep, wl, H)
    assert p.obs_1.shape == (2, 5, H, S) and p.act_2.shape == (2, 5, H, A)
    assert p.weight[1].tolist() == [1, 1, 1, 0, 0] and (p.label == 1).all()
    win_return = (p.obs_1 @ W_TRUE).sum(-1)
    lose_return = (p.obs_2 @ W_TRUE).sum(-1)
    assert bool((win_return[0] >= lose_return[0] - 1e-4).all())


def test_normalize_rewards_matches_pt():
    """r · 1000 / (R_max − R_min) + 0.5 on real steps: the return range becomes exactly 1000 (offset 0)."""
    rew = jnp.array([[1.0, 2.0, 3.0], [0.5, 0.5, 9.0], [4.0, 4.0, 4.0]])
    mask = jnp.array([[1, 1, 1], [1, 1, 0], [1, 0, 0]], bool)
    out = np.asarray(normalize_rewards(rew, mask, max_episode_steps=1000, offset=0.0))
    returns = out.sum(-1)  # 6, 1, 4 -> scaled by 1000 / 5
    np.testing.assert_allclose(returns, [1200.0, 200.0, 800.0], rtol=1e-6)
    shifted = np.asarray(normalize_rewards(rew, mask))
    np.testing.assert_allclose(shifted[np.asarray(mask)], out[np.asarray(mask)] + 0.5, rtol=1e-6)
    assert (shifted[~np.asarray(mask)] == 0).all()


def test_schedule_is_pts_warmup_cosine():
    sched = pt_schedule(PTConfig(n_steps=1000, lr=1e-4))
    np.testing.assert_allclose([float(sched(0)), float(sched(100)), float(sched(1000))], [1e-4, 1e-3, 1e-4], rtol=1e-5)
    assert float(sched(50)) == pytest.approx(5.5e-4, rel=1e-5)


@pytest.mark.parametrize(
    "cfg, match",
    [
        (PTConfig(embd_dim=30, n_head=4), "n_head"),
        (PTConfig(n_steps=250, chunk_size=100), "chunk_size"),
        (PTConfig(dropout=1.0), "dropout"),
        (PTConfig(lr=0.0), "lr"),
    ],
)
def test_bad_config_is_refused(cfg, match):
    with pytest.raises(PleInputError, match=match):
        cfg.validate()


def test_bad_pairs_are_refused():
    o, a = np.zeros((4, H, S)), np.zeros((4, H, A))
    with pytest.raises(PleInputError, match="query_len"):
        train_pt(CFG, o[:, :2], a[:, :2], o[:, :2], a[:, :2], jax.random.PRNGKey(0))
    with pytest.raises(PleInputError, match="obs_dim"):
        train_pt(CFG.replace(obs_dim=5), o, a, o, a, jax.random.PRNGKey(0))
    with pytest.raises(PleInputError, match="probabilities"):
        train_pt(CFG, o, a, o, a, jax.random.PRNGKey(0), label=np.array([1.0, 2.0, 0.0, 0.5]))
    with pytest.raises(PleInputError, match="segment-2"):
        make_pairs(o, a, o[:3], a)
    with pytest.raises(PleInputError, match="weight > 0"):
        train_pt(CFG, o, a, o, a, jax.random.PRNGKey(0), weight=np.zeros(4))
