"""Guided-sampling baseline: a Bradley–Terry reward model over segments and Diffuser-style classifier
guidance of the pretrained (unconditional) planner.

Reward model: a per-step MLP r_φ(x_t) over the diffused features of a segment, summed over its H steps,
trained per user on that user's labelled pairs with

    P(x^w ≻ x^l) = σ(Σ_t r_φ(x^w_t) − Σ_t r_φ(x^l_t)),   loss = −log P   (mean over a minibatch of pairs).

All users train in one compiled call: φ is stacked [U, ...] and the step is `vmap`ped over users; each
user's init, minibatches and order come from `fold_in(key, user_id)`, so a user's φ does not depend on
who else is in the batch.

Guidance (Dhariwal & Nichol's ε form, with Diffuser's settings):
    x⁽⁰⁾ = x_k,   x⁽ʲ⁾ = x⁽ʲ⁻¹⁾ + s·(1−ᾱ_k)·∇_x r_φ(x⁽ʲ⁻¹⁾)   (j = 1 … n_guide_steps, s_0 held fixed),
    ε̄ = ε(x_k, k) − (x⁽ⁿ⁾ − x_k) / sqrt(1−ᾱ_k),               and ε̄ = ε for k < t_stopgrad.
With n_guide_steps = 1 this is exactly ε̄ = ε − sqrt(1−ᾱ_k)·s·∇_x r_φ(x_k); more steps follow the reward
gradient further, as Diffuser's `n_step_guided_p_sample` does (it scales by the posterior variance and
moves x itself; here the move is folded into ε so any sampler (DDIM/DDPM) takes it unchanged).

Choices (documented, the paper is silent): r_φ is trained on clean segments (the offline data), not on
noised x_k as Diffuser's value function is, because the paper's reward model is a plain BT model on
segments; t_stopgrad counts training-schedule steps k (k < t_stopgrad means the last, least noisy
steps); Diffuser's locomotion settings are scale 0.1, t_stopgrad 2, n_guide_steps 2.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from ple_jax import rng
from ple_jax.data.episodes import gather_segments
from ple_jax.data.labels import WinnerLoser
from ple_jax.diffusion.schedule import Schedule
from ple_jax.errors import require
from ple_jax.types import Array, Metrics, Params, PRNGKey

EpsFn = Callable[[Array, Array], Array]


@struct.dataclass
class RewardConfig:
    """BT reward model: per-step MLP `hidden` widths, Adam `lr`, `n_steps` updates (N_adapt) of
    `batch_size` pairs, `chunk_size` steps per compiled call."""

    hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(256, 256))
    n_steps: int = struct.field(pytree_node=False, default=5000)
    batch_size: int = struct.field(pytree_node=False, default=32)
    chunk_size: int = struct.field(pytree_node=False, default=250)
    lr: float = 3e-4

    def validate(self) -> "RewardConfig":
        require(len(self.hidden) > 0 and all(h > 0 for h in self.hidden), f"reward.hidden must be positive widths, got {self.hidden}")
        require(self.n_steps > 0 and self.batch_size > 0 and self.chunk_size > 0, "reward: n_steps, batch_size, chunk_size must be > 0")
        require(float(self.lr) > 0, f"reward.lr must be > 0, got {self.lr}")
        return self


@struct.dataclass
class GuidanceConfig:
    """Classifier guidance: scale s, no guidance for k < t_stopgrad, n_guide_steps gradient steps (Diffuser)."""

    scale: float = 0.1
    t_stopgrad: int = struct.field(pytree_node=False, default=2)
    n_guide_steps: int = struct.field(pytree_node=False, default=2)

    def validate(self) -> "GuidanceConfig":
        if isinstance(self.scale, (int, float)):  # traced under jit (a sweep over scales): nothing to check
            require(float(self.scale) >= 0, f"guidance.scale must be >= 0, got {self.scale}")
        require(self.t_stopgrad >= 0 and self.n_guide_steps >= 1, "guidance: t_stopgrad must be >= 0 and n_guide_steps >= 1")
        return self


class StepReward(nn.Module):
    """r_φ: x [..., H, D] -> per-step rewards [..., H]."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, x: Array) -> Array:
        h = x
        for w in self.hidden:
            h = jax.nn.swish(nn.Dense(w)(h))  # smooth, so ∇_x r is informative everywhere
        return nn.Dense(1)(h)[..., 0]


@struct.dataclass
class RewardModel:
    """Pure functions of one user's φ; `net` is static."""

    net: StepReward = struct.field(pytree_node=False)

    def init(self, key: PRNGKey, horizon: int, dim: int) -> Params:
        """Kernels ~ N(0, 1/fan_in), zero biases, all drawn from ONE random-bits call (each Flax
        initializer would be its own threefry instance, which XLA:CPU compiles slowly)."""
        shapes = jax.eval_shape(lambda: self.net.init(jax.random.PRNGKey(0), jnp.zeros((1, horizon, dim)))["params"])
        return lecun_tree(key, shapes)

    def step_rewards(self, params: Params, x: Array) -> Array:
        """x [B, H, D] -> [B, H]."""
        return self.net.apply({"params": params}, x)

    def segment_return(self, params: Params, x: Array) -> Array:
        """x [B, H, D] -> Σ_t r_φ(x_t) [B]."""
        return self.step_rewards(params, x).sum(-1)


def lecun_tree(key: PRNGKey, shapes: Params) -> Params:
    """A params tree shaped like `shapes`: leaves named 'kernel' ~ N(0, 1/fan_in) (fan_in = all but the
    last axis), every other leaf zero; one `jax.random.bits` call for all kernels."""
    return rng.init_kernels(key, shapes, lambda z, shape: (z / math.sqrt(max(math.prod(shape[:-1]), 1))).reshape(shape))


def bt_loss(model: RewardModel, params: Params, x_w: Array, x_l: Array) -> tuple[Array, Metrics]:
    """Bradley–Terry loss of pairs x_w ≻ x_l [B, H, D]: (mean −log σ(R_w − R_l), metrics)."""
    margin = model.segment_return(params, x_w) - model.segment_return(params, x_l)
    loss = -jax.nn.log_sigmoid(margin).mean()
    return loss, {"reward/loss": loss, "reward/accuracy": (margin > 0).mean()}


def pair_accuracy(model: RewardModel, params: Params, x_1: Array, x_2: Array, first_wins: Array) -> Array:
    """Fraction of pairs [B, H, D] × 2 ranked as `first_wins` [B] says."""
    margin = model.segment_return(params, x_1) - model.segment_return(params, x_2)
    return ((margin > 0) == first_wins).mean()


@struct.dataclass
class RewardTrainState:
    """step scalar · params φ [U, ...] · opt_state [U, ...] · keys [U] (per-user training keys)."""

    step: Array
    params: Params
    opt_state: optax.OptState
    keys: Array


def draw_pairs(b: Array, diffused: Array, pairs: WinnerLoser, row: Array, batch_size: int, horizon: int) -> tuple[Array, Array]:
    """One user's minibatch of decided pairs, uniform over its valid rows, from random words b [≥ B]
    (ple_jax.rng: one threefry call per step compiles far faster than one per draw): x_w, x_l [B, H, D]."""
    pick = rng.pick_valid(b[:batch_size], pairs.valid[row])
    x_w = gather_segments(diffused, pairs.episode_w[row, pick], pairs.start_w[row, pick], horizon)
    x_l = gather_segments(diffused, pairs.episode_l[row, pick], pairs.start_l[row, pick], horizon)
    return x_w, x_l


def user_keys(key: PRNGKey, user_ids: Array) -> Array:
    """[U] training keys fold_in(fold_in(key, user_id), 1): a user's draws do not depend on the batch."""
    return jax.vmap(lambda uid: jax.random.fold_in(jax.random.fold_in(key, uid), 1))(user_ids)


def make_reward_trainer(cfg: RewardConfig, horizon: int, dim: int):
    """-> (model, init(key, user_ids [U]) -> RewardTrainState, train_chunk(state, diffused, pairs) -> (state,
    metrics {name: [chunk, U]})). Both jitted; pairs [U, N] row u belongs to the user of state row u."""
    cfg = cfg.validate()
    model = RewardModel(StepReward(tuple(cfg.hidden)))
    optimizer = optax.inject_hyperparams(optax.adam)(learning_rate=cfg.lr)

    def init(key: PRNGKey, user_ids: Array) -> RewardTrainState:
        params = jax.vmap(lambda uid: model.init(jax.random.fold_in(jax.random.fold_in(key, uid), 0), horizon, dim))(user_ids)
        return RewardTrainState(jnp.zeros((), jnp.int32), params, jax.vmap(optimizer.init)(params), user_keys(key, user_ids))

    def user_step(params, opt_state, key, step, diffused, pairs, row):
        b = rng.bits(jax.random.fold_in(key, step), cfg.batch_size)
        x_w, x_l = draw_pairs(b, diffused, pairs, row, cfg.batch_size, horizon)
        (_, metrics), grads = jax.value_and_grad(lambda p: bt_loss(model, p, x_w, x_l), has_aux=True)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, metrics

    def step(state: RewardTrainState, diffused, pairs):
        rows = jnp.arange(state.keys.shape[0])
        params, opt_state, metrics = jax.vmap(user_step, in_axes=(0, 0, 0, None, None, None, 0))(
            state.params, state.opt_state, state.keys, state.step, diffused, pairs, rows
        )
        return state.replace(step=state.step + 1, params=params, opt_state=opt_state), metrics

    def train_chunk(state: RewardTrainState, diffused: Array, pairs: WinnerLoser):
        return jax.lax.scan(lambda st, _: step(st, diffused, pairs), state, None, length=cfg.chunk_size)

    return model, jax.jit(init), jax.jit(train_chunk)


def reward_guided_eps(
    base: EpsFn, reward_fn: Callable[[Array], Array], schedule: Schedule, cfg: GuidanceConfig, obs_dim: int
) -> EpsFn:
    """ε̄ from a base ε function and a reward reward_fn(x [B, H, D]) -> [B] (see the module docstring)."""
    cfg = cfg.validate()
    grad_fn = jax.grad(lambda x: reward_fn(x).sum())

    def eps_fn(x: Array, k: Array) -> Array:
        e = base(x, k)
        var = (1.0 - schedule.alphas_cumprod[k])[:, None, None]

        def guide(_, xg):
            g = grad_fn(xg).at[:, 0, :obs_dim].set(0.0)  # s_0 is the condition: never moved
            return xg + cfg.scale * var * g

        xg = jax.lax.fori_loop(0, cfg.n_guide_steps, guide, x)
        on = (k >= cfg.t_stopgrad)[:, None, None]
        return e - jnp.where(on, (xg - x) / jnp.sqrt(var), 0.0)

    return eps_fn
