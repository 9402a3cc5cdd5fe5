"""Resumable single-device SAC, built from brax's parts: brax `sac.train`'s algorithm, with its state on disk.

    program = SACProgram(env, cfg, wrap_env)      # env: brax Env; wrap_env: the batched training wrapper
    state = program.start()                       # SACState: learner, envs, prefilled buffer, keys
    state, metrics = program.epoch(state)        # one of brax's epochs: cfg-sized scan of training steps
    save_state(resume_dir, epoch, state)          # Orbax; restore_state(...) continues bit for bit

Why not brax's `sac.train`: it keeps the critic, the optimisers and the replay buffer inside one Python
call, so a run cannot outlive its process (its `restore_checkpoint_path` reloads the policy only). A lent
GPU call lasts at most 10 minutes and an expert walker needs longer. Here the same pieces (brax's SAC
networks, losses, `gradient_update_fn`, `UniformSamplingQueue`, `actor_step`, running statistics) run in
the same order with the same key schedule on one device, without pmap; `tests/behavior/test_sac.py`
checks that the params after training equal `sac.train`'s, and that a run stopped and resumed from its
checkpoint ends with the bytes of an uninterrupted one.

A checkpoint has two parts under `resume_dir`: `learner/` (params, optimiser states, normaliser, keys:
~4 MB for 256x256 networks) and `replay/` (the envs' states and the replay buffer: max_replay_size rows,
~180 MB for Walker2d at 2^20). Resuming from `learner/` alone (e.g. on another machine) starts fresh envs
and refills the buffer with min_replay_size transitions of the current policy: the run continues, not
bit for bit (`SACState.resumed_without_replay` counts how often).

Shapes: B = cfg.num_envs envs per actor step; a training step = one actor step (B transitions) then
cfg.grad_updates_per_step SGD steps on batches of cfg.batch_size from the buffer.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.envs.base import Env
from brax.training import acting, gradients, replay_buffers
from brax.training import types as brax_types
from brax.training.acme import running_statistics, specs
from brax.training.agents.sac import losses as sac_losses
from brax.training.agents.sac import networks as sac_networks
from brax.training.agents.sac.train import TrainingState
from brax.training.types import Transition

from ple_jax import checkpoint as ckpt
from ple_jax.behavior.config import SACConfig
from ple_jax.errors import require

Array = jax.Array


class SACState(NamedTuple):
    training: TrainingState  # brax's learner state (params, optimiser states, normaliser, step counters)
    env: Any  # brax State of the B training envs (wrapped)
    buffer: replay_buffers.ReplayBufferState
    key: Array  # brax's local_key: split once per epoch
    eval_key: Array  # evaluation keys are fold_in(eval_key, epoch)
    refill_key: Array  # keys of a resume without the replay buffer
    resumed_without_replay: Array  # int32 []: how many times the buffer was refilled on resume


class SACProgram:
    """The jitted programs of one SAC run (env wrapped for training, networks, buffer, updates)."""

    def __init__(self, env: Env, cfg: SACConfig, wrap_env, keep_history: bool = False):
        """env: a brax Env; wrap_env(env, episode_length) -> the batched training env (VmapWrapper inside).
        keep_history: size the buffer to hold every step of the run (the prefill's too; D4RL's medium-replay) instead
        of brax's min(max_replay_size, num_timesteps), which drops the oldest rows once the run passes num_timesteps."""
        self.cfg = cfg
        self.keep_history = keep_history
        self.env = wrap_env(env, cfg.episode_length)
        self.obs_size, self.action_size = env.observation_size, env.action_size
        require(isinstance(self.obs_size, int), "behavior: SAC needs a flat observation")
        normalize = running_statistics.normalize if cfg.normalize_observations else (lambda x, y: x)
        self.networks = sac_networks.make_sac_networks(
            self.obs_size, self.action_size, preprocess_observations_fn=normalize,
            hidden_layer_sizes=tuple(cfg.hidden_layer_sizes))
        self.make_policy = sac_networks.make_inference_fn(self.networks)
        self.alpha_opt = optax.adam(learning_rate=3e-4)  # brax's fixed alpha learning rate
        self.policy_opt = optax.adam(learning_rate=cfg.learning_rate)
        self.q_opt = optax.adam(learning_rate=cfg.learning_rate)
        dummy_obs, dummy_action = jnp.zeros((self.obs_size,)), jnp.zeros((self.action_size,))
        dummy = Transition(observation=dummy_obs, action=dummy_action, reward=0.0, discount=0.0, next_observation=dummy_obs,
                           extras={"state_extras": {"truncation": 0.0}, "policy_extras": {}})
        self.dummy_transition = dummy  # the buffer's row layout (ravel_pytree order; behavior/replay.py reads rows back)
        self.buffer = replay_buffers.UniformSamplingQueue(
            max_replay_size=self.max_replay_size, dummy_data_sample=dummy,
            sample_batch_size=cfg.batch_size * cfg.grad_updates_per_step)
        alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
            sac_network=self.networks, reward_scaling=cfg.reward_scaling, discounting=cfg.discounting,
            action_size=self.action_size)
        self._alpha_update = gradients.gradient_update_fn(alpha_loss, self.alpha_opt, pmap_axis_name=None)
        self._critic_update = gradients.gradient_update_fn(critic_loss, self.q_opt, pmap_axis_name=None)
        self._actor_update = gradients.gradient_update_fn(actor_loss, self.policy_opt, pmap_axis_name=None)
        self.prefill = jax.jit(self._prefill, donate_argnums=0)
        self.epoch = jax.jit(self._epoch, donate_argnums=0)

    # -- sizes (brax's arithmetic) -------------------------------------------------------------
    @property
    def max_replay_size(self) -> int:
        brax = min(self.cfg.max_replay_size, self.cfg.num_timesteps)
        return max(brax, self.total_env_steps) if self.keep_history else brax

    @property
    def total_env_steps(self) -> int:
        """Env steps of the whole run: the prefill's and every epoch's (≥ num_timesteps by brax's rounding)."""
        return (self.prefill_actor_steps + self.num_epochs * self.steps_per_epoch) * self.cfg.num_envs

    @property
    def prefill_actor_steps(self) -> int:
        return -(-self.cfg.min_replay_size // self.cfg.num_envs)

    @property
    def num_epochs(self) -> int:
        return max(self.cfg.num_evals - 1, 1)

    @property
    def steps_per_epoch(self) -> int:
        """Training steps per epoch: ceil((num_timesteps - prefill env steps) / (epochs * B))."""
        cfg = self.cfg
        return -(-(cfg.num_timesteps - self.prefill_actor_steps * cfg.num_envs) // (self.num_epochs * cfg.num_envs))

    # -- state ---------------------------------------------------------------------------------
    def start(self) -> SACState:
        """A fresh run after brax's replay prefill (the state brax's first epoch starts from)."""
        return self.prefill(*self.init())

    def template(self) -> SACState:
        """Shapes and dtypes of a live state (jax.ShapeDtypeStruct leaves), for restoring checkpoints."""
        return jax.eval_shape(lambda: self._prefill(*self.init()))

    def init(self) -> tuple[SACState, Array]:
        """Fresh learner, envs and empty buffer, with brax `sac.train`'s key schedule for cfg.seed; and the
        prefill key."""
        rng = jax.random.PRNGKey(self.cfg.seed)
        rng, _ = jax.random.split(rng)  # brax: the randomization_fn key
        global_key, local_key = jax.random.split(rng)
        local_key = jax.random.fold_in(local_key, 0)  # process index
        key_policy, key_q = jax.random.split(global_key)
        log_alpha = jnp.asarray(0.0, dtype=jnp.float32)
        policy_params = self.networks.policy_network.init(key_policy)
        q_params = self.networks.q_network.init(key_q)
        training = TrainingState(
            policy_optimizer_state=self.policy_opt.init(policy_params), policy_params=policy_params,
            q_optimizer_state=self.q_opt.init(q_params), q_params=q_params, target_q_params=q_params,
            gradient_steps=brax_types.UInt64(hi=0, lo=0), env_steps=brax_types.UInt64(hi=0, lo=0),
            alpha_optimizer_state=self.alpha_opt.init(log_alpha), alpha_params=log_alpha,
            normalizer_params=running_statistics.init_state(specs.Array((self.obs_size,), jnp.dtype("float32"))))
        local_key, rb_key, env_key, eval_key = jax.random.split(local_key, 4)
        env_state = self.env.reset(jax.random.split(env_key, self.cfg.num_envs))
        buffer_state = self.buffer.init(jax.random.split(rb_key, 1)[0])
        prefill_key, local_key = jax.random.split(local_key)
        refill_key = jax.random.fold_in(eval_key, 2**31 - 1)
        state = SACState(training, env_state, buffer_state, local_key, eval_key, refill_key, jnp.zeros((), jnp.int32))
        # a copy per leaf: target_q_params starts as q_params itself, and the programs donate their input
        return jax.tree_util.tree_map(jnp.array, state), jax.random.split(prefill_key, 1)[0]

    def refill(self, state: SACState) -> SACState:
        """`state` with fresh envs and an empty buffer, refilled by its current policy (resume without replay)."""
        k_env, k_rb, k_pre, nxt = jax.random.split(state.refill_key, 4)
        fresh = state._replace(env=self.env.reset(jax.random.split(k_env, self.cfg.num_envs)), buffer=self.buffer.init(k_rb),
                               refill_key=nxt, resumed_without_replay=state.resumed_without_replay + 1)
        # a copy per leaf, as init's: prefill donates its input, and the MJX envs' batched reset state holds obs and
        # info['final_obs'] as one array (donating it twice is an error)
        return self.prefill(jax.tree_util.tree_map(jnp.array, fresh), k_pre)

    # -- programs (brax's sac.train bodies, pmap removed) --------------------------------------
    def _experience(self, training: TrainingState, env_state, buffer_state, key):
        policy = self.make_policy((training.normalizer_params, training.policy_params))
        env_state, transitions = acting.actor_step(self.env, env_state, policy, key, extra_fields=("truncation",))
        normalizer = running_statistics.update(training.normalizer_params, transitions.observation)
        buffer_state = self.buffer.insert(buffer_state, transitions)
        training = training.replace(normalizer_params=normalizer, env_steps=training.env_steps + self.cfg.num_envs)
        return training, env_state, buffer_state

    def _prefill(self, state: SACState, key: Array) -> SACState:
        def body(carry, _):
            training, env_state, buffer_state, key = carry
            key, new_key = jax.random.split(key)
            training, env_state, buffer_state = self._experience(training, env_state, buffer_state, key)
            return (training, env_state, buffer_state, new_key), ()

        carry = (state.training, state.env, state.buffer, key)
        training, env_state, buffer_state, _ = jax.lax.scan(body, carry, (), length=self.prefill_actor_steps)[0]
        return state._replace(training=training, env=env_state, buffer=buffer_state)

    def _sgd_step(self, carry, transitions: Transition):
        ts, key = carry
        tau = self.cfg.tau
        key, key_alpha, key_critic, key_actor = jax.random.split(key, 4)
        alpha_loss, alpha_params, alpha_opt_state = self._alpha_update(
            ts.alpha_params, ts.policy_params, ts.normalizer_params, transitions, key_alpha, optimizer_state=ts.alpha_optimizer_state)
        alpha = jnp.exp(ts.alpha_params)
        critic_loss, q_params, q_opt_state = self._critic_update(
            ts.q_params, ts.policy_params, ts.normalizer_params, ts.target_q_params, alpha, transitions, key_critic,
            optimizer_state=ts.q_optimizer_state)
        actor_loss, policy_params, policy_opt_state = self._actor_update(
            ts.policy_params, ts.normalizer_params, ts.q_params, alpha, transitions, key_actor,
            optimizer_state=ts.policy_optimizer_state)
        target = jax.tree_util.tree_map(lambda x, y: x * (1 - tau) + y * tau, ts.target_q_params, q_params)
        metrics = {"critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss, "alpha": jnp.exp(alpha_params)}
        ts = ts.replace(policy_optimizer_state=policy_opt_state, policy_params=policy_params, q_optimizer_state=q_opt_state,
                        q_params=q_params, target_q_params=target, gradient_steps=ts.gradient_steps + 1,
                        alpha_optimizer_state=alpha_opt_state, alpha_params=alpha_params)
        return (ts, key), metrics

    def _training_step(self, training, env_state, buffer_state, key):
        experience_key, training_key = jax.random.split(key)
        training, env_state, buffer_state = self._experience(training, env_state, buffer_state, experience_key)
        buffer_state, transitions = self.buffer.sample(buffer_state)
        transitions = jax.tree_util.tree_map(
            lambda x: jnp.reshape(x, (self.cfg.grad_updates_per_step, -1) + x.shape[1:]), transitions)
        (training, _), metrics = jax.lax.scan(self._sgd_step, (training, training_key), transitions)
        metrics["buffer_current_size"] = self.buffer.size(buffer_state)
        return training, env_state, buffer_state, metrics

    def _epoch(self, state: SACState) -> tuple[SACState, dict]:
        epoch_key, local_key = jax.random.split(state.key)
        epoch_key = jax.random.split(epoch_key, 1)[0]  # brax splits one key per local device

        def body(carry, _):
            ts, es, bs, k = carry
            k, new_key = jax.random.split(k)
            ts, es, bs, metrics = self._training_step(ts, es, bs, k)
            return (ts, es, bs, new_key), metrics

        carry = (state.training, state.env, state.buffer, epoch_key)
        (training, env_state, buffer_state, _), metrics = jax.lax.scan(body, carry, (), length=self.steps_per_epoch)
        metrics = jax.tree_util.tree_map(jnp.mean, metrics)
        return state._replace(training=training, env=env_state, buffer=buffer_state, key=local_key), metrics


def policy_params(state: SACState):
    """(normalizer, policy MLP) params: what a snapshot holds."""
    return state.training.normalizer_params, state.training.policy_params


def env_steps(state: SACState) -> int:
    """Env steps taken so far (brax's UInt64 counter)."""
    c = state.training.env_steps
    return (int(c.hi) << 32) + int(c.lo)


# -- checkpoints -------------------------------------------------------------------------------
_LEARNER, _REPLAY = "learner", "replay"


def _learner_part(state: SACState) -> dict:
    return {"training": state.training, "key": state.key, "eval_key": state.eval_key, "refill_key": state.refill_key,
            "resumed_without_replay": state.resumed_without_replay}


def _sized_leaves(tree) -> list:
    """The leaves of `tree` that hold data: Orbax refuses zero-size arrays (mjx.Data has several)."""
    return [x for x in jax.tree_util.tree_leaves(tree) if x.size > 0]


def _with_sized_leaves(template, leaves: list):
    """`template` (ShapeDtypeStruct leaves) with its sized leaves replaced by `leaves`, the others empty."""
    flat, treedef = jax.tree_util.tree_flatten(template)
    it = iter(leaves)
    return jax.tree_util.tree_unflatten(treedef, [next(it) if x.size > 0 else jnp.zeros(x.shape, x.dtype) for x in flat])


def save_state(resume_dir: str | os.PathLike, epoch: int, state: SACState, meta: dict, with_replay: bool = True) -> None:
    """Write the state after `epoch` epochs: learner/ always, replay/ when with_replay (the previous replay
    checkpoint is dropped first, so a stale buffer is never paired with a newer learner)."""
    resume_dir = Path(resume_dir)
    replay = ckpt.manager(resume_dir / _REPLAY, max_to_keep=1)
    for step in replay.all_steps():
        replay.delete(step)
    if with_replay:
        ckpt.save(replay, epoch, {"env": _sized_leaves(state.env), "buffer": state.buffer}, {**meta, "epoch": epoch})
    ckpt.save(ckpt.manager(resume_dir / _LEARNER, max_to_keep=1), epoch, _learner_part(state), {**meta, "epoch": epoch})


def latest_epoch(resume_dir: str | os.PathLike) -> tuple[int, dict] | None:
    """(epoch, meta) of the latest learner checkpoint, or None when there is none."""
    path = Path(resume_dir) / _LEARNER
    if not path.is_dir():
        return None
    mngr = ckpt.manager(path, max_to_keep=1, create=False)
    return None if mngr.latest_step() is None else ckpt.read_meta(mngr)


def restore_state(program: SACProgram, resume_dir: str | os.PathLike, epoch: int) -> tuple[SACState, bool]:
    """The state saved after `epoch` epochs, and whether its replay part was there (else refilled)."""
    resume_dir = Path(resume_dir)
    template = program.template()
    learner = ckpt.restore(ckpt.manager(resume_dir / _LEARNER, max_to_keep=1, create=False), epoch, _learner_part(template))
    state = template._replace(**learner)
    replay_dir = resume_dir / _REPLAY
    replay = ckpt.manager(replay_dir, max_to_keep=1, create=False) if replay_dir.is_dir() else None
    if replay is not None and epoch in replay.all_steps():
        part = ckpt.restore(replay, epoch, {"env": _sized_leaves(template.env), "buffer": template.buffer})
        return state._replace(env=_with_sized_leaves(template.env, part["env"]), buffer=part["buffer"]), True
    return program.refill(state), False  # refill builds the envs and buffer that the template only shapes


__all__ = ["SACProgram", "SACState", "env_steps", "latest_epoch", "policy_params", "restore_state", "save_state"]
