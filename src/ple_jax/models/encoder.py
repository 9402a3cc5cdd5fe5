"""PLE encoder f: z = sigmoid(meanpool_t(Dense(mask(τ_full)))) ∈ [0, 1]^{d_e}.

The mask hides the segment's own timesteps (no leakage of what is being denoised) and padding;
the mean over the remaining timesteps removes time and handles any episode length. Dense is affine,
so pooling the features first and applying Dense once is the same function: `from_pooled` is the
fast path pretraining uses (data/episodes.segment_context), `__call__` the literal definition.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import flax.linen as nn

from ple_jax.types import Array


class PLEEncoder(nn.Module):
    d_e: int

    def setup(self):
        self.proj = nn.Dense(self.d_e)

    def __call__(self, tau_full: Array, keep: Array) -> Array:
        """tau_full [B, L, F], keep [B, L] bool (real steps outside the segment) -> z [B, d_e]."""
        h = self.proj(tau_full)
        w = keep.astype(h.dtype)[..., None]
        pooled = (h * w).sum(axis=1) / jnp.maximum(w.sum(axis=1), 1.0)
        return jax.nn.sigmoid(pooled)

    def from_pooled(self, pooled_features: Array) -> Array:
        """pooled_features [B, F] = masked mean of τ_full features -> z [B, d_e]."""
        return jax.nn.sigmoid(self.proj(pooled_features))
