"""Cosine noise schedule (Nichol & Dhariwal, s = 0.008), as used by Decision Diffuser."""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp
from flax import struct

from ple_jax.types import Array


@struct.dataclass
class Schedule:
    """betas, alphas_cumprod [K]; step index k ∈ {0 … K−1} (k = 0 is the least noisy)."""

    betas: Array
    alphas_cumprod: Array

    @property
    def n_steps(self) -> int:
        return int(self.betas.shape[0])

    def q_sample(self, x0: Array, k: Array, noise: Array) -> Array:
        """x0, noise [B, H, D], k [B] -> x_k."""
        ab = self.alphas_cumprod[k][:, None, None]
        return jnp.sqrt(ab) * x0 + jnp.sqrt(1.0 - ab) * noise

    def predict_x0(self, x_k: Array, k: Array, eps: Array) -> Array:
        ab = self.alphas_cumprod[k][:, None, None]
        return (x_k - jnp.sqrt(1.0 - ab) * eps) / jnp.sqrt(ab)


def cosine_schedule(n_steps: int, s: float = 0.008) -> Schedule:
    t = np.linspace(0, n_steps, n_steps + 1, dtype=np.float64)
    f = np.cos(((t / n_steps) + s) / (1 + s) * np.pi * 0.5) ** 2
    ab = f / f[0]
    betas = np.clip(1 - ab[1:] / ab[:-1], 0.0, 0.999)
    return Schedule(betas=jnp.asarray(betas, jnp.float32), alphas_cumprod=jnp.asarray(np.cumprod(1 - betas), jnp.float32))
