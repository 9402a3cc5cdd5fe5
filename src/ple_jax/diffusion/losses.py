"""ε-prediction denoising error with state inpainting, the one loss pretraining, preference
inversion and the DPO baselines share.

The first state s_0 of every segment is the planner's condition: it is written into x_k (inpainting)
and left out of the error, so the network is never asked to predict what it is given.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from ple_jax.diffusion.schedule import Schedule
from ple_jax.types import Array, PRNGKey


def inpaint(x: Array, x0: Array, obs_dim: int) -> Array:
    """Write the known first state of x0 [B, H, D] into x [B, H, D]."""
    return x.at[:, 0, :obs_dim].set(x0[:, 0, :obs_dim])


def condition_weights(horizon: int, dim: int, obs_dim: int) -> Array:
    """[H, D] 1 where the error counts, 0 on the inpainted s_0."""
    return jnp.ones((horizon, dim)).at[0, :obs_dim].set(0.0)


def draw_noise(key: PRNGKey, schedule: Schedule, shape: tuple[int, ...]) -> tuple[Array, Array]:
    """[B] steps k and [B, H, D] noise ε for one denoising-error evaluation."""
    k_key, e_key = jax.random.split(key)
    k = jax.random.randint(k_key, (shape[0],), 0, schedule.n_steps)
    return k, jax.random.normal(e_key, shape)


def denoising_error(
    eps_fn: Callable[[Array, Array], Array], schedule: Schedule, x0: Array, k: Array, noise: Array, obs_dim: int
) -> Array:
    """Per-sample mean ||ε − ε̂(x_k, k)||² over the non-inpainted entries.

    eps_fn(x_k [B, H, D], k [B]) -> [B, H, D]; x0, noise [B, H, D]; k [B] -> [B].
    """
    x_k = inpaint(schedule.q_sample(x0, k, noise), x0, obs_dim)
    w = condition_weights(x0.shape[1], x0.shape[2], obs_dim)
    err = ((noise - eps_fn(x_k, k)) ** 2) * w
    return err.sum(axis=(1, 2)) / w.sum()
