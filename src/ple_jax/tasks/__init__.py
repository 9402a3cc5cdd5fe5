"""Every task in one registry: one `Task` record per task, one module each.

    task = get_task("Half_Cheetah")       # case and aliases folded -> Task(name='halfcheetah', ...)
    env = task.make_env()                 # its MJX env (no auto-reset; episode_length = the time limit)
    task.reference                        # D4RL's ScoreReference (None: no reward to score)
    task.people, task.gait_features       # the labelling app's simulated people and what they see
    infer_task(17, ("walker2d-medium",))  # a dataset's task from its observation size and names

Adding a task: a module here that defines `TASK = Task(...)` (record.py says what each field means), its
line in `REGISTRY`, and a test (tests/test_tasks.py runs the same checks on every registered task).
"""

from __future__ import annotations

from ple_jax.errors import PleInputError
from ple_jax.tasks import halfcheetah, hopper, pointmass, walker2d
from ple_jax.tasks.record import ScoreReference, SimulatedPerson, Task, feature_weights

REGISTRY: dict[str, Task] = {t.name: t for t in (hopper.TASK, walker2d.TASK, halfcheetah.TASK, pointmass.TASK)}
_NAMES: dict[str, str] = {spelling: t.name for t in REGISTRY.values() for spelling in (t.name, *t.aliases)}


def task_names() -> tuple[str, ...]:
    """The canonical names, in registry order."""
    return tuple(REGISTRY)


def canonical_name(name: str) -> str:
    """'Hopper', 'half_cheetah' -> 'hopper', 'halfcheetah'; PleInputError listing the known tasks."""
    key = str(name).strip().lower()
    if key not in _NAMES:
        raise PleInputError(f"unknown task {name!r}; known tasks: {', '.join(REGISTRY)}")
    return _NAMES[key]


def get_task(name: str) -> Task:
    """The Task record of a name or alias."""
    return REGISTRY[canonical_name(name)]


def dataset_tasks() -> tuple[str, ...]:
    """The tasks whose D4RL-style datasets ple_jax builds (those with a behaviour-policy recipe)."""
    return tuple(t.name for t in REGISTRY.values() if t.has_datasets)


def infer_task(obs_dim: int, hints: tuple[str, ...] = ()) -> str:
    """A dataset's task from its observation size, or, where several tasks share it, from names in `hints`
    (file name, checkpoint meta): the one task whose name or an alias occurs there (e.g. 'walker', 'cheetah')."""
    fits = [t for t in REGISTRY.values() if t.obs_dim == int(obs_dim)]
    if len(fits) == 1:
        return fits[0].name
    text = " ".join(hints).lower()
    named = [t for t in fits if any(s in text for s in (t.name, *t.aliases))]
    if len(named) == 1:
        return named[0].name
    raise PleInputError(f"cannot tell the task of {obs_dim}-dimensional observations from {hints}; pass --task")


__all__ = [
    "REGISTRY",
    "ScoreReference",
    "SimulatedPerson",
    "Task",
    "canonical_name",
    "dataset_tasks",
    "feature_weights",
    "get_task",
    "infer_task",
    "task_names",
]
