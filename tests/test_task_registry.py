"""Every registered task (ple_jax.tasks) is complete and consistent: its names resolve, its env and drawn body
have the record's sizes and time step, its references, gait features, people and dataset tables fit it."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.behavior import SACConfig
from ple_jax.errors import PleInputError
from ple_jax.tasks import REGISTRY, canonical_name, dataset_tasks, get_task, infer_task, task_names

KINDS = ("random", "medium", "medium-replay", "medium-expert", "expert")


@pytest.mark.parametrize("name", task_names())
def test_names_and_aliases_resolve(name):
    task = get_task(name)
    for spelling in (name, *task.aliases):
        assert canonical_name(spelling) == name and canonical_name(f" {spelling.upper()} ") == name
    assert infer_task(task.obs_dim, (f"runs/{name}-medium.hdf5",)) == name


def test_unknown_task_lists_the_registry():
    with pytest.raises(PleInputError, match="known tasks: hopper, walker2d, halfcheetah, pointmass"):
        get_task("ant")
    with pytest.raises(PleInputError, match="cannot tell the task"):
        infer_task(17, ("data.hdf5",))  # walker2d and halfcheetah share 17-dimensional observations


@pytest.mark.parametrize("name", task_names())
def test_env_and_body_match_the_record(name):
    task = get_task(name)
    env = task.make_env()
    assert (env.observation_size, env.action_size) == (task.obs_dim, task.act_dim)
    model, dt = task.mj_model()
    assert dt == pytest.approx(env.dt) and int(model.nu) == task.act_dim
    assert task.view in ("side", "top") and task.plane == ("xy" if task.view == "top" else "xz")


@pytest.mark.parametrize("name", task_names())
def test_features_people_and_references_fit(name):
    task = get_task(name)
    for index in (task.height, task.forward_velocity):
        assert index is None or 0 <= index < task.obs_dim
    if task.reference is not None:
        assert task.reference.expert > task.reference.random
    if task.people:
        obs = jnp.asarray(np.random.default_rng(0).normal(size=(2, 5, 8, task.obs_dim)), jnp.float32)
        phi = np.asarray(task.gait_features(obs))
        assert phi.shape == (2, 5, len(task.gait_feature_names)) and np.isfinite(phi).all()
        assert len({p.name for p in task.people}) == len(task.people)
        assert all(len(p.weights) == len(task.gait_feature_names) and any(p.weights) for p in task.people)


def test_dataset_tasks_have_a_recipe_and_d4rl_sizes():
    assert dataset_tasks() == ("hopper", "walker2d", "halfcheetah")
    for name in dataset_tasks():
        task = REGISTRY[name]
        assert isinstance(SACConfig(**task.behavior), SACConfig)
        assert tuple(task.d4rl_sizes) == KINDS and all(n > e > 0 for n, e in task.d4rl_sizes.values())
        assert task.reference is not None and task.forward_velocity is not None
