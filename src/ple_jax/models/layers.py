"""1-D convolutions written as im2col + one einsum.

Why not `flax.linen.Conv`: on XLA's CPU backend a k=5 'SAME' convolution over a sequence shorter than
its kernel (the U-Net's coarsest level, H/4 = 4 at H = 16) falls off the fast path: measured here
10.4 ms vs 0.7 ms for this einsum form at [64, 4, 128] (benchmarks/conv_cpu.py). The einsum is a
plain matmul on every backend, vmaps over users without becoming a grouped convolution, and
compiles faster. Parameters keep Flax's layout: kernel [k, C_in, C_out], bias [C_out].
"""

from __future__ import annotations

import jax.numpy as jnp
import flax.linen as nn

from ple_jax.types import Array


def _windows(x: Array, k: int, pad_left: int, pad_right: int) -> Array:
    """x [B, H, C] -> sliding windows [B, H + pads − k + 1, k, C]."""
    xp = jnp.pad(x, ((0, 0), (pad_left, pad_right), (0, 0)))
    n = xp.shape[1] - k + 1
    return jnp.stack([xp[:, i : i + n] for i in range(k)], axis=2)


class Conv1d(nn.Module):
    """'SAME' convolution over H with optional stride: [B, H, C] -> [B, ceil(H / stride), features]."""

    features: int
    kernel_size: int
    stride: int = 1

    @nn.compact
    def __call__(self, x: Array) -> Array:
        k = self.kernel_size
        w = self.param("kernel", nn.initializers.lecun_normal(), (k, x.shape[-1], self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        cols = _windows(x, k, (k - 1) // 2, k // 2)
        if self.stride > 1:
            cols = cols[:, :: self.stride]
        return jnp.einsum("bhkc,kcf->bhf", cols, w) + b


class ConvTranspose1d(nn.Module):
    """Stride-2 transposed convolution (zero insertion, then a k-tap conv): [B, H, C] -> [B, 2H, features]."""

    features: int
    kernel_size: int = 4

    @nn.compact
    def __call__(self, x: Array) -> Array:
        b_, h, c = x.shape
        up = jnp.zeros((b_, 2 * h, c), x.dtype).at[:, ::2].set(x)
        k = self.kernel_size
        w = self.param("kernel", nn.initializers.lecun_normal(), (k, c, self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        cols = _windows(up, k, k // 2 - 1, k // 2)  # output length 2H
        return jnp.einsum("bhkc,kcf->bhf", cols, w) + b
