"""Simulated users whose preference is not the task reward.

A user scores a segment through its FEATURES φ = features_fn(obs [.., H, S], act [.., H, A]) -> [.., F]
(any jittable function; `observations` may be any per-step array, e.g. qpos), with utility

    u(φ) = Σ_f w_f φ_f − Σ_f b_f · dist(φ_f, [lo_f, hi_f]),   dist(x, [lo, hi]) = max(lo − x, 0) + max(x − hi, 0)

so "high torso" is w = +1 on a height feature, "low energy" w = −1 on an energy feature, and "forward speed
in [a, b]" is b = 1 with the band [a, b] on a speed feature (utility 0 inside the band, falling linearly
outside). Pairs are answered with Bradley–Terry noise of temperature T:

    P(1 ≻ 2) = σ((u_1 − u_2) / T),     label ~ Bernoulli(P)  (1.0: segment 1 preferred).

T = 0 is the deterministic limit: label 1.0 / 0.0 by the sign of u_1 − u_2, and 0.5 ("can't tell", ignored
by preference inversion) on an exact tie. Every field of `SimulatedUser` may carry a leading [U] axis
(`stack_users`); `answer_users` vmaps over it, with user u's noise drawn from fold_in(key, user_ids[u]) so a
user's labels do not depend on who else is in the batch.

Feature indices for gym/gymnasium locomotion observations (exclude_current_positions_from_observation, the
default: obs = [qpos[1:], qvel]): torso height obs[0] (all three tasks), forward velocity obs[5] (hopper),
obs[8] (walker2d, halfcheetah).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import jax
import jax.numpy as jnp
from flax import struct

from ple_jax.data.episodes import gather_segments
from ple_jax.data.labels import PreferenceLabels
from ple_jax.data.teacher import QueryPairs
from ple_jax.errors import require
from ple_jax.tasks import REGISTRY
from ple_jax.types import Array, PRNGKey

FeatureFn = Callable[[Array, Array], Array]
"""segment_obs [..., H, S], segment_act [..., H, A] -> features [..., F]."""

# each task's `height` and `forward_velocity` indices (ple_jax.tasks): hopper, walker2d, halfcheetah
LOCOMOTION_INDICES: dict[str, dict[str, int]] = {
    t.name: {"height": t.height, "forward_velocity": t.forward_velocity} for t in REGISTRY.values() if t.forward_velocity is not None
}


@struct.dataclass
class SimulatedUser:
    """weights [F] · low, high [F] (band; ±inf = unbounded) · band_weights [F] · temperature [] (T ≥ 0).

    Stacked users carry a leading [U] axis on every field.
    """

    weights: Array
    low: Array
    high: Array
    band_weights: Array
    temperature: Array

    @property
    def num_features(self) -> int:
        return int(self.weights.shape[-1])


def linear_user(weights, temperature: float = 0.0) -> SimulatedUser:
    """u = w · φ (e.g. w = [0, 1, 0] on [speed, height, energy] for "high torso")."""
    w = jnp.asarray(weights, jnp.float32)
    require(w.ndim == 1, f"linear_user: weights must be [F], got shape {w.shape}")
    require(temperature >= 0, f"linear_user: temperature must be >= 0, got {temperature}")
    inf = jnp.full_like(w, jnp.inf)
    return SimulatedUser(w, -inf, inf, jnp.zeros_like(w), jnp.asarray(temperature, jnp.float32))


def band_user(num_features: int, index: int, low: float, high: float, temperature: float = 0.0, scale: float = 1.0) -> SimulatedUser:
    """u = −scale · dist(φ_index, [low, high]): e.g. "forward speed in [1, 2]" (0 inside the band)."""
    require(0 <= index < num_features, f"band_user: index {index} outside [0, {num_features})")
    require(low <= high, f"band_user: low={low} must be <= high={high}")
    require(temperature >= 0 and scale > 0, "band_user: temperature must be >= 0 and scale > 0")
    lo = np.full(num_features, -np.inf, np.float32)
    hi = np.full(num_features, np.inf, np.float32)
    b = np.zeros(num_features, np.float32)
    lo[index], hi[index], b[index] = low, high, scale
    return SimulatedUser(
        jnp.zeros(num_features, jnp.float32), jnp.asarray(lo), jnp.asarray(hi), jnp.asarray(b), jnp.asarray(temperature, jnp.float32)
    )


def stack_users(users: Sequence[SimulatedUser]) -> SimulatedUser:
    """U single users -> one SimulatedUser with a leading [U] axis."""
    require(len(users) > 0, "stack_users: no users")
    require(len({u.num_features for u in users}) == 1, "stack_users: users disagree on the number of features")
    return jax.tree.map(lambda *x: jnp.stack(x), *users)


def utility(user: SimulatedUser, phi: Array) -> Array:
    """One user, features [..., F] -> utility [...]."""
    dist = jnp.maximum(user.low - phi, 0.0) + jnp.maximum(phi - user.high, 0.0)
    return (phi * user.weights).sum(-1) - (dist * user.band_weights).sum(-1)


def preference_probability(user: SimulatedUser, phi_1: Array, phi_2: Array) -> Array:
    """One user, features [N, F] twice -> P(1 ≻ 2) [N]; at T = 0 the step function (0.5 on ties)."""
    d = utility(user, phi_1) - utility(user, phi_2)
    t = user.temperature
    soft = jax.nn.sigmoid(d / jnp.where(t > 0, t, 1.0))
    hard = jnp.where(d > 0, 1.0, jnp.where(d < 0, 0.0, 0.5))
    return jnp.where(t > 0, soft, hard)


def answer(key: PRNGKey, user: SimulatedUser, phi_1: Array, phi_2: Array) -> Array:
    """One user's labels [N] in {0, 1} (T > 0: Bernoulli draws; T = 0: deterministic, 0.5 on ties)."""
    p = preference_probability(user, phi_1, phi_2)
    draw = (jax.random.uniform(key, p.shape) < p).astype(jnp.float32)
    return jnp.where(user.temperature > 0, draw, p)


def answer_users(key: PRNGKey, users: SimulatedUser, phi_1: Array, phi_2: Array, user_ids: Array | None = None) -> Array:
    """Stacked users [U] label the same pairs: features [N, F] twice -> labels [U, N]; jittable.

    user_ids [U] int (default arange(U)) seed each user's noise via fold_in(key, id).
    """
    u = users.weights.shape[0]
    ids = jnp.arange(u) if user_ids is None else jnp.asarray(user_ids)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(ids)
    return jax.vmap(answer, in_axes=(0, 0, None, None))(keys, users, phi_1, phi_2)


def expected_accuracy(user: SimulatedUser, phi_1: Array, phi_2: Array) -> Array:
    """Analytic probability [] that a label agrees with the true utility order, over pairs with u_1 ≠ u_2.

    For one pair it is σ(|u_1 − u_2| / T) (1 at T = 0).
    """
    d = utility(user, phi_1) - utility(user, phi_2)
    p = preference_probability(user, phi_1, phi_2)
    agree = jnp.where(d > 0, p, 1.0 - p)
    decided = d != 0
    return (agree * decided).sum() / jnp.maximum(decided.sum(), 1)


def pair_features(observations: Array, actions: Array, pairs: QueryPairs, horizon: int, features_fn: FeatureFn) -> tuple[Array, Array]:
    """observations [E, L, S], actions [E, L, A], N pairs -> features (φ_1 [N, F], φ_2 [N, F])."""
    seg = lambda x, e, s: gather_segments(x, e, s, horizon)
    phi_1 = features_fn(seg(observations, pairs.episode_1, pairs.start_1), seg(actions, pairs.episode_1, pairs.start_1))
    phi_2 = features_fn(seg(observations, pairs.episode_2, pairs.start_2), seg(actions, pairs.episode_2, pairs.start_2))
    return phi_1, phi_2


def label_pairs(
    key: PRNGKey,
    users: SimulatedUser,
    observations: Array,
    actions: Array,
    pairs: QueryPairs,
    horizon: int,
    features_fn: FeatureFn,
    user_ids: Array | None = None,
) -> Array:
    """Stacked users [U] label N pairs of segments of the episodes -> labels [U, N]; jittable
    (horizon and features_fn static)."""
    phi_1, phi_2 = pair_features(observations, actions, pairs, horizon, features_fn)
    return answer_users(key, users, phi_1, phi_2, user_ids)


def per_user_labels(pairs: QueryPairs, labels: Array) -> list[PreferenceLabels]:
    """labels [U, N] for shared pairs -> one PreferenceLabels per user (for to_winner_loser / save_labels)."""
    return [pairs.with_labels(row) for row in jnp.asarray(labels)]


# ----- feature functions: (obs [..., H, S], act [..., H, A]) -> [..., F] -----


def mean_observation(indices: Sequence[int]) -> FeatureFn:
    """Mean over the segment of the chosen per-step columns (e.g. torso height, forward velocity)."""
    idx = jnp.asarray(indices, jnp.int32)
    return lambda obs, act: obs[..., idx].mean(-2)


def action_energy() -> FeatureFn:
    """Mean over the segment of Σ_a a² (control effort) -> [..., 1]."""
    return lambda obs, act: (act**2).sum(-1).mean(-1, keepdims=True)


def concat_features(*fns: FeatureFn) -> FeatureFn:
    """Features of several functions side by side [..., F_1 + F_2 + ...]."""
    return lambda obs, act: jnp.concatenate([f(obs, act) for f in fns], axis=-1)


def locomotion_features(task: str) -> FeatureFn:
    """[forward speed, torso height, energy] for hopper / walker2d / halfcheetah observations."""
    require(task in LOCOMOTION_INDICES, f"locomotion_features: unknown task {task!r}; known: {sorted(LOCOMOTION_INDICES)}")
    ix = LOCOMOTION_INDICES[task]
    return concat_features(mean_observation([ix["forward_velocity"], ix["height"]]), action_energy())


__all__ = [
    "FeatureFn",
    "LOCOMOTION_INDICES",
    "SimulatedUser",
    "linear_user",
    "band_user",
    "stack_users",
    "utility",
    "preference_probability",
    "answer",
    "answer_users",
    "expected_accuracy",
    "pair_features",
    "label_pairs",
    "per_user_labels",
    "mean_observation",
    "action_energy",
    "concat_features",
    "locomotion_features",
]
