"""Padded episodes and the segment sampler used by pretraining.

An `Episodes` holds E episodes padded to a common length L with a validity mask, so every
operation (sampling, context pooling, feature extraction) is a fixed-shape array program, with
no Python loop over episodes.

The PLE encoder f (models/encoder.py) mean-pools a Dense map of τ_full over the timesteps outside
the segment. Dense is affine, so mean_t(W x_t + b) = W mean_t(x_t) + b: pooling the *features*
first is exact. `segment_context` does that pooling in O(1) per segment from per-episode prefix
sums, which is what makes pretraining on 1000-step episodes cheap.
"""

from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp
from flax import struct

from ple_jax.errors import PleInputError, require
from ple_jax.types import Array, PRNGKey


@struct.dataclass
class Episodes:
    """E padded episodes.

    observations [E, L, S] · actions [E, L, A] · rewards [E, L] · mask [E, L] (True on real steps;
    real steps are a prefix of each row).
    """

    observations: Array
    actions: Array
    rewards: Array
    mask: Array

    @property
    def lengths(self) -> Array:
        """[E] number of real steps per episode."""
        return self.mask.sum(axis=-1).astype(jnp.int32)

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[-1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[-1])

    @property
    def num_episodes(self) -> int:
        return int(self.observations.shape[0])

    @property
    def max_length(self) -> int:
        return int(self.observations.shape[1])

    def features(self) -> Array:
        """τ_full features [E, L, S + A]: observations then actions (padding zeroed)."""
        x = jnp.concatenate([self.observations, self.actions], axis=-1)
        return x * self.mask[..., None]


def fingerprint(obs, act, lengths) -> str:
    """SHA-256 of a dataset's content: observations [E, L, S] and actions [E, L, A] as float32, lengths [E]
    as int64, each with its shape. Label pairs index the episodes of one dataset: the labelling app binds its
    database to this, label and PLE files record it (`dataset_identity`)."""
    import hashlib

    h = hashlib.sha256()
    for a in (np.ascontiguousarray(obs, np.float32), np.ascontiguousarray(act, np.float32), np.ascontiguousarray(lengths, np.int64)):
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def dataset_identity(ep: Episodes) -> dict:
    """{"episodes": E, "fingerprint": sha256 of the content}: what label and PLE files record of their dataset."""
    return {"episodes": int(ep.num_episodes), "fingerprint": fingerprint(np.asarray(ep.observations), np.asarray(ep.actions), np.asarray(ep.lengths))}


def validate_episodes(ep: Episodes, horizon: int, source: str = "dataset") -> np.ndarray:
    """Check shapes and values on the host; return the [E] bool array of episodes usable at `horizon`.

    Raises PleInputError naming `source` and the field for wrong ranks or sizes, NaN/inf, a mask that
    is not a prefix, or no episode at least `horizon` long. Shorter episodes are not an error: they
    are skipped by the sampler and counted by the caller.
    """
    obs, act, rew, mask = (np.asarray(a) for a in (ep.observations, ep.actions, ep.rewards, ep.mask))
    require(obs.ndim == 3, f"{source}: observations must be [E, L, S], got shape {obs.shape}")
    require(act.ndim == 3, f"{source}: actions must be [E, L, A], got shape {act.shape}")
    require(rew.shape == obs.shape[:2], f"{source}: rewards must be [E, L]={obs.shape[:2]}, got {rew.shape}")
    require(mask.shape == obs.shape[:2], f"{source}: mask must be [E, L]={obs.shape[:2]}, got {mask.shape}")
    require(act.shape[:2] == obs.shape[:2], f"{source}: actions {act.shape[:2]} and observations {obs.shape[:2]} disagree on [E, L]")
    for name, arr in (("observations", obs), ("actions", act), ("rewards", rew)):
        bad = ~np.isfinite(arr) & (mask if arr.ndim == 2 else mask[..., None])
        if bad.any():
            e, t = np.argwhere(bad)[0][:2]
            raise PleInputError(f"{source}: {name} has {int(bad.sum())} NaN/inf values (first at episode {e}, step {t})")
    m = mask.astype(bool)
    lengths = m.sum(-1)
    prefix = np.arange(m.shape[1])[None, :] < lengths[:, None]
    require(bool((prefix == m).all()), f"{source}: mask must mark a prefix of each episode as real steps")
    usable = lengths >= horizon
    require(bool(usable.any()), f"{source}: no episode is at least horizon={horizon} steps long (longest {lengths.max(initial=0)})")
    return usable


def from_arrays(observations, actions, rewards=None, lengths=None) -> Episodes:
    """Build Episodes from padded numpy arrays [E, L, ·] and optional [E] lengths (default: all L)."""
    observations = np.asarray(observations, np.float32)
    actions = np.asarray(actions, np.float32)
    e, l = observations.shape[:2]
    if rewards is None:
        rewards = np.zeros((e, l), np.float32)
    if lengths is None:
        lengths = np.full((e,), l)
    mask = np.arange(l)[None, :] < np.asarray(lengths)[:, None]
    return Episodes(
        observations=jnp.asarray(observations),
        actions=jnp.asarray(actions),
        rewards=jnp.asarray(rewards, jnp.float32),
        mask=jnp.asarray(mask),
    )


@struct.dataclass
class SegmentIndex:
    """Uniform sampler over all valid (episode, start) pairs of a horizon.

    cumulative [E] int: running count of valid starts; an episode of length n has max(n - H + 1, 0).
    """

    cumulative: Array
    horizon: int = struct.field(pytree_node=False)

    @property
    def total(self) -> Array:
        return self.cumulative[-1]


def make_segment_index(ep: Episodes, horizon: int) -> SegmentIndex:
    counts = jnp.maximum(ep.lengths - horizon + 1, 0)
    return SegmentIndex(cumulative=jnp.cumsum(counts), horizon=horizon)


def sample_segments(key: PRNGKey, index: SegmentIndex, batch_size: int) -> tuple[Array, Array]:
    """Draw [B] (episode, start) uniformly over all valid segments; jittable."""
    flat = jax.random.randint(key, (batch_size,), 0, index.total)
    episode = jnp.searchsorted(index.cumulative, flat, side="right")
    before = jnp.where(episode > 0, index.cumulative[jnp.maximum(episode - 1, 0)], 0)
    return episode.astype(jnp.int32), (flat - before).astype(jnp.int32)


def gather_segments(x: Array, episode: Array, start: Array, horizon: int) -> Array:
    """x [E, L, F], episode/start [...] -> segments [..., H, F]."""
    t = start[..., None] + jnp.arange(horizon)
    return x[episode[..., None], t]


@struct.dataclass
class ContextTable:
    """Prefix sums of τ_full features for O(1) masked mean pooling.

    prefix [E, L + 1, F] with prefix[e, t] = Σ_{t' < t} x[e, t']; lengths [E].
    """

    prefix: Array
    lengths: Array


def make_context_table(features: Array, mask: Array) -> ContextTable:
    """features [E, L, F] (normalised τ_full), mask [E, L] -> ContextTable."""
    x = features * mask[..., None]
    zeros = jnp.zeros_like(x[:, :1])
    prefix = jnp.concatenate([zeros, jnp.cumsum(x, axis=1)], axis=1)
    return ContextTable(prefix=prefix, lengths=mask.sum(-1).astype(jnp.int32))


def segment_context(table: ContextTable, episode: Array, start: Array, horizon: int) -> tuple[Array, Array]:
    """Mean of τ_full features outside [start, start + H) of each episode.

    Returns pooled [B, F] and has_context [B] bool (False where the segment covers the whole
    episode: nothing is left to pool, and the caller uses the null context).
    """
    p = table.prefix[episode]  # [B, L+1, F]
    n = table.lengths[episode]
    take = lambda t: jnp.take_along_axis(p, t[:, None, None], axis=1)[:, 0]
    total = take(n)
    inside = take(start + horizon) - take(start)
    count = (n - horizon).astype(jnp.float32)
    has = count > 0
    pooled = (total - inside) / jnp.maximum(count, 1.0)[:, None]
    return pooled, has


def episode_means(table: ContextTable) -> Array:
    """Mean of τ_full features over each whole episode -> [E, F] (what f pools for the full trajectory)."""
    n = table.lengths
    total = table.prefix[jnp.arange(n.shape[0]), n]
    return total / jnp.maximum(n, 1)[:, None].astype(total.dtype)


def outside_segment_mask(mask: Array, start: Array, horizon: int) -> Array:
    """mask [B, L] of τ_full real steps, start [B] -> [B, L] real steps outside the segment."""
    t = jnp.arange(mask.shape[-1])[None, :]
    inside = (t >= start[:, None]) & (t < start[:, None] + horizon)
    return mask & ~inside


__all__ = [
    "Episodes",
    "validate_episodes",
    "from_arrays",
    "SegmentIndex",
    "make_segment_index",
    "sample_segments",
    "gather_segments",
    "ContextTable",
    "make_context_table",
    "segment_context",
    "episode_means",
    "outside_segment_mask",
    "PleInputError",
]
