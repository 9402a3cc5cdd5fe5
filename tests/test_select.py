"""Held-out selection (adapt/select.py): folds keyed by user identity, cross-validation rows equal direct adaptations
on their training folds, margins that mean what the docstring says."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.adapt import adapt_users, cross_validate, fold_of_pairs, make_adapt, pair_margins
from ple_jax.adapt.select import CVResult
from ple_jax.data.labels import to_winner_loser
from ple_jax.diffusion import cosine_schedule
from ple_jax.errors import PleInputError
from tests.test_adapt import CFG, random_pairs, setup  # noqa: F401  (module fixture)


def test_folds_cover_each_decided_pair_once_and_ignore_other_users():
    valid = np.ones((3, 10), bool)
    valid[1, 7:] = False
    fold = fold_of_pairs(valid, np.array([5, 9, 2]), 3, seed=1)
    assert ((fold >= 0) == valid).all()
    for i in range(3):
        counts = np.bincount(fold[i][valid[i]], minlength=3)
        assert counts.max() - counts.min() <= 1  # dealt round-robin
    alone = fold_of_pairs(valid[1:2], np.array([9]), 3, seed=1)
    np.testing.assert_array_equal(alone[0], fold[1])  # user 9's folds do not depend on users 5 and 2
    assert not np.array_equal(fold_of_pairs(valid, np.array([5, 9, 2]), 3, seed=2), fold)


def test_cross_validation_row_is_the_adaptation_on_its_training_fold(setup, tiny_diffusion_cfg):
    planner, params, lengths, diffused = setup
    sched = cosine_schedule(tiny_diffusion_cfg.n_steps)
    cfg = CFG.replace(objective="contrastive")
    ad = make_adapt(cfg, planner, sched)
    pairs = to_winner_loser(random_pairs(2, 9, lengths, 8, seed=3))
    ids = jnp.array([11, 12])
    key = jax.random.PRNGKey(8)
    res = cross_validate(ad, params, diffused, pairs, ids, key, grid={"beta": [20.0, 200.0]}, u_values=(0.0, 0.5), n_folds=3, n_draws=4)
    assert res.accuracy.shape == res.loglik.shape == (2, 2, 2)
    assert ((res.accuracy >= 0) & (res.accuracy <= 1)).all() and (res.loglik <= 0).all()
    # user 12 at β = 200 by hand: for each fold, adapt on the other folds alone and score the held-out fold
    fold = fold_of_pairs(np.asarray(pairs.valid), np.asarray(ids), 3)
    one = jax.tree_util.tree_map(lambda a: np.asarray(a)[1:2], pairs)
    correct, logp = np.zeros(2), np.zeros(2)
    for f in range(3):
        train = one.replace(valid=jnp.asarray(np.asarray(one.valid) & (fold[1:2] != f)))
        z, _ = adapt_users(make_adapt(cfg.replace(beta=200.0), planner, sched), params, diffused, train, ids[1:], key, progress=False)
        d_w, d_l = pair_margins(ad, params, diffused, one, z.z_w, z.z_l, jax.random.fold_in(key, 1), 4)
        test = np.asarray(one.valid)[0] & (fold[1] == f)
        for j, u in enumerate((0.0, 0.5)):
            m = ((1 + u) * d_w - u * d_l)[0][test]
            correct[j] += (m > 0).sum()
            logp[j] += -np.logaddexp(0.0, -200.0 * m).sum()
    n = np.asarray(one.valid).sum()
    np.testing.assert_allclose(res.accuracy[1, :, 1], correct / n, atol=1e-6)
    np.testing.assert_allclose(res.loglik[1, :, 1], logp / n, rtol=1e-4, atol=1e-5)
    table = res.table()
    assert len(table) == 4 and {r["beta"] for r in table} == {20.0, 200.0} and {r["u"] for r in table} == {0.0, 0.5}
    assert res.best() in table


def test_margins_of_one_z_for_winner_and_loser_agree(setup, tiny_diffusion_cfg):
    planner, params, lengths, diffused = setup
    ad = make_adapt(CFG, planner, cosine_schedule(tiny_diffusion_cfg.n_steps))
    pairs = to_winner_loser(random_pairs(2, 6, lengths, 8, seed=1))
    z = jax.random.uniform(jax.random.PRNGKey(0), (2, 4))
    d_w, d_l = pair_margins(ad, params, diffused, pairs, z, z, jax.random.PRNGKey(1), 3)
    np.testing.assert_allclose(d_w, d_l, atol=1e-6)
    # swapping winner and loser flips the sign
    swapped = pairs.replace(episode_w=pairs.episode_l, start_w=pairs.start_l, episode_l=pairs.episode_w, start_l=pairs.start_w)
    s_w, _ = pair_margins(ad, params, diffused, swapped, z, z, jax.random.PRNGKey(1), 3)
    np.testing.assert_allclose(s_w, -d_w, atol=1e-5)


def test_best_breaks_accuracy_ties_by_loglik_and_bad_input_is_refused(setup, tiny_diffusion_cfg):
    r = CVResult({"beta": np.array([1.0, 2.0])}, (0.0,), np.array([[[0.8]], [[0.8]]]), np.array([[[-0.6]], [[-0.4]]]), np.array([10]))
    assert r.best()["beta"] == 2.0
    planner, params, lengths, diffused = setup
    ad = make_adapt(CFG, planner, cosine_schedule(tiny_diffusion_cfg.n_steps))
    pairs = to_winner_loser(random_pairs(1, 4, lengths, 8, seed=0))
    with pytest.raises(PleInputError, match="unknown grid axes"):
        cross_validate(ad, params, diffused, pairs, jnp.arange(1), jax.random.PRNGKey(0), grid={"temperature": [1.0]})
    with pytest.raises(PleInputError, match="decided pairs"):
        cross_validate(ad, params, diffused, pairs, jnp.arange(1), jax.random.PRNGKey(0), n_folds=5)
