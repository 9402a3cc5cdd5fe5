"""Finetuning baselines: Diffusion-DPO (Wallace et al. 2023) of the pretrained U-Net against a frozen
reference copy, per user, for all users in one compiled call.

For a pair (x^w ≻ x^l) with the SAME step k and noise ε for winner and loser,

    m_w = ||ε − ε_θ(x^w_k, k)||²,  r_w = ||ε − ε_ref(x^w_k, k)||²   (same for l; per-sample means over the
    non-inpainted elements, diffusion/losses.denoising_error),
    inside = −½β [(m_w − m_l) − (r_w − r_l)],   L = −log σ(inside)   (mean over the minibatch),

and the implicit preference accuracy is the fraction of pairs with inside > 0 (Diffusion-DPO's
`implicit_acc`); it is reported for every step, per user, so a bad β shows (β = 5000 was tuned for
image latents; its effect scales with how many elements the means run over).

What trains is a pytree `trainable` that a `transform(trainable, base_unet) -> unet params` turns into
the network: the identity on a full copy of the U-Net (full finetuning), or `lora.apply_lora` on rank-r
adapters (LoRA). Per-user trainables are stacked [U, ...] and the step is `vmap`ped over users; the
frozen base/reference U-Net is shared (not batched). Keys per user come from `fold_in(key, user_id)`.

Choices (the paper is silent): the finetuned network is the pretrained planner with the null context ∅
(the unadapted 'Diffuser' planner is what gets finetuned, and sampling uses ε_θ(x, ∅)); Adam with global
gradient clipping 1.0; lr 1e-5 for full finetuning (Diffusion-DPO used 1e-8 × batch 2048 on SD1.5) and
1e-4 for LoRA (LoRA's usual order of magnitude); both recorded in DPOConfig.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree
from flax import struct

from ple_jax import rng
from ple_jax.baselines.reward_model import draw_pairs, user_keys
from ple_jax.data.labels import WinnerLoser
from ple_jax.diffusion.losses import denoising_error, draw_noise
from ple_jax.diffusion.schedule import Schedule
from ple_jax.errors import require
from ple_jax.models.planner import Planner
from ple_jax.types import Array, Metrics, Params, PRNGKey

Transform = Callable[[Params, Params], Params]  # (trainable, base unet params) -> unet params


@struct.dataclass
class DPOConfig:
    """Diffusion-DPO: β, Adam lr, `n_steps` updates (N_adapt) of `batch_size` pairs, `chunk_size` steps per call."""

    n_steps: int = struct.field(pytree_node=False, default=5000)
    batch_size: int = struct.field(pytree_node=False, default=32)
    chunk_size: int = struct.field(pytree_node=False, default=250)
    beta: float = 5000.0
    lr: float = 1e-5
    grad_clip: float = 1.0

    def validate(self) -> "DPOConfig":
        require(self.n_steps > 0 and self.batch_size > 0 and self.chunk_size > 0, "dpo: n_steps, batch_size, chunk_size must be > 0")
        require(float(self.beta) > 0, f"dpo.beta must be > 0, got {self.beta}")
        require(float(self.lr) > 0, f"dpo.lr must be > 0, got {self.lr}")
        return self


@struct.dataclass
class DPOTrainState:
    """step scalar · trainable [U, ...] · opt_state [U, ...] · keys [U] (per-user training keys)."""

    step: Array
    trainable: Params
    opt_state: optax.OptState
    keys: Array


def null_unet_eps(planner: Planner, unet: Params) -> Callable[[Array, Array], Array]:
    """ε_θ(x, ∅, k) of a U-Net params tree: x [B, H, D], k [B] -> [B, H, D]."""
    d_e = planner.cfg.d_e

    def eps_fn(x: Array, k: Array) -> Array:
        b = x.shape[0]
        return planner.eps({"unet": unet}, x, k, jnp.zeros((b, d_e)), jnp.zeros((b,), bool))

    return eps_fn


def dpo_terms(planner: Planner, schedule: Schedule, unet: Params, ref_unet: Params, x_w: Array, x_l: Array, k: Array, noise: Array) -> Array:
    """(m_w − m_l) − (r_w − r_l) [B] for pairs x_w, x_l [B, H, D] with shared k [B] and noise [B, H, D]."""
    s = planner.cfg.obs_dim
    x0 = jnp.concatenate([x_w, x_l])
    kk = jnp.concatenate([k, k])
    nn_ = jnp.concatenate([noise, noise])
    m = denoising_error(null_unet_eps(planner, unet), schedule, x0, kk, nn_, s)
    r = jax.lax.stop_gradient(denoising_error(null_unet_eps(planner, ref_unet), schedule, x0, kk, nn_, s))
    m_w, m_l = jnp.split(m, 2)
    r_w, r_l = jnp.split(r, 2)
    return (m_w - m_l) - (r_w - r_l)


def dpo_loss(planner: Planner, schedule: Schedule, beta, unet: Params, ref_unet: Params, batch) -> tuple[Array, Metrics]:
    """Diffusion-DPO loss of one minibatch (x_w, x_l, k, noise) -> (scalar, metrics)."""
    inside = -0.5 * beta * dpo_terms(planner, schedule, unet, ref_unet, *batch)
    loss = -jax.nn.log_sigmoid(inside).mean()
    return loss, {"dpo/loss": loss, "dpo/implicit_accuracy": (inside > 0).mean()}


def draw_dpo_batch(key: PRNGKey, schedule: Schedule, diffused: Array, pairs: WinnerLoser, row: Array, batch_size: int, horizon: int):
    """One user's minibatch from ONE random-bits call (ple_jax.rng): x_w, x_l [B, H, D], one k [B]
    and one noise [B, H, D] shared by winner and loser."""
    d = diffused.shape[-1]
    b = rng.bits(key, 2 * batch_size + batch_size * horizon * d)
    x_w, x_l = draw_pairs(b[:batch_size], diffused, pairs, row, batch_size, horizon)
    k = rng.to_index(b[batch_size : 2 * batch_size], schedule.n_steps)
    noise = rng.to_normal(b[2 * batch_size :]).reshape(batch_size, horizon, d)
    return x_w, x_l, k, noise


def make_dpo_trainer(
    cfg: DPOConfig,
    planner: Planner,
    schedule: Schedule,
    transform: Transform,
    init_trainable: Callable[[PRNGKey, Params], Params],
):
    """-> (init(key, base_unet, user_ids [U]) -> DPOTrainState,
           train_chunk(state, base_unet, diffused, pairs) -> (state, metrics {name: [chunk, U]})),
    both jitted. The frozen reference is `base_unet` itself (never updated, never differentiated)."""
    cfg = cfg.validate()
    h = planner.cfg.horizon
    optimizer = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.inject_hyperparams(optax.adam)(learning_rate=cfg.lr))

    # Adam runs on each user's gradient raveled into one vector [P] (as in pretraining: a few fused ops instead
    # of ~10 per leaf in XLA's compile of the full-finetuning step); opt_state is [U, P]-shaped.
    def init(key: PRNGKey, base_unet: Params, user_ids: Array) -> DPOTrainState:
        trainable = jax.vmap(lambda uid: init_trainable(jax.random.fold_in(jax.random.fold_in(key, uid), 0), base_unet))(user_ids)
        opt_state = jax.vmap(lambda t: optimizer.init(ravel_pytree(t)[0]))(trainable)
        return DPOTrainState(jnp.zeros((), jnp.int32), trainable, opt_state, user_keys(key, user_ids))

    def user_step(trainable, opt_state, key, step, base_unet, diffused, pairs, row):
        batch = draw_dpo_batch(jax.random.fold_in(key, step), schedule, diffused, pairs, row, cfg.batch_size, h)
        loss_fn = lambda t: dpo_loss(planner, schedule, cfg.beta, transform(t, base_unet), base_unet, batch)
        (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(trainable)
        g, unravel = ravel_pytree(grads)
        updates, opt_state = optimizer.update(g, opt_state)
        metrics = {**metrics, "dpo/grad_norm": jnp.linalg.norm(g)}
        return optax.apply_updates(trainable, unravel(updates)), opt_state, metrics

    def step(state: DPOTrainState, base_unet, diffused, pairs):
        rows = jnp.arange(state.keys.shape[0])
        trainable, opt_state, metrics = jax.vmap(user_step, in_axes=(0, 0, 0, None, None, None, None, 0))(
            state.trainable, state.opt_state, state.keys, state.step, base_unet, diffused, pairs, rows
        )
        return state.replace(step=state.step + 1, trainable=trainable, opt_state=opt_state), metrics

    def train_chunk(state: DPOTrainState, base_unet: Params, diffused: Array, pairs: WinnerLoser):
        base_unet = jax.lax.stop_gradient(base_unet)
        return jax.lax.scan(lambda st, _: step(st, base_unet, diffused, pairs), state, None, length=cfg.chunk_size)

    return jax.jit(init), jax.jit(train_chunk)


def full_transform(trainable: Params, base_unet: Params) -> Params:
    """Full finetuning: the trainable IS the U-Net."""
    return trainable


def full_init(key: PRNGKey, base_unet: Params) -> Params:
    """A copy of the pretrained U-Net (the reference stays the shared `base_unet`)."""
    return jax.tree_util.tree_map(lambda p: p + 0.0, base_unet)


def implicit_accuracy(
    planner: Planner, schedule: Schedule, unet: Params, ref_unet: Params, x_w: Array, x_l: Array, key: PRNGKey, n_draws: int = 8
) -> Array:
    """Implicit preference accuracy on fixed pairs [B, H, D], averaged over n_draws fresh (k, ε) per pair.

    A pair counts as right when the finetuned model's error gap beats the reference's, (m_w − m_l) < (r_w − r_l).
    """

    def one(kd):
        k, noise = draw_noise(kd, schedule, x_w.shape)
        return (dpo_terms(planner, schedule, unet, ref_unet, x_w, x_l, k, noise) < 0).mean()

    return jax.vmap(one)(jax.random.split(key, n_draws)).mean()
