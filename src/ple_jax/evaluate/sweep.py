"""The evaluation sweep: E episodes × S seeds × U users, chunks of episode rows, one compiled program.

    cfg = EvalConfig(episodes=100, seeds=(0, 1, 2, 3, 4))
    run = run_evaluation(env, agent, states [U, ...], cfg)            # EvalRun: returns [U, S, E], ...
    doc = results_from_run(run, names, "hopper", "ple", reference)    # results JSON (results.py)

Keys (host-side, fixed by seed and episode only, so every method and user sees the same starts and a
cell's numbers do not depend on the chunking or on who else is evaluated):
    reset key of (seed s, episode e)        fold_in(fold_in(PRNGKey(s), 0), e)
    agent key of (user id i, seed s, ep e)  fold_in(fold_in(fold_in(PRNGKey(s), 1), e), i)

Host loop, not jittable: one `jit(...).lower().compile()` (timed apart), then one call per chunk of
`chunk_episodes` rows (the last one padded), with a tqdm progress bar over episodes.
"""

from __future__ import annotations

import functools
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ple_jax.data.scores import ScoreReference, reference_from_returns
from ple_jax.errors import require
from ple_jax.evaluate.agents import Agent, policy_agent
from ple_jax.evaluate.criteria import Criteria
from ple_jax.evaluate.results import results_doc, user_summary
from ple_jax.evaluate.rollout import Trajectories, action_bounds, make_evaluate
from ple_jax.evaluate.tasks import episode_length
from ple_jax.parallel.memory import ChunkPlan, device_budget, plan_rows
from ple_jax.progress import progress_bar


@struct.dataclass
class EvalConfig:
    """episodes per seed and user · seeds · n_steps (0: the env's time limit, 1000 for locomotion) ·
    chunk_episodes: rows (seed × episode) per compiled call, 0 = as many as fit the device's memory (all at
    once when they fit: XLA's memory analysis of the compiled call, ple_jax.parallel.memory.plan_rows) ·
    memory_budget_bytes: that budget (0: 85 % of the device's free memory; half the RAM on a CPU) ·
    keep_episodes: full trajectories kept for the first k rows of each user (for viewing) · progress bar on/off."""

    episodes: int = struct.field(pytree_node=False, default=10)
    seeds: tuple[int, ...] = struct.field(pytree_node=False, default=(0,))
    n_steps: int = struct.field(pytree_node=False, default=0)
    chunk_episodes: int = struct.field(pytree_node=False, default=0)
    keep_episodes: int = struct.field(pytree_node=False, default=0)
    progress: bool = struct.field(pytree_node=False, default=True)
    memory_budget_bytes: int = struct.field(pytree_node=False, default=0)

    def validate(self) -> "EvalConfig":
        require(self.episodes >= 1, f"eval.episodes must be >= 1, got {self.episodes}")
        require(len(self.seeds) >= 1, "eval.seeds: need at least one seed")
        require(len(set(self.seeds)) == len(self.seeds), f"eval.seeds must be distinct, got {self.seeds}")
        require(self.n_steps >= 0 and self.chunk_episodes >= 0 and self.keep_episodes >= 0 and self.memory_budget_bytes >= 0,
                "eval: n_steps, chunk_episodes, keep_episodes, memory_budget_bytes must be >= 0")
        return self

    @property
    def rows(self) -> int:
        return self.episodes * len(self.seeds)

    def chunk(self) -> int:
        """Rows per call asked for (all rows when chunk_episodes is 0; run_evaluation may take fewer to fit)."""
        return min(self.chunk_episodes or self.rows, self.rows)


class EvalRun(NamedTuple):
    """Host arrays: returns [U, S, E], lengths, nan_actions [U, S, E] int; criteria {name: [U, S, E]};
    trajectories: numpy Trajectories of the first keep_episodes rows ([U, k, T, ...]) or None;
    n_steps; wall_s (all chunks, compile included); compile_s; env_steps computed (U · rows · T);
    chunk_episodes: rows per compiled call used; memory: the memory plan that chose it (None: chunk_episodes was set)."""

    returns: np.ndarray
    lengths: np.ndarray
    nan_actions: np.ndarray
    criteria: dict
    trajectories: Trajectories | None
    n_steps: int
    wall_s: float
    compile_s: float
    env_steps: int
    chunk_episodes: int
    memory: ChunkPlan | None


def evaluation_keys(seeds, episodes: int, user_ids) -> tuple[jax.Array, jax.Array]:
    """-> agent keys [U, S·E], reset keys [S·E] (row = seed index · E + episode)."""
    return _evaluation_keys(tuple(int(s) for s in seeds), int(episodes), jnp.asarray(user_ids, jnp.uint32))


@functools.partial(jax.jit, static_argnums=(0, 1))
def _evaluation_keys(seeds: tuple[int, ...], episodes: int, ids: jax.Array) -> tuple[jax.Array, jax.Array]:
    eps = jnp.arange(episodes, dtype=jnp.uint32)
    reset, act = [], []
    for s in seeds:
        base = jax.random.PRNGKey(s)
        reset.append(jax.vmap(lambda e: jax.random.fold_in(jax.random.fold_in(base, 0), e))(eps))
        per_ep = jax.vmap(lambda e: jax.random.fold_in(jax.random.fold_in(base, 1), e))(eps)  # [E]
        act.append(jax.vmap(lambda i: jax.vmap(lambda k: jax.random.fold_in(k, i))(per_ep))(ids))  # [U, E]
    return jnp.concatenate(act, 1), jnp.concatenate(reset, 0)


def _stack_rows(x: np.ndarray, n_seeds: int, episodes: int) -> np.ndarray:
    """[U, S·E, ...] -> [U, S, E, ...]."""
    return x.reshape(x.shape[:1] + (n_seeds, episodes) + x.shape[2:])


_COMPILED: dict = {}


def _compiled(fn, static_key: tuple, args: tuple):
    """jit(fn).lower(*args).compile(), reused for the same (env, n_steps, criteria, keep) and the same
    argument structure (agent functions, shapes, dtypes): a sweep over states (users, N_query cells)
    or params compiles once."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    key = (static_key, tree, tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves))
    if key not in _COMPILED:
        if len(_COMPILED) >= 16:
            _COMPILED.pop(next(iter(_COMPILED)))
        _COMPILED[key] = jax.jit(fn).lower(*args).compile()
    return _COMPILED[key]


def run_evaluation(
    env,
    agent: Agent,
    states: Any,
    cfg: EvalConfig,
    user_ids=None,
    n_users: int | None = None,
    criteria: Criteria | None = None,
) -> EvalRun:
    """Roll `agent` out for every user (leading [U] axis of `states`; n_users when states is None)."""
    cfg = cfg.validate()
    leaves = jax.tree_util.tree_leaves(states)
    if n_users is None:
        require(bool(leaves), "run_evaluation: pass n_users for an agent without per-user state")
        n_users = int(leaves[0].shape[0])
    require(all(x.shape[0] == n_users for x in leaves), f"run_evaluation: every state leaf needs a leading [U={n_users}] axis")
    user_ids = np.arange(n_users) if user_ids is None else np.asarray(user_ids)
    require(user_ids.shape == (n_users,), f"run_evaluation: user_ids must be [{n_users}], got {user_ids.shape}")
    n_steps = cfg.n_steps or episode_length(env)
    rows = cfg.rows
    keys, reset_keys = evaluation_keys(cfg.seeds, cfg.episodes, user_ids)
    evaluate = make_evaluate(env, n_steps)

    def chunk_fn(agent, states, keys, reset_keys):
        tr = evaluate(agent, states, keys, reset_keys)
        out = {"returns": tr.returns, "lengths": tr.lengths, "nan_actions": tr.nan_actions}
        if criteria is not None:
            out["criteria"] = criteria(tr)
        keep = min(cfg.keep_episodes, jnp.shape(reset_keys)[0])
        if keep:
            out["trajectories"] = jax.tree_util.tree_map(lambda x: x[:, :keep], tr)
        return out

    t0 = time.perf_counter()
    keys, reset_keys = np.asarray(keys), np.asarray(reset_keys)  # host-side slicing: no per-shape compiles
    static = (env, n_steps, criteria, cfg.keep_episodes)
    compile_at = lambda c: _compiled(chunk_fn, static, (agent, states, keys[:, :c], reset_keys[:c]))  # noqa: E731
    plan = None
    if cfg.chunk_episodes:
        chunk = cfg.chunk()
        compiled = compile_at(chunk)
    else:  # as many rows per call as the device's memory holds (one compile when all of them fit)
        plan, compiled = plan_rows(compile_at, rows, cfg.memory_budget_bytes or device_budget(), probe_rows=4096)
        chunk = plan.rows_per_call
    n_chunks = -(-rows // chunk)
    pad = n_chunks * chunk - rows
    keys = np.concatenate([keys, np.repeat(keys[:, -1:], pad, 1)], 1)
    reset_keys = np.concatenate([reset_keys, np.repeat(reset_keys[-1:], pad, 0)], 0)
    compile_s = time.perf_counter() - t0
    outs = []
    bar = progress_bar(rows * n_users, f"evaluate {agent.name}", "episode", enabled=cfg.progress)
    try:
        for i in range(n_chunks):
            sl = slice(i * chunk, (i + 1) * chunk)
            out = jax.device_get(compiled(agent, states, keys[:, sl], reset_keys[sl]))
            outs.append(out)
            done = min((i + 1) * chunk, rows) - i * chunk
            bar.update(done * n_users)
            bar.set_postfix(nan_actions=int(sum(np.sum(o["nan_actions"]) for o in outs)))
    finally:
        bar.close()
    wall_s = time.perf_counter() - t0
    cat = lambda name: np.concatenate([o[name] for o in outs], 1)[:, :rows]
    s, e = len(cfg.seeds), cfg.episodes
    crit = {}
    if criteria is not None:
        for name in outs[0]["criteria"]:
            crit[name] = _stack_rows(np.concatenate([o["criteria"][name] for o in outs], 1)[:, :rows], s, e)
    traj = outs[0].get("trajectories")
    if traj is not None:
        traj = Trajectories(*(np.asarray(x) for x in traj))
    return EvalRun(
        returns=_stack_rows(cat("returns"), s, e),
        lengths=_stack_rows(cat("lengths"), s, e),
        nan_actions=_stack_rows(cat("nan_actions"), s, e),
        criteria=crit,
        trajectories=traj,
        n_steps=n_steps,
        wall_s=wall_s,
        compile_s=compile_s,
        env_steps=int(n_users * n_chunks * chunk * n_steps),
        chunk_episodes=chunk,
        memory=plan,
    )


def results_from_run(
    run: EvalRun,
    user_names,
    task: str,
    method: str,
    reference: ScoreReference | None,
    cfg: EvalConfig,
    config: dict | None = None,
    n_query: int | None = None,
) -> dict:
    """The results document (results.py) of a run; user_names in the order of the users evaluated."""
    names = list(user_names)
    require(len(names) == run.returns.shape[0], f"results: {len(names)} user names for {run.returns.shape[0]} users")
    require(len(set(names)) == len(names), f"results: user names must be distinct, got {names}")
    users = {
        name: user_summary(run.returns[i], run.lengths[i], run.nan_actions[i], reference, {k: v[i] for k, v in run.criteria.items()})
        for i, name in enumerate(names)
    }
    full = {"eval": {"episodes": cfg.episodes, "seeds": list(cfg.seeds), "n_steps": run.n_steps, "chunk_episodes": run.chunk_episodes},
            **(config or {})}
    return results_doc(task, method, users, cfg.seeds, cfg.episodes, run.n_steps, reference, full, n_query, run.wall_s, run.compile_s)


def random_agent(env) -> Agent:
    """Uniform random actions within the actuators' bounds (the 'random' score reference)."""
    low, high = (jnp.asarray(x) for x in action_bounds(env))
    return policy_agent(lambda obs, key: jax.random.uniform(key, (obs.shape[0], low.shape[0]), minval=low, maxval=high), name="random")


def measure_reference(env, expert: Agent, cfg: EvalConfig, expert_states: Any = None, source: str = "measured") -> ScoreReference:
    """Our own score reference: mean returns of uniform random actions and of an expert agent (e.g.
    policy_agent(load_policy(dir, 'expert'))) on the same episodes and seeds."""
    rnd = run_evaluation(env, random_agent(env), None, cfg, n_users=1)
    exp = run_evaluation(env, expert, expert_states, cfg, n_users=None if expert_states is not None else 1)
    return reference_from_returns(rnd.returns.reshape(-1), exp.returns.reshape(-1), source=source)
