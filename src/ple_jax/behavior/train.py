"""Behaviour policies the D4RL way: SAC on our MJX tasks, a snapshot at every evaluation, resumable.

    run = train_behavior("hopper", SACConfig(), "runs/behavior/hopper", progress=print)
    run = train_behavior("hopper", cfg, "runs/behavior/hopper", resume=True)    # continue a stopped run
    run.index["labels"]       # {'expert': 'step_001966080', 'medium': 'step_000262144', 'final': ...}
    policy = load_policy(run.directory, "medium")

D4RL built its data with SAC (rlkit): medium = an early-stopped policy at about 1/3 of the expert's
return, medium-replay = the replay buffer until then, expert = the trained policy. A run here keeps the
policy (params + observation normaliser) at every evaluation with its eval return, so the medium policy
and the sequence of policies before it (to regenerate replay-like data) come from the same run.

Training is brax `sac.train`'s algorithm run by `sac.SACProgram` (same parts, same key schedule, equal
params; see sac.py for why not brax's trainer itself): one epoch = num_timesteps / (num_evals - 1) env
steps, then an evaluation, a snapshot and a checkpoint of the whole training state under `resume_dir`
(default <directory>/.resume, never committed). `cfg.max_wall_s` stops the run after the last epoch that
fits; `resume=True` continues it from its checkpoint, bit for bit when the replay part is there.

Evaluation: `make_episode_returns` (rollout.py) with the deterministic (or, per cfg, stochastic) policy,
cfg.num_eval_envs episodes from fresh initial states, first episode per slot, up to episode_length steps;
it stops once every episode has ended. Training envs use `FreshAutoResetWrapper` (new initial state per
episode) when cfg.fresh_resets, else brax's AutoResetWrapper (every slot returns to its own first state).
Host-side and not jittable; the hot loop (env steps and SGD) is one jitted program per epoch.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
from brax import envs as brax_envs
from brax.envs.base import Env, Wrapper

from ple_jax.behavior import sac
from ple_jax.behavior.config import PolicyNetwork, SACConfig
from ple_jax.behavior.replay import buffer_transitions
from ple_jax.behavior.rollout import make_episode_returns
from ple_jax.behavior.snapshots import PolicyParams, SnapshotWriter, make_policy_fn, read_index
from ple_jax.checkpoint import check_same
from ple_jax.envs import FreshAutoResetWrapper, make_env
from ple_jax.errors import require
from ple_jax.progress import host_loop, progress_bar

RESUME_DIR = ".resume"  # under the run directory unless resume_dir says otherwise


class BehaviorRun(NamedTuple):
    directory: Path
    index: dict  # the final index.json (curve, snapshots, labels, status, resumes)
    params: PolicyParams | None  # the final (normalizer, policy) params; None when stopped early
    transitions: dict | None = None  # keep_replay, trained to done in this call: the replay buffer in order (replay.buffer_transitions)


class _KeepMetrics(Wrapper):
    """Carries metric keys that outer wrappers added (brax's EvalWrapper adds 'reward') through `step`.

    brax's own envs update state.metrics in place; LocomotionEnv.step returns a fresh metrics dict, and
    brax's EpisodeWrapper scans over step, so without this the scan carry changes structure.
    """

    def step(self, state, action):
        nxt = self.env.step(state, action)
        return nxt.replace(metrics={**state.metrics, **nxt.metrics})


def training_wrapper(fresh_resets: bool):
    """`wrap(env, episode_length)` -> the batched training env: fresh resets or brax's wrappers."""

    def wrap(env: Env, episode_length: int = 1000, action_repeat: int = 1, randomization_fn=None) -> Env:
        require(action_repeat == 1 and randomization_fn is None, "behavior: action_repeat=1 and no randomization")
        if fresh_resets:
            return brax_envs.training.VmapWrapper(FreshAutoResetWrapper(env, episode_length))
        return brax_envs.training.wrap(_KeepMetrics(env), episode_length=episode_length)

    return wrap


def _entry(steps: int, returns: np.ndarray, lengths: np.ndarray, wall_s: float, sps: float | None, metrics: dict) -> dict:
    """One curve point: the evaluation's statistics and the epoch's mean SGD metrics."""
    get = lambda k: float(metrics[k]) if k in metrics else None  # noqa: E731
    return {
        "env_steps": int(steps),
        "eval_return": float(returns.mean()),
        "eval_return_std": float(returns.std()),
        "eval_length": float(lengths.mean()),
        "wall_s": round(wall_s, 2),
        "sps": None if sps is None else round(sps, 1),
        "critic_loss": get("critic_loss"),
        "actor_loss": get("actor_loss"),
        "alpha": get("alpha"),
    }


def medium_target_of(expert_run: str | os.PathLike, medium_fraction: float = 1.0 / 3.0) -> float:
    """medium_fraction * the best eval return of a finished or stopped run (D4RL: medium ≈ 1/3 of expert)."""
    index = read_index(expert_run)
    require(bool(index.get("snapshots")), f"{expert_run}: no snapshots, so no expert return to take 1/3 of")
    return medium_fraction * max(float(r["eval_return"]) for r in index["snapshots"])


def train_behavior(
    env: Env | str,
    cfg: SACConfig,
    directory: str | os.PathLike,
    *,
    task: str | None = None,
    progress: Callable[[dict], None] | None = None,
    resume: bool = False,
    resume_dir: str | os.PathLike | None = None,
    save_replay: bool = True,
    medium_return: float | None = None,
    keep_replay: bool = False,
) -> BehaviorRun:
    """Train SAC on `env` (a brax Env or a task name for make_env) and snapshot every evaluation.

    directory: new or empty (or, with resume, a run to continue); receives index.json and one .msgpack per
    snapshot (snapshots.py). resume: continue the run in `directory` from its latest checkpoint (cfg must
    equal the run's except max_wall_s); a directory without a run starts fresh. resume_dir: where the
    training state goes (default <directory>/.resume); save_replay: also checkpoint the envs and replay
    buffer (else a resume refills the buffer, see sac.py). medium_return: label as 'medium' the snapshot
    closest to this return instead of medium_fraction * the run's best (a run trained for its medium policy
    and replay data, with the target from the expert run: medium_target_of).
    progress: called after each evaluation with its curve entry (env_steps, eval_return, eval_return_std,
    eval_length, wall_s, sps, critic_loss, actor_loss, alpha; 'snapshot': name, or None at step 0).
    Returns the directory, the final index (index['status'] is 'done', or 'stopped: max_wall_s' when
    cfg.max_wall_s ended the run early), the final params when done and, with keep_replay, the whole replay buffer
    in insertion order when done (D4RL's medium-replay: replay.split_episodes up to the medium snapshot's env
    steps; max_replay_size must hold every step). Not jittable.
    """
    cfg = cfg.validate()
    if isinstance(env, str):
        task = task or env
        env = make_env(env)
    require(isinstance(env, Env), f"behavior: expected a brax Env or a task name, got {type(env).__name__}")
    network = PolicyNetwork(env.observation_size, env.action_size, tuple(cfg.hidden_layer_sizes), cfg.normalize_observations)
    directory = Path(directory)
    resume_dir = Path(resume_dir) if resume_dir is not None else directory / RESUME_DIR
    program = sac.SACProgram(env, cfg, training_wrapper(cfg.fresh_resets), keep_history=keep_replay)
    evaluate = jax.jit(make_episode_returns(env, make_policy_fn(network, cfg.deterministic_eval), cfg.num_eval_envs, cfg.episode_length))
    meta = {
        "task": task or type(env).__name__,
        "sac": cfg.to_json(),
        "eval": {"deterministic": cfg.deterministic_eval, "episodes": cfg.num_eval_envs, "episode_length": cfg.episode_length},
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        **({"replay_history": True} if keep_replay else {}),  # the buffer holds every step: a resume must keep it so
    }
    t0 = time.perf_counter()
    continuing = resume and (directory / "index.json").exists()
    if continuing:
        writer = SnapshotWriter.reopen(directory)
        check_same(writer.index["sac"], cfg.to_json(), str(directory), ignore=("max_wall_s",))
        require(bool(writer.index.get("replay_history")) == keep_replay,
                f"{directory}: the run was started with keep_replay={bool(writer.index.get('replay_history'))} (its buffer's size), not {keep_replay}")
        require(writer.medium_return == medium_return,
                f"{directory}: the run was started with medium_return {writer.medium_return}, not {medium_return}")
        if writer.index["status"] == "done":
            return BehaviorRun(directory, writer.index, None)
        latest = sac.latest_epoch(resume_dir)
        require(latest is not None, f"{resume_dir}: no training-state checkpoint to resume {directory} from")
        epoch, saved = latest
        state, had_replay = sac.restore_state(program, resume_dir, epoch)
        # a run killed between an evaluation and its checkpoint redoes that epoch: drop what it recorded
        writer.truncate(int(saved["env_steps"]))
        wall0 = writer.index["curve"][-1]["wall_s"] if writer.index["curve"] else 0.0
        writer.index.setdefault("resumes", []).append(
            {"epoch": epoch, "env_steps": sac.env_steps(state), "replay": had_replay, "device": meta["device"]})
        writer.finish("running", device=meta["device"], backend=meta["backend"])
    else:
        require(medium_return is None or np.isfinite(medium_return), f"behavior: medium_return must be finite, got {medium_return}")
        writer = SnapshotWriter(directory, network, meta, cfg.medium_fraction, medium_return)
        state, epoch, wall0 = program.start(), 0, 0.0
        # the evaluation before training (brax's too) enters the curve, without a snapshot; the learner-only
        # checkpoint of epoch 0 stops a broken Orbax install here rather than after the first epoch
        stats = evaluate(sac.policy_params(state), jax.random.fold_in(state.eval_key, 0))
        entry = _entry(0, np.asarray(stats.returns), np.asarray(stats.lengths), time.perf_counter() - t0, None, {})
        writer.record_eval(entry)
        sac.save_state(resume_dir, 0, state, {"env_steps": sac.env_steps(state)}, with_replay=False)
        if progress is not None:
            progress({**entry, "snapshot": None})

    def one_epoch(carry: tuple) -> tuple[tuple, dict]:
        """Train an epoch, evaluate, snapshot and checkpoint it (all inside the chunk: its wall time is what the
        budget rule predicts with)."""
        state, epoch = carry
        t_epoch = time.perf_counter()
        state, metrics = program.epoch(state)
        metrics = jax.device_get(metrics)
        train_s = time.perf_counter() - t_epoch
        epoch += 1
        steps = sac.env_steps(state)
        stats = evaluate(sac.policy_params(state), jax.random.fold_in(state.eval_key, epoch))
        sps = program.steps_per_epoch * cfg.num_envs / train_s
        entry = _entry(steps, np.asarray(stats.returns), np.asarray(stats.lengths), wall0 + time.perf_counter() - t0, sps, metrics)
        writer.record_eval(entry)
        record = writer.add(jax.device_get(sac.policy_params(state)), entry)
        sac.save_state(resume_dir, epoch, state, {"env_steps": steps}, with_replay=save_replay and epoch < program.num_epochs)
        return (state, epoch), {**entry, "snapshot": record["name"]}

    try:
        end = host_loop(one_epoch, (state, epoch), program.num_epochs - epoch,
                        progress_bar(program.num_epochs, "sac", "epoch", enabled=progress is None, initial=epoch),
                        postfix=lambda e: {"eval_return": f"{e['eval_return']:.0f}"}, fetch=lambda e: e,
                        after_chunk=None if progress is None else (lambda i, carry, e, late: progress(e)),
                        time_budget_s=cfg.max_wall_s, started=t0, budget_before_chunk=True)
    except BaseException as e:
        writer.finish(f"failed: {type(e).__name__}: {e}"[:500], wall_s=round(wall0 + time.perf_counter() - t0, 2))
        raise
    (state, epoch), status = end.state, "stopped: max_wall_s" if end.out_of_time else "done"
    index = writer.finish(status, wall_s=round(wall0 + time.perf_counter() - t0, 2))
    params = jax.device_get(sac.policy_params(state)) if status == "done" else None
    transitions = buffer_transitions(program, state) if keep_replay and status == "done" else None
    return BehaviorRun(directory, index, params, transitions)
