"""Array aliases and protocols shared across ple_jax.

Shape letters used in docstrings throughout:
  U users · E episodes · L episode length (padded) · N query pairs · B batch · H horizon
  S observation size · A action size · D diffused features (S, or S + A for the joint variant)
  K diffusion steps · d_e PLE size
"""

from __future__ import annotations

from typing import Any, Protocol

import jax

Array = jax.Array
PRNGKey = jax.Array
Params = Any  # a Flax variables pytree
Metrics = dict[str, Array]


class EpsModel(Protocol):
    """ε_θ(x_k, k, context, use_context) -> ε̂, all batched over the leading axis.

    x [B, H, D], k [B] int, context [B, d_e], use_context [B] bool -> [B, H, D]
    """

    def __call__(self, params: Params, x: Array, k: Array, context: Array, use_context: Array) -> Array: ...
