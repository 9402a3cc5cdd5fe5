"""Implicit Q-Learning (Kostrikov, Nair & Levine, ICLR 2022) on an offline transition dataset.

Settings of IQL's MuJoCo locomotion config (ikostrikov/implicit_q_learning `configs/mujoco_config.py`,
also what PreferenceTransformer's `train_offline.py` runs): Adam 3e-4 for actor, critic and value,
MLPs (256, 256) with ReLU and orthogonal(√2) initialisation, γ = 0.99, expectile τ = 0.7, inverse
temperature β = 3.0, soft target update 0.005, batch 256, the actor's learning rate cosine-decayed to 0
over the run. Per step, in IQL's order:

1. value:  L_V = E |τ − 1(u < 0)| u²,  u = min(Q₁, Q₂)_target(s, a) − V(s)       (expectile regression)
2. actor:  L_π = −E[min(exp(β (Q_target(s, a) − V(s))), 100) · log π(a | s)]    (advantage-weighted regression)
3. critic: L_Q = E (Q₁(s, a) − y)² + (Q₂(s, a) − y)²,  y = r + γ · mask · V(s')
4. target: Q_target ← 0.005 · Q + 0.995 · Q_target

policy="gaussian" (IQL's locomotion actor): N(tanh(μ(s)), diag exp(log σ)) with a state-independent
log σ clipped to [−5, 2] (tanh on the mean, not a squashed distribution), evaluated at its mean, as IQL's
`evaluate` does with temperature 0. policy="deterministic": a_π = tanh(μ(s)) and the AWR term becomes
the weighted squared error exp(β A) ‖a_π − a‖². The Gaussian log-density is written out (one line)
rather than pulling in distrax / tensorflow-probability for it.

Observations go in unnormalised (IQL does not normalise them on locomotion); rewards are whatever the
caller gives (PT+IQL: `preference_transformer.normalize_rewards`). Training is one compiled program
(init + outer lax.scan over chunks); `train_iql_users` vmaps it over users who share the transitions
but not the rewards. The whole PT + IQL baseline (PT, relabelling, normalisation, IQL) is one pipeline:
baselines.methods.PTIQLMethod.adapt.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, Literal

import jax
import jax.numpy as jnp
import numpy as np
import flax.linen as nn
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from ple_jax import rng
from ple_jax.data.episodes import Episodes
from ple_jax.errors import require
from ple_jax.types import Array, Metrics, Params, PRNGKey

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


@struct.dataclass
class IQLConfig:
    """IQL sizes (static) and hyper-parameters (traced). Defaults: IQL's MuJoCo locomotion config."""

    hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(256, 256))
    batch_size: int = struct.field(pytree_node=False, default=256)
    chunk_size: int = struct.field(pytree_node=False, default=1000)
    policy: Literal["gaussian", "deterministic"] = struct.field(pytree_node=False, default="gaussian")
    actor_cosine: bool = struct.field(pytree_node=False, default=True)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    value_lr: float = 3e-4
    discount: float = 0.99
    expectile: float = 0.7
    temperature: float = 3.0
    tau: float = 0.005
    max_weight: float = 100.0

    def validate(self) -> "IQLConfig":
        require(len(self.hidden) >= 1 and all(int(h) > 0 for h in self.hidden), f"iql.hidden must be positive layer sizes, got {self.hidden}")
        require(self.batch_size > 0 and self.chunk_size > 0, f"iql: batch_size and chunk_size must be > 0, got {self.batch_size}, {self.chunk_size}")
        require(self.policy in ("gaussian", "deterministic"), f"iql.policy must be 'gaussian' or 'deterministic', got {self.policy!r}")
        for name in ("actor_lr", "critic_lr", "value_lr", "temperature", "max_weight"):
            require(float(getattr(self, name)) > 0, f"iql.{name} must be > 0, got {getattr(self, name)}")
        require(0.0 <= float(self.discount) <= 1.0, f"iql.discount must be in [0, 1], got {self.discount}")
        require(0.0 < float(self.expectile) < 1.0, f"iql.expectile must be in (0, 1), got {self.expectile}")
        require(0.0 < float(self.tau) <= 1.0, f"iql.tau must be in (0, 1], got {self.tau}")
        return self


# ----------------------------------------------------------------------------------------------------
# data


@struct.dataclass
class Transitions:
    """N transitions: observations, next_observations [N, S] · actions [N, A] · rewards [N] ·
    masks [N] (0 where s' is terminal: no bootstrap; 1 otherwise)."""

    observations: Array
    actions: Array
    rewards: Array
    next_observations: Array
    masks: Array

    @property
    def size(self) -> int:
        return int(self.rewards.shape[-1])


def episodes_to_transitions(episodes: Episodes, terminated=None, rewards=None, clip_actions: float = 1.0 - 1e-5) -> Transitions:
    """Padded episodes -> flat transitions (host-side, numpy), as d4rl.qlearning_dataset builds them.

    Step t of an episode of length n gives (s_t, a_t, r_t, s_{t+1}, mask 1) for t < n − 1. The last step
    is kept with mask 0 when terminated[e] (no bootstrap: its s' is never used) and dropped otherwise
    (a timeout, or an open end: no next observation is known). terminated [E] bool (default all
    False); rewards [E, L] overrides episodes.rewards (e.g. PT's relabelled rewards). Actions are
    clipped to ±clip_actions as IQL's D4RL loader does.
    """
    obs = np.asarray(episodes.observations, np.float32)
    act = np.asarray(episodes.actions, np.float32)
    rew = np.asarray(episodes.rewards if rewards is None else rewards, np.float32)
    e, l = obs.shape[:2]
    require(rew.shape == (e, l), f"transitions: rewards must be [E, L]={(e, l)}, got {rew.shape}")
    lengths = np.asarray(episodes.lengths)
    term = np.zeros(e, bool) if terminated is None else np.asarray(terminated, bool)
    require(term.shape == (e,), f"transitions: terminated must be [E]={e}, got {term.shape}")
    t = np.arange(l)[None, :]
    inner = t < lengths[:, None] - 1
    last = (t == lengths[:, None] - 1) & term[:, None]
    keep = inner | last
    require(bool(keep.any()), "transitions: no transition (every episode has < 2 steps and none terminated)")
    next_obs = np.concatenate([obs[:, 1:], obs[:, -1:]], axis=1)
    next_obs = np.where(last[..., None], obs, next_obs)  # terminal s' is masked out; keep something finite
    return Transitions(
        observations=jnp.asarray(obs[keep]),
        actions=jnp.asarray(np.clip(act[keep], -clip_actions, clip_actions)),
        rewards=jnp.asarray(rew[keep]),
        next_observations=jnp.asarray(next_obs[keep]),
        masks=jnp.asarray((~last[keep]).astype(np.float32)),
    )


def transition_rewards(episodes: Episodes, rewards: Array, terminated=None) -> Array:
    """rewards [..., E, L] -> [..., N] in the order `episodes_to_transitions` lays transitions out
    (for per-user rewards over shared transitions, e.g. `train_iql_users`)."""
    lengths = np.asarray(episodes.lengths)
    e, l = np.asarray(episodes.mask).shape
    term = np.zeros(e, bool) if terminated is None else np.asarray(terminated, bool)
    t = np.arange(l)[None, :]
    keep = (t < lengths[:, None] - 1) | ((t == lengths[:, None] - 1) & term[:, None])
    ei, ti = np.nonzero(keep)
    return jnp.asarray(rewards)[..., ei, ti]


# ----------------------------------------------------------------------------------------------------
# networks


def _init(scale: float = math.sqrt(2.0)):
    return nn.initializers.orthogonal(scale)


class MLP(nn.Module):
    hidden: tuple[int, ...]
    out: int

    @nn.compact
    def __call__(self, x: Array) -> Array:
        for h in self.hidden:
            x = nn.relu(nn.Dense(h, kernel_init=_init())(x))
        return nn.Dense(self.out, kernel_init=_init())(x)


class Actor(nn.Module):
    """obs [..., S] -> (mean action tanh(μ(s)) [..., A], log σ [A])."""

    hidden: tuple[int, ...]
    act_dim: int

    @nn.compact
    def __call__(self, obs: Array) -> tuple[Array, Array]:
        mean = jnp.tanh(MLP(self.hidden, self.act_dim)(obs))
        log_std = self.param("log_std", nn.initializers.zeros, (self.act_dim,))
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class DoubleCritic(nn.Module):
    """(obs [..., S], act [..., A]) -> (Q₁, Q₂) [2, ...]."""

    hidden: tuple[int, ...]

    @nn.compact
    def __call__(self, obs: Array, act: Array) -> Array:
        x = jnp.concatenate([obs, act], -1)
        return jnp.stack([MLP(self.hidden, 1, name=f"q{i}")(x)[..., 0] for i in (1, 2)])


class Value(nn.Module):
    """obs [..., S] -> V(s) [...]."""

    hidden: tuple[int, ...]

    @nn.compact
    def __call__(self, obs: Array) -> Array:
        return MLP(self.hidden, 1)(obs)[..., 0]


def gaussian_log_prob(mean: Array, log_std: Array, x: Array) -> Array:
    """log N(x; mean, diag exp(2 log_std)) summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi), axis=-1)


def expectile_loss(diff: Array, expectile: Array) -> Array:
    """|τ − 1(diff < 0)| · diff² (elementwise)."""
    return jnp.where(diff > 0, expectile, 1.0 - expectile) * diff**2


# ----------------------------------------------------------------------------------------------------
# training


@struct.dataclass
class IQLState:
    """Trained IQL networks (Flax variables; a leading [U] axis for several users). obs_dim/act_dim/hidden/
    policy are static so `iql_act_fn` can rebuild the actor."""

    step: Array
    actor: Params
    critic: Params
    target_critic: Params
    value: Params
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)
    hidden: tuple[int, ...] = struct.field(pytree_node=False)
    policy: str = struct.field(pytree_node=False)


def orthogonal_tree(key: PRNGKey, shapes: Params, scale: float = math.sqrt(2.0)) -> Params:
    """IQL's initialisation (every kernel orthogonal(√2), biases and log σ zero) for a params tree shaped
    like `shapes`, from ONE random-bits call and one QR per kernel. Flax's orthogonal initializer per
    kernel would be one threefry instance each, and XLA:CPU compiles those slowly (ple_jax.rng;
    here init_iql's compile went from 29 s to a few seconds on the shared 2-core CPU)."""

    def kernel(z: Array, shape: tuple[int, ...]) -> Array:
        rows, cols = shape
        q, r = jnp.linalg.qr(z.reshape(max(rows, cols), min(rows, cols)))
        q = q * jnp.sign(jnp.diagonal(r))[None, :]
        return scale * (q if rows >= cols else q.T)

    return rng.init_kernels(key, shapes, kernel)


def init_iql(cfg: IQLConfig, obs_dim: int, act_dim: int, key: PRNGKey) -> IQLState:
    """Fresh networks (target critic = critic); jittable."""
    o, a = jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim))
    k0 = jax.random.PRNGKey(0)
    shapes = jax.eval_shape(lambda: {
        "actor": Actor(cfg.hidden, act_dim).init(k0, o),
        "critic": DoubleCritic(cfg.hidden).init(k0, o, a),
        "value": Value(cfg.hidden).init(k0, o),
    })
    p = orthogonal_tree(key, shapes)
    return IQLState(
        step=jnp.zeros((), jnp.int32), actor=p["actor"], critic=p["critic"],
        target_critic=jax.tree_util.tree_map(lambda x: x + 0.0, p["critic"]), value=p["value"],
        obs_dim=obs_dim, act_dim=act_dim, hidden=tuple(cfg.hidden), policy=cfg.policy,
    )


@struct.dataclass
class _Carry:
    """Scan carry: each network's parameters raveled into one vector, and their Adam states.

    One fused Adam update per network instead of one per parameter leaf, for compile time on XLA:CPU
    (the same change took the Preference Transformer's train step from 25.7 s to 14.3 s of compile here)."""

    step: Array
    actor: Array
    critic: Array
    target_critic: Array
    value: Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    value_opt: optax.OptState


def _optimizers(cfg: IQLConfig, n_steps: int):
    actor_lr = optax.cosine_decay_schedule(cfg.actor_lr, n_steps) if cfg.actor_cosine else cfg.actor_lr
    return optax.adam(actor_lr), optax.adam(cfg.critic_lr), optax.adam(cfg.value_lr)


def _losses(cfg: IQLConfig, init: IQLState):
    """Unravel functions and the three IQL losses over raveled parameter vectors."""
    _, un_a = ravel_pytree(init.actor)
    _, un_c = ravel_pytree(init.critic)
    _, un_v = ravel_pytree(init.value)
    actor_net, critic_net, value_net = Actor(init.hidden, init.act_dim), DoubleCritic(init.hidden), Value(init.hidden)
    q_fn = lambda th, o, a: critic_net.apply(un_c(th), o, a)
    v_fn = lambda th, o: value_net.apply(un_v(th), o)
    pi_fn = lambda th, o: actor_net.apply(un_a(th), o)
    return (un_a, un_c, un_v), q_fn, v_fn, pi_fn


def _update(cfg: IQLConfig, policy: str, fns, opts, st: _Carry, batch: Transitions) -> tuple[_Carry, Metrics]:
    """One IQL step on a batch [B]: value, then actor, then critic, then target (IQL's order)."""
    _, q_fn, v_fn, pi_fn = fns
    opt_a, opt_c, opt_v = opts
    q_target = q_fn(st.target_critic, batch.observations, batch.actions).min(0)

    def value_loss(th):
        v = v_fn(th, batch.observations)
        return expectile_loss(q_target - v, cfg.expectile).mean(), v

    (l_v, v), g_v = jax.value_and_grad(value_loss, has_aux=True)(st.value)
    up_v, value_opt = opt_v.update(g_v, st.value_opt, st.value)
    value = st.value + up_v

    adv = q_target - v_fn(value, batch.observations)
    weight = jnp.minimum(jnp.exp(adv * cfg.temperature), cfg.max_weight)

    def actor_loss(th):
        mean, log_std = pi_fn(th, batch.observations)
        if policy == "gaussian":
            return -(weight * gaussian_log_prob(mean, log_std, batch.actions)).mean()
        return (weight * ((mean - batch.actions) ** 2).sum(-1)).mean()

    l_pi, g_a = jax.value_and_grad(actor_loss)(st.actor)
    up_a, actor_opt = opt_a.update(g_a, st.actor_opt, st.actor)

    y = batch.rewards + cfg.discount * batch.masks * v_fn(value, batch.next_observations)

    def critic_loss(th):
        q = q_fn(th, batch.observations, batch.actions)
        return ((q - y[None]) ** 2).sum(0).mean(), q

    (l_q, q), g_c = jax.value_and_grad(critic_loss, has_aux=True)(st.critic)
    up_c, critic_opt = opt_c.update(g_c, st.critic_opt, st.critic)
    critic = st.critic + up_c
    target = cfg.tau * critic + (1.0 - cfg.tau) * st.target_critic

    metrics = {
        "iql/value_loss": l_v, "iql/actor_loss": l_pi, "iql/critic_loss": l_q,
        "iql/v": v.mean(), "iql/q": q.mean(), "iql/adv": adv.mean(), "iql/weight": weight.mean(),
        "iql/actor_grad_norm": jnp.linalg.norm(g_a), "iql/critic_grad_norm": jnp.linalg.norm(g_c),
    }
    new = _Carry(st.step + 1, st.actor + up_a, critic, target, value, actor_opt, critic_opt, value_opt)
    return new, metrics


def _print_progress(chunk, n_chunks: int, metrics: Metrics) -> None:
    vals = " ".join(f"{k.split('/')[-1]}={np.asarray(v).mean():.4g}" for k, v in sorted(metrics.items()))
    print(f"[iql] chunk {int(np.asarray(chunk).max()) + 1}/{n_chunks} {vals}", flush=True)


def _iql_train(cfg: IQLConfig, data: Transitions, key: PRNGKey, n_steps: int, progress: bool = False) -> tuple[IQLState, Metrics]:
    """Init + n_steps IQL steps in one program (outer lax.scan over chunks); step i samples its batch
    uniformly with replacement from fold_in(k_train, i). Returns (state, chunk-mean metrics [n_chunks])."""
    k_init, k_train = jax.random.split(key)
    init = init_iql(cfg, data.observations.shape[-1], data.actions.shape[-1], k_init)
    fns = _losses(cfg, init)
    opts = _optimizers(cfg, n_steps)
    flat = [ravel_pytree(p)[0] for p in (init.actor, init.critic, init.target_critic, init.value)]
    carry = _Carry(init.step, *flat, opts[0].init(flat[0]), opts[1].init(flat[1]), opts[2].init(flat[3]))
    n = data.rewards.shape[0]
    n_chunks = n_steps // cfg.chunk_size

    def step(st: _Carry, _):
        idx = jax.random.randint(jax.random.fold_in(k_train, st.step), (cfg.batch_size,), 0, n)
        return _update(cfg, init.policy, fns, opts, st, jax.tree_util.tree_map(lambda x: x[idx], data))

    def chunk(st: _Carry, c):
        st, metrics = jax.lax.scan(step, st, None, length=cfg.chunk_size)
        metrics = jax.tree_util.tree_map(jnp.mean, metrics)
        if progress:
            jax.debug.callback(functools.partial(_print_progress, n_chunks=n_chunks), c, metrics)
        return st, metrics

    carry, metrics = jax.lax.scan(chunk, carry, jnp.arange(n_chunks))
    (un_a, un_c, un_v) = fns[0]
    state = init.replace(step=carry.step, actor=un_a(carry.actor), critic=un_c(carry.critic),
                         target_critic=un_c(carry.target_critic), value=un_v(carry.value))
    return state, metrics


_iql_train_jit = jax.jit(_iql_train, static_argnames=("n_steps", "progress"))


def _iql_train_users(cfg, data, rewards, keys, n_steps, progress=False):
    return jax.vmap(lambda r, k: _iql_train(cfg, data.replace(rewards=r), k, n_steps, progress))(rewards, keys)


_iql_train_users_jit = jax.jit(_iql_train_users, static_argnames=("n_steps", "progress"))


def _check(cfg: IQLConfig, data: Transitions, n_steps: int) -> None:
    require(n_steps > 0 and n_steps % cfg.chunk_size == 0, f"iql: n_steps={n_steps} must be a positive multiple of iql.chunk_size={cfg.chunk_size}")
    o, a, o2 = data.observations, data.actions, data.next_observations
    require(o.ndim == 2 and a.ndim == 2 and o2.shape == o.shape,
            f"iql transitions: observations/next_observations must be [N, S] and actions [N, A], got {o.shape}, {o2.shape}, {a.shape}")
    n = o.shape[0]
    require(n > 0, "iql transitions: empty dataset")
    require(a.shape[0] == n and data.masks.shape == (n,), f"iql transitions: actions {a.shape} and masks {data.masks.shape} must have N={n} rows")
    for name in ("observations", "actions", "next_observations", "masks"):
        require(bool(np.isfinite(np.asarray(getattr(data, name))).all()), f"iql transitions: {name} has NaN/inf values")


def train_iql(cfg: IQLConfig, transitions: Transitions, key: PRNGKey, n_steps: int, progress: bool = False,
              history: dict | None = None) -> IQLState:
    """Train IQL for n_steps (a multiple of cfg.chunk_size) as one compiled program; returns IQLState.

    transitions: Transitions [N] (see episodes_to_transitions). progress: print one line per chunk.
    history: if a dict is given, it receives the chunk-mean metrics {"iql/...": [n_chunks]}.
    """
    cfg = cfg.validate()
    _check(cfg, transitions, n_steps)
    require(transitions.rewards.shape == transitions.masks.shape, f"iql transitions: rewards must be [N]={transitions.masks.shape}, got {transitions.rewards.shape}")
    require(bool(np.isfinite(np.asarray(transitions.rewards)).all()), "iql transitions: rewards has NaN/inf values")
    state, metrics = _iql_train_jit(cfg, transitions, key, n_steps=n_steps, progress=progress)
    if history is not None:
        history.update({k: np.asarray(v) for k, v in metrics.items()})
    return state


def train_iql_users(cfg: IQLConfig, transitions: Transitions, rewards: Array, keys: Array, n_steps: int,
                    progress: bool = False, history: dict | None = None) -> IQLState:
    """U IQL agents in one vmapped program: shared transitions, per-user rewards [U, N], keys [U].

    Agent u equals `train_iql` on transitions with rewards[u] and key keys[u]. Returns IQLState with a
    leading [U] axis on every array (history entries [n_chunks, U]).
    """
    cfg = cfg.validate()
    _check(cfg, transitions, n_steps)
    rewards = jnp.asarray(rewards, jnp.float32)
    require(rewards.ndim == 2 and rewards.shape[1] == transitions.size, f"iql: rewards must be [U, N={transitions.size}], got {rewards.shape}")
    require(keys.shape[0] == rewards.shape[0], f"iql: {keys.shape[0]} keys for {rewards.shape[0]} users")
    require(bool(np.isfinite(np.asarray(rewards)).all()), "iql: rewards has NaN/inf values")
    state, metrics = _iql_train_users_jit(cfg, transitions, rewards, keys, n_steps=n_steps, progress=progress)
    if history is not None:
        history.update({k: np.moveaxis(np.asarray(v), 0, 1) for k, v in metrics.items()})
    return state


# ----------------------------------------------------------------------------------------------------
# acting


def iql_actions(state: IQLState, obs: Array, key: PRNGKey | None = None, deterministic: bool = True) -> Array:
    """obs [..., S] in env units -> actions [..., A] in [−1, 1]: the actor's mean (IQL's evaluation), or
    a sample of N(mean, σ²) clipped to [−1, 1] when deterministic=False (gaussian policy only)."""
    mean, log_std = Actor(state.hidden, state.act_dim).apply(state.actor, obs)
    if deterministic or state.policy == "deterministic":
        return mean
    return jnp.clip(mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape), -1.0, 1.0)


def iql_act_fn(state: IQLState, deterministic: bool = True) -> Callable[[Array, PRNGKey], Array]:
    """-> act_fn(obs [B, S], key) -> action [B, A], the form evaluate's `policy_agent` takes (pure,
    jittable; for U users vmap `iql_actions` over a state with leading [U])."""

    def act_fn(obs: Array, key: PRNGKey) -> Array:
        return iql_actions(state, obs, key, deterministic)

    return act_fn


def iql_q(state: IQLState, obs: Array, act: Array) -> Array:
    """min(Q₁, Q₂)(s, a) [...] of the trained critic (diagnostics, tests)."""
    return DoubleCritic(state.hidden).apply(state.critic, obs, act).min(0)


def iql_value(state: IQLState, obs: Array) -> Array:
    """V(s) [...] (diagnostics, tests)."""
    return Value(state.hidden).apply(state.value, obs)


__all__ = [
    "IQLConfig",
    "IQLState",
    "Transitions",
    "episodes_to_transitions",
    "transition_rewards",
    "init_iql",
    "orthogonal_tree",
    "train_iql",
    "train_iql_users",
    "iql_actions",
    "iql_act_fn",
    "iql_q",
    "iql_value",
    "gaussian_log_prob",
    "expectile_loss",
]
