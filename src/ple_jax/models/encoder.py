"""PLE encoder f: z = sigmoid(meanpool_t(Dense(mask(τ_full)))) ∈ [0, 1]^{d_e}.

The mask hides the segment's own timesteps (no leakage of what is being denoised) and padding;
the mean over the remaining timesteps removes time and handles any episode length. Dense is affine,
so pooling the features first and applying Dense once is the same function: `from_pooled` is the
fast path pretraining uses (data/episodes.segment_context), `__call__` the literal definition.

Calibration (our choice; the paper is silent): averaging over hundreds of steps shrinks the pooled
features towards a constant, so a freshly initialised Dense gives z ≈ 0.5 for every episode and the
model learns to ignore z. The encoder therefore standardises the pooled features with frozen,
data-derived `pool_mean` / `pool_scale` (set once by `calibrate_encoder` before pretraining, never
trained). Because Dense is affine this is a reparametrisation of the same function class
(W' = W / σ, b' = b − W μ / σ): it only changes the conditioning of the optimisation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import flax.linen as nn

from ple_jax.types import Array


def lift_features(x: Array, kind: str) -> Array:
    """Per-step features f pools: x [..., F] -> [..., F] ('linear', the paper) or [..., F + F(F+1)/2]
    ('quadratic': x and x_i·x_j for i ≤ j; ModelConfig.encoder_features)."""
    if kind == "linear":
        return x
    i, j = np.triu_indices(x.shape[-1])
    return jnp.concatenate([x, x[..., i] * x[..., j]], axis=-1)


class PLEEncoder(nn.Module):
    d_e: int
    features: int

    def setup(self):
        self.proj = nn.Dense(self.d_e)
        self.pool_mean = self.param("pool_mean", nn.initializers.zeros, (self.features,))
        self.pool_scale = self.param("pool_scale", nn.initializers.ones, (self.features,))

    def from_pooled(self, pooled_features: Array) -> Array:
        """pooled_features [B, F] = masked mean of τ_full features -> z [B, d_e]."""
        x = (pooled_features - jax.lax.stop_gradient(self.pool_mean)) / jax.lax.stop_gradient(self.pool_scale)
        return jax.nn.sigmoid(self.proj(x))

    def __call__(self, tau_full: Array, keep: Array) -> Array:
        """tau_full [B, L, F], keep [B, L] bool (real steps outside the segment) -> z [B, d_e]."""
        w = keep.astype(tau_full.dtype)[..., None]
        pooled = (tau_full * w).sum(axis=1) / jnp.maximum(w.sum(axis=1), 1.0)
        return self.from_pooled(pooled)


def calibrate_encoder(encoder_params: dict, episode_means: Array) -> dict:
    """Set pool_mean / pool_scale from per-episode mean features [E, F] (host-side, before training)."""
    mu = episode_means.mean(0)
    sd = jnp.maximum(episode_means.std(0), 1e-3)
    return {**encoder_params, "pool_mean": mu, "pool_scale": sd}
