"""D4RL normalized score: 100 · (R − R_random) / (R_expert − R_random).

Reference returns are D4RL's (d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE, the same for every dataset of a
task). They were measured with MuJoCo 2.x on gym's -v2/-v3 envs; returns from our MJX/gymnasium-v5 envs are
comparable only approximately, so `reference_from_returns` builds a reference from our own measured random
and expert returns, and every score says which reference it used.
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from ple_jax.errors import PleInputError, require
from ple_jax.tasks import REGISTRY, ScoreReference
from ple_jax.types import Array

# each task's `reference` (ple_jax.tasks): hopper, walker2d, halfcheetah
D4RL_REFERENCES: dict[str, ScoreReference] = {t.name: t.reference for t in REGISTRY.values() if t.reference is not None}


def task_name(name: str) -> str:
    """'hopper-medium-expert-v2', 'Hopper-v5', 'half_cheetah' -> 'hopper', 'hopper', 'halfcheetah'."""
    return name.strip().lower().split("-")[0].replace("_", "")


def d4rl_reference(task: str) -> ScoreReference:
    """D4RL's reference for a task or dataset name; PleInputError listing the known tasks otherwise."""
    key = task_name(task)
    if key not in D4RL_REFERENCES:
        raise PleInputError(f"no D4RL reference returns for task {task!r}; known tasks: {sorted(D4RL_REFERENCES)}")
    return D4RL_REFERENCES[key]


def reference_from_returns(random_returns, expert_returns, source: str = "measured") -> ScoreReference:
    """Reference from our own episode returns [N_r], [N_e] (their means); expert mean must exceed random."""
    r = np.asarray(random_returns, np.float64).reshape(-1)
    x = np.asarray(expert_returns, np.float64).reshape(-1)
    require(r.size > 0 and x.size > 0, "score reference: need at least one random and one expert return")
    require(bool(np.isfinite(r).all() and np.isfinite(x).all()), "score reference: returns must be finite")
    ref = ScoreReference(random=float(r.mean()), expert=float(x.mean()), source=source)
    require(ref.expert > ref.random, f"score reference: expert mean {ref.expert} must exceed random mean {ref.random}")
    return ref


def normalized_score(returns, task: str | None = None, reference: ScoreReference | None = None) -> Array:
    """returns [...] -> normalized scores [...]; pass a task name (D4RL reference) or a reference, not both.

    Jittable in `returns` once the reference is fixed (the reference is static data).
    """
    require((task is None) != (reference is None), "normalized_score: pass exactly one of task= or reference=")
    ref = d4rl_reference(task) if reference is None else reference
    return 100.0 * (jnp.asarray(returns, jnp.float32) - ref.random) / (ref.expert - ref.random)


__all__ = [
    "ScoreReference",
    "D4RL_REFERENCES",
    "task_name",
    "d4rl_reference",
    "reference_from_returns",
    "normalized_score",
]
