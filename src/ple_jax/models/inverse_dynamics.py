"""Inverse dynamics a_t = g(s_t, s_{t+1}) of Decision Diffuser: MLP 2S → 256 → 256 → A, ReLU."""

from __future__ import annotations

import jax.numpy as jnp
import flax.linen as nn

from ple_jax.types import Array


class InverseDynamics(nn.Module):
    act_dim: int
    hidden: int = 256

    @nn.compact
    def __call__(self, s: Array, s_next: Array) -> Array:
        """s, s_next [..., S] (normalised) -> a [..., A] (normalised)."""
        h = jnp.concatenate([s, s_next], axis=-1)
        h = nn.relu(nn.Dense(self.hidden)(h))
        h = nn.relu(nn.Dense(self.hidden)(h))
        return nn.Dense(self.act_dim)(h)
