"""Random draws from ONE `jax.random.bits` call per row and step (preference inversion, the baselines' trainers,
the row keys of adaptation and sampling sweeps: `seed_key`).

Why not jax.random.normal / randint / categorical directly: each of them is its own threefry
instance, and XLA:CPU compiles a threefry instance slowly (measured on the project's 2-core CPU:
3.5 s for one `jax.random.normal`, 2.7 s for `categorical`; the old adapt step made eight such draws,
about 26 s of its ~65 s compile). Here every draw of a row's step is a slice of one bits vector,
turned into numbers by cheap elementwise maps:
  uniform  p = (m + 0.5) / 2^23 with m the top 23 bits, in (0, 1) open: m + 0.5 < 2^23 is exact in
           float32 (24 significant bits), so p ≤ 1 − 2^-24 < 1. With 24 bits, m = 2^24 − 1 rounded
           to p = 1.0 and the normal map gave +inf once every 2^24 draws: one noise element in
           ~17 M, i.e. every few Adam steps at 64 users × 64 pairs (the non-finite z of the H100
           benchmark at U ≥ 64).
  normal   √2 · erfinv(2p − 1)          (the inverse-CDF map jax.random.normal also uses)
  index    ⌊p · n⌋ ∈ {0 … n−1}          (bias ≤ n / 2^23, far below Monte-Carlo noise)
"""

from __future__ import annotations

import math
from typing import Any, Callable

import jax
import jax.numpy as jnp

from ple_jax.types import Array, PRNGKey


def seed_key(key: PRNGKey, seed: Array) -> PRNGKey:
    """key for seed 0, fold_in(key, seed) otherwise (seed traced): a row of seed s draws what a run
    with key fold_in(key, s) draws, and seed 0 what a run with `key` draws."""
    return jnp.where(seed == 0, key, jax.random.fold_in(key, seed))


def bits(key: PRNGKey, n: int) -> Array:
    """[n] uint32 random words."""
    return jax.random.bits(key, (n,), jnp.uint32)


def to_uniform(b: Array) -> Array:
    """uint32 words -> float32 in the open interval (0, 1)."""
    return ((b >> 9).astype(jnp.float32) + 0.5) * (1.0 / (1 << 23))


def to_normal(b: Array) -> Array:
    """uint32 words -> standard normal float32."""
    return jnp.sqrt(2.0).astype(jnp.float32) * jax.lax.erf_inv(2.0 * to_uniform(b) - 1.0)


def to_index(b: Array, n) -> Array:
    """uint32 words -> int32 uniform on {0 … n−1} (n may be traced)."""
    return jnp.minimum(jnp.floor(to_uniform(b) * n).astype(jnp.int32), jnp.asarray(n, jnp.int32) - 1)


def pick_valid(b: Array, valid: Array) -> Array:
    """uint32 words [B], valid [N] bool (≥ 1 True) -> [B] indices drawn uniformly among the valid ones."""
    cum = jnp.cumsum(valid.astype(jnp.int32))
    r = to_index(b, cum[-1])
    return jnp.searchsorted(cum, r + 1, side="left").astype(jnp.int32)


def uniform(key: PRNGKey, shape: tuple[int, ...]) -> Array:
    return to_uniform(bits(key, math.prod(shape))).reshape(shape)


def normal(key: PRNGKey, shape: tuple[int, ...]) -> Array:
    return to_normal(bits(key, math.prod(shape))).reshape(shape)


def init_kernels(key: PRNGKey, shapes: Any, kernel: Callable[[Array, tuple[int, ...]], Array]) -> Any:
    """A params tree shaped like `shapes` (e.g. from jax.eval_shape of a Flax init) from ONE bits call:
    every leaf named 'kernel' is kernel(standard normals [prod(shape)], shape), in tree order; every
    other leaf is zero. Flax's initialisers are one threefry instance per kernel, slow to compile on CPU."""
    flat, tree = jax.tree_util.tree_flatten_with_path(shapes)
    is_kernel = [str(getattr(p[-1], "key", p[-1])) == "kernel" for p, _ in flat]
    z = normal(key, (max(sum(math.prod(l.shape) for (_, l), k in zip(flat, is_kernel) if k), 1),))
    leaves, off = [], 0
    for (_, leaf), k in zip(flat, is_kernel):
        n = math.prod(leaf.shape)
        if k:
            leaves.append(kernel(z[off : off + n], leaf.shape).astype(leaf.dtype))
            off += n
        else:
            leaves.append(jnp.zeros(leaf.shape, leaf.dtype))
    return jax.tree_util.tree_unflatten(tree, leaves)
