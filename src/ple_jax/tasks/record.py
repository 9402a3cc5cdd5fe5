"""The `Task` record: everything ple_jax knows about one task, in one place.

A task module (tasks/hopper.py, ...) defines `TASK = Task(...)`; tasks/__init__.py registers it. Nothing
here imports MuJoCo, MJX or brax: the env factory and the renderer's model load them when called, so task
names, aliases, references and people are cheap to read (CLI --help, `data info`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Literal, Mapping

from flax import struct

from ple_jax.types import Array

GaitFeatures = Callable[[Array], Array]
"""observations [..., T, S] -> gait features [..., F] (jittable; gymnasium's obs = [qpos[1:], qvel])."""


@struct.dataclass
class ScoreReference:
    """Returns that map to score 0 (random) and 100 (expert); source says where they come from."""

    random: float = struct.field(pytree_node=False)
    expert: float = struct.field(pytree_node=False)
    source: str = struct.field(pytree_node=False, default="custom")


@dataclasses.dataclass(frozen=True)
class SimulatedPerson:
    """A person: name, the criterion they would write, weights [F] over the task's standardised gait features."""

    name: str
    criterion: str
    weights: tuple[float, ...]


def feature_weights(names: tuple[str, ...], **weights: float) -> tuple[float, ...]:
    """Weights [F] in the order of `names` from keywords (spaces in a name are underscores): 0 where not given."""
    key = lambda n: n.replace(" ", "_")
    unknown = set(weights) - {key(n) for n in names}
    if unknown:
        raise ValueError(f"unknown feature(s) {sorted(unknown)}; features: {names}")
    return tuple(float(weights.get(key(n), 0.0)) for n in names)


@dataclasses.dataclass(frozen=True)
class Task:
    """One task.

    name, aliases: the canonical name and the other spellings accepted (case is folded everywhere).
    obs_dim, act_dim: observation and action sizes of its env (a dataset's and a checkpoint's must match).
    env_factory(**kwargs) -> env: the MJX env, no auto-reset, `episode_length` = the time limit.
    mj_model() -> (mujoco.MjModel, seconds per env step): the body the labelling app draws.
    view: "side" (x, z: the walkers) or "top" (x, y: the point mass).
    reference: D4RL's score reference (None: no reward to score).
    height, forward_velocity: observation indices of torso height and forward velocity (simulated users).
    front_geoms: geom-name prefixes drawn in the near-side colour besides names containing "left".
    gait_features, gait_feature_names, people: the labelling app's simulated people and what they see.
    behavior: SAC overrides of its behaviour policies (ple_jax.behavior.SACConfig fields; {} = the brax
      recipe as is); None: no D4RL-style datasets are built for it.
    d4rl_sizes: D4RL v2's (transitions, episodes) per dataset kind ("medium", "medium-replay", ...).
    """

    name: str
    obs_dim: int
    act_dim: int
    env_factory: Callable[..., Any]
    mj_model: Callable[[], tuple[Any, float]]
    aliases: tuple[str, ...] = ()
    view: Literal["side", "top"] = "side"
    reference: ScoreReference | None = None
    height: int | None = None
    forward_velocity: int | None = None
    front_geoms: tuple[str, ...] = ()
    gait_features: GaitFeatures | None = None
    gait_feature_names: tuple[str, ...] = ()
    people: tuple[SimulatedPerson, ...] = ()
    behavior: Mapping[str, Any] | None = None
    d4rl_sizes: Mapping[str, tuple[int, int]] = dataclasses.field(default_factory=dict)

    def make_env(self, **kwargs):
        """The task's MJX env (kwargs: the env's own keyword arguments, e.g. gymnasium's v5 ones)."""
        return self.env_factory(**kwargs)

    @property
    def plane(self) -> Literal["xz", "xy"]:
        """The plane a person looks at: 'xz' for a side view, 'xy' for a top view."""
        return "xy" if self.view == "top" else "xz"

    @property
    def has_datasets(self) -> bool:
        """Whether ple_jax builds D4RL-style datasets (behaviour policies) for it."""
        return self.behavior is not None
