"""Sampling: DDPM (all K steps) and DDIM (any n ≤ K steps, η = 0), with s_0 inpainting and the
paper's PLE guidance computed in ONE network call over stacked contexts.

Guidance (paper §3.3):  ε̇ = (1+u) ε(z_w) − u ε(z_l),   ε̂ = (1+v) ε̇ − v ε(∅).
At u = 0 this is plain classifier-free guidance; at u = v = 0 it is the conditional model ε(z_w).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.config import SampleConfig
from ple_jax.diffusion.losses import inpaint
from ple_jax.diffusion.schedule import Schedule
from ple_jax.models.planner import Planner
from ple_jax.types import Array, Params, PRNGKey

EpsFn = Callable[[Array, Array], Array]  # (x_k [B, H, D], k [B]) -> ε̂ [B, H, D]


def combine_guidance(e_w: Array, e_l: Array, e_null: Array, u: Array, v: Array) -> Array:
    """(1+v)[(1+u) e_w − u e_l] − v e_null; u, v scalars or broadcastable to e_w."""
    e_dot = (1.0 + u) * e_w - u * e_l
    return (1.0 + v) * e_dot - v * e_null


def ple_guided_eps(planner: Planner, params: Params, z_w: Array, z_l: Array, u, v) -> EpsFn:
    """ε̂ for PLE pairs z_w, z_l [B, d_e]; u, v scalars or [B]. One U-Net call on a [3B] batch."""
    b = z_w.shape[0]
    contexts = jnp.concatenate([z_w, z_l, jnp.zeros_like(z_w)], axis=0)
    use = jnp.concatenate([jnp.ones((2 * b,), bool), jnp.zeros((b,), bool)])
    u = jnp.reshape(jnp.asarray(u, jnp.float32), (-1, 1, 1)) if jnp.ndim(u) else u
    v = jnp.reshape(jnp.asarray(v, jnp.float32), (-1, 1, 1)) if jnp.ndim(v) else v

    def eps_fn(x: Array, k: Array) -> Array:
        e = planner.eps(params, jnp.concatenate([x, x, x]), jnp.concatenate([k, k, k]), contexts, use)
        e_w, e_l, e_null = jnp.split(e, 3)
        return combine_guidance(e_w, e_l, e_null, u, v)

    return eps_fn


def null_eps(planner: Planner, params: Params, d_e: int) -> EpsFn:
    """ε(∅): the unconditional model (the unadapted 'Diffuser' planner)."""

    def eps_fn(x: Array, k: Array) -> Array:
        b = x.shape[0]
        return planner.eps(params, x, k, jnp.zeros((b, d_e)), jnp.zeros((b,), bool))

    return eps_fn


def sampling_steps(n_train_steps: int, n_sample_steps: int) -> np.ndarray:
    """Decreasing, distinct step indices for DDIM, from K−1 down to 0."""
    n = min(n_sample_steps, n_train_steps)
    return np.unique(np.round(np.linspace(0, n_train_steps - 1, n)).astype(np.int32))[::-1].copy()


def sample(
    eps_fn: EpsFn,
    schedule: Schedule,
    cfg: SampleConfig,
    key: PRNGKey,
    x_cond: Array,
    horizon: int,
    obs_dim: int,
    clip: bool = True,
) -> Array:
    """Generate plans [B, H, D] whose first state is x_cond's (x_cond [B, D'] with D' ≥ S).

    DDIM (η = 0) on `cfg.n_steps` steps or DDPM on all K; x_T and DDPM step noise scaled by
    cfg.noise_scale (Decision Diffuser uses 0.5). Jittable; `clip` bounds x̂_0 to [−1, 1].
    """
    b = x_cond.shape[0]
    d = x_cond.shape[-1]
    x0_cond = jnp.zeros((b, horizon, d)).at[:, 0, :].set(x_cond)
    init_key, loop_key = jax.random.split(key)
    x = inpaint(cfg.noise_scale * jax.random.normal(init_key, (b, horizon, d)), x0_cond, obs_dim)
    ab = schedule.alphas_cumprod

    def x0_and_eps(x, k):
        kb = jnp.full((b,), k, jnp.int32)
        eps = eps_fn(x, kb)
        x0 = schedule.predict_x0(x, kb, eps)
        if clip:
            x0 = jnp.clip(x0, -1.0, 1.0)
            eps = (x - jnp.sqrt(ab[k]) * x0) / jnp.sqrt(1.0 - ab[k])
        return x0, eps

    if cfg.method == "ddim":
        ks = jnp.asarray(sampling_steps(schedule.n_steps, cfg.n_steps))
        k_prev = jnp.concatenate([ks[1:], jnp.array([-1], jnp.int32)])

        def step(x, kk):
            k, kp = kk
            x0, eps = x0_and_eps(x, k)
            ab_prev = jnp.where(kp >= 0, ab[jnp.maximum(kp, 0)], 1.0)
            x = jnp.sqrt(ab_prev) * x0 + jnp.sqrt(1.0 - ab_prev) * eps
            return inpaint(x, x0_cond, obs_dim), None

        x, _ = jax.lax.scan(step, x, (ks, k_prev))
        return x

    betas = schedule.betas
    ab_prev_all = jnp.concatenate([jnp.ones((1,)), ab[:-1]])

    def step(x, k):
        x0, _ = x0_and_eps(x, k)
        ab_k, ab_p, beta = ab[k], ab_prev_all[k], betas[k]
        mean = (jnp.sqrt(ab_p) * beta / (1 - ab_k)) * x0 + (jnp.sqrt(1 - beta) * (1 - ab_p) / (1 - ab_k)) * x
        var = beta * (1 - ab_p) / (1 - ab_k)
        noise = jax.random.normal(jax.random.fold_in(loop_key, k), x.shape)
        x = mean + jnp.where(k > 0, cfg.noise_scale * jnp.sqrt(var), 0.0) * noise
        return inpaint(x, x0_cond, obs_dim), None

    x, _ = jax.lax.scan(step, x, jnp.arange(schedule.n_steps - 1, -1, -1, dtype=jnp.int32))
    return x
