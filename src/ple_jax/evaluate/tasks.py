"""Evaluation tasks by name (the records live in ple_jax.tasks): the MJX env, its score reference, the checks
of a run before any work.

    env = make_task_env("hopper")              # ple_jax.tasks.get_task("hopper").make_env()
    ref = task_reference("hopper")             # D4RL's, or ScoreReference(random, expert, 'custom')
"""

from __future__ import annotations

from pathlib import Path

from ple_jax import checkpoint as ckpt
from ple_jax.data.d4rl import D4RLData
from ple_jax.data.sources import load_dataset
from ple_jax.errors import require
from ple_jax.tasks import ScoreReference, get_task, task_names
from ple_jax.tasks import canonical_name as canonical_task

TASKS = task_names()


def make_task_env(name: str, **kwargs):
    """The MJX env of an evaluation task (no auto-reset; episode_length = the time limit)."""
    return get_task(name).make_env(**kwargs)


def episode_length(env) -> int:
    return int(getattr(env, "episode_length", 1000))


def task_reference(name: str, random: float | None = None, expert: float | None = None) -> ScoreReference | None:
    """Returns that map to normalized score 0 / 100: our own when both are given (source 'custom'),
    else D4RL's for hopper / walker2d / halfcheetah, else None (pointmass has no reward to score)."""
    task = get_task(name)
    require((random is None) == (expert is None), "score reference: give both random and expert returns, or neither")
    if random is not None:
        require(float(expert) > float(random), f"score reference: expert return {expert} must exceed random return {random}")
        return ScoreReference(random=float(random), expert=float(expert), source="custom")
    return task.reference


def view_plane(name: str) -> str:
    """Plane a person looks at: 'xz' (side view) for the walkers, 'xy' (top view) for the point mass."""
    return get_task(name).plane


def check_checkpoint_fits_task(checkpoint: Path, model: dict, task: str, env) -> None:
    """The checkpoint's observation and action sizes must be the task's (before any work)."""
    s, a = int(env.observation_size), int(env.action_size)
    require(model["obs_dim"] == s and model["act_dim"] == a,
            f"{checkpoint}: the checkpoint's model has obs_dim={model['obs_dim']}, act_dim={model['act_dim']} but task "
            f"{task!r} has observations of size {s} and actions of size {a}; evaluate it on the task it was trained for")


def check_task_run(task: str, checkpoint: Path, dataset: Path, replan_every: int = 1, step: int | None = None) -> tuple[str, object, int, D4RLData]:
    """Checks of a run of a checkpoint (its `step`, default the latest) on a task and a dataset before any work
    (ple-jax compare, ablate) -> (task name, env, the checkpoint's horizon, the loaded dataset): the task is known,
    the checkpoint's sizes are the task's, 1 <= replan_every <= H (H − 1 for the states variant), the dataset loads."""
    task = canonical_task(task)
    env = make_task_env(task)
    run_dir = Path(checkpoint)
    ck = run_dir / "checkpoints" if (run_dir / "checkpoints").is_dir() else run_dir
    _, meta = ckpt.read_meta(ckpt.manager(ck, create=False), step)
    check_checkpoint_fits_task(checkpoint, meta["model"], task, env)
    horizon, variant = int(meta["model"]["horizon"]), meta["model"].get("variant", "states")
    limit = horizon if variant == "joint" else horizon - 1
    require(1 <= replan_every <= limit, f"--replan-every must be in [1, {limit}] for the checkpoint's horizon {horizon}, got {replan_every}")
    d4rl, _ = load_dataset(dataset, horizon)
    return task, env, horizon, d4rl

