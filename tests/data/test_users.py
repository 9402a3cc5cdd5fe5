"""Simulated users: Bradley–Terry accuracy matches the temperature, T = 0 is deterministic, users vmap
independently, and features come from the segments the pairs name."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.data.episodes import from_arrays
from ple_jax.data.teacher import QueryPairs
from ple_jax.data.users import (
    answer,
    answer_users,
    band_user,
    expected_accuracy,
    label_pairs,
    linear_user,
    locomotion_features,
    per_user_labels,
    stack_users,
    utility,
)

W = np.array([1.0, -0.5, 0.25], np.float32)
TEMPS = [0.0, 0.3, 1.0, 3.0]
answer_users_jit = jax.jit(answer_users)


def features(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def test_label_accuracy_matches_bradley_terry_temperature():
    phi_1, phi_2 = features()
    users = stack_users([linear_user(W, t) for t in TEMPS])
    labels = np.asarray(answer_users_jit(jax.random.PRNGKey(3), users, phi_1, phi_2))
    d = (phi_1 - phi_2) @ W
    better_first = d > 0
    n = d.shape[0]
    accs = []
    for u, t in enumerate(TEMPS):
        agree = labels[u] == better_first
        if t == 0:
            assert agree.all()  # deterministic limit: always the truly better segment
            accs.append(1.0)
            continue
        p_correct = sigmoid(np.abs(d) / t)
        analytic, empirical = p_correct.mean(), agree.mean()
        sigma = np.sqrt((p_correct * (1 - p_correct)).sum()) / n
        assert abs(empirical - analytic) < 4 * sigma, (t, empirical, analytic, sigma)
        np.testing.assert_allclose(float(expected_accuracy(jax.tree.map(lambda x: x[u], users), phi_1, phi_2)), analytic, rtol=1e-5)
        # calibration on the other side too: mean label equals mean P(1 ≻ 2)
        p_first = sigmoid(d / t)
        assert abs(labels[u].mean() - p_first.mean()) < 4 * np.sqrt((p_first * (1 - p_first)).sum()) / n
        accs.append(empirical)
    assert accs[1] > accs[2] > accs[3] and accs[3] < 0.8  # the temperature matters, visibly


def test_zero_temperature_is_deterministic_and_ties_are_half():
    phi_1, phi_2 = features(n=64)
    phi_2[:8] = phi_1[:8]  # exact ties
    users = stack_users([linear_user(W, 0.0), band_user(3, 0, -0.5, 0.5, 0.0)])
    a = np.asarray(answer_users_jit(jax.random.PRNGKey(0), users, phi_1, phi_2))
    b = np.asarray(answer_users_jit(jax.random.PRNGKey(1), users, phi_1, phi_2))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[:, :8], 0.5)
    d = (phi_1 - phi_2) @ W
    np.testing.assert_array_equal(a[0, 8:], np.where(d[8:] > 0, 1.0, 0.0))


def test_users_vmap_independently_of_the_batch():
    phi_1, phi_2 = features(n=256)
    users = stack_users([linear_user(W, t) for t in TEMPS])
    key = jax.random.PRNGKey(5)
    batch = np.asarray(answer_users_jit(key, users, phi_1, phi_2, jnp.arange(4) + 10))
    single = jax.jit(answer)
    for u in range(4):
        alone = single(jax.random.fold_in(key, 10 + u), jax.tree.map(lambda x: x[u], users), phi_1, phi_2)
        np.testing.assert_array_equal(batch[u], np.asarray(alone))
    labs = per_user_labels(QueryPairs(*(jnp.zeros(256, jnp.int32),) * 4), batch)
    assert len(labs) == 4 and labs[2].num_pairs == 256


def test_band_and_linear_utilities():
    speed_band = band_user(3, 0, 1.0, 2.0, scale=2.0)  # "forward speed in [1, 2]"
    phi = jnp.array([[0.0, 9.0, 9.0], [1.5, 0.0, 0.0], [2.0, 5.0, 5.0], [3.5, 0.0, 0.0]])
    np.testing.assert_allclose(np.asarray(utility(speed_band, phi)), [-2.0, 0.0, 0.0, -3.0])
    high_torso = linear_user([0.0, 1.0, 0.0])
    np.testing.assert_allclose(np.asarray(utility(high_torso, phi)), [9.0, 0.0, 5.0, 0.0])


def test_labels_come_from_the_named_segments_features():
    # hopper-shaped observations: height obs[0], forward velocity obs[5]; E=3, L=10
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(3, 10, 11)).astype(np.float32)
    act = rng.normal(size=(3, 10, 3)).astype(np.float32)
    ep = from_arrays(obs, act)
    fn = locomotion_features("hopper")
    seg = obs[1, 2:6][None]
    np.testing.assert_allclose(
        np.asarray(fn(jnp.asarray(seg), jnp.asarray(act[1, 2:6][None]))[0]),
        [seg[0, :, 5].mean(), seg[0, :, 0].mean(), (act[1, 2:6] ** 2).sum(-1).mean()],
        rtol=1e-5,
    )
    pairs = QueryPairs(
        jnp.array([0, 1, 2, 0, 2]), jnp.array([0, 3, 6, 5, 1]), jnp.array([1, 2, 0, 0, 1]), jnp.array([4, 0, 2, 1, 6])
    )
    users = stack_users([linear_user([0.0, 1.0, 0.0]), linear_user([-1.0, 0.0, 0.0])])  # high torso, slow
    run = jax.jit(functools.partial(label_pairs, horizon=4, features_fn=fn))
    labels = np.asarray(run(jax.random.PRNGKey(0), users, ep.observations, ep.actions, pairs))
    for i in range(5):
        e1, s1, e2, s2 = (int(np.asarray(a)[i]) for a in (pairs.episode_1, pairs.start_1, pairs.episode_2, pairs.start_2))
        h1, h2 = obs[e1, s1 : s1 + 4, 0].mean(), obs[e2, s2 : s2 + 4, 0].mean()
        v1, v2 = obs[e1, s1 : s1 + 4, 5].mean(), obs[e2, s2 : s2 + 4, 5].mean()
        assert labels[0, i] == float(h1 > h2) and labels[1, i] == float(v1 < v2)
