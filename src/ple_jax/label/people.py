"""Simulated people for the labelling app: each task's people (a written criterion and a linear utility over the
task's gait features, standardised over the dataset's segments; `Task.people` and `Task.gait_features` in
ple_jax.tasks) answering pairs with Bradley–Terry noise through `ple_jax.data.users` (linear_user, utility, answer).

    walker2d     forward speed, torso height, uprightness (−|pitch|), rear-foot height, knee bend,
                 stride rate (hip angular speed), stride length (horizontal distance between the ankles)
    hopper, halfcheetah   forward speed, torso height, uprightness, joint speed
    pointmass    eastward, northward, speed, anticlockwise turning
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.data.users import SimulatedUser, answer, linear_user, utility
from ple_jax.errors import require
from ple_jax.evaluate.criteria import user_utility_criteria
from ple_jax.tasks import REGISTRY, SimulatedPerson
from ple_jax.types import Array

FeatureFn = Callable[[Array], Array]
"""observations [..., T, S] -> features [..., F]."""


def person_user(person: SimulatedPerson, temperature: float) -> SimulatedUser:
    """The data.users form of a person: u = weights · standardised features, Bradley–Terry temperature T."""
    return linear_user(person.weights, temperature)


@dataclasses.dataclass(frozen=True)
class Panel:
    """A task's gait features and its simulated people."""

    task: str
    features: FeatureFn
    feature_names: tuple[str, ...]
    people: tuple[SimulatedPerson, ...]

    def person(self, name: str) -> SimulatedPerson:
        found = [p for p in self.people if p.name == name]
        require(bool(found), f"{self.task}: unknown simulated person {name!r}; known: {[p.name for p in self.people]}")
        return found[0]


PANELS: dict[str, Panel] = {
    t.name: Panel(t.name, t.gait_features, t.gait_feature_names, t.people) for t in REGISTRY.values() if t.people
}


def panel(task: str) -> Panel:
    require(task in PANELS, f"no simulated people for task {task!r}; known: {sorted(PANELS)}")
    return PANELS[task]


def standardiser(features: FeatureFn, observations: np.ndarray, lengths: np.ndarray, horizon: int) -> FeatureFn:
    """Features divided by their spread over all non-overlapping H-step segments of the dataset (after
    removing the mean), so one temperature means the same for every feature. observations [E, L, S]."""
    segs = [observations[e, s : s + horizon] for e in range(observations.shape[0]) for s in range(0, int(lengths[e]) - horizon + 1, horizon)]
    require(bool(segs), f"standardiser: no episode is at least {horizon} steps long")
    phi = np.asarray(features(jnp.asarray(np.stack(segs))))
    mu, sd = jnp.asarray(phi.mean(0)), jnp.asarray(phi.std(0) + 1e-6)
    return lambda obs: (features(obs) - mu) / sd


def people_criteria(task: str, names, observations: np.ndarray, lengths: np.ndarray, horizon: int):
    """Closed-loop scoring of simulated people: an evaluate.Criteria that gives user u (the person named
    names[u]) their own utility (standardised over the dataset's segments, as when they labelled) of the
    executed episodes, averaged over fully-alive `horizon`-step segments."""
    p = panel(task)
    people = [p.person(n) for n in names]
    users = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[person_user(q, 0.0) for q in people])
    scaled = standardiser(p.features, observations, lengths, horizon)
    return user_utility_criteria(users, lambda obs, act: scaled(obs), horizon, p.feature_names)


@functools.partial(jax.jit, static_argnums=(0,))
def _utility(scaled: FeatureFn, weights: Array, obs: Array) -> Array:
    return utility(linear_user(weights), scaled(obs))


def person_utility(person: SimulatedPerson, scaled: FeatureFn, obs: np.ndarray) -> np.ndarray:
    """Utility of trajectories obs [..., T, S] for a person (standardised features) -> [...]; one compiled
    program per feature function and shape, shared by all people."""
    return np.asarray(_utility(scaled, jnp.asarray(person.weights, jnp.float32), jnp.asarray(obs, jnp.float32)))


@functools.partial(jax.jit, static_argnums=(1,))
def _pair_label(key, scaled: FeatureFn, weights: Array, left: Array, right: Array, temperature: Array, tie_margin: Array) -> Array:
    phi = scaled(jnp.stack([left, right]))
    user = linear_user(weights).replace(temperature=temperature)
    lab = answer(key, user, phi[:1], phi[1:])[0]
    gap = jnp.abs(utility(user, phi[0]) - utility(user, phi[1]))
    return jnp.where(gap < tie_margin, 0.5, lab)


def choose_pair(key, person: SimulatedPerson, scaled: FeatureFn, left: np.ndarray, right: np.ndarray, temperature: float, tie_margin: float = 0.0) -> str:
    """Bradley–Terry answer to one pair of segments [H, S]: 'left' | 'right' | 'tie'.

    P(left) = σ((u_l − u_r)/T) (data.users.answer; T = 0: the better one, 'tie' on equal utility);
    |u_l − u_r| < tie_margin: 'tie'.
    """
    require(temperature >= 0 and tie_margin >= 0, f"temperature and tie_margin must be >= 0, got {temperature}, {tie_margin}")
    lab = float(_pair_label(key, scaled, jnp.asarray(person.weights, jnp.float32), jnp.asarray(left, jnp.float32),
                            jnp.asarray(right, jnp.float32), jnp.float32(temperature), jnp.float32(tie_margin)))
    return {1.0: "left", 0.0: "right"}.get(lab, "tie")


def choose_option(key, person: SimulatedPerson, scaled: FeatureFn, options: np.ndarray, temperature: float) -> int:
    """The survey option [M, T, S] closest to the criterion: Luce choice P(i) ∝ exp(u_i / T) (argmax at T = 0),
    Bradley–Terry for two options."""
    u = jnp.asarray(person_utility(person, scaled, options))
    if temperature <= 0:
        return int(jnp.argmax(u))
    return int(jax.random.categorical(key, u / temperature))
