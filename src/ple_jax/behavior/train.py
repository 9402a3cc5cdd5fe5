"""Behaviour policies the D4RL way: brax SAC on our MJX tasks, a snapshot at every evaluation.

    run = train_behavior("hopper", RECIPES["hopper"], "runs/behavior/hopper", progress=print)
    run.index["labels"]       # {'expert': 'step_001966080', 'medium': 'step_000262144', 'final': ...}
    policy = load_policy(run.directory, "medium")

D4RL built its data with SAC (rlkit): medium = an early-stopped policy at about 1/3 of the expert's
return, medium-replay = the replay buffer until then, expert = the trained policy. A run here keeps the
policy (params + observation normaliser) at every evaluation with its eval return, so the medium policy
and the sequence of policies before it (to regenerate replay-like data) come from the same run.

How params reach the snapshot: brax's SAC exposes them only through its `checkpoint_logdir` (saved just
before each evaluation, Orbax) and calls `progress_fn(step, metrics)` right after that evaluation. The
progress hook reads that checkpoint back, writes a compact snapshot (snapshots.py) with the eval metrics,
and deletes brax's copy. The evaluation before training (step 0) has no checkpoint: it enters the curve
only. A save/load round trip through brax's checkpoint code runs before training, so a broken
Orbax/flax install stops the run in seconds instead of at the first evaluation.

Environments: training envs use `FreshAutoResetWrapper` (new initial state per episode) when
cfg.fresh_resets, else brax's AutoResetWrapper (every slot returns to its own first state); brax's
evaluator always gets brax's own wrappers, which count the first episode of each eval env from a fresh
key, with correct episode lengths. Host-side and not jittable (brax's trainer is a Python loop); the
hot loop (env steps and SGD) runs jitted on the device inside brax.
"""

from __future__ import annotations

import functools
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
from brax import envs as brax_envs
from brax.envs.base import Env, Wrapper

from ple_jax.behavior.config import PolicyNetwork, SACConfig
from ple_jax.behavior.snapshots import PolicyParams, SnapshotWriter, params_template
from ple_jax.compat import ensure_brax_compat
from ple_jax.envs import FreshAutoResetWrapper, make_env
from ple_jax.errors import require

_CKPT = ".brax_checkpoints"  # brax's per-evaluation Orbax checkpoints, deleted once converted


class BehaviorRun(NamedTuple):
    directory: Path
    index: dict  # the final index.json (curve, snapshots, labels, status)
    params: PolicyParams | None  # brax's final (normalizer, policy) params; None when stopped early


class _EvalEnv(Wrapper):
    """Marks the env handed to brax as `eval_env`, so `_wrap_fn` gives it brax's own wrappers."""


class _KeepMetrics(Wrapper):
    """Carries metric keys that outer wrappers added (brax's EvalWrapper adds 'reward') through `step`.

    brax's own envs update state.metrics in place; LocomotionEnv.step returns a fresh metrics dict, and
    brax's EpisodeWrapper scans over step, so without this the scan carry changes structure.
    """

    def step(self, state, action):
        nxt = self.env.step(state, action)
        return nxt.replace(metrics={**state.metrics, **nxt.metrics})


class _StopTraining(Exception):
    """Raised from brax's progress_fn when the wall-clock budget is spent."""


def _wrap_fn(fresh_resets: bool):
    """brax `wrap_env_fn`: training envs (fresh or brax resets) vs the evaluator's env (brax's)."""

    def wrap(env: Env, episode_length: int = 1000, action_repeat: int = 1, randomization_fn=None) -> Env:
        require(action_repeat == 1 and randomization_fn is None, "behavior: action_repeat=1 and no randomization")
        if isinstance(env, _EvalEnv):
            return brax_envs.training.wrap(_KeepMetrics(env.env), episode_length=episode_length)
        if fresh_resets:
            return brax_envs.training.VmapWrapper(FreshAutoResetWrapper(env, episode_length))
        return brax_envs.training.wrap(_KeepMetrics(env), episode_length=episode_length)

    return wrap


def _network_factory(cfg: SACConfig):
    from brax.training.agents.sac import networks as sac_networks

    return functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=tuple(cfg.hidden_layer_sizes))


def _preflight_checkpoint(ckpt_dir: Path, network: PolicyNetwork, factory) -> None:
    """Round-trip dummy params through brax's SAC checkpoint save/load (see module docstring)."""
    from brax.training.agents.sac import checkpoint as sac_checkpoint

    params = params_template(network)
    config = sac_checkpoint.network_config(network.obs_size, network.action_size, network.normalize_observations, factory)
    try:
        sac_checkpoint.save(ckpt_dir / "preflight", 0, params, config)
        loaded = sac_checkpoint.load(ckpt_dir / "preflight" / f"{0:012d}")
    except Exception as e:
        raise RuntimeError(f"brax's SAC checkpointing does not work with this orbax/flax ({type(e).__name__}: {e})") from e
    same = jax.tree.map(lambda a, b: bool(np.array_equal(np.asarray(a), np.asarray(b))), tuple(params), tuple(loaded))
    require(all(jax.tree.leaves(same)), "brax checkpoint round trip changed the params")
    shutil.rmtree(ckpt_dir / "preflight")


def _entry(step: int, metrics: dict, wall_s: float) -> dict:
    """One curve point from brax's metrics (eval/* always; training/* after the first epoch)."""
    get = lambda k: float(metrics[k]) if k in metrics else None
    return {
        "env_steps": int(step),
        "eval_return": get("eval/episode_reward"),
        "eval_return_std": get("eval/episode_reward_std"),
        "eval_length": get("eval/avg_episode_length"),
        "wall_s": round(wall_s, 2),
        "sps": get("training/sps"),
        "critic_loss": get("training/critic_loss"),
        "actor_loss": get("training/actor_loss"),
        "alpha": get("training/alpha"),
    }


def train_behavior(
    env: Env | str,
    cfg: SACConfig,
    directory: str | os.PathLike,
    *,
    task: str | None = None,
    progress: Callable[[dict], None] | None = None,
) -> BehaviorRun:
    """Train brax SAC on `env` (a brax Env or a task name for make_env) and snapshot every evaluation.

    directory: new or empty; receives index.json and one .msgpack per snapshot (snapshots.py).
    progress: called after each evaluation with its curve entry (env_steps, eval_return, eval_return_std,
    eval_length, wall_s, sps, critic_loss, actor_loss, alpha; 'snapshot': name, or None at step 0).
    Returns the directory, the final index (index['status'] is 'done', or 'stopped: max_wall_s' when
    cfg.max_wall_s ended the run early) and brax's final params (equal to the 'final' snapshot's when
    done). Not jittable.
    """
    cfg = cfg.validate()
    ensure_brax_compat()
    from brax.training.agents.sac import checkpoint as sac_checkpoint
    from brax.training.agents.sac import train as sac

    if isinstance(env, str):
        task = task or env
        env = make_env(env)
    require(isinstance(env, Env), f"behavior: expected a brax Env or a task name, got {type(env).__name__}")
    network = PolicyNetwork(env.observation_size, env.action_size, tuple(cfg.hidden_layer_sizes), cfg.normalize_observations)
    directory = Path(directory)
    meta = {
        "task": task or type(env).__name__,
        "sac": cfg.to_json(),
        "eval": {"deterministic": cfg.deterministic_eval, "episodes": cfg.num_eval_envs, "episode_length": cfg.episode_length},
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
    }
    writer = SnapshotWriter(directory, network, meta, cfg.medium_fraction)
    ckpt_dir = directory / _CKPT
    factory = _network_factory(cfg)
    _preflight_checkpoint(ckpt_dir, network, factory)

    t0 = time.perf_counter()
    epoch_s: list[float] = []  # wall time between consecutive evaluations

    def progress_fn(step: int, metrics: dict) -> None:
        now = time.perf_counter() - t0
        if writer.index["curve"]:
            epoch_s.append(now - writer.index["curve"][-1]["wall_s"])
        entry = _entry(step, metrics, now)
        writer.record_eval(entry)
        path = ckpt_dir / f"{int(step):012d}"
        record = None
        if path.is_dir():  # brax saved (normalizer, policy) just before this evaluation
            params = sac_checkpoint.load(path)
            record = writer.add((params[0], params[1]), entry)
            shutil.rmtree(path)
        if progress is not None:
            progress({**entry, "snapshot": record["name"] if record else None})
        last = step >= cfg.num_timesteps  # brax's final evaluation: nothing left to stop
        if cfg.max_wall_s is not None and epoch_s and not last and now + min(epoch_s) > cfg.max_wall_s:
            raise _StopTraining

    status, params = "done", None
    try:
        _, params, _ = sac.train(
            environment=env,
            eval_env=_EvalEnv(env),
            wrap_env_fn=_wrap_fn(cfg.fresh_resets),
            network_factory=factory,
            progress_fn=progress_fn,
            checkpoint_logdir=str(ckpt_dir),
            **{**cfg.brax_kwargs(), "max_replay_size": min(cfg.max_replay_size, cfg.num_timesteps)},
        )
    except _StopTraining:
        status = "stopped: max_wall_s"
    except BaseException as e:
        writer.finish(f"failed: {type(e).__name__}: {e}"[:500], wall_s=round(time.perf_counter() - t0, 2))
        raise
    finally:
        shutil.rmtree(ckpt_dir, ignore_errors=True)
    index = writer.finish(status, wall_s=round(time.perf_counter() - t0, 2))
    return BehaviorRun(directory, index, None if params is None else (params[0], params[1]))
