"""gymnasium's Walker2d-v5 on MJX: obs [17] = (qpos[1:9], qvel[9]), action [6]; forward velocity obs[8].

Its gait features need the feet: planar forward kinematics of gymnasium's walker2d_v5.xml (hip 0.2 below the
torso centre, thigh 0.45, shin 0.5; rooty turns about +y, the leg joints about −y), checked against
`mujoco.mj_kinematics` in tests/label/test_label_people.py.
"""

from __future__ import annotations

import jax.numpy as jnp

from ple_jax.tasks.locomotion import d4rl_sizes, locomotion_env, locomotion_model
from ple_jax.tasks.record import ScoreReference, SimulatedPerson, Task, feature_weights
from ple_jax.types import Array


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

TASK = Task(
    name="walker2d",
    aliases=("walker",),
    obs_dim=17,
    act_dim=6,
    env_factory=locomotion_env("walker2d"),
    mj_model=locomotion_model("walker2d"),
    reference=ScoreReference(random=1.629008, expert=4592.3, source="d4rl"),
    height=0,
    forward_velocity=8,
    gait_features=walker_features,
    gait_feature_names=WALKER_FEATURES,
    people=(
        SimulatedPerson("upright", "Body upright and tall while walking forward.", feature_weights(WALKER_FEATURES, uprightness=1.0, torso_height=0.5, forward_speed=0.25)),
        SimulatedPerson("rear-leg-up", "The rear leg raised high behind the body.", feature_weights(WALKER_FEATURES, rear_foot_height=1.0)),
        SimulatedPerson("short-fast", "Short, fast strides.", feature_weights(WALKER_FEATURES, stride_rate=1.0, stride_length=-1.0)),
        SimulatedPerson("crouched", "A low, crouched gait with bent knees.", feature_weights(WALKER_FEATURES, torso_height=-1.0, knee_bend=1.0)),
    ),
    behavior={},
    d4rl_sizes=d4rl_sizes({"random": 48_908, "medium": 1_191, "medium-replay": 1_093, "medium-expert": 2_191, "expert": 1_001}, 302_000),
)
