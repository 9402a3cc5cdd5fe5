"""NAIVE REFERENCE ONLY (benchmarks, not library code): the temporal U-Net of
ple_jax.models.unet written with the standard `flax.linen.Conv` / `flax.linen.ConvTranspose`
instead of the library's im2col-einsum convs (ple_jax.models.layers).

It is the same function with the same parameter tree (module names mirror the library's, so one
params pytree drives both; `check_same_function` asserts it), so any speed difference is the conv
lowering alone. `NaivePlanner` swaps it into ple_jax's Planner, so `make_adapt(..., NaivePlanner(cfg),
...)` with batching='vmap' is the issue's "naive vmap of a Diffuser-size U-Net".
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.config import ModelConfig
from ple_jax.models.planner import Planner
from ple_jax.models.unet import mish, sinusoidal_embedding


def conv(features: int, k: int, name: str, stride: int = 1) -> nn.Conv:
    """nn.Conv with the padding of layers.Conv1d ((k-1)//2 left, k//2 right; PyTorch's for stride 2)."""
    return nn.Conv(features, (k,), strides=(stride,), padding=(((k - 1) // 2, k // 2),), name=name)


def conv_transpose(features: int, name: str) -> nn.ConvTranspose:
    """nn.ConvTranspose k=4 stride 2 equal to layers.ConvTranspose1d (PyTorch ConvTranspose1d(4, 2, 1))."""
    return nn.ConvTranspose(features, (4,), strides=(2,), padding=((1, 3),), name=name)


class Conv1dBlock(nn.Module):
    features: int
    kernel_size: int
    groups: int

    @nn.compact
    def __call__(self, x):
        x = conv(self.features, self.kernel_size, "Conv1d_0")(x)
        x = nn.GroupNorm(num_groups=self.groups)(x)
        return mish(x)


class ResidualTemporalBlock(nn.Module):
    features: int
    kernel_size: int
    groups: int

    @nn.compact
    def __call__(self, x, emb):
        h = Conv1dBlock(self.features, self.kernel_size, self.groups)(x)
        h = h + nn.Dense(self.features)(mish(emb))[:, None, :]
        h = Conv1dBlock(self.features, self.kernel_size, self.groups)(h)
        res = x if x.shape[-1] == self.features else conv(self.features, 1, "Conv1d_0")(x)
        return h + res


class NaiveTemporalUnet(nn.Module):
    """ε_θ(x_k, k, c) as ple_jax.models.unet.TemporalUnet, convs by flax.linen.Conv/ConvTranspose."""

    cfg: ModelConfig

    @nn.compact
    def __call__(self, x, k, context, use_context):
        cfg = self.cfg
        dim = cfg.dim
        t = sinusoidal_embedding(k, dim)
        t = nn.Dense(dim * 4)(t)
        t = nn.Dense(dim)(mish(t))
        c = nn.Dense(dim)(context)
        c = nn.Dense(dim)(mish(c))
        c = c * use_context.astype(c.dtype)[:, None]
        emb = jnp.concatenate([t, c], axis=-1)

        block = lambda f: ResidualTemporalBlock(f, cfg.kernel_size, cfg.groups)
        widths = [dim * m for m in cfg.dim_mults]
        n_conv, n_up = 0, 0
        h, skips = x, []
        for i, w in enumerate(widths):
            h = block(w)(h, emb)
            h = block(w)(h, emb)
            skips.append(h)
            if i < len(widths) - 1:
                h = conv(w, 3, f"Conv1d_{n_conv}", stride=2)(h)
                n_conv += 1
        h = block(widths[-1])(h, emb)
        h = block(widths[-1])(h, emb)
        for i in reversed(range(len(widths) - 1)):
            h = jnp.concatenate([h, skips.pop()], axis=-1)
            h = block(widths[i])(h, emb)
            h = block(widths[i])(h, emb)
            h = conv_transpose(widths[i], f"ConvTranspose1d_{n_up}")(h)
            n_up += 1
        h = Conv1dBlock(dim, cfg.kernel_size, cfg.groups)(h)
        return conv(x.shape[-1], 1, f"Conv1d_{n_conv}")(h)


@dataclasses.dataclass(frozen=True)
class NaivePlanner(Planner):
    """ple_jax's Planner with the naive nn.Conv U-Net; same params pytree."""

    @property
    def unet(self) -> NaiveTemporalUnet:
        return NaiveTemporalUnet(self.cfg)


def check_same_function(cfg: ModelConfig, batch: int = 4, seed: int = 0) -> float:
    """Assert the naive and library U-Nets agree on one params pytree; returns max |Δε̂|."""
    ours, naive = Planner(cfg), NaivePlanner(cfg)
    params = ours.init(jax.random.PRNGKey(seed))
    shapes = lambda p: jax.tree_util.tree_map(jnp.shape, p)
    naive_params = naive.init(jax.random.PRNGKey(seed))
    assert shapes(params) == shapes(naive_params), "naive U-Net's params pytree differs from the library's"
    kx, kc = jax.random.split(jax.random.PRNGKey(seed + 1))
    x = jax.random.normal(kx, (batch, cfg.horizon, cfg.transition_dim))
    k = jnp.arange(batch, dtype=jnp.int32)
    ctx = jax.random.uniform(kc, (batch, cfg.d_e))
    use = jnp.ones((batch,), bool)
    a = np.asarray(jax.jit(ours.eps)(params, x, k, ctx, use))  # jitted: eager Flax compiles op by op
    b = np.asarray(jax.jit(naive.eps)(params, x, k, ctx, use))
    err = float(np.abs(a - b).max())
    assert err < 1e-3 * max(1.0, float(np.abs(a).max())), f"naive U-Net differs from the library's: max |Δ| = {err}"
    return err
