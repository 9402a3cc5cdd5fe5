"""Mixed precision for the frozen-or-trained U-Net: parameters and activations in bf16, losses in float32.

Used by preference inversion (`AdaptConfig.compute_dtype`) and pretraining (`PretrainConfig.compute_dtype`).
Every Flax module's floating inputs are cast on entry (a `flax.linen.intercept_methods` interceptor), because
the U-Net's float32 time embedding would otherwise promote every activation back to float32; GroupNorm's
statistics stay float32 (Flax's `force_float32_reductions`); ε̂ is cast back to float32 before any error.
`cast_params` is differentiable: the gradient of a loss of the bf16 copy reaches the float32 master
parameters as float32 (the cast's transpose casts back).
"""

from __future__ import annotations

from typing import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp

from ple_jax.models.planner import Planner
from ple_jax.types import Array, Params

def compute_dtype(name: str):
    """'float32' | 'bfloat16' -> the jnp dtype."""
    return {"float32": jnp.float32, "bfloat16": jnp.bfloat16}[name]


def cast_params(params: Params, dtype) -> Params:
    """Every floating leaf of `params` as `dtype` (integer leaves unchanged)."""
    return jax.tree_util.tree_map(lambda p: p.astype(dtype) if jnp.issubdtype(p.dtype, jnp.floating) else p, params)


def cast_inputs(dtype) -> Callable:
    """A flax.linen interceptor casting every floating array argument of a module call to dtype."""

    def cast(a):
        return a.astype(dtype) if isinstance(a, jax.Array) and jnp.issubdtype(a.dtype, jnp.floating) else a

    def interceptor(next_fun, args, kwargs, context):
        return next_fun(*(cast(a) for a in args), **{k: cast(v) for k, v in kwargs.items()})

    return interceptor


def make_eps_fn(planner: Planner, params: Params, ctx: Array, use: Array, dtype) -> Callable[[Array, Array], Array]:
    """ε̂(x [B, H, D], k [B]) -> float32 [B, H, D], computing in `dtype` (params already cast to it)."""
    if dtype == jnp.float32:
        return lambda x, k: planner.eps(params, x, k, ctx, use)

    def eps_fn(x, k):
        with nn.intercept_methods(cast_inputs(dtype)):
            return planner.eps(params, x.astype(dtype), k, ctx.astype(dtype), use).astype(jnp.float32)

    return eps_fn
