"""Simulated people for the labelling app: a written criterion and a linear utility over gait features
(standardised over the dataset's segments), answering pairs with Bradley–Terry noise through
`ple_jax.data.users` (linear_user, utility, answer).

Gait features are jittable functions of observations [..., T, S] (gymnasium's obs = [qpos[1:], qvel]):

    walker2d     forward speed, torso height, uprightness (−|pitch|), rear-foot height, knee bend,
                 stride rate (hip angular speed), stride length (horizontal distance between the ankles)
    hopper, halfcheetah   forward speed, torso height, uprightness, joint speed
    pointmass    eastward, northward, speed, anticlockwise turning (demo/pointmass.py)

Walker2d's feet come from planar forward kinematics of gymnasium's walker2d_v5.xml (hip 0.2 below the torso
centre, thigh 0.45, shin 0.5; rooty turns about +y, the leg joints about −y), checked against
`mujoco.mj_kinematics` in tests/label/test_people.py.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.data.users import SimulatedUser, linear_user, utility
from ple_jax.errors import require
from ple_jax.types import Array

FeatureFn = Callable[[Array], Array]
"""observations [..., T, S] -> features [..., F]."""


def walker_feet(obs: Array) -> tuple[Array, Array]:
    """walker2d obs [..., S] -> ankle positions (x relative to the torso, z), right and left: [..., 2] each."""
    z, pitch = obs[..., 0], obs[..., 1]

    def down(angle, length):  # a link hanging along −z, turned by `angle` about +y, in (x, z)
        return -length * jnp.sin(angle), -length * jnp.cos(angle)

    hx, hz = down(pitch, 0.2)
    out = []
    for thigh, knee in ((obs[..., 2], obs[..., 3]), (obs[..., 5], obs[..., 6])):
        a1 = pitch - thigh
        kx, kz = down(a1, 0.45)
        ax, az = down(a1 - knee, 0.5)
        out.append(jnp.stack([hx + kx + ax, z + hz + kz + az], -1))
    return out[0], out[1]


def walker_features(obs: Array) -> Array:
    """walker2d obs [..., T, 17] -> [..., 7] (see WALKER_FEATURES)."""
    right, left = walker_feet(obs)
    rear_z = jnp.where(right[..., 0] < left[..., 0], right[..., 1], left[..., 1])
    per_step = jnp.stack(
        [
            obs[..., 8],
            obs[..., 0],
            -jnp.abs(obs[..., 1]),
            rear_z,
            0.5 * (jnp.abs(obs[..., 3]) + jnp.abs(obs[..., 6])),
            0.5 * (jnp.abs(obs[..., 11]) + jnp.abs(obs[..., 14])),
            jnp.abs(right[..., 0] - left[..., 0]),
        ],
        -1,
    )
    return per_step.mean(-2)


WALKER_FEATURES = ("forward speed", "torso height", "uprightness", "rear foot height", "knee bend", "stride rate", "stride length")


def _locomotion(vx: int, first_joint_vel: int) -> FeatureFn:
    def features(obs: Array) -> Array:
        return jnp.stack(
            [obs[..., vx], obs[..., 0], -jnp.abs(obs[..., 1]), jnp.abs(obs[..., first_joint_vel:]).mean(-1)], -1
        ).mean(-2)

    return features


LOCOMOTION_FEATURES = ("forward speed", "torso height", "uprightness", "joint speed")


def pointmass_features(obs: Array) -> Array:
    """obs [..., T, 4] = (x, y, v_x, v_y) -> [..., 4] (demo/pointmass.raw_features)."""
    from ple_jax.demo.pointmass import raw_features

    return raw_features(obs, obs[..., :0])


@dataclasses.dataclass(frozen=True)
class SimulatedPerson:
    """A person: name, the criterion they would write, weights [F] over the task's standardised features."""

    name: str
    criterion: str
    weights: tuple[float, ...]

    def user(self, temperature: float) -> SimulatedUser:
        return linear_user(self.weights, temperature)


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


def _w(names: tuple[str, ...], **weights: float) -> tuple[float, ...]:
    key = lambda n: n.replace(" ", "_")
    unknown = set(weights) - {key(n) for n in names}
    assert not unknown, unknown
    return tuple(float(weights.get(key(n), 0.0)) for n in names)


_LOCO_PEOPLE = (
    SimulatedPerson("sprinter", "As fast forward as possible.", _w(LOCOMOTION_FEATURES, forward_speed=1.0)),
    SimulatedPerson("tall", "Body held high, tall posture.", _w(LOCOMOTION_FEATURES, torso_height=1.0)),
    SimulatedPerson("upright", "Torso upright, not tilted.", _w(LOCOMOTION_FEATURES, uprightness=1.0)),
    SimulatedPerson("calm", "Calm, smooth motion with little flailing of the joints.", _w(LOCOMOTION_FEATURES, joint_speed=-1.0)),
)

PANELS: dict[str, Panel] = {
    "walker2d": Panel(
        "walker2d",
        walker_features,
        WALKER_FEATURES,
        (
            SimulatedPerson("upright", "Body upright and tall while walking forward.", _w(WALKER_FEATURES, uprightness=1.0, torso_height=0.5, forward_speed=0.25)),
            SimulatedPerson("rear-leg-up", "The rear leg raised high behind the body.", _w(WALKER_FEATURES, rear_foot_height=1.0)),
            SimulatedPerson("short-fast", "Short, fast strides.", _w(WALKER_FEATURES, stride_rate=1.0, stride_length=-1.0)),
            SimulatedPerson("crouched", "A low, crouched gait with bent knees.", _w(WALKER_FEATURES, torso_height=-1.0, knee_bend=1.0)),
        ),
    ),
    "hopper": Panel("hopper", _locomotion(5, 8), LOCOMOTION_FEATURES, _LOCO_PEOPLE),
    "halfcheetah": Panel("halfcheetah", _locomotion(8, 11), LOCOMOTION_FEATURES, _LOCO_PEOPLE),
    "pointmass": Panel(
        "pointmass",
        pointmass_features,
        ("eastward", "northward", "speed", "anticlockwise turning"),
        tuple(
            SimulatedPerson(n, crit[0].upper() + crit[1:] + ".", w)
            for n, (w, crit) in {
                "eastbound": ((1.0, 0.0, 0.0, 0.0), "head east"),
                "westbound": ((-1.0, 0.0, 0.0, 0.0), "head west"),
                "northbound": ((0.0, 1.0, 0.0, 0.0), "head north"),
                "dawdler": ((0.0, 0.0, -1.0, 0.0), "move slowly"),
                "spinner": ((0.0, 0.0, 0.0, 1.0), "turn anticlockwise"),
            }.items()
        ),
    ),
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
    from ple_jax.evaluate.criteria import user_utility_criteria

    p = panel(task)
    people = [p.person(n) for n in names]
    users = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[q.user(0.0) for q in people])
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
    from ple_jax.data.users import answer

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
