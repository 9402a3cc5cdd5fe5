"""The one-bits-call random maps of preference inversion (ple_jax.rng) at their edges."""

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax import rng

# the largest and smallest words, and every word whose top 23 bits are all ones or all zeros
EDGE_WORDS = np.concatenate([np.arange(0, 1024), np.arange(2**32 - 1024, 2**32)]).astype(np.uint32)


def test_uniform_stays_inside_the_open_interval():
    p = np.asarray(rng.to_uniform(jnp.asarray(EDGE_WORDS)))
    assert p.min() > 0.0 and p.max() < 1.0


def test_normal_is_finite_for_every_edge_word():
    # with 24 bits, the word 0xFFFFFFFF mapped to p = 1.0 and erf_inv gave +inf (one draw in 2^24:
    # the non-finite PLEs of the 64-user GPU benchmark)
    z = np.asarray(rng.to_normal(jnp.asarray(EDGE_WORDS)))
    assert np.isfinite(z).all()
    assert z.max() > 5.0 and z.min() < -5.0  # the tails are still reached


def test_normal_and_index_moments():
    b = rng.bits(jax.random.PRNGKey(0), 1 << 20)
    z = np.asarray(rng.to_normal(b))
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01
    idx = np.asarray(rng.to_index(b, 7))
    assert idx.min() == 0 and idx.max() == 6
    assert np.abs(np.bincount(idx, minlength=7) / idx.size - 1 / 7).max() < 0.005
