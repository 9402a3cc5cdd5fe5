"""Receding-horizon planning in MJX: every env step (or every `replan_every` steps) sample plans
conditioned on the current state, act, step the physics; all episodes in one `lax.scan`.

One interface for every method: a `PlanFn(key, x_cond [B, D']) -> plans [B, H, D]` in normalised
space. `ple_plan_fn` builds it for PLE pairs (the unadapted planner is the row-wise special case
u = 0, v = −1, which turns ε̂ into ε(∅), so adapted and unadapted rows share one compiled program).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from ple_jax.config import SampleConfig
from ple_jax.data.normalization import Normalizer
from ple_jax.diffusion.sampling import ple_guided_eps, sample
from ple_jax.diffusion.schedule import Schedule
from ple_jax.models.planner import Planner
from ple_jax.types import Array, Params, PRNGKey

PlanFn = Callable[[PRNGKey, Array], Array]


def ple_plan_fn(
    planner: Planner, params: Params, schedule: Schedule, cfg: SampleConfig, z_w: Array, z_l: Array, u: Array, v: Array, clip: bool = True
) -> PlanFn:
    """Plans for B rows with their own z_w, z_l [B, d_e] and u, v [B]."""
    h, s = planner.cfg.horizon, planner.cfg.obs_dim

    def plan(key: PRNGKey, x_cond: Array) -> Array:
        eps = ple_guided_eps(planner, params, z_w, z_l, u, v)
        return sample(eps, schedule, cfg, key, x_cond, h, s, clip=clip)

    return plan


def unadapted_weights(n: int) -> tuple[Array, Array]:
    """(u, v) rows that make ε̂ = ε(∅): the pretrained planner with no user information."""
    return jnp.zeros((n,)), jnp.full((n,), -1.0)


class Rollout(NamedTuple):
    """Per step t of B episodes: obs [T, B, S] (before acting), actions [T, B, A], rewards [T, B],
    alive [T, B] (False after termination), nan_actions [B] (steps whose action was not finite)."""

    obs: Array
    actions: Array
    rewards: Array
    alive: Array
    nan_actions: Array


@struct.dataclass
class _Carry:
    env_state: object
    plan: Array
    alive: Array
    nan_count: Array


def make_rollout(env, planner: Planner, normalizer: Normalizer, n_steps: int, replan_every: int = 1):
    """-> rollout(plan_fn, key, reset_keys [B]) -> Rollout. env: a Brax Env (no auto-reset: a
    terminated episode stays masked). Actions are clipped to [−1, 1]; non-finite ones are replaced
    by 0 and counted. Jittable with plan_fn closed over (build it inside the jitted function).
    """
    s, a_dim = planner.cfg.obs_dim, planner.cfg.act_dim
    obs_norm = normalizer.slice(0, s)
    act_norm = normalizer.slice(s, s + a_dim)
    joint = planner.cfg.variant == "joint"

    def rollout(plan_fn: PlanFn, params: Params, key: PRNGKey, reset_keys: Array) -> Rollout:
        states = jax.vmap(env.reset)(reset_keys)
        b = reset_keys.shape[0]
        d = planner.cfg.transition_dim
        init = _Carry(states, jnp.zeros((b, planner.cfg.horizon, d)), jnp.ones((b,), bool), jnp.zeros((b,), jnp.int32))

        def body(carry: _Carry, t):
            obs = carry.env_state.obs
            x = obs_norm.normalize(obs)
            j = t % replan_every
            x_cond = jnp.concatenate([x, jnp.zeros((b, d - s))], -1) if joint else x
            plan = jax.lax.cond(j == 0, lambda: plan_fn(jax.random.fold_in(key, t), x_cond), lambda: carry.plan)
            if joint:
                a = plan[:, j, s:]
            else:
                a = planner.inverse(params, x, plan[:, j + 1, :s])
            a = jnp.clip(act_norm.unnormalize(a), -1.0, 1.0)
            finite = jnp.isfinite(a).all(-1)
            a = jnp.where(finite[:, None], a, 0.0)
            nxt = jax.vmap(env.step)(carry.env_state, a)
            alive_next = carry.alive & (nxt.done == 0)
            out = (obs, a, nxt.reward * carry.alive, carry.alive)
            return _Carry(nxt, plan, alive_next, carry.nan_count + (~finite & carry.alive)), out

        final, (obs, act, rew, alive) = jax.lax.scan(body, init, jnp.arange(n_steps))
        return Rollout(obs, act, rew, alive, final.nan_count)

    if replan_every < 1 or replan_every >= planner.cfg.horizon:
        raise ValueError(f"replan_every must be in [1, horizon-1={planner.cfg.horizon - 1}], got {replan_every}")
    return rollout
