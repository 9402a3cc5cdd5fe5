"""Agents: what acts in an env during evaluation, one interface for every method.

An `Agent` is a pytree: `params` (shared by all users, traced) plus two static pure functions

    init(params, state, obs [B, S])                          -> carry (pytree [B, ...])
    act(params, state, carry, obs [B, S], t [], keys [B])    -> (action [B, A] in env units, carry)

where `state` is ONE user's method state (the rollout vmaps over a leading [U] axis of the stacked
states), obs are env observations (env units), t the env step and keys one PRNG key per episode row.
Row r's randomness at step t comes from fold_in(keys[r], t) only, so an episode's result does not
depend on which other episodes or users share the batch (and a Python loop over single episodes
reproduces the vectorised rollout; tests/evaluate).

Diffusion methods supply an ε builder `eps_fn_builder(params, state) -> eps_fn(x [B, H, D], k [B]) -> ε
[B, H, D]` in normalised space (baselines/base.py); builders for the methods of the paper:

    null_eps_builder(planner)                        Diffuser: ε(∅), state unused
    ple_eps_builder(planner)                         PLE: state = PLEState(z_w, z_l, u, v)
    reward_guided_eps_builder(planner, schedule, r)  ε − sqrt(1−ᾱ_k) s ∇_x r(x), state = reward params
    finetuned_eps_builder(inner)                     DPO / LoRA: state = FinetunedState(params, inner)

Plain policies (IQL): `policy_agent(act_fn)` with act_fn(obs [B, S], key) -> action [B, A].
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from ple_jax.config import SampleConfig
from ple_jax.data.normalization import Normalizer
from ple_jax.diffusion.sampling import EpsFn, combine_guidance, sample
from ple_jax.diffusion.schedule import Schedule
from ple_jax.errors import require
from ple_jax.models.planner import Planner
from ple_jax.types import Array, Params, PRNGKey

EpsBuilder = Callable[[Params, Any], EpsFn]
"""(shared params, one user's state) -> eps_fn(x [B, H, D], k [B]) -> ε [B, H, D] (normalised space)."""

InitFn = Callable[[Params, Any, Array], Any]
ActFn = Callable[[Params, Any, Any, Array, Array, Array], tuple[Array, Any]]


@struct.dataclass
class Agent:
    """params: shared pytree (traced) · init, act: see the module docstring (static) · name."""

    params: Params
    init: InitFn = struct.field(pytree_node=False)
    act: ActFn = struct.field(pytree_node=False)
    name: str = struct.field(pytree_node=False, default="agent")


@struct.dataclass
class PLEState:
    """One user's PLE pair z_w, z_l [d_e] and guidance weights u, v [] (stacked: [U, d_e], [U])."""

    z_w: Array
    z_l: Array
    u: Array
    v: Array


@struct.dataclass
class FinetunedState:
    """A user's own parameters (DPO: full U-Net params; LoRA: adapters, see finetuned_eps_builder's
    `merge`) and the state of the inner ε builder (e.g. a PLEState, or None for ε(∅))."""

    params: Params
    inner: Any = None


def ple_states(z_w: Array, z_l: Array, u=0.02, v=0.2) -> PLEState:
    """Stack U users: z_w, z_l [U, d_e]; u, v scalars or [U] -> PLEState with leading [U]."""
    z_w, z_l = jnp.asarray(z_w, jnp.float32), jnp.asarray(z_l, jnp.float32)
    require(z_w.ndim == 2 and z_w.shape == z_l.shape, f"ple_states: z_w, z_l must both be [U, d_e], got {z_w.shape}, {z_l.shape}")
    n = z_w.shape[0]
    fill = lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (n,))
    return PLEState(z_w, z_l, fill(u), fill(v))


def unadapted_states(n_users: int, d_e: int) -> PLEState:
    """PLE states that make ε̂ = ε(∅) (u = 0, v = −1): the pretrained planner, sharing PLE's program."""
    z = jnp.zeros((n_users, d_e))
    return PLEState(z, z, jnp.zeros((n_users,)), jnp.full((n_users,), -1.0))


# ----- ε builders ---------------------------------------------------------------------------------


def null_eps_builder(planner: Planner) -> EpsBuilder:
    """ε(∅): the unconditional model (the 'Diffuser' baseline); the user state is ignored."""
    d_e = planner.cfg.d_e

    def build(params: Params, state: Any) -> EpsFn:
        def eps_fn(x: Array, k: Array) -> Array:
            b = x.shape[0]
            return planner.eps(params, x, k, jnp.zeros((b, d_e)), jnp.zeros((b,), bool))

        return eps_fn

    return build


def ple_eps_builder(planner: Planner) -> EpsBuilder:
    """ε̂ = (1+v)[(1+u) ε(z_w) − u ε(z_l)] − v ε(∅) for one user's PLEState, in one U-Net call on [3B]."""

    def build(params: Params, state: PLEState) -> EpsFn:
        def eps_fn(x: Array, k: Array) -> Array:
            b = x.shape[0]
            zw = jnp.broadcast_to(state.z_w, (b, state.z_w.shape[-1]))
            zl = jnp.broadcast_to(state.z_l, (b, state.z_l.shape[-1]))
            contexts = jnp.concatenate([zw, zl, jnp.zeros_like(zw)], 0)
            use = jnp.concatenate([jnp.ones((2 * b,), bool), jnp.zeros((b,), bool)])
            e = planner.eps(params, jnp.concatenate([x, x, x]), jnp.concatenate([k, k, k]), contexts, use)
            e_w, e_l, e_null = jnp.split(e, 3)
            return combine_guidance(e_w, e_l, e_null, state.u, state.v)

        return eps_fn

    return build


def reward_guided_eps_builder(
    schedule: Schedule,
    reward_fn: Callable[[Any, Array], Array],
    scale: float,
    base: EpsBuilder,
    t_stopgrad: int = 0,
) -> EpsBuilder:
    """Diffuser-style classifier guidance: ε̄ = ε − sqrt(1−ᾱ_k) · scale · ∇_x Σ r(x), none for k < t_stopgrad.

    reward_fn(state, x [B, H, D]) -> [B] (a user's reward model on normalised plans; state = its params);
    base builds the unguided ε (usually null_eps_builder(planner)) and receives the same state.
    """
    ab = schedule.alphas_cumprod

    def build(params: Params, state: Any) -> EpsFn:
        eps0 = base(params, state)

        def eps_fn(x: Array, k: Array) -> Array:
            g = jax.grad(lambda y: reward_fn(state, y).sum())(x)
            w = jnp.sqrt(1.0 - ab[k]) * scale * (k >= t_stopgrad)
            return eps0(x, k) - w[:, None, None] * g

        return eps_fn

    return build


def finetuned_eps_builder(inner: EpsBuilder, merge: Callable[[Params, Params], Params] | None = None) -> EpsBuilder:
    """Per-user finetuned weights (DPO, LoRA): state = FinetunedState(params, inner_state).

    The inner builder runs on merge(shared params, state.params) (default: the user's params replace the
    shared ones entirely; LoRA passes a merge that adds its low-rank deltas).
    """
    merge = merge or (lambda shared, own: own)

    def build(params: Params, state: FinetunedState) -> EpsFn:
        return inner(merge(params, state.params), state.inner)

    return build


# ----- agents -------------------------------------------------------------------------------------


@struct.dataclass
class PlanCarry:
    """The plan being executed, [B, H, D] normalised (replaced every `replan_every` steps)."""

    plan: Array


def _planning_agent(
    planner: Planner,
    params: Params,
    normalizer: Normalizer,
    plan_rows: Callable[[Params, Any, Array, Array, Array], Array],
    replan_every: int,
    name: str,
) -> Agent:
    """Receding horizon around plan_rows(params, state, x_cond [B, D], t, keys [B]) -> plans [B, H, D]."""
    cfg = planner.cfg
    s, a_dim, d, h = cfg.obs_dim, cfg.act_dim, cfg.transition_dim, cfg.horizon
    joint = cfg.variant == "joint"
    limit = h if joint else h - 1
    require(1 <= replan_every <= limit,
            f"replan_every must be in [1, {limit}] for horizon {h} ({cfg.variant} variant), got {replan_every}")
    obs_norm = normalizer.slice(0, s)
    act_norm = normalizer.slice(s, s + a_dim)

    def init(params: Params, state: Any, obs: Array) -> PlanCarry:
        return PlanCarry(jnp.zeros((obs.shape[0], h, d), jnp.float32))

    def act(params: Params, state: Any, carry: PlanCarry, obs: Array, t: Array, keys: Array) -> tuple[Array, PlanCarry]:
        x = obs_norm.normalize(obs)
        b = obs.shape[0]
        j = t % replan_every
        x_cond = jnp.concatenate([x, jnp.zeros((b, d - s))], -1) if joint else x
        if replan_every == 1:  # static: no conditional in the program (on GPU a cond syncs its predicate to the host)
            plan = plan_rows(params, state, x_cond, t, keys)
        else:
            plan = jax.lax.cond(j == 0, lambda: plan_rows(params, state, x_cond, t, keys), lambda: carry.plan)
        if joint:
            a = plan[:, j, s:]
        else:
            a = planner.inverse(params, x, plan[:, j + 1, :s])
        return act_norm.unnormalize(a), PlanCarry(plan)

    return Agent(params=params, init=init, act=act, name=name)


def diffusion_agent(
    planner: Planner,
    params: Params,
    schedule: Schedule,
    sample_cfg: SampleConfig,
    normalizer: Normalizer,
    eps_fn_builder: EpsBuilder,
    replan_every: int = 1,
    clip: bool | None = None,
    name: str = "diffusion",
) -> Agent:
    """Receding-horizon diffusion planner: every `replan_every` steps sample a plan per episode row
    conditioned on the current (normalised) state; act with the plan's action at that offset (joint
    variant) or inverse dynamics from the current state to the planned next state (states variant).

    Each row is sampled with its own key fold_in(keys[r], t) (vmapped over rows; the U-Net still runs as
    one batched call). clip (default: normalizer.bounded) bounds x̂_0 to [−1, 1].
    """
    sample_cfg = sample_cfg.validate()
    cfg = planner.cfg
    clip = normalizer.bounded if clip is None else clip

    def plan_rows(params: Params, state: Any, x_cond: Array, t: Array, keys: Array) -> Array:
        eps_fn = eps_fn_builder(params, state)

        def one(key: PRNGKey, xc: Array) -> Array:
            return sample(eps_fn, schedule, sample_cfg, jax.random.fold_in(key, t), xc[None], cfg.horizon, cfg.obs_dim, clip=clip)[0]

        return jax.vmap(one)(keys, x_cond)

    return _planning_agent(planner, params, normalizer, plan_rows, replan_every, name)


def policy_agent(act_fn: Callable, stateful: bool = False, params: Params = None, name: str = "policy") -> Agent:
    """A plain policy: act_fn(obs [B, S] env units, key) -> action [B, A] env units (e.g. IQL).

    stateful=True: act_fn(state, obs, key) with the user's state (e.g. per-user IQL params [U, ...]).
    params (optional) are passed first: act_fn(params, [state,] obs, key). Rows get their own keys.
    """

    def call(params, state, obs, key):
        args = (() if params is None else (params,)) + ((state,) if stateful else ())
        return act_fn(*args, obs, key)

    def init(params: Params, state: Any, obs: Array) -> None:
        return None

    def act(params: Params, state: Any, carry: None, obs: Array, t: Array, keys: Array) -> tuple[Array, None]:
        one = lambda o, k: call(params, state, o[None], jax.random.fold_in(k, t))[0]
        return jax.vmap(one)(obs, keys), None

    return Agent(params=params, init=init, act=act, name=name)
