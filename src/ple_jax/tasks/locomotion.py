"""What gymnasium's v5 locomotion tasks share: the env factory, the drawn body, the generic gait features and
people (hopper, halfcheetah; walker2d has its own gait features).

Observations are gymnasium's default obs = [qpos[1:], qvel] (exclude_current_positions_from_observation).
"""

from __future__ import annotations

from typing import Any, Callable

import jax.numpy as jnp

from ple_jax.tasks.record import GaitFeatures, SimulatedPerson, feature_weights
from ple_jax.types import Array


def locomotion_env(name: str) -> Callable[..., Any]:
    """(**gymnasium v5 kwargs) -> ple_jax.envs.LocomotionEnv of physics config `name`."""

    def make(**kwargs):
        # local: MuJoCo and MJX load only when an env is built (task names and references need neither)
        from ple_jax.envs.registry import make_env

        return make_env(name, **kwargs)

    return make


def locomotion_model(name: str) -> Callable[[], tuple[Any, float]]:
    """() -> (mujoco.MjModel of gymnasium's XML, seconds per env step = timestep · frame_skip)."""

    def model():
        # local: MuJoCo loads only when a body is drawn
        import mujoco

        from ple_jax.envs.registry import task_config

        cfg = task_config(name)
        m = mujoco.MjModel.from_xml_path(cfg.xml_path)
        return m, float(m.opt.timestep) * cfg.frame_skip

    return model


def gait_features(vx: int, first_joint_vel: int) -> GaitFeatures:
    """obs [..., T, S] -> [..., 4] = LOCOMOTION_FEATURES averaged over T: forward speed obs[vx], torso height
    obs[0], uprightness −|obs[1]|, joint speed mean |obs[first_joint_vel:]|."""

    def features(obs: Array) -> Array:
        return jnp.stack(
            [obs[..., vx], obs[..., 0], -jnp.abs(obs[..., 1]), jnp.abs(obs[..., first_joint_vel:]).mean(-1)], -1
        ).mean(-2)

    return features


LOCOMOTION_FEATURES = ("forward speed", "torso height", "uprightness", "joint speed")

LOCOMOTION_PEOPLE = (
    SimulatedPerson("sprinter", "As fast forward as possible.", feature_weights(LOCOMOTION_FEATURES, forward_speed=1.0)),
    SimulatedPerson("tall", "Body held high, tall posture.", feature_weights(LOCOMOTION_FEATURES, torso_height=1.0)),
    SimulatedPerson("upright", "Torso upright, not tilted.", feature_weights(LOCOMOTION_FEATURES, uprightness=1.0)),
    SimulatedPerson("calm", "Calm, smooth motion with little flailing of the joints.", feature_weights(LOCOMOTION_FEATURES, joint_speed=-1.0)),
)


def d4rl_sizes(episodes: dict[str, int], replay_transitions: int) -> dict[str, tuple[int, int]]:
    """D4RL v2's {kind: (transitions, episodes)} (TFDS catalog d4rl_mujoco_<task>/v2-<kind>, train split):
    1 M transitions for random / medium / expert, 2 M for medium-expert, `replay_transitions` for medium-replay."""
    transitions = {"random": 1_000_000, "medium": 1_000_000, "expert": 1_000_000, "medium-expert": 2_000_000,
                   "medium-replay": replay_transitions}
    return {k: (transitions[k], episodes[k]) for k in ("random", "medium", "medium-replay", "medium-expert", "expert")}
