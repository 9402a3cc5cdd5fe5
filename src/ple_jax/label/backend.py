"""What the labelling app computes: query pairs of the dataset, their drawable trajectories, one person's
preference inversion and the plans generated for them (and for the survey's other methods).

Model work (adaptation, sampling) runs under one lock: JAX programs are compiled once (`warmup`) for fixed
shapes — a person's pairs are padded to `AppConfig.pairs`, every generation call makes
`max(show, len(methods))` plans — so pressing "adapt" costs seconds, not a compile.
"""

from __future__ import annotations

import functools
import threading
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.adapt import adapt_users, anchors_for, make_adapt
from ple_jax.baselines import get_method
from ple_jax.baselines.base import BaselineData
from ple_jax.config import SampleConfig
from ple_jax.data.episodes import fingerprint  # a labels DB is bound to the dataset its pairs index
from ple_jax.data.labels import WinnerLoser, to_winner_loser, PreferenceLabels, user_id
from ple_jax.data.sources import load_dataset, resolve_dataset
from ple_jax.data.teacher import sample_query_pairs
from ple_jax.diffusion import ple_guided_eps, sample
from ple_jax.errors import require
from ple_jax.label.config import METHODS, AppConfig
from ple_jax.label.render import TASKS, BodyRenderer
from ple_jax.pretrain import load_pretrained, prepare_data
from ple_jax.tasks import infer_task

def make_chain_sampler(pre, cfg: SampleConfig, chain: int):
    """-> generate(z_w, z_l [N, d_e], u, v [N], starts [N, S] raw states, key) -> observations [N, T, S] raw,
    T = chain·(H−1)+1: `chain` PLE-guided plans (one compiled program), each from the previous plan's last state."""

    planner, schedule, norm = pre.trainer.planner, pre.trainer.schedule, pre.normalizer
    s, h = pre.trainer.model_cfg.obs_dim, pre.trainer.model_cfg.horizon

    @jax.jit
    def once(params, z_w, z_l, u, v, x, key):
        return sample(ple_guided_eps(planner, params, z_w, z_l, u, v), schedule, cfg, key, x, h, s, clip=norm.bounded)

    def generate(z_w, z_l, u, v, starts, key) -> np.ndarray:
        args = [jnp.asarray(a, jnp.float32) for a in (z_w, z_l, u, v)]
        return chain_plans(pre, lambda x, k: once(pre.params, *args, x, k), starts, key, chain)

    return generate


def chain_plans(pre, plan_fn, starts, key, chain: int) -> np.ndarray:
    """plan_fn(x_cond [N, D] normalised, key) -> plans [N, H, D], chained `chain` times from raw states starts [N, S]
    (each plan starts at the previous one's last state; key folded with the link's index) -> observations [N, T, S] raw."""
    mcfg, norm = pre.trainer.model_cfg, pre.normalizer
    s, d = mcfg.obs_dim, mcfg.transition_dim
    x = norm.slice(0, s).normalize(jnp.asarray(starts, jnp.float32))
    if d > s:
        x = jnp.concatenate([x, jnp.zeros((x.shape[0], d - s))], -1)
    pieces = []
    for i in range(chain):
        p = plan_fn(x, jax.random.fold_in(key, i))
        pieces.append(p if i == chain - 1 else p[:, :-1])
        x = p[:, -1]
    return np.asarray(norm.slice(0, s).unnormalize(jnp.concatenate(pieces, axis=1)[..., :s]))


def random_dataset_states(rng: np.random.Generator, lengths: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n states drawn uniformly over the real steps of episodes of these lengths [E] -> (episode [n], t [n])."""
    cum = np.cumsum(lengths)
    flat = rng.integers(0, cum[-1], n)
    ep = np.searchsorted(cum, flat, side="right")
    return ep, flat - np.concatenate([[0], cum[:-1]])[ep]


def pad_pairs(labels: PreferenceLabels, n: int) -> WinnerLoser:
    """One person's labels -> WinnerLoser [1, max(n, N)] (fixed shape: one compiled adaptation)."""
    wl = to_winner_loser([labels])
    have = int(wl.valid.shape[1])
    if have >= n:
        return wl
    pad = lambda a, fill: jnp.concatenate([a, jnp.full((1, n - have), fill, a.dtype)], axis=1)
    return WinnerLoser(*(pad(getattr(wl, f), 0) for f in ("episode_w", "start_w", "episode_l", "start_l")), valid=pad(wl.valid, False))


class LabelBackend:
    """A dataset (D4RL-layout HDF5) and a pretrained checkpoint, ready to serve one labelling app."""

    def __init__(self, dataset: str | Path, checkpoint: str | Path, cfg: AppConfig = AppConfig(), task: str = "auto",
                 baselines: dict | None = None):
        """baselines: {name: ple_jax.baselines Method} overriding the registry (default: get_method(name,
        sample=cfg.sample, progress=False), each method's own training config)."""

        self.cfg = cfg.validate()
        resolve_dataset(dataset)  # a missing dataset stops here, before the checkpoint loads
        self.pre = load_pretrained(checkpoint)
        mcfg = self.mcfg = self.pre.trainer.model_cfg
        self.horizon = mcfg.horizon
        data, _ = load_dataset(dataset, self.horizon)
        ep = self.episodes = data.episodes
        require(ep.obs_dim == mcfg.obs_dim and ep.act_dim == mcfg.act_dim,
                f"{dataset}: observations/actions have {ep.obs_dim}/{ep.act_dim} features, the checkpoint's model has {mcfg.obs_dim}/{mcfg.act_dim}")
        self.dataset_name = str(dataset)
        if task == "auto":
            task = infer_task(ep.obs_dim, (str(dataset), str(self.pre.meta.get("dataset", {}).get("name", "")), str(checkpoint)))
        require(task in TASKS, f"task must be auto or one of {TASKS}, got {task!r}")
        self.task = task
        self.renderer = BodyRenderer(task)
        require(self.renderer.obs_dim == ep.obs_dim, f"{dataset}: {ep.obs_dim}-dimensional observations are not {task}'s ({self.renderer.obs_dim})")
        self.obs = np.asarray(ep.observations)
        self.act = np.asarray(ep.actions)
        self.lengths = np.asarray(ep.lengths)
        self.qpos = None if data.qpos is None else np.asarray(data.qpos)
        require(self.qpos is None or self.qpos.shape[-1] == self.renderer.nq,
                f"{dataset}: infos/qpos has {None if self.qpos is None else self.qpos.shape[-1]} columns, {task} has nq={self.renderer.nq}")
        require(bool((self.lengths > self.horizon).any()), f"{dataset}: no episode is longer than the horizon {self.horizon}")
        self.segment_length = int(self.cfg.segment_length or self.horizon)
        require(self.segment_length >= self.horizon, f"segment_length {self.segment_length} is shorter than the planner's horizon "
                f"{self.horizon}: adaptation needs the H-step windows of what the person saw")
        require(bool((self.lengths > self.segment_length).any()), f"{dataset}: no episode is longer than the segment length {self.segment_length}")
        self.windows = self.segment_length // self.horizon  # H-step windows per labelled pair
        self.max_pairs = self.cfg.pairs * self.windows  # adaptation's fixed number of (padded) pairs
        self.fingerprint = fingerprint(self.obs, self.act, self.lengths)
        self.data = prepare_data(ep, mcfg, self.pre.normalizer)
        self.adapter = make_adapt(self.cfg.adapt, self.pre.trainer.planner, self.pre.trainer.schedule)
        self.anchors = anchors_for(self.cfg.adapt, self.pre.trainer.planner, self.pre.params, self.data.context)
        self.rows = max(self.cfg.show, len(self.cfg.methods))
        self._lock = threading.Lock()
        self._chain = make_chain_sampler(self.pre, self.cfg.sample, self.cfg.chain)
        self._baselines = dict(baselines or {})
        self._baseline_gen: dict[str, Callable] = {}
        self._baseline_state: dict[tuple[int, str], object] = {}  # (adaptation id, method) -> one user's state
        self._segment = functools.lru_cache(maxsize=4096)(self._segment_uncached)

        self._pairs = jax.jit(lambda key, lengths, first: sample_query_pairs(key, lengths, self.cfg.pairs, self.segment_length, first))
        self.make_pairs("warmup", 0, 1)  # compiles the sampler (small) before the first person arrives

    # ----- pairs and their pictures -----

    def make_pairs(self, name: str, first: int, n: int):
        """Pairs first … first+n−1 of person `name`: PT's sampler (data/teacher.py) keyed by the name, so a
        pair depends only on (seed, name, position). One compiled program (cfg.pairs pairs per call)."""
        key = jax.random.fold_in(jax.random.PRNGKey(self.cfg.seed), user_id(name))
        out = [[] for _ in range(4)]
        for lo in range(first, first + n, self.cfg.pairs):
            q = self._pairs(key, jnp.asarray(self.lengths), jnp.asarray(lo, jnp.int32))
            for o, a in zip(out, (q.episode_1, q.start_1, q.episode_2, q.start_2)):
                o.append(np.asarray(a)[: first + n - lo])
        return tuple(np.concatenate(o) for o in out)

    def _segment_uncached(self, episode: int, start: int) -> dict:
        sl = slice(start, start + self.segment_length)
        obs = self.obs[episode, sl]
        qpos = self.qpos[episode, sl] if self.qpos is not None else self.renderer.qpos_from_observations(obs)
        return self.renderer.trajectory(qpos, obs, self.act[episode, sl])

    def segment(self, episode: int, start: int) -> dict:
        """A dataset segment [segment_length] as drawable JSON (cached)."""
        return self._segment(int(episode), int(start))

    # ----- adaptation -----

    def adapt(self, user_id: int, labels: PreferenceLabels) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Preference inversion for one person -> (z_w [d_e], z_l [d_e], final loss, seconds). labels: over the
        planner's horizon (store.segment_windows), at most max_pairs. user_id keys the person's random stream:
        the server passes data.labels.user_id(name), as `ple-jax adapt` does."""

        pairs = pad_pairs(labels, self.max_pairs)
        require(bool(np.asarray(pairs.valid).any()), "label at least one pair left or right (not only can't tell) before adapting")
        t0 = time.time()
        with self._lock:
            state, hist = adapt_users(self.adapter, self.pre.params, self.data.diffused, pairs, jnp.asarray([user_id]),
                                      jax.random.PRNGKey(self.cfg.seed), progress=False, anchors=self.anchors)
            z_w, z_l = np.asarray(state.z_w[0]), np.asarray(state.z_l[0])
        return z_w, z_l, float(hist[-1, 0]), time.time() - t0

    # ----- generation -----

    def generate(self, z_w, z_l, methods: list[str], starts: np.ndarray, key) -> np.ndarray:
        """One plan chain per row: methods [R] names, starts [R, S] states -> observations [R, T, S],
        T = chain·(H−1)+1. Rows are padded to `self.rows` (one compiled program)."""
        r = len(methods)
        require(0 < r <= self.rows, f"generate: 1..{self.rows} rows, got {r}")
        n = self.rows
        uv = np.asarray([METHODS[m](self.cfg.sample) for m in methods] + [(0.0, -1.0)] * (n - r), np.float32)
        starts = np.concatenate([starts, np.repeat(starts[:1], n - r, 0)]) if r < n else starts
        zw = np.broadcast_to(np.asarray(z_w, np.float32), (n, self.mcfg.d_e))
        zl = np.broadcast_to(np.asarray(z_l, np.float32), (n, self.mcfg.d_e))
        with self._lock:
            obs = self._chain(zw, zl, uv[:, 0], uv[:, 1], starts, key)
        return obs[:r]

    def random_states(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """n dataset states drawn uniformly over real steps -> (episode [n], t [n])."""
        return random_dataset_states(rng, self.lengths, n)

    def draw(self, obs: np.ndarray) -> dict:
        """A generated trajectory obs [T, S] as drawable JSON (root x starts at 0)."""
        return self.renderer.trajectory(self.renderer.qpos_from_observations(obs), obs)

    def show(self, z_w, z_l, adaptation_id: int) -> list[dict]:
        """cfg.show PLE trajectories for a person, from random dataset states."""
        rng = np.random.default_rng([self.cfg.seed, 1, adaptation_id])
        ep, t = self.random_states(rng, self.cfg.show)
        obs = self.generate(z_w, z_l, ["ple"] * self.cfg.show, self.obs[ep, t], jax.random.fold_in(jax.random.PRNGKey(self.cfg.seed + 1), adaptation_id))
        return [{**self.draw(o), "episode": int(e), "t": int(tt)} for o, e, tt in zip(obs, ep, t)]

    def survey(self, z_w, z_l, user_id: int, item_number: int, adaptation_id: int = 0, labels: PreferenceLabels | None = None
               ) -> tuple[int, int, list[str], np.ndarray]:
        """One blind survey item: every method from the same dataset state with the same noise, in a
        shuffled order -> (episode, t, methods [M] as displayed, observations [M, T, S]). Baseline methods
        need the person's labels (adapted once per adaptation id, kept in memory)."""
        rng = np.random.default_rng([self.cfg.seed, 2, user_id, item_number])
        ep, t = self.random_states(rng, 1)
        methods = [self.cfg.methods[i] for i in rng.permutation(len(self.cfg.methods))]
        key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(self.cfg.seed + 2), user_id), item_number)
        start = self.obs[ep[0], t[0]]
        # each method alone from the same start and key (the same initial noise): they differ only by the model
        rows = []
        for m in methods:
            if m in METHODS:
                rows.append(self.generate(z_w, z_l, [m], start[None], key)[0])
            else:
                require(labels is not None, f"survey: method {m!r} needs the person's labels")
                rows.append(self.generate_baseline(m, self.baseline_state(m, adaptation_id, labels, user_id), start, key))
        return int(ep[0]), int(t[0]), methods, np.stack(rows)

    # ----- baselines (ple_jax.baselines) -----

    def baseline_method(self, name: str):
        if name not in self._baselines:
            self._baselines[name] = get_method(name, sample=self.cfg.sample, progress=False)
        return self._baselines[name]

    def baseline_state(self, name: str, adaptation_id: int, labels: PreferenceLabels, user_id: int = 0):
        """One person's state of a baseline method (leading user axis removed), adapted on their labels with
        their random stream (user_id: data.labels.user_id of their name)."""
        k = (adaptation_id, name)
        if k not in self._baseline_state:
            m = self.baseline_method(name)
            pairs = pad_pairs(labels, self.max_pairs)
            with self._lock:
                state = m.adapt(self.pre, BaselineData(self.data, self.episodes), pairs, jax.random.PRNGKey(self.cfg.seed),
                                user_ids=np.asarray([user_id], np.int32))
                self._baseline_state[k] = jax.tree_util.tree_map(lambda a: a[0], m.eval_state(state))
        return self._baseline_state[k]

    def generate_baseline(self, name: str, state_u, start: np.ndarray, key) -> np.ndarray:
        """A chain of plans of a baseline's ε for one start [S] -> observations [T, S]; the batch is padded
        to `self.rows` like `generate`, so row 0 gets the same initial noise as the built-in methods."""

        if name not in self._baseline_gen:
            builder = self.baseline_method(name).eps_builder(self.pre)
            self._baseline_gen[name] = jax.jit(lambda params, st, x, k: sample(
                builder(params, st), self.pre.trainer.schedule, self.cfg.sample, k, x, self.horizon, self.mcfg.obs_dim,
                clip=self.pre.normalizer.bounded))
        gen = self._baseline_gen[name]
        with self._lock:
            return chain_plans(self.pre, lambda x, k: gen(self.pre.params, state_u, x, k), np.repeat(start[None], self.rows, 0), key, self.cfg.chain)[0]

    def warmup(self) -> float:
        """Compile adaptation and generation now (seconds taken), so the first click is fast."""
        t0 = time.time()
        ok = np.flatnonzero(self.lengths > self.horizon)
        e = int(ok[0])
        one = PreferenceLabels(*(jnp.asarray([v], jnp.int32) for v in (e, 0, e, 1)), label=jnp.asarray([1.0]))
        z_w, z_l, _, _ = self.adapt(0, one)
        self.generate(z_w, z_l, ["ple"], self.obs[e, :1], jax.random.PRNGKey(0))
        return time.time() - t0
