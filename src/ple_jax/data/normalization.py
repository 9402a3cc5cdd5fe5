"""Per-feature normalisers fitted on the real steps of a dataset.

kinds:
  gaussian  (x − mean) / std                          (Diffuser)
  cdf       2·F̂(x) − 1 ∈ [−1, 1], F̂ the empirical CDF  (Decision Diffuser)
  limits    min–max to [−1, 1]                        (Diffuser's locomotion configs)

The CDF is stored as Q quantiles per feature, so normalise/unnormalise are `jnp.interp` calls that
jit and vmap; bounded kinds let the sampler clip x̂_0 to [−1, 1].
"""

from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp
from flax import struct

from ple_jax.errors import require
from ple_jax.types import Array

KINDS = ("gaussian", "cdf", "limits")


@struct.dataclass
class Normalizer:
    """kind (static) · a, b [F]: mean/std or min/max · quantiles [Q, F] (cdf only)."""

    a: Array
    b: Array
    quantiles: Array
    kind: str = struct.field(pytree_node=False)

    @property
    def bounded(self) -> bool:
        return self.kind in ("cdf", "limits")

    def normalize(self, x: Array) -> Array:
        """x [..., F] -> [..., F]."""
        if self.kind == "gaussian":
            return (x - self.a) / self.b
        if self.kind == "limits":
            return 2.0 * (x - self.a) / self.b - 1.0
        levels = jnp.linspace(0.0, 1.0, self.quantiles.shape[0])
        f = jax.vmap(lambda xi, q: jnp.interp(xi, q, levels), in_axes=(-1, -1), out_axes=-1)
        return 2.0 * f(x, self.quantiles) - 1.0

    def unnormalize(self, y: Array) -> Array:
        """y [..., F] -> [..., F]; inverse of normalize on the data range."""
        if self.kind == "gaussian":
            return y * self.b + self.a
        if self.kind == "limits":
            return (jnp.clip(y, -1.0, 1.0) + 1.0) / 2.0 * self.b + self.a
        levels = jnp.linspace(0.0, 1.0, self.quantiles.shape[0])
        p = (jnp.clip(y, -1.0, 1.0) + 1.0) / 2.0
        f = jax.vmap(lambda pi, q: jnp.interp(pi, levels, q), in_axes=(-1, -1), out_axes=-1)
        return f(p, self.quantiles)

    def slice(self, start: int, stop: int) -> "Normalizer":
        """The normaliser of features [start:stop] (e.g. observations out of [obs, act])."""
        return Normalizer(self.a[start:stop], self.b[start:stop], self.quantiles[:, start:stop], self.kind)


def fit_normalizer(x, mask=None, kind: str = "cdf", num_quantiles: int = 1001) -> Normalizer:
    """Fit on x [..., F] at the steps where mask [...] is True (host-side, numpy)."""
    require(kind in KINDS, f"normalizer kind must be one of {KINDS}, got {kind!r}")
    x = np.asarray(x, np.float64)
    flat = x.reshape(-1, x.shape[-1])
    if mask is not None:
        flat = flat[np.asarray(mask, bool).reshape(-1)]
    require(flat.shape[0] > 1, "normalizer: need at least two real steps to fit")
    f = flat.shape[-1]
    q = np.zeros((2, f))
    if kind == "gaussian":
        a, b = flat.mean(0), np.maximum(flat.std(0), 1e-6)
    else:
        lo, hi = flat.min(0), flat.max(0)
        a, b = lo, np.maximum(hi - lo, 1e-6)
        if kind == "cdf":
            q = np.quantile(flat, np.linspace(0, 1, num_quantiles), axis=0)
            # strictly increasing knots so interp is invertible on constant features
            q = q + np.linspace(0.0, 1e-6, num_quantiles)[:, None] * np.maximum(b, 1.0)
    return Normalizer(
        a=jnp.asarray(a, jnp.float32), b=jnp.asarray(b, jnp.float32), quantiles=jnp.asarray(q, jnp.float32), kind=kind
    )
