"""Property tests for episodes.py's segment sampler and prefix-sum context pooling.

Shapes are fixed (E = 5, L = 12, F = 3) and only lengths, horizon and seeds vary, so the eager jax ops
compile once and hypothesis can afford many examples.
"""

from __future__ import annotations

import jax
import numpy as np
from hypothesis import HealthCheck, assume, given, settings, strategies as st

from ple_jax.data.episodes import (
    from_arrays,
    gather_segments,
    make_context_table,
    make_segment_index,
    outside_segment_mask,
    sample_segments,
    segment_context,
)

E, L, F = 5, 12, 3
PROPS = settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

lengths_st = st.lists(st.integers(0, L), min_size=E, max_size=E)


def episodes(lengths, seed):
    rng = np.random.default_rng(seed)
    mask = np.arange(L)[None] < np.asarray(lengths)[:, None]
    obs = rng.normal(size=(E, L, 2)) * mask[..., None]
    act = rng.normal(size=(E, L, 1)) * mask[..., None]
    # step ids as rewards: a gathered segment must read exactly steps start..start+H−1 of its episode
    rew = (np.arange(E)[:, None] * 100 + np.arange(L)[None]) * mask
    return from_arrays(obs, act, rew, lengths=lengths)


@PROPS
@given(lengths=lengths_st, horizon=st.integers(1, L), seed=st.integers(0, 2**31 - 1))
def test_every_sampled_segment_lies_inside_a_real_episode(lengths, horizon, seed):
    assume(max(lengths) >= horizon)
    ep = episodes(lengths, seed)
    index = make_segment_index(ep, horizon)
    assert int(index.total) == sum(max(n - horizon + 1, 0) for n in lengths)
    e, s = sample_segments(jax.random.PRNGKey(seed), index, 64)
    e, s = np.asarray(e), np.asarray(s)
    n = np.asarray(lengths)[e]
    assert ((0 <= e) & (e < E)).all() and (s >= 0).all() and (s + horizon <= n).all()
    # the rows a segment covers are real steps of that episode (rewards hold step ids)
    t = s[:, None] + np.arange(horizon)
    assert np.asarray(ep.mask)[e[:, None], t].all()
    np.testing.assert_array_equal(np.asarray(ep.rewards)[e[:, None], t], e[:, None] * 100 + t)


def test_gather_segments_reads_the_named_steps():
    ep = episodes([12, 7, 0, 4, 9], 0)
    e, s = jax.numpy.array([0, 1, 3, 4]), jax.numpy.array([8, 3, 0, 5])
    seg = np.asarray(gather_segments(ep.rewards[..., None], e, s, 4))[..., 0]
    np.testing.assert_array_equal(seg, np.asarray(e)[:, None] * 100 + np.asarray(s)[:, None] + np.arange(4))


@settings(max_examples=15, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(lengths=lengths_st, horizon=st.integers(1, 6), seed=st.integers(0, 2**31 - 1))
def test_all_valid_starts_are_reachable_and_uniform(lengths, horizon, seed):
    valid = [(e, s) for e, n in enumerate(lengths) for s in range(max(n - horizon + 1, 0))]
    assume(valid)
    b = 4096
    e, s = sample_segments(jax.random.PRNGKey(seed), make_segment_index(episodes(lengths, 0), horizon), b)
    counts = np.zeros((E, L), np.int64)
    np.add.at(counts, (np.asarray(e), np.asarray(s)), 1)
    k = len(valid)
    observed = np.array([counts[v] for v in valid])
    assert observed.sum() == b  # nothing outside the valid set
    assert (observed > 0).all()  # every valid (episode, start) is reachable
    # uniform: Pearson χ² with k − 1 dof stays below mean + 6 sd (a loose bound; fails for any real bias)
    expected = b / k
    chi2 = ((observed - expected) ** 2 / expected).sum()
    assert chi2 < (k - 1) + 6 * np.sqrt(2 * max(k - 1, 1)) + 6, (chi2, k)


@PROPS
@given(lengths=lengths_st, horizon=st.integers(1, L), seed=st.integers(0, 2**31 - 1))
def test_context_pooling_equals_brute_force_masked_mean(lengths, horizon, seed):
    assume(max(lengths) >= horizon)
    ep = episodes(lengths, seed)
    feats = np.random.default_rng(seed + 1).normal(size=(E, L, F)).astype(np.float32)
    table = make_context_table(jax.numpy.asarray(feats), ep.mask)
    e, s = sample_segments(jax.random.PRNGKey(seed), make_segment_index(ep, horizon), 16)
    pooled, has = segment_context(table, e, s, horizon)
    outside = np.asarray(outside_segment_mask(ep.mask[e], s, horizon))
    e, s = np.asarray(e), np.asarray(s)
    for i in range(16):
        n = lengths[e[i]]
        steps = [t for t in range(n) if not (s[i] <= t < s[i] + horizon)]
        np.testing.assert_array_equal(np.flatnonzero(outside[i]), steps)
        assert bool(has[i]) == (len(steps) > 0)
        if steps:
            np.testing.assert_allclose(np.asarray(pooled[i]), feats[e[i], steps].mean(0), rtol=1e-4, atol=1e-5)
