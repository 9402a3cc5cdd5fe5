"""The methods of the comparison behind one protocol (baselines/base.py): adapt, act, cost.

Every diffusion method reduces, for one user, to (planner params, ε function) in normalised space:
    ple       ple_guided_eps(z_w, z_l, u, v) with the pretrained params
    diffuser  ε(∅) with the pretrained params (no user information)
    guided    ε(∅) − sqrt(1−ᾱ_k)·s·∇_x r_φ(x_k)  (reward_model.py)
    dpo       ε_θu(∅) with the user's finetuned U-Net
    lora      ε(∅) with W + (α/r)·A_u B_u in every U-Net kernel
`eps_builder(pre)` is the evaluate package's EpsBuilder (shared params, one user's state) -> ε, so
`agent(pre)` is `evaluate.diffusion_agent(...)` and `run_evaluation(env, agent, eval_state(state), cfg)`
rolls all users out in one program (the rollout vmaps over the users' states; a DPO user's own U-Net
is part of its state). PT+IQL acts as a plain policy (evaluate.policy_agent).
"""

from __future__ import annotations

import abc
import dataclasses
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ple_jax.adapt.inversion import AdaptData, RowHyper, anchors_for, check_anchors, default_hyper, make_adapt
from ple_jax.adapt.select import best_restarts
from ple_jax.baselines import iql as iql_lib
from ple_jax.baselines import lora as lora_lib
from ple_jax.baselines import preference_transformer as pt_lib
from ple_jax.baselines.base import BaselineData, Program, cost_report, strip_metrics, timing_summary
from ple_jax.baselines.dpo import DPOConfig, full_init, full_transform, make_dpo_trainer
from ple_jax.baselines.iql import IQLConfig, iql_actions
from ple_jax.baselines.preference_transformer import PTConfig
from ple_jax.baselines.reward_model import GuidanceConfig, RewardConfig, RewardModel, StepReward, make_reward_trainer, reward_guided_eps
from ple_jax.config import AdaptConfig, SampleConfig
from ple_jax.data.labels import WinnerLoser
from ple_jax.diffusion.sampling import null_eps, ple_guided_eps
from ple_jax.errors import require
from ple_jax.evaluate.agents import diffusion_agent, policy_agent
from ple_jax.types import Array, Params, PRNGKey

EpsFn = Callable[[Array, Array], Array]


def _ids(pairs: WinnerLoser, user_ids: Array | None = None) -> Array:
    """[U] int32 ids keying each user's random stream: the caller's (data.labels.user_ids of the users'
    names, so a user's result does not depend on the other rows), else the row index."""
    u = pairs.valid.shape[0]
    if user_ids is None:
        return jnp.arange(u, dtype=jnp.int32)
    ids = jnp.asarray(user_ids, jnp.int32)
    require(ids.shape == (u,), f"user_ids must be [U]=({u},), got shape {ids.shape}")
    return ids


# ---------------------------------------------------------------- states (all leaves [U, ...])


@struct.dataclass
class PLEState:
    """z_w, z_l [U, d_e] · metrics {adapt/loss [U, n_chunks], time/chunk_s [U, n_chunks]}."""

    z_w: Array
    z_l: Array
    metrics: dict


@struct.dataclass
class DiffuserState:
    """user_ids [U]: nothing is adapted."""

    user_ids: Array
    metrics: dict


@struct.dataclass
class GuidedState:
    """reward model φ [U, ...] · metrics {reward/loss, reward/accuracy [U, n_steps], time/chunk_s}."""

    reward_params: Params
    metrics: dict


@struct.dataclass
class DPOState:
    """the user's finetuned U-Net [U, ...] · metrics {dpo/loss, dpo/implicit_accuracy, dpo/grad_norm [U, n_steps], time/chunk_s}."""

    unet: Params
    metrics: dict


@struct.dataclass
class LoRAState:
    """LoRA adapters {kernel path: {a, b}} [U, ...] · metrics as DPOState."""

    adapters: Params
    metrics: dict


# ---------------------------------------------------------------- shared acting code


class _DiffusionMethod(abc.ABC):
    """agent / eval_state / timing from `eps_builder` and `n_updates`; subclasses define adapt, cost, eps_builder, n_updates."""

    sample: SampleConfig
    name: str

    @property
    @abc.abstractmethod
    def n_updates(self) -> int:
        """Updates per user that adapt runs."""

    @abc.abstractmethod
    def eps_builder(self, pre) -> Callable[[Params, Any], EpsFn]:
        """(shared planner params, ONE user's state) -> ε function (evaluate.agents.EpsBuilder)."""

    def timing(self, state) -> dict[str, float]:
        """Wall seconds of the adaptation from its chunk times: total, first chunk (incl. compile), steady s/update."""
        return timing_summary(state.metrics, self.n_updates)

    def user_eps(self, pre, state_u) -> EpsFn:
        """ε of one user (leading axis removed) with the pretrained params."""
        return self.eps_builder(pre)(pre.params, strip_metrics(state_u))

    def eval_state(self, state):
        """What the rollout vmaps over: the state without its metrics (leaves [U, ...])."""
        return strip_metrics(state)

    def agent(self, pre, state=None, replan_every: int = 1):
        """evaluate.diffusion_agent for these users; roll out with run_evaluation(env, agent, eval_state(state), cfg)."""
        t = pre.trainer
        return diffusion_agent(t.planner, pre.params, t.schedule, self.sample, pre.normalizer, self.eps_builder(pre), replan_every, name=self.name)


# ---------------------------------------------------------------- PLE (ours) and the unadapted planner


RESTART_SCORE_STREAM = 0x5E57  # fold_in of the adaptation key for the restarts' scoring draws (no other stream uses it)


@dataclasses.dataclass(frozen=True)
class PLEMethod(_DiffusionMethod):
    """Preference inversion (ple_jax.adapt) of (z_w, z_l) per user, θ frozen; PLE guidance with sample.u, v."""

    adapt_cfg: AdaptConfig = AdaptConfig(n_steps=5000)
    sample: SampleConfig = SampleConfig()
    progress: bool = True
    name: str = "ple"

    @property
    def n_updates(self) -> int:
        return self.adapt_cfg.n_steps

    def program(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None,
                hyper: RowHyper | None = None) -> Program:
        adapter = make_adapt(self.adapt_cfg, pre.trainer.planner, pre.trainer.schedule)
        ids = _ids(pairs, user_ids)
        anchors = check_anchors(self.adapt_cfg, anchors_for(self.adapt_cfg, pre.trainer.planner, pre.params, data.prepared.context), adapter.d_e)
        adata = AdaptData(diffused=data.prepared.diffused, pairs=pairs, user_ids=ids, hyper=hyper, anchors=anchors)
        return Program(adapter.adapt_chunk, adapter.init(key, ids, hyper, anchors), (pre.params, adata, key), self.adapt_cfg.n_steps,
                       self.adapt_cfg.chunk_size, False, "adapt[ple]")

    def adapt(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> PLEState:
        """adapt_cfg.restarts R > 1: every user adapted R times as rows (restart j keyed by seed j; j = 0 is the plain
        run), each user's restart with the highest likelihood of its own labels kept (ple_jax.adapt.best_restarts;
        metrics gain adapt/restart, adapt/restart_loglik and adapt/restart_loglik_gap, each [U, 1]). The cost counted
        is all R restarts'."""
        r, u_n = self.adapt_cfg.restarts, int(pairs.valid.shape[0])
        if r == 1:
            state, metrics = self.program(pre, data, pairs, key, user_ids).run(u_n, self.progress)
            return PLEState(state.z_w, state.z_l, metrics)
        tile = lambda a: jnp.tile(jnp.asarray(a), (r,) + (1,) * (jnp.ndim(a) - 1))
        rows = jax.tree_util.tree_map(tile, pairs)
        hyper = default_hyper(self.adapt_cfg, r * u_n).replace(seed=np.repeat(np.arange(r, dtype=np.int32), u_n))
        program = self.program(pre, data, rows, key, tile(_ids(pairs, user_ids)), hyper)
        state, metrics = program.run(r * u_n, self.progress)
        adapter = make_adapt(self.adapt_cfg, pre.trainer.planner, pre.trainer.schedule)
        best, ll = best_restarts(adapter, pre.params, data.prepared.diffused, rows, state.z_w, state.z_l, r,
                                 jax.random.fold_in(key, RESTART_SCORE_STREAM), self.sample.u)
        kept = {k: np.asarray(v)[best] for k, v in metrics.items()}  # every metric [U, T], as for one restart
        kept["adapt/restart"] = (best // u_n)[:, None].astype(np.float64)  # [U, 1]: the kept restart
        kept["adapt/restart_loglik"] = ll.max(0)[:, None]  # [U, 1]: its labels' likelihood
        kept["adapt/restart_loglik_gap"] = (ll.max(0) - ll.min(0))[:, None]  # [U, 1]: over the worst restart's
        return PLEState(state.z_w[best], state.z_l[best], kept)

    def eps_builder(self, pre):
        planner, u, v = pre.trainer.planner, self.sample.u, self.sample.v

        def build(params: Params, st: PLEState) -> EpsFn:
            def eps_fn(x: Array, k: Array) -> Array:
                b = x.shape[0]
                z_w = jnp.broadcast_to(st.z_w, (b,) + st.z_w.shape[-1:])
                z_l = jnp.broadcast_to(st.z_l, (b,) + st.z_l.shape[-1:])
                return ple_guided_eps(planner, params, z_w, z_l, u, v)(x, k)

            return eps_fn

        return build

    def cost(self, state: PLEState) -> dict[str, int]:
        return cost_report((state.z_w, state.z_l), state.z_w.shape[0])


@dataclasses.dataclass(frozen=True)
class DiffuserMethod(_DiffusionMethod):
    """The pretrained planner with the null context ε(∅): no user information."""

    sample: SampleConfig = SampleConfig()
    name: str = "diffuser"
    n_updates = 0

    def timing(self, state) -> dict[str, float]:
        """{}: nothing is adapted."""
        return {}

    def adapt(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> DiffuserState:
        ids = _ids(pairs, user_ids)
        return DiffuserState(ids, {"time/chunk_s": jnp.zeros((int(ids.shape[0]), 1))})

    def eps_builder(self, pre):
        planner, d_e = pre.trainer.planner, pre.trainer.model_cfg.d_e
        return lambda params, st: null_eps(planner, params, d_e)

    def cost(self, state: DiffuserState) -> dict[str, int]:
        return {"trainable_params_per_user": 0, "bytes_per_user": 0, "train_state_bytes_per_user": 0}


# ---------------------------------------------------------------- reward-guided sampling


@dataclasses.dataclass(frozen=True)
class GuidedMethod(_DiffusionMethod):
    """A Bradley–Terry reward model per user; classifier guidance of ε(∅) (reward_model.py)."""

    reward: RewardConfig = RewardConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    sample: SampleConfig = SampleConfig()
    progress: bool = True
    name: str = "guided"

    @property
    def n_updates(self) -> int:
        return self.reward.n_steps

    def model(self) -> RewardModel:
        return RewardModel(StepReward(tuple(self.reward.hidden)))

    def program(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> Program:
        mcfg = pre.trainer.model_cfg
        _, init, chunk = make_reward_trainer(self.reward, mcfg.horizon, mcfg.transition_dim)
        return Program(chunk, init(key, _ids(pairs, user_ids)), (data.prepared.diffused, pairs), self.reward.n_steps, self.reward.chunk_size,
                       True, "adapt[guided]")

    def adapt(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> GuidedState:
        state, metrics = self.program(pre, data, pairs, key, user_ids).run(int(pairs.valid.shape[0]), self.progress)
        return GuidedState(state.params, metrics)

    def eps_builder(self, pre):
        planner, schedule, mcfg = pre.trainer.planner, pre.trainer.schedule, pre.trainer.model_cfg
        model, guidance = self.model(), self.guidance

        def build(params: Params, st: GuidedState) -> EpsFn:
            reward_fn = lambda x: model.segment_return(st.reward_params, x)
            return reward_guided_eps(null_eps(planner, params, mcfg.d_e), reward_fn, schedule, guidance, mcfg.obs_dim)

        return build

    def cost(self, state: GuidedState) -> dict[str, int]:
        return cost_report(state.reward_params, _lead(state.reward_params))


# ---------------------------------------------------------------- Diffusion-DPO: full and LoRA


def _lead(tree) -> int:
    return int(jax.tree_util.tree_leaves(tree)[0].shape[0])


def _dpo_program(pre, data: BaselineData, pairs, key, cfg: DPOConfig, transform, init_trainable, desc: str, user_ids=None) -> Program:
    init, chunk = make_dpo_trainer(cfg, pre.trainer.planner, pre.trainer.schedule, transform, init_trainable)
    base = pre.params["unet"]
    return Program(chunk, init(key, base, _ids(pairs, user_ids)), (base, data.prepared.diffused, pairs), cfg.n_steps, cfg.chunk_size, True, desc)


@dataclasses.dataclass(frozen=True)
class DPOMethod(_DiffusionMethod):
    """Diffusion-DPO finetuning of the whole U-Net per user against the frozen pretrained one (dpo.py)."""

    dpo: DPOConfig = DPOConfig()
    sample: SampleConfig = SampleConfig()
    progress: bool = True
    name: str = "dpo"

    @property
    def n_updates(self) -> int:
        return self.dpo.n_steps

    def program(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> Program:
        return _dpo_program(pre, data, pairs, key, self.dpo, full_transform, full_init, "adapt[dpo]", user_ids)

    def adapt(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> DPOState:
        state, metrics = self.program(pre, data, pairs, key, user_ids).run(int(pairs.valid.shape[0]), self.progress)
        return DPOState(state.trainable, metrics)

    def eps_builder(self, pre):
        planner, d_e = pre.trainer.planner, pre.trainer.model_cfg.d_e
        return lambda params, st: null_eps(planner, {**params, "unet": st.unet}, d_e)

    def cost(self, state: DPOState) -> dict[str, int]:
        return cost_report(state.unet, _lead(state.unet))


@dataclasses.dataclass(frozen=True)
class LoRAMethod(_DiffusionMethod):
    """The DPO loss on rank-`rank` LoRA adapters of every U-Net kernel; the base stays frozen (lora.py)."""

    rank: int = 8
    alpha: float = 8.0
    dpo: DPOConfig = DPOConfig(lr=1e-4)
    sample: SampleConfig = SampleConfig()
    progress: bool = True
    name: str = "lora"

    @property
    def n_updates(self) -> int:
        return self.dpo.n_steps

    def program(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> Program:
        rank = self.rank
        init_trainable = lambda k, base: lora_lib.init_lora(k, base, rank)
        return _dpo_program(pre, data, pairs, key, self.dpo, lora_lib.lora_transform(self.alpha, rank), init_trainable, "adapt[lora]", user_ids)

    def adapt(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> LoRAState:
        state, metrics = self.program(pre, data, pairs, key, user_ids).run(int(pairs.valid.shape[0]), self.progress)
        return LoRAState(state.trainable, metrics)

    def merged(self, params: Params, adapters: Params) -> Params:
        """Planner params with W + (α/r)·A B in every U-Net kernel (one user's adapters)."""
        return {**params, "unet": lora_lib.apply_lora(params["unet"], adapters, self.alpha / self.rank)}

    def eps_builder(self, pre):
        planner, d_e = pre.trainer.planner, pre.trainer.model_cfg.d_e
        return lambda params, st: null_eps(planner, self.merged(params, st.adapters), d_e)

    def cost(self, state: LoRAState) -> dict[str, int]:
        return cost_report(state.adapters, _lead(state.adapters))


# ---------------------------------------------------------------- Preference Transformer + IQL


@struct.dataclass
class PTIQLState:
    """pt: the user's Preference Transformer variables [U, ...] · iql: its IQLState [U, ...] ·
    metrics {pt/... [U, PT chunks], iql/... [U, IQL chunks], time/chunk_s [U, 3] = PT, relabel, IQL seconds}."""

    pt: Params
    iql: Any
    metrics: dict


@dataclasses.dataclass(frozen=True)
class PTIQLMethod:
    """PT trained from scratch on the user's labels (preference_transformer.py), the dataset relabelled
    with its rewards and normalised as PT does, then IQL (iql.py) on it, acting as a plain policy.

    pt.obs_dim / act_dim / query_len are taken from the data and the labels' horizon. iql_steps: IQL
    updates (IQL and PT train 1e6; the comparison command uses fewer, and says so in its table).
    """

    pt: Any = None
    iql: Any = None
    iql_steps: int = 1_000_000
    reward_scale_steps: int = 1000
    reward_offset: float = 0.5
    relabel_chunk: int = 256
    deterministic: bool = True
    progress: bool = True
    name: str = "pt_iql"

    @property
    def n_updates(self) -> int:
        """IQL's updates (PT's, pt.n_steps, come before them)."""
        return self.iql_steps

    def timing(self, state: PTIQLState) -> dict[str, float]:
        """{}: time/chunk_s holds the PT, relabelling and IQL phases, not chunks of updates."""
        return {}

    def configs(self, pre, data: BaselineData):
        ep = data.episodes
        pt = (self.pt or PTConfig()).replace(obs_dim=ep.obs_dim, act_dim=ep.act_dim, query_len=pre.trainer.model_cfg.horizon)
        return pt.validate(), (self.iql or IQLConfig()).validate()

    def adapt(self, pre, data: BaselineData, pairs: WinnerLoser, key: PRNGKey, user_ids: Array | None = None) -> PTIQLState:
        """The PT+IQL baseline for U users, as PreferenceTransformer's code runs it (host-side, not jittable):

        1. train a Preference Transformer per user from scratch on its pairs (`train_pt_users`);
        2. relabel every step of data.episodes with it (`pt_relabel_users`, PT's "last" mode, window = query_len);
        3. normalise as PT does before IQL (`normalize_rewards`: · reward_scale_steps / (R_max − R_min) + reward_offset);
        4. IQL per user on the shared transitions with the user's rewards (`train_iql_users`).

        PT and IQL see data.episodes in env units (the policy then acts on env observations directly);
        data.terminated [E]: episodes that ended by termination (None treats every end as a timeout: no terminal
        transitions, which biases IQL's values on tasks with early termination). User u's keys are
        fold_in(fold_in(key, id_u), 0) (PT) and fold_in(fold_in(key, id_u), 1) (IQL), id_u its stable id
        (user_ids, default the row): a user's result depends neither on the other users nor on how many there are.
        """
        pt_cfg, iql_cfg = self.configs(pre, data)
        ep = data.episodes
        ids = _ids(pairs, user_ids)
        u = int(ids.shape[0])
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(ids)
        pt_keys = jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys)
        iql_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
        times = []
        t0 = time.perf_counter()
        pt_params, pt_hist = pt_lib.train_pt_users(pt_cfg, pt_lib.pairs_from_winner_loser(ep, pairs, pt_cfg.query_len), pt_keys,
                                                   progress=self.progress)
        jax.block_until_ready(pt_params.variables)
        times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rewards = pt_lib.pt_relabel_users(pt_params, ep, chunk=self.relabel_chunk, progress=self.progress)  # [U, E, L]
        rewards = pt_lib.normalize_rewards(rewards, ep.mask, self.reward_scale_steps, self.reward_offset)
        transitions = iql_lib.episodes_to_transitions(ep, data.terminated)
        per_user = iql_lib.transition_rewards(ep, rewards, data.terminated)  # [U, N]
        times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        iql_hist: dict = {}
        state = iql_lib.train_iql_users(iql_cfg, transitions, per_user, iql_keys, self.iql_steps, progress=self.progress, history=iql_hist)
        jax.block_until_ready(state.actor)
        times.append(time.perf_counter() - t0)
        metrics = {k: np.asarray(v).T for k, v in pt_hist.items() if k != "pt/step"}
        metrics.update({k: np.asarray(v).T for k, v in iql_hist.items()})
        metrics["time/chunk_s"] = np.broadcast_to(np.asarray(times), (u, 3)).copy()
        return PTIQLState(pt_params.variables, state, metrics)

    def eval_state(self, state: PTIQLState):
        """What acting needs: the IQL state (leaves [U, ...])."""
        return state.iql

    def agent(self, pre=None, state=None, replan_every: int = 1):
        """evaluate.policy_agent over the users' IQL actors (state = eval_state(...) rows); the policy acts at every
        step, so replan_every (the planners' argument) has nothing to change."""
        deterministic = self.deterministic
        return policy_agent(lambda st, obs, key: iql_actions(st, obs, key, deterministic), stateful=True, name=self.name)

    def cost(self, state: PTIQLState) -> dict[str, int]:
        iql = state.iql
        trainable = (state.pt, iql.actor, iql.critic, iql.value)
        return cost_report(trainable, _lead(state.pt), stored=iql.actor)
