"""Preference inversion: per user, optimise a winner and a loser PLE (z_w, z_l) ∈ [0,1]^{d_e}
with θ and f frozen, on
    L(z_w, z_l) = E_{k, ε, pair} ||ε − ε_θ(x^w_k, z_w, k)||² + ||ε − ε_θ(x^l_k, z_l, k)||².

Many users in one compiled call. A user's result does not depend on who else is in the batch:
its prior draw and every minibatch, k and ε come from `fold_in(key, user_id)`, and Adam is
elementwise, so adapting user i alone or among 63 others gives the same z up to float rounding
(tests/test_adapt.py). `make_adapt` is the factory; `adapt_users` is the host loop with a progress
bar and user chunks of bounded size.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from tqdm.auto import tqdm

from ple_jax.config import AdaptConfig
from ple_jax.data.episodes import gather_segments
from ple_jax.data.labels import WinnerLoser
from ple_jax.diffusion.losses import denoising_error, draw_noise
from ple_jax.diffusion.schedule import Schedule
from ple_jax.errors import require
from ple_jax.models.planner import Planner
from ple_jax.types import Array, Metrics, Params, PRNGKey


@struct.dataclass
class AdaptState:
    """step scalar · z_w, z_l [U, d_e] · opt_state (Adam moments [U, d_e])."""

    step: Array
    z_w: Array
    z_l: Array
    opt_state: optax.OptState


@struct.dataclass
class AdaptData:
    """diffused [E, L, D]: the normalised dataset the labels index · pairs [U, N] · user_ids [U]."""

    diffused: Array
    pairs: WinnerLoser
    user_ids: Array


def draw_prior(key: PRNGKey, prior: str, shape: tuple[int, ...]) -> Array:
    """uniform U[0,1] | gaussian N(0.5, (0.5/3)²) clipped to [0,1] | fixed 0.5."""
    if prior == "uniform":
        return jax.random.uniform(key, shape)
    if prior == "gaussian":
        return jnp.clip(0.5 + (0.5 / 3.0) * jax.random.normal(key, shape), 0.0, 1.0)
    return jnp.full(shape, 0.5)


@dataclasses.dataclass(frozen=True)
class Adapter:
    cfg: AdaptConfig
    init: Callable[[PRNGKey, Array], AdaptState]
    adapt_chunk: Callable[[AdaptState, Params, AdaptData, PRNGKey], tuple[AdaptState, Metrics]]
    user_loss: Callable[..., Array]


def make_adapt(cfg: AdaptConfig, planner: Planner, schedule: Schedule) -> Adapter:
    cfg = cfg.validate()
    mcfg = planner.cfg
    d_e, h, s = mcfg.d_e, mcfg.horizon, mcfg.obs_dim
    optimizer = optax.inject_hyperparams(optax.adam)(learning_rate=cfg.lr)

    def user_key(key: PRNGKey, user_id: Array) -> PRNGKey:
        return jax.random.fold_in(key, user_id)

    def init(key: PRNGKey, user_ids: Array) -> AdaptState:
        def one(uid):
            kw, kl = jax.random.split(jax.random.fold_in(user_key(key, uid), 0))
            return draw_prior(kw, cfg.prior, (d_e,)), draw_prior(kl, cfg.prior, (d_e,))

        z_w, z_l = jax.vmap(one)(user_ids)
        return AdaptState(jnp.zeros((), jnp.int32), z_w, z_l, optimizer.init((z_w, z_l)))

    def draw_batch(key: PRNGKey, diffused: Array, pairs: WinnerLoser, row: Array):
        """One user's minibatch: x_w, x_l [B, H, D], shared k [B] and noise [2, B, H, D] (per pair)."""
        k_pick, k_noise_w, k_noise_l = jax.random.split(key, 3)
        logits = jnp.where(pairs.valid[row], 0.0, -jnp.inf)
        pick = jax.random.categorical(k_pick, logits, shape=(cfg.batch_size,))
        x_w = gather_segments(diffused, pairs.episode_w[row, pick], pairs.start_w[row, pick], h)
        x_l = gather_segments(diffused, pairs.episode_l[row, pick], pairs.start_l[row, pick], h)
        k_w, n_w = draw_noise(k_noise_w, schedule, x_w.shape)
        k_l, n_l = draw_noise(k_noise_l, schedule, x_l.shape)
        return x_w, x_l, k_w, n_w, k_l, n_l

    def user_loss(params: Params, z_w: Array, z_l: Array, batch) -> Array:
        """One user: z_w, z_l [d_e] -> scalar loss (mean over its minibatch)."""
        x_w, x_l, k_w, n_w, k_l, n_l = batch
        b = x_w.shape[0]
        x0 = jnp.concatenate([x_w, x_l])
        ctx = jnp.concatenate([jnp.broadcast_to(z_w, (b, d_e)), jnp.broadcast_to(z_l, (b, d_e))])
        use = jnp.ones((2 * b,), bool)
        eps_fn = lambda x, k: planner.eps(params, x, k, ctx, use)
        err = denoising_error(eps_fn, schedule, x0, jnp.concatenate([k_w, k_l]), jnp.concatenate([n_w, n_l]), s)
        return 2.0 * err.mean()  # = mean_B(err_w + err_l)

    def folded_loss(z, params: Params, batches) -> tuple[Array, Array]:
        """All users in one U-Net call of batch U·2B; returns (Σ_u L_u, L [U])."""
        z_w, z_l = z
        x_w, x_l, k_w, n_w, k_l, n_l = batches  # [U, B, ...]
        u, b = x_w.shape[:2]
        flat = lambda a: a.reshape((u * b,) + a.shape[2:])
        x0 = jnp.concatenate([flat(x_w), flat(x_l)])
        ctx = jnp.concatenate([jnp.repeat(z_w, b, axis=0), jnp.repeat(z_l, b, axis=0)])
        use = jnp.ones((2 * u * b,), bool)
        eps_fn = lambda x, k: planner.eps(params, x, k, ctx, use)
        err = denoising_error(eps_fn, schedule, x0, jnp.concatenate([flat(k_w), flat(k_l)]), jnp.concatenate([flat(n_w), flat(n_l)]), s)
        per_user = err.reshape(2, u, b).sum(0).mean(-1)
        return per_user.sum(), per_user

    def step(state: AdaptState, params: Params, data: AdaptData, key: PRNGKey) -> tuple[AdaptState, Array]:
        rows = jnp.arange(data.user_ids.shape[0])
        keys = jax.vmap(lambda uid: jax.random.fold_in(jax.random.fold_in(user_key(key, uid), 1), state.step))(data.user_ids)
        batches = jax.vmap(lambda k, r: draw_batch(k, data.diffused, data.pairs, r))(keys, rows)
        if cfg.batching == "fold":
            (_, per_user), grads = jax.value_and_grad(folded_loss, has_aux=True)((state.z_w, state.z_l), params, batches)
        else:
            per_user, (g_w, g_l) = jax.vmap(jax.value_and_grad(lambda zw, zl, bt: user_loss(params, zw, zl, bt), argnums=(0, 1)))(
                state.z_w, state.z_l, batches
            )
            grads = (g_w, g_l)
        updates, opt_state = optimizer.update(grads, state.opt_state, (state.z_w, state.z_l))
        z_w, z_l = optax.apply_updates((state.z_w, state.z_l), updates)
        if cfg.project:
            z_w, z_l = jnp.clip(z_w, 0.0, 1.0), jnp.clip(z_l, 0.0, 1.0)
        return AdaptState(state.step + 1, z_w, z_l, opt_state), per_user

    def adapt_chunk(state: AdaptState, params: Params, data: AdaptData, key: PRNGKey) -> tuple[AdaptState, Metrics]:
        """cfg.chunk_size inversion steps; metrics: adapt/loss [U] averaged over the chunk."""
        params = jax.lax.stop_gradient(params)
        state, losses = jax.lax.scan(lambda st, _: step(st, params, data, key), state, None, length=cfg.chunk_size)
        return state, {"adapt/loss": losses.mean(0)}

    return Adapter(cfg, jax.jit(init), jax.jit(adapt_chunk), user_loss)


def check_pairs(pairs: WinnerLoser, names: list[str] | None = None) -> None:
    """Every user needs at least one decided (non-tie) pair."""
    counts = np.asarray(pairs.valid).sum(-1)
    empty = np.flatnonzero(counts == 0)
    if empty.size:
        who = [names[i] for i in empty] if names else empty.tolist()
        require(False, f"labels: users {who[:5]} have no decided pair (all ties or none)")


def adapt_users(
    adapter: Adapter,
    params: Params,
    diffused: Array,
    pairs: WinnerLoser,
    user_ids: Array,
    key: PRNGKey,
    max_users_per_call: int | None = None,
    progress: bool = True,
) -> tuple[AdaptState, np.ndarray]:
    """Adapt U users to cfg.n_steps (rounded up to whole chunks); returns the final state and the
    [n_chunks, U] loss history. Users are processed in chunks of ≤ max_users_per_call (results do
    not depend on the chunking). Host loop, not jittable.
    """
    cfg = adapter.cfg
    check_pairs(pairs)
    user_ids = jnp.asarray(user_ids, jnp.int32)
    u = int(user_ids.shape[0])
    per_call = u if max_users_per_call is None else max(1, min(u, max_users_per_call))
    n_chunks = math.ceil(cfg.n_steps / cfg.chunk_size)
    chunk = adapter.adapt_chunk
    states, history = [], []
    bar = tqdm(total=n_chunks * cfg.chunk_size * u, disable=not progress, desc="adapt", unit="user·step", dynamic_ncols=True)
    for lo in range(0, u, per_call):
        sl = slice(lo, lo + per_call)
        sub = WinnerLoser(*(getattr(pairs, f.name)[sl] for f in dataclasses.fields(WinnerLoser)))
        ids = user_ids[sl]
        data = AdaptData(diffused=diffused, pairs=sub, user_ids=ids)
        state = adapter.init(key, ids)
        hist = []
        for _ in range(n_chunks):
            state, metrics = chunk(state, params, data, key)
            hist.append(np.asarray(metrics["adapt/loss"]))
            bar.update(cfg.chunk_size * int(ids.shape[0]))
            bar.set_postfix(loss=f"{float(np.mean(hist[-1])):.4f}")
        states.append(state)
        history.append(np.stack(hist))
    bar.close()
    if len(states) == 1:
        return states[0], history[0]
    cat = lambda *xs: jnp.concatenate(xs) if jnp.ndim(xs[0]) else xs[0]
    merged = jax.tree_util.tree_map(cat, *states)
    return merged, np.concatenate(history, axis=1)
