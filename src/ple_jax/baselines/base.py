"""One interface for every method (PLE ours and the paper's baselines), so adaptation, cost and
evaluation are written once (the contract, stated here).

    class Method(Protocol):
        name: str
        n_updates: int               # updates per user that adapt runs (0: nothing is adapted)
        adapt(pre, data, pairs, key, user_ids=None) -> state  # pytree, every leaf with a leading user axis [U, ...]
        agent(pre, state, replan_every=1) -> evaluate Agent for the U users of `state` (a planner replans every
                                        replan_every steps; a policy acts at every step and has nothing to replan)
        eval_state(state)            -> what run_evaluation vmaps over (the state without its metrics)
        cost(state)                  -> {"trainable_params_per_user": int, "bytes_per_user": int, ...}
        timing(state)                -> timing_summary of the state's chunk times ({} where they are not chunks of updates)

pre: pretrain.Pretrained · data: BaselineData (the labelled dataset, normalised for the diffusion
methods and in env units for PT+IQL; `make_data(pre, episodes)`) · pairs: WinnerLoser [U, N] · user_ids [U] int:
the users' stable ids (data.labels.user_ids of their names) keying each user's random stream, so a user's
result does not depend on the other rows; None keys them by row (0 … U−1), for callers without names.

The methods implement it in methods.py; registry.py names them (`METHODS[name](**config)`, `get_method`,
and `adapt(name, pre, labels, key, data=...)`, the one-call entry). This module imports neither.

Every state also carries `metrics` {name: [U, T]} (per user, per step or per chunk), including
`time/chunk_s` [U, n_chunks]: the wall seconds of each compiled chunk (the same for every user; the first
chunk includes compilation), so cost per user in seconds can be read from the state itself.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from flax import struct

from ple_jax.data.episodes import Episodes
from ple_jax.data.labels import WinnerLoser
from ple_jax.errors import require
from ple_jax.pretrain import prepare_data
from ple_jax.progress import host_loop, progress_bar
from ple_jax.types import Array, Params, PRNGKey


@struct.dataclass
class BaselineData:
    """The dataset the labels index: prepared (pretrain.PretrainData, normalised with the checkpoint's
    normaliser: diffused [E, L, D] ...), episodes (data.Episodes in env units, for PT + IQL) and
    terminated [E] bool (episode ended in a terminal state, D4RL's `terminals`; None: none did)."""

    prepared: Any
    episodes: Episodes
    terminated: Any = None


def make_data(pre: Any, episodes: Episodes, terminated=None) -> BaselineData:
    """BaselineData of `episodes` normalised with the pretrained run's normaliser."""
    return BaselineData(prepare_data(episodes, pre.trainer.model_cfg, pre.normalizer), episodes, terminated)


@runtime_checkable
class Method(Protocol):
    name: str

    @property
    def n_updates(self) -> int: ...

    def adapt(self, pre: Any, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> Any: ...

    def agent(self, pre: Any, state: Any, replan_every: int = 1) -> Any: ...

    def eval_state(self, state: Any) -> Any: ...

    def cost(self, state: Any) -> dict[str, int]: ...

    def timing(self, state: Any) -> dict[str, float]: ...


def num_users(state: Any) -> int:
    leaves = jax.tree_util.tree_leaves(state)
    require(bool(leaves), "state has no arrays")
    return int(leaves[0].shape[0])


def per_user_size(tree: Params, n_users: int) -> tuple[int, int]:
    """(parameters, bytes) per user of a pytree whose leaves are [U, ...]."""
    leaves = jax.tree_util.tree_leaves(tree)
    n = sum(int(x.size) for x in leaves)
    b = sum(int(x.size) * jnp.dtype(x.dtype).itemsize for x in leaves)
    return n // max(n_users, 1), b // max(n_users, 1)


def cost_report(trainable: Params, n_users: int, stored: Params | None = None) -> dict[str, int]:
    """trainable_params_per_user, bytes_per_user (what is kept per user to act: `stored`, default the
    trainables) and train_state_bytes_per_user (estimate: trainables + their gradient + Adam's two moments)."""
    n, b = per_user_size(trainable, n_users)
    _, stored_b = per_user_size(trainable if stored is None else stored, n_users)
    return {"trainable_params_per_user": n, "bytes_per_user": stored_b, "train_state_bytes_per_user": 4 * b}


def run_chunks(
    chunk: Callable[[Any], tuple[Any, dict[str, Array]]],
    state: Any,
    n_steps: int,
    chunk_size: int,
    n_users: int,
    desc: str,
    progress: bool = True,
    per_step: bool = True,
) -> tuple[Any, dict[str, np.ndarray]]:
    """Host loop: call `chunk(state) -> (state, metrics)` until n_steps (rounded up to whole chunks).

    Metrics come back as {name: [U, T]}: T steps when the chunk returns [chunk, U] per-step values
    (per_step), else one value per chunk ([U] per call). Adds time/chunk_s [U, n_chunks]. Not jittable.
    """
    n_chunks = -(-n_steps // chunk_size)
    # Commit the initial state to the device: a jitted init's outputs can be uncommitted while every
    # chunk's outputs are committed, and jit compiles the chunk once per argument placement (measured:
    # the second chunk recompiled, doubling compile time, before this line).
    state = jax.device_put(state, jax.devices()[0])
    first = lambda m: {k.split("/")[-1]: f"{float(np.mean(v)):.4f}" for k, v in list(m.items())[:1]}
    end = host_loop(chunk, state, n_chunks, progress_bar(n_chunks * chunk_size, desc, "step", enabled=progress),
                    units_per_chunk=chunk_size, postfix=first)
    state, times = end.state, end.chunk_s
    hist = {name: [m[name] if per_step else m[name][None] for m in end.metrics] for name in (end.metrics[0] if end.metrics else {})}
    out = {name: np.concatenate(v, axis=0).T for name, v in hist.items()}  # [U, T]
    out["time/chunk_s"] = np.broadcast_to(np.asarray(times, np.float64), (n_users, n_chunks)).copy()
    return state, out


def strip_metrics(state: Any) -> Any:
    """The state without its `metrics` (what acting needs)."""
    return state.replace(metrics={}) if hasattr(state, "metrics") else state


@dataclasses.dataclass(frozen=True)
class Program:
    """A method's adaptation as one jitted chunk: `fn(state, *args) -> (state, metrics)` run from `state`
    for n_steps in chunks of chunk_size (per_step: metrics [chunk, U] per step, else [U] per chunk).
    Exposed so cost measurements can lower/compile the exact program adaptation runs (baselines/cost.py)."""

    fn: Callable
    state: Any
    args: tuple
    n_steps: int
    chunk_size: int
    per_step: bool
    desc: str

    def run(self, n_users: int, progress: bool = True) -> tuple[Any, dict[str, np.ndarray]]:
        return run_chunks(lambda st: self.fn(st, *self.args), self.state, self.n_steps, self.chunk_size, n_users, self.desc,
                          progress, self.per_step)


def user_slice(state: Any, i: int) -> Any:
    """The state of user i (leading axis removed)."""
    return jax.tree_util.tree_map(lambda x: x[i], state)


def timing_summary(metrics: dict[str, np.ndarray], n_steps: int) -> dict[str, float]:
    """Wall seconds from a state's time/chunk_s: total, first chunk (incl. compile), steady s/step."""
    t = np.asarray(metrics["time/chunk_s"])[0]
    steady = float(np.median(t[1:])) if t.size > 1 else float(t[0])
    steps_per_chunk = n_steps / max(t.size, 1)
    return {"total_s": float(t.sum()), "first_chunk_s": float(t[0]), "steady_s_per_step": steady / max(steps_per_chunk, 1)}


__all__ = [
    "BaselineData",
    "make_data",
    "strip_metrics",
    "Method",
    "cost_report",
    "num_users",
    "per_user_size",
    "run_chunks",
    "Program",
    "timing_summary",
    "user_slice",
]
