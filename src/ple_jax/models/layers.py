"""1-D convolutions with two lowerings of the same function: im2col + one einsum, or XLA's convolution.

'einsum' (the CPU default, and the GPU default for small batches): on XLA's CPU backend a k=5 'SAME'
convolution over a sequence shorter than its kernel (the U-Net's coarsest level, H/4 = 4 at H = 16)
falls off the fast path: measured here 10.4 ms vs 0.7 ms for this einsum form at [64, 4, 128]
(benchmarks/conv_cpu.py). The einsum is a plain matmul on every backend, vmaps over users without
becoming a grouped convolution, and compiles faster.
'xla': `lax.conv_general_dilated`, which XLA:GPU hands to cuDNN. It wins on the GPU only at large batch.
Measured side by side (same call, one H200, benchmarks/results/h200-s7/; bf16 Diffuser-size U-Net unless
said): inversion for one user (128 rows) einsum 1.96x xla; pretraining the compare cell's U-Net at batch 32
einsum 1.70x, at batch 256 level (xla 0.98x); inversion at 64 and 1024 users folded (8192 and 131072 rows)
xla 1.7x einsum (one H100, benchmarks/results/adapt_gpu_cudnn.json; docs/PERFORMANCE.md).
'auto' (default) picks at trace time: 'xla' on a GPU backend when the conv's batch has at least
AUTO_XLA_MIN_ROWS rows, otherwise 'einsum' (rows between 256 and 8192 are not measured; the threshold sits just
above 256, where the two were level). The environment variable PLE_JAX_CONV (einsum | xla) overrides it. Both give
the same numbers to float rounding (tests/test_models.py) and share one parameter layout (Flax's: kernel
[k, C_in, C_out], bias [C_out]), so a checkpoint runs under either.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
from jax import lax
import flax.linen as nn

from ple_jax.errors import require
from ple_jax.types import Array

CONV_IMPLS = ("auto", "einsum", "xla")
_DIMS = ("NWC", "WIO", "NWC")
AUTO_XLA_MIN_ROWS = 512  # 'auto' on a GPU: batches of at least this many rows use XLA's (cuDNN) convolution


def conv_impl(impl: str = "auto", rows: int | None = None) -> str:
    """The lowering a Conv1d with `impl` uses now for a batch of `rows` sequences: 'einsum' or 'xla' (see the
    module docstring; rows None means a large batch)."""
    if impl == "auto":
        impl = os.environ.get("PLE_JAX_CONV", "auto")
    require(impl in CONV_IMPLS, f"conv implementation must be one of {CONV_IMPLS} (PLE_JAX_CONV), got {impl!r}")
    if impl == "auto":
        large = rows is None or rows >= AUTO_XLA_MIN_ROWS
        impl = "xla" if jax.default_backend() in ("gpu", "cuda", "rocm") and large else "einsum"
    return impl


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
    impl: str = "auto"

    @nn.compact
    def __call__(self, x: Array) -> Array:
        k = self.kernel_size
        w = self.param("kernel", nn.initializers.lecun_normal(), (k, x.shape[-1], self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        if conv_impl(self.impl, x.shape[0]) == "xla":
            dt = jnp.result_type(x, w)  # the einsum's promotion
            return lax.conv_general_dilated(x.astype(dt), w.astype(dt), (self.stride,), [((k - 1) // 2, k // 2)], dimension_numbers=_DIMS) + b
        cols = _windows(x, k, (k - 1) // 2, k // 2)
        if self.stride > 1:
            cols = cols[:, :: self.stride]
        return jnp.einsum("bhkc,kcf->bhf", cols, w) + b


class ConvTranspose1d(nn.Module):
    """Stride-2 transposed convolution (zero insertion, then a k-tap conv): [B, H, C] -> [B, 2H, features]."""

    features: int
    kernel_size: int = 4
    impl: str = "auto"

    @nn.compact
    def __call__(self, x: Array) -> Array:
        b_, h, c = x.shape
        k = self.kernel_size
        w = self.param("kernel", nn.initializers.lecun_normal(), (k, c, self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        if conv_impl(self.impl, b_) == "xla":  # zero insertion as lhs dilation: 2H − 1 samples, one more zero padded right
            dt = jnp.result_type(x, w)
            return lax.conv_general_dilated(x.astype(dt), w.astype(dt), (1,), [(k // 2 - 1, k // 2 + 1)], lhs_dilation=(2,), dimension_numbers=_DIMS) + b
        up = jnp.zeros((b_, 2 * h, c), x.dtype).at[:, ::2].set(x)
        cols = _windows(up, k, k // 2 - 1, k // 2)  # output length 2H
        return jnp.einsum("bhkc,kcf->bhf", cols, w) + b
