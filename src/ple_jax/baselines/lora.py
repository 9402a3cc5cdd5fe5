"""LoRA (Hu et al. 2021) as a parameter transform of the U-Net, not a copy of the model.

Every U-Net `kernel` (Dense [C_in, C_out]; Conv1d / ConvTranspose1d [k, C_in, C_out]) gets a rank-r pair
A [k·C_in, r], B [r, C_out]; the effective kernel is

    W' = W + (α / r) · (A @ B).reshape(W.shape)

(a conv kernel is the matrix [k·C_in, C_out] of its im2col form, models/layers.py). Biases and GroupNorm
scales are not adapted; neither are the PLE encoder nor inverse dynamics. B starts at zero, so at init
W' = W exactly and the adapted model's output equals the base model's bit for bit. A is Gaussian with
std 1/sqrt(k·C_in). α defaults to r (scale 1, PEFT's default for r = 8).

Adapters are a flat dict {"Conv1d_0/kernel": {"a": ..., "b": ...}, ...} keyed by the kernel's path, so
they stack over users ([U, ...]) and vmap like any pytree; the base params are shared and never trained.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from flax import traverse_util

from ple_jax import rng

from ple_jax.types import Array, Params, PRNGKey


def lora_targets(unet: Params) -> dict[str, tuple[int, ...]]:
    """{path: kernel shape} of every kernel of a U-Net params tree, in a fixed order."""
    flat = traverse_util.flatten_dict(unet, sep="/")
    return {p: tuple(v.shape) for p, v in sorted(flat.items()) if p.endswith("kernel")}


def _as_matrix(shape: tuple[int, ...]) -> tuple[int, int]:
    return math.prod(shape[:-1]), shape[-1]


def init_lora(key: PRNGKey, unet: Params, rank: int = 8) -> Params:
    """Adapters for every kernel: a [fan_in, r] ~ N(0, 1/fan_in), b [r, C_out] = 0. All a's come from
    ONE random-bits call (ple_jax.rng; one threefry instance per kernel compiles slowly on CPU)."""
    targets = lora_targets(unet)
    sizes = [_as_matrix(s) for s in targets.values()]
    z = rng.to_normal(rng.bits(key, sum(f * rank for f, _ in sizes)))
    out, off = {}, 0
    for path, (fan_in, fan_out) in zip(targets, sizes):
        a = z[off : off + fan_in * rank].reshape(fan_in, rank) / math.sqrt(fan_in)
        off += fan_in * rank
        out[path] = {"a": a, "b": jnp.zeros((rank, fan_out))}
    return out


def apply_lora(unet: Params, adapters: Params, scale: float | Array = 1.0) -> Params:
    """W' = W + scale · (A @ B).reshape(W.shape) on the adapted kernels; every other leaf unchanged."""
    flat = traverse_util.flatten_dict(unet, sep="/")
    for path, ab in adapters.items():
        w = flat[path]
        flat[path] = w + scale * (ab["a"] @ ab["b"]).reshape(w.shape).astype(w.dtype)
    return traverse_util.unflatten_dict(flat, sep="/")


def lora_param_count(unet: Params, rank: int) -> int:
    """Σ_kernels r · (fan_in + C_out): the trainable parameters per user."""
    return sum(rank * sum(_as_matrix(s)) for s in lora_targets(unet).values())


def lora_transform(alpha: float, rank: int):
    """The DPO `transform(trainable, base_unet)` of LoRA with scale α / r."""
    scale = alpha / rank
    return lambda adapters, base: apply_lora(base, adapters, scale)
