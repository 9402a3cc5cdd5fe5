"""CANDIDATE library changes (benchmarks only; src/ is untouched): drop-in replacements for
ple_jax.models.layers.Conv1d / ConvTranspose1d with the same parameters and module names, and a
context manager that swaps them into ple_jax.models.unet so whole-model benchmarks can compare.

  Conv1d (hybrid)      lax.conv_general_dilated when H >= k (XLA:CPU's fast path: ~2x faster than
                       im2col there, benchmarks/conv_cpu.py); the library's im2col einsum when H < k
                       (where XLA:CPU's conv is 25-40x slower)
  im2col_vjp           the library's im2col einsum with a hand-written backward (custom_vjp): ∂x is
                       the same im2col einsum on the cotangent with the flipped kernel
  toeplitz (H < k)     y = x · T with T the banded [H, H] Toeplitz expansion of w: H·H instead of H·k
                       taps and no pads or slices (used only where H < k)
  ConvTranspose1d      polyphase: the two output phases of the k = 4, stride-2 transposed conv are
                       2-tap convs of x, done as one einsum on [x_s, x_{s+1}] windows: no zero
                       insertion, half the multiply-adds of layers.ConvTranspose1d
"""

from __future__ import annotations

import contextlib

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import ple_jax.models.unet as unet_mod
from ple_jax.models import layers


def conv_same(x, w, stride: int = 1):
    """x [B, H, C], w [k, C, F] -> [B, ceil(H / stride), F], padding ((k-1)//2, k//2) as layers.Conv1d."""
    k = w.shape[0]
    return lax.conv_general_dilated(x, w, (stride,), [((k - 1) // 2, k // 2)], dimension_numbers=("NWC", "WIO", "NWC"))


def im2col_same(x, w, stride: int = 1):
    """The library's form: sliding windows [B, H, k, C] then one einsum."""
    k = w.shape[0]
    cols = layers._windows(x, k, (k - 1) // 2, k // 2)
    if stride > 1:
        cols = cols[:, ::stride]
    return jnp.einsum("bhkc,kcf->bhf", cols, w)


def toeplitz_same(x, w, stride: int = 1):
    """y[t] = Σ_s x[s] T[t, s] with T[t, s] = w[s − t + (k−1)//2] (0 outside the kernel): all dots,
    H_in/k times the multiply-adds of im2col (fewer when H < k), no pads or slices to differentiate."""
    k, h = w.shape[0], x.shape[1]
    n_out = -(-h // stride)
    tap = np.arange(h)[None, :] - stride * np.arange(n_out)[:, None] + (k - 1) // 2  # [H_out, H_in]
    shift = jnp.asarray((tap[..., None] == np.arange(k)).astype(np.float32), x.dtype)  # [H_out, H_in, k] one-hot
    t = jnp.einsum("tsi,icf->tscf", shift, w)
    return jnp.einsum("bsc,tscf->btf", x, t)


def _im2col_fwd_math(x, w, pl, pr):
    return jnp.einsum("bhkc,kcf->bhf", layers._windows(x, w.shape[0], pl, pr), w)


@jax.custom_vjp
def im2col_vjp_same(x, w):
    """im2col einsum (stride 1) whose backward is written out instead of autodiffed: ∂x is the same
    im2col einsum on the cotangent with the flipped, transposed kernel (one window stack and one dot,
    instead of k pads and adds), ∂w one dot of the windows with the cotangent."""
    k = w.shape[0]
    return _im2col_fwd_math(x, w, (k - 1) // 2, k // 2)


def _vjp_fwd(x, w):
    return im2col_vjp_same(x, w), (x, w)


def _vjp_bwd(res, g):
    x, w = res
    k = w.shape[0]
    pl, pr = (k - 1) // 2, k // 2
    dx = _im2col_fwd_math(g, jnp.swapaxes(w[::-1], 1, 2), pr, pl)
    dw = jnp.einsum("bhkc,bhf->kcf", layers._windows(x, k, pl, pr), g)
    return dx, dw


im2col_vjp_same.defvjp(_vjp_fwd, _vjp_bwd)


def im2col_vjp_or_autodiff(x, w, stride: int = 1):
    return im2col_vjp_same(x, w) if stride == 1 else im2col_same(x, w, stride)


FORMS = {"lax": conv_same, "im2col": im2col_same, "toeplitz": toeplitz_same, "im2col_vjp": im2col_vjp_or_autodiff}


def make_conv1d(small: str, large: str = "lax"):
    """A Conv1d class (same name, params and padding as layers.Conv1d): `large` when H >= k, `small` else."""
    small_fn, large_fn = FORMS[small], FORMS[large]

    class Conv1d(nn.Module):
        features: int
        kernel_size: int
        stride: int = 1

        @nn.compact
        def __call__(self, x):
            k = self.kernel_size
            w = self.param("kernel", nn.initializers.lecun_normal(), (k, x.shape[-1], self.features))
            b = self.param("bias", nn.initializers.zeros, (self.features,))
            fn = large_fn if x.shape[1] >= k else small_fn
            return fn(x, w, self.stride) + b

    Conv1d.__doc__ = f"Hybrid 'SAME' conv: {large} when H >= kernel_size, {small} otherwise."
    return Conv1d


class ConvTranspose1d(nn.Module):
    """Polyphase stride-2 transposed conv (k = 4 only): [B, H, C] -> [B, 2H, features]."""

    features: int
    kernel_size: int = 4

    @nn.compact
    def __call__(self, x):
        assert self.kernel_size == 4, "polyphase form written for k = 4"
        b_, h, c = x.shape
        f = self.features
        w = self.param("kernel", nn.initializers.lecun_normal(), (4, c, f))
        b = self.param("bias", nn.initializers.zeros, (f,))
        xn = jnp.pad(x, ((0, 0), (0, 1), (0, 0)))[:, 1:]
        cols = jnp.stack([x, xn], axis=2)  # [B, H, 2, C]
        w2 = jnp.concatenate([w[jnp.array([1, 3])], w[jnp.array([0, 2])]], axis=-1)  # [2, C, 2F]: even ‖ odd phase
        return (jnp.einsum("bhkc,kcf->bhf", cols, w2).reshape(b_, h, 2, f) + b).reshape(b_, 2 * h, f)


class LaxConvTranspose1d(nn.Module):
    """XLA's transposed conv (input dilation 2, pads (1, 3)) = layers.ConvTranspose1d = nn.ConvTranspose."""

    features: int
    kernel_size: int = 4

    @nn.compact
    def __call__(self, x):
        k = self.kernel_size
        w = self.param("kernel", nn.initializers.lecun_normal(), (k, x.shape[-1], self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        y = lax.conv_general_dilated(x, w, (1,), [(k // 2 - 1, k // 2 + 1)], lhs_dilation=(2,), dimension_numbers=("NWC", "WIO", "NWC"))
        return y + b


LaxConvTranspose1d.__name__ = "ConvTranspose1d"  # flax names submodules by class name: keep the library's
LaxConvTranspose1d.__qualname__ = "ConvTranspose1d"

LAYER_SETS = {  # name -> (Conv1d class, ConvTranspose1d class)
    "library": (layers.Conv1d, layers.ConvTranspose1d),
    "hybrid_conv": (make_conv1d("im2col"), layers.ConvTranspose1d),
    "polyphase_up": (layers.Conv1d, ConvTranspose1d),
    "lax_up": (layers.Conv1d, LaxConvTranspose1d),
    "hybrid_conv+polyphase_up": (make_conv1d("im2col"), ConvTranspose1d),
    "hybrid_conv+lax_up": (make_conv1d("im2col"), LaxConvTranspose1d),
    "hybrid_toeplitz+lax_up": (make_conv1d("toeplitz"), LaxConvTranspose1d),
    "hybrid_toeplitz+polyphase_up": (make_conv1d("toeplitz"), ConvTranspose1d),
    "toeplitz_small": (make_conv1d("toeplitz", "im2col"), layers.ConvTranspose1d),
    "im2col_vjp": (make_conv1d("im2col_vjp", "im2col_vjp"), layers.ConvTranspose1d),
    "im2col_vjp+toeplitz_small+polyphase_up": (make_conv1d("toeplitz", "im2col_vjp"), ConvTranspose1d),
    "toeplitz_small+polyphase_up": (make_conv1d("toeplitz", "im2col"), ConvTranspose1d),
}


@contextlib.contextmanager
def unet_layers(name: str):
    """Trace ple_jax's TemporalUnet with the layer set `name` (module globals swapped, then restored).

    Flax modules are traced when jit lowers, so lower inside this context."""
    conv, up = LAYER_SETS[name]
    saved = unet_mod.Conv1d, unet_mod.ConvTranspose1d
    unet_mod.Conv1d, unet_mod.ConvTranspose1d = conv, up
    try:
        yield
    finally:
        unet_mod.Conv1d, unet_mod.ConvTranspose1d = saved
