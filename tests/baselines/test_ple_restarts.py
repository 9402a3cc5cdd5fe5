"""PLE's restarts (AdaptConfig.restarts, an extension): R inversions per user as rows, the one whose z give the
user's own labels the highest likelihood kept. Restart 0 is the plain run; the kept row is the likelihood's argmax."""

import dataclasses

import jax
import numpy as np
import pytest

from ple_jax.adapt import adapt_users, best_restarts, label_loglik, make_adapt, pair_margins
from ple_jax.adapt.inversion import default_hyper
from ple_jax.baselines import METHODS
from ple_jax.config import AdaptConfig
from ple_jax.errors import PleInputError


def test_restarts_keep_each_users_most_likely_restart_and_restart_0_is_the_plain_run(toy):
    pre, data, pairs, _, _ = toy
    key = jax.random.PRNGKey(1)
    cfg = AdaptConfig(n_steps=20, chunk_size=10, batch_size=4, lr=0.2)
    plain = METHODS["ple"](adapt_cfg=cfg, progress=False).adapt(pre, data, pairs, key)
    three = METHODS["ple"](adapt_cfg=dataclasses.replace(cfg, restarts=3), progress=False)
    st = three.adapt(pre, data, pairs, key)
    u_n = pairs.valid.shape[0]
    chosen = np.asarray(st.metrics["adapt/restart"])[:, 0].astype(int)
    assert all(np.shape(v)[0] == u_n and np.ndim(v) == 2 for v in st.metrics.values())  # [U, T] like any run's metrics
    # restart 0 of the tiled rows reproduces the plain run's z (seed 0 is the call's key)
    tile = lambda a: np.tile(np.asarray(a), (3,) + (1,) * (np.ndim(a) - 1))
    hyper = default_hyper(three.adapt_cfg, 3 * u_n).replace(seed=np.repeat(np.arange(3, dtype=np.int32), u_n))
    rows, _ = three.program(pre, data, jax.tree_util.tree_map(tile, pairs), key, tile(np.arange(u_n, dtype=np.int32)), hyper).run(3 * u_n, False)
    np.testing.assert_allclose(np.asarray(rows.z_w[:u_n]), np.asarray(plain.z_w), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(st.z_w), np.asarray(rows.z_w)[chosen * u_n + np.arange(u_n)], rtol=1e-5, atol=1e-6)
    adapter = make_adapt(three.adapt_cfg, pre.trainer.planner, pre.trainer.schedule)
    tiled = jax.tree_util.tree_map(tile, pairs)
    best, ll = best_restarts(adapter, pre.params, data.prepared.diffused, tiled, rows.z_w, rows.z_l, 3, jax.random.fold_in(key, 0x5E57), three.sample.u)
    np.testing.assert_array_equal(best, chosen * u_n + np.arange(u_n))  # each user's most likely restart
    np.testing.assert_allclose(np.asarray(st.metrics["adapt/restart_loglik"])[:, 0], ll.max(0), rtol=1e-5, atol=1e-6)
    assert np.any(np.ptp(ll, axis=0) > 0), "three restarts gave the labels exactly the same likelihood"
    # the kept z score as recorded: rescoring them alone with the same draws gives each user's maximum
    d_w, d_l = pair_margins(adapter, pre.params, data.prepared.diffused, pairs, st.z_w, st.z_l, jax.random.fold_in(key, 0x5E57), 16)
    np.testing.assert_allclose(label_loglik(d_w, d_l, pairs.valid, three.sample.u, cfg.beta), ll.max(0), rtol=1e-4, atol=1e-5)


def test_label_loglik_counts_decided_pairs_only():
    d_w = np.array([[1.0, -5.0], [2.0, 9.0]])
    ll = label_loglik(d_w, np.zeros_like(d_w), np.array([[True, False], [True, False]]), 0.0, 1.0)
    assert ll[1] > ll[0] and np.isclose(ll[0], -np.logaddexp(0.0, -1.0))


def test_restarts_must_be_positive_and_are_refused_where_they_would_be_ignored(toy):
    with pytest.raises(PleInputError, match="restarts must be >= 1"):
        AdaptConfig(restarts=0).validate()
    pre, data, pairs, _, _ = toy
    adapter = make_adapt(AdaptConfig(n_steps=10, chunk_size=10, restarts=2), pre.trainer.planner, pre.trainer.schedule)
    with pytest.raises(PleInputError, match="restarts are chosen by compare"):
        adapt_users(adapter, pre.params, data.prepared.diffused, pairs, np.arange(2, dtype=np.int32), jax.random.PRNGKey(0), progress=False)
