"""1-D temporal U-Net of Diffuser / Decision Diffuser, in Flax linen.

x [B, H, D] -> ε̂ [B, H, D], conditioned on the diffusion step k [B] and a context c [B, d_e]
with a per-row flag use_context [B]; the null context ∅ is a zeroed context embedding (Decision
Diffuser's classifier-free dropout), so ε(∅) needs no separate network.

Blocks: Conv1d(k=5, im2col form: models/layers.py) → GroupNorm(8) → Mish; residual blocks add a Mish → Dense projection of the
[time ‖ context] embedding (ModelConfig.conditioning 'add', Diffuser's), or scale and shift by one ('film'); levels of 2
residual blocks; stride-2 conv down, transposed conv up.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import flax.linen as nn

from ple_jax.config import ModelConfig
from ple_jax.models.layers import Conv1d, ConvTranspose1d
from ple_jax.types import Array


def mish(x: Array) -> Array:
    return x * jnp.tanh(jax.nn.softplus(x))


def sinusoidal_embedding(k: Array, dim: int) -> Array:
    """k [B] -> [B, dim] sinusoidal position embedding (Diffuser's SinusoidalPosEmb)."""
    half = dim // 2
    freqs = jnp.exp(-math.log(10000.0) * jnp.arange(half) / (half - 1))
    ang = k.astype(jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(ang), jnp.cos(ang)], axis=-1)


class Conv1dBlock(nn.Module):
    features: int
    kernel_size: int
    groups: int

    @nn.compact
    def __call__(self, x: Array) -> Array:
        x = Conv1d(self.features, self.kernel_size)(x)
        x = nn.GroupNorm(num_groups=self.groups)(x)
        return mish(x)


class ResidualTemporalBlock(nn.Module):
    features: int
    kernel_size: int
    groups: int
    film: bool = False

    @nn.compact
    def __call__(self, x: Array, emb: Array) -> Array:
        """x [B, H, C], emb [B, E] -> [B, H, features]. The embedding shifts the first conv block's output
        (Diffuser), or with film=True scales and shifts it: h·(1 + γ) + β (FiLM)."""
        h = Conv1dBlock(self.features, self.kernel_size, self.groups)(x)
        if self.film:
            gamma, beta = jnp.split(nn.Dense(2 * self.features)(mish(emb))[:, None, :], 2, axis=-1)
            h = h * (1.0 + gamma) + beta
        else:
            h = h + nn.Dense(self.features)(mish(emb))[:, None, :]
        h = Conv1dBlock(self.features, self.kernel_size, self.groups)(h)
        res = x if x.shape[-1] == self.features else Conv1d(self.features, 1)(x)
        return h + res


class TemporalUnet(nn.Module):
    """ε_θ(x_k, k, c): x [B, H, D], k [B], context [B, d_e], use_context [B] -> [B, H, D]."""

    cfg: ModelConfig

    @nn.compact
    def __call__(self, x: Array, k: Array, context: Array, use_context: Array) -> Array:
        cfg = self.cfg
        dim = cfg.dim
        t = sinusoidal_embedding(k, dim)
        t = nn.Dense(dim * 4)(t)
        t = nn.Dense(dim)(mish(t))
        c = nn.Dense(dim)(context)
        c = nn.Dense(dim)(mish(c))
        c = c * use_context.astype(c.dtype)[:, None]
        emb = jnp.concatenate([t, c], axis=-1)

        block = lambda f: ResidualTemporalBlock(f, cfg.kernel_size, cfg.groups, cfg.conditioning == "film")
        widths = [dim * m for m in cfg.dim_mults]
        h, skips = x, []
        for i, w in enumerate(widths):  # down: 2 blocks, keep a skip, halve H (not at the last level)
            h = block(w)(h, emb)
            h = block(w)(h, emb)
            skips.append(h)
            if i < len(widths) - 1:
                h = Conv1d(w, 3, stride=2)(h)
        h = block(widths[-1])(h, emb)  # mid
        h = block(widths[-1])(h, emb)
        for i in reversed(range(len(widths) - 1)):  # up: as Diffuser, the finest skip is unused
            h = jnp.concatenate([h, skips.pop()], axis=-1)
            h = block(widths[i])(h, emb)
            h = block(widths[i])(h, emb)
            h = ConvTranspose1d(widths[i], 4)(h)
        h = Conv1dBlock(dim, cfg.kernel_size, cfg.groups)(h)
        return Conv1d(x.shape[-1], 1)(h)
