"""Reward-free pretraining of ε_θ, the PLE encoder f and inverse dynamics, end to end.

`make_pretrain(model_cfg, diffusion_cfg, pretrain_cfg)` does the static work and returns a
`Pretrainer` whose `init(key)` and `train_chunk(state, data, key)` are pure and jittable: a chunk is
`lax.scan` over `chunk_size` steps, each step's randomness is `fold_in(key, step)`, so a run resumed
from a checkpoint replays exactly the steps an uninterrupted run would. `fit` is the host loop
(progress bar, metrics.jsonl and TensorBoard events, Orbax checkpoints, NaN stop) and is not jittable.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.flatten_util import ravel_pytree
from tensorboardX import SummaryWriter

from ple_jax import checkpoint as ckpt
from ple_jax.config import DiffusionConfig, ModelConfig, PretrainConfig, from_dict, to_dict
from ple_jax.data.episodes import (
    ContextTable,
    Episodes,
    SegmentIndex,
    episode_means,
    gather_segments,
    make_context_table,
    make_segment_index,
    sample_segments,
    segment_context,
    validate_episodes,
)
from ple_jax.data.normalization import KINDS as NORMALIZER_KINDS, Normalizer, fit_normalizer
from ple_jax.diffusion.losses import denoising_error, draw_noise
from ple_jax.diffusion.schedule import Schedule, cosine_schedule
from ple_jax.errors import PleInputError, require
from ple_jax.models.encoder import calibrate_encoder, lift_features
from ple_jax.models.planner import Planner
from ple_jax.models.precision import cast_params, compute_dtype, make_eps_fn
from ple_jax.progress import host_loop, progress_bar
from ple_jax.types import Array, Metrics, Params, PRNGKey


@struct.dataclass
class PretrainData:
    """Normalised dataset on device.

    diffused [E, L, D] (what the U-Net models) · observations [E, L, S] · actions [E, L, A] ·
    context: prefix sums of lift_features(τ_full = [obs ‖ act]) for f · index: valid segment starts.
    """

    diffused: Array
    observations: Array
    actions: Array
    context: ContextTable
    index: SegmentIndex


def prepare_data(episodes: Episodes, model_cfg: ModelConfig, normalizer: Normalizer) -> PretrainData:
    """Normalise episodes with `normalizer` (fitted on [obs ‖ act]) and build the sampler tables (jitted)."""
    return _prepare_data(episodes, model_cfg, normalizer)


@functools.partial(jax.jit, static_argnums=(1,))
def _prepare_data(episodes: Episodes, model_cfg: ModelConfig, normalizer: Normalizer) -> PretrainData:
    s = model_cfg.obs_dim
    feats = normalizer.normalize(jnp.concatenate([episodes.observations, episodes.actions], -1))
    feats = feats * episodes.mask[..., None]
    diffused = feats if model_cfg.variant == "joint" else feats[..., :s]
    return PretrainData(
        diffused=diffused,
        observations=feats[..., :s],
        actions=feats[..., s:],
        context=make_context_table(lift_features(feats, model_cfg.encoder_features), episodes.mask),
        index=make_segment_index(episodes, model_cfg.horizon),
    )


def check_dataset(episodes: Episodes, model_cfg: ModelConfig, source: str = "dataset") -> dict:
    """Validate before any work; returns facts stored in checkpoints (sizes, skipped episodes)."""
    usable = validate_episodes(episodes, model_cfg.horizon, source)
    require(episodes.obs_dim == model_cfg.obs_dim, f"{source}: observations have {episodes.obs_dim} features, model.obs_dim={model_cfg.obs_dim}")
    require(episodes.act_dim == model_cfg.act_dim, f"{source}: actions have {episodes.act_dim} features, model.act_dim={model_cfg.act_dim}")
    return {
        "num_episodes": episodes.num_episodes,
        "max_length": episodes.max_length,
        "obs_dim": episodes.obs_dim,
        "act_dim": episodes.act_dim,
        "episodes_shorter_than_horizon": int((~usable).sum()),
    }


@struct.dataclass
class TrainState:
    """step · params and ema_params (pytrees) · opt_state: the optimiser's state over the gradient raveled
    into one vector [P] (see `make_pretrain`)."""

    step: Array
    params: Params
    ema_params: Params
    opt_state: optax.OptState


@dataclasses.dataclass(frozen=True)
class Pretrainer:
    model_cfg: ModelConfig
    diffusion_cfg: DiffusionConfig
    cfg: PretrainConfig
    planner: Planner
    schedule: Schedule
    optimizer: optax.GradientTransformation
    init: Callable[[PRNGKey], TrainState]
    loss: Callable[[Params, PretrainData, PRNGKey], tuple[Array, Metrics]]
    train_chunk: Callable[[TrainState, PretrainData, PRNGKey], tuple[TrainState, Metrics]]
    # runs as rows of one program (seeds, learning rates): states with a leading [R] axis, keys [R], lrs [R]
    init_rows: Callable[[Array, Array], TrainState]
    train_chunk_rows: Callable[[TrainState, PretrainData, Array], tuple[TrainState, Metrics]]

    def meta(self, dataset: dict, normalizer: Normalizer | None = None) -> dict:
        meta = {
            "model": to_dict(self.model_cfg),
            "diffusion": to_dict(self.diffusion_cfg),
            "pretrain": to_dict(self.cfg),
            "dataset": dataset,
        }
        if normalizer is not None:
            meta["normalizer"] = {"kind": normalizer.kind, "num_quantiles": int(normalizer.quantiles.shape[0])}
        return meta


def make_pretrain(model_cfg: ModelConfig, diffusion_cfg: DiffusionConfig, cfg: PretrainConfig) -> Pretrainer:
    model_cfg, diffusion_cfg, cfg = model_cfg.validate(), diffusion_cfg.validate(), cfg.validate()
    planner = Planner(model_cfg)
    schedule = cosine_schedule(diffusion_cfg.n_steps)
    # warm-up scales Adam's step by min(1, (t + 1) / W); only present when W > 0, so a run without it keeps the
    # optimiser state (and checkpoints) it always had
    warmup = [optax.scale_by_schedule(lambda t: jnp.minimum(1.0, (t + 1.0) / cfg.warmup_steps))] if cfg.warmup_steps else []
    optimizer = optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip),
        optax.inject_hyperparams(optax.adam)(learning_rate=cfg.lr),
        *warmup,
    )
    dtype = compute_dtype(cfg.compute_dtype)
    h, s = model_cfg.horizon, model_cfg.obs_dim

    # Adam (and the clip) run on the gradient raveled into one vector [P]: the same arithmetic as per leaf (to
    # float rounding in the global norm) in a few fused ops instead of ~10 per leaf (114 leaves in the tiny test
    # U-Net); the update is unraveled into the per-leaf parameter adds, and the EMA stays per leaf, so no
    # parameter vector is copied each step. benchmarks/optimizer_layout_cpu.py: XLA:CPU compiles train_chunk in
    # 0.7-0.8x the per-leaf layout's time at 1.03-1.13x its step time (raveling params and EMA too: 1.14-1.22x).
    def init_with_lr(key: PRNGKey, lr: Array) -> TrainState:
        params = planner._init(key)
        ema = jax.tree_util.tree_map(lambda p: p + 0.0, params)  # distinct buffers: train_chunk donates the state
        opt_state = optimizer.init(ravel_pytree(params)[0])  # inject_hyperparams would bake cfg.lr in: set it from the argument
        lr = jnp.asarray(lr, optax.tree_utils.tree_get(opt_state, "learning_rate").dtype)
        opt_state = optax.tree_utils.tree_set(opt_state, learning_rate=lr)
        return TrainState(step=jnp.zeros((), jnp.int32), params=params, ema_params=ema, opt_state=opt_state)

    # the learning rate is an argument, so trainers that differ only in lr share one init program (a hit in
    # the persistent compilation cache, like train_chunk, which reads lr from the optimiser state)
    init_jit = jax.jit(init_with_lr)
    init = lambda key: init_jit(key, cfg.lr)  # noqa: E731

    def loss(params: Params, data: PretrainData, key: PRNGKey) -> tuple[Array, Metrics]:
        k_seg, k_drop, k_noise = jax.random.split(key, 3)
        ep, st = sample_segments(k_seg, data.index, cfg.batch_size)
        x0 = gather_segments(data.diffused, ep, st, h)
        pooled, has_context = segment_context(data.context, ep, st, h)
        z = planner.encode_pooled(params, pooled)
        use = has_context & ~jax.random.bernoulli(k_drop, diffusion_cfg.p_drop, (cfg.batch_size,))
        k, noise = draw_noise(k_noise, schedule, x0.shape)
        eps_params = params if dtype == jnp.float32 else cast_params(params, dtype)  # bf16 copy; grads reach float32
        err = denoising_error(make_eps_fn(planner, eps_params, z, use, dtype), schedule, x0, k, noise, s)
        diffusion_loss = err.mean()
        metrics = {"pretrain/diffusion_loss": diffusion_loss, "pretrain/z_mean": z.mean()}
        total = diffusion_loss
        if model_cfg.variant == "states":
            obs = gather_segments(data.observations, ep, st, h)
            act = gather_segments(data.actions, ep, st, h)
            pred = planner.inverse(params, obs[:, :-1], obs[:, 1:])
            inv_loss = ((pred - act[:, :-1]) ** 2).mean()
            metrics["pretrain/inverse_loss"] = inv_loss
            total = total + cfg.inv_weight * inv_loss
        metrics["pretrain/loss"] = total
        return total, metrics

    def train_step(state: TrainState, data: PretrainData, key: PRNGKey) -> tuple[TrainState, Metrics]:
        (_, metrics), grads = jax.value_and_grad(loss, has_aux=True)(state.params, data, jax.random.fold_in(key, state.step))
        g, unravel = ravel_pytree(grads)  # [P]
        updates, opt_state = optimizer.update(g, state.opt_state)
        params = optax.apply_updates(state.params, unravel(updates))
        step = state.step + 1
        in_warmup = step < cfg.ema_start
        do_ema = (step % cfg.ema_every) == 0
        ema = jax.tree_util.tree_map(
            lambda e, p: jnp.where(in_warmup, p, jnp.where(do_ema, cfg.ema_decay * e + (1 - cfg.ema_decay) * p, e)),
            state.ema_params,
            params,
        )
        metrics = {
            **metrics,
            "pretrain/grad_norm": jnp.linalg.norm(g),
            "pretrain/update_norm": jnp.linalg.norm(updates),
            "pretrain/param_norm": optax.global_norm(params),
        }
        return TrainState(step=step, params=params, ema_params=ema, opt_state=opt_state), metrics

    def train_chunk(state: TrainState, data: PretrainData, key: PRNGKey) -> tuple[TrainState, Metrics]:
        """cfg.chunk_size steps; metrics averaged over the chunk (last-step values for norms)."""
        state, metrics = jax.lax.scan(lambda st, _: train_step(st, data, key), state, None, length=cfg.chunk_size)
        return state, jax.tree_util.tree_map(jnp.mean, metrics)

    # jitted once here so every fit() with this trainer reuses the compiled programs; the row versions map the same
    # functions over a leading axis of states and keys (the data shared), so R seeds or learning rates train as one
    # program (ple_jax.pretrain.rows)
    return Pretrainer(
        model_cfg, diffusion_cfg, cfg, planner, schedule, optimizer, init, loss, jax.jit(train_chunk, donate_argnums=(0,)),
        jax.jit(jax.vmap(init_with_lr)), jax.jit(jax.vmap(train_chunk, in_axes=(0, None, 0)), donate_argnums=(0,)),
    )


def restore_state(trainer: Pretrainer, mngr, step: int, meta: dict) -> tuple[TrainState, dict]:
    """(TrainState, normalizer payload) of checkpoint `step`. Checkpoints written before the optimiser state
    was raveled (per-leaf Adam moments, before 2026-12-14) are read too and their moments raveled, so an old run
    resumes or samples unchanged."""
    template = {"state": jax.eval_shape(trainer.init, jax.random.PRNGKey(0)), "normalizer": normalizer_template(meta)}
    try:
        restored = ckpt.restore(mngr, step, template)
        return restored["state"], restored["normalizer"]
    except PleInputError as err:
        params = template["state"].params
        legacy = template["state"].replace(opt_state=jax.eval_shape(trainer.optimizer.init, params))
        try:
            restored = ckpt.restore(mngr, step, {**template, "state": legacy})
        except PleInputError:
            raise err from None
    tree = jax.tree_util.tree_structure(params)
    is_moment = lambda x: jax.tree_util.tree_structure(x) == tree  # noqa: E731
    state = restored["state"]
    opt_state = jax.tree_util.tree_map(lambda x: ravel_pytree(x)[0] if is_moment(x) else x, state.opt_state, is_leaf=is_moment)
    return state.replace(opt_state=opt_state), restored["normalizer"]


def episode_normalizer(episodes: Episodes, kind: str = "cdf") -> Normalizer:
    """The normaliser pretraining fits: over [obs ‖ act] of the episodes' valid steps."""
    feats = np.concatenate([np.asarray(episodes.observations), np.asarray(episodes.actions)], -1)
    return fit_normalizer(feats, np.asarray(episodes.mask), kind)


def calibrate_state(state: TrainState, data: PretrainData, rows: bool = False) -> TrainState:
    """A fresh state with the encoder's frozen calibration from the data (models/encoder.py) in params and EMA;
    rows: states with a leading [R] axis (every row gets the same statistics)."""
    means = episode_means(data.context)
    one = lambda e: calibrate_encoder(e, means)  # noqa: E731
    encoder = jax.vmap(one) if rows else one
    cal = lambda p: {**p, "encoder": encoder(p["encoder"])}  # noqa: E731
    return state.replace(params=cal(state.params), ema_params=cal(state.ema_params))


def normalizer_payload(n: Normalizer) -> dict:
    return {"a": n.a, "b": n.b, "quantiles": n.quantiles}


def normalizer_template(meta: dict) -> dict:
    f = meta["model"]["obs_dim"] + meta["model"]["act_dim"]
    q = meta["normalizer"]["num_quantiles"]
    z = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)
    return {"a": z(f), "b": z(f), "quantiles": z(q, f)}


class DivergedError(RuntimeError):
    """Raised when a chunk produces a non-finite loss; the last good checkpoint is kept."""


def nonfinite_leaves(tree: Any) -> list[str]:
    """Paths ('params/unet/...') of the floating-point leaves of `tree` that hold a NaN or inf."""
    bad = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.asarray(leaf)
        if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
            bad.append("/".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in path))
    return bad


def truncate_metrics(path: Path, step: int) -> None:
    """Drop metrics.jsonl lines past `step` (written after the checkpoint a resumed run restarts from), so
    the resumed run's log equals an uninterrupted run's. Atomic: temp file + rename."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= step:
                keep.append(line + "\n")
        except (json.JSONDecodeError, KeyError, TypeError):
            pass  # a line cut off by a crash
    tmp = path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(keep))
    os.replace(tmp, path)


def fit(
    trainer: Pretrainer,
    episodes: Episodes,
    key: PRNGKey,
    run_dir: str | Path | None = None,
    normalizer_kind: str = "cdf",
    dataset_name: str = "dataset",
    progress: bool = True,
    stop_after_chunks: int | None = None,
    time_budget_s: float | None = None,
    run_info: dict | None = None,
) -> tuple[TrainState, Normalizer]:
    """Train to `cfg.n_steps`, resuming from the latest checkpoint under run_dir if there is one.

    Host loop, not jittable. Writes <run_dir>/checkpoints (Orbax), <run_dir>/metrics.jsonl and TensorBoard event
    files beside it (`tensorboard --logdir <run_dir>`: the same scalars at the same steps). A run that starts at step
    S (resumed, or fresh) drops the metrics.jsonl lines past S and opens its event file with purge_step S + 1, so
    TensorBoard hides the events an earlier attempt logged past S and every step shows once.
    `stop_after_chunks` ends early (used by tests to simulate an interrupted run).
    `time_budget_s`: stop at the first chunk boundary after this many wall seconds (counted from the
    call), saving a checkpoint there; the same call again continues (a GPU lease, a cluster slot).
    A refused call creates nothing: run_dir is made only once every check has passed.
    `run_info` (JSON data: `ple-jax pretrain` gives its dataset's path and its seed) is stored in every
    checkpoint's meta under "run", so that the run can be continued from its directory alone (run_meta).
    """
    t_start = time.perf_counter()
    require(time_budget_s is None or time_budget_s > 0, f"time budget must be > 0 seconds, got {time_budget_s}")
    require(normalizer_kind in NORMALIZER_KINDS, f"normalizer kind must be one of {NORMALIZER_KINDS}, got {normalizer_kind!r}")
    cfg = trainer.cfg
    facts = check_dataset(episodes, trainer.model_cfg, dataset_name)
    facts["name"] = dataset_name
    mngr = None
    state = None
    normalizer = None
    if run_dir is not None:
        run_dir = Path(run_dir)
        if (run_dir / "checkpoints").is_dir():  # opening an existing directory creates nothing
            mngr = ckpt.manager(run_dir / "checkpoints")
        if mngr is not None and mngr.latest_step() is not None:  # resume: refuse another config before any work
            step, meta = ckpt.read_meta(mngr)
            wanted = trainer.meta(facts)
            for part, cls in (("model", ModelConfig), ("diffusion", DiffusionConfig)):
                # a field added since the checkpoint was written takes its default (from_dict), as load_pretrained does
                ckpt.check_same(to_dict(from_dict(cls, meta[part])), wanted[part], f"{mngr.directory}/{step} [{part}]")
            ckpt.check_same(to_dict(from_dict(PretrainConfig, meta["pretrain"])), wanted["pretrain"], f"{mngr.directory}/{step} [pretrain]", ignore=("n_steps",))
            ckpt.check_same(meta["dataset"], wanted["dataset"], f"{mngr.directory}/{step} [dataset]")
            require(meta["normalizer"]["kind"] == normalizer_kind, f"{mngr.directory}/{step}: normalizer {meta['normalizer']['kind']!r} vs requested {normalizer_kind!r}")
            state, n = restore_state(trainer, mngr, step, meta)
            normalizer = Normalizer(n["a"], n["b"], n["quantiles"], normalizer_kind)
    if state is None:
        state = trainer.init(jax.random.fold_in(key, 0))
    if normalizer is None:
        normalizer = episode_normalizer(episodes, normalizer_kind)
    data = prepare_data(episodes, trainer.model_cfg, normalizer)
    if int(state.step) == 0:  # fresh run: frozen encoder calibration from the data
        state = calibrate_state(state, data)
    meta = trainer.meta(facts, normalizer)
    if run_info is not None:
        meta["run"] = run_info
    if run_dir is not None and mngr is None:  # a fresh run: its directory appears now, after the checks
        mngr = ckpt.manager(run_dir / "checkpoints")
    train_key = jax.random.fold_in(key, 1)
    chunk = trainer.train_chunk
    start = int(state.step)
    n_chunks = max(0, math.ceil((cfg.n_steps - start) / cfg.chunk_size))
    log = board = None
    if run_dir is not None:
        # lines and events an earlier attempt logged past `start` (after its last checkpoint) are dropped: from the
        # file for metrics.jsonl, by TensorBoard's purge for the events (each attempt writes its own event file,
        # named so that TensorBoard reads the attempts in order)
        truncate_metrics(run_dir / "metrics.jsonl", start)
        log = open(run_dir / "metrics.jsonl", "a")
        board = SummaryWriter(str(run_dir), purge_step=start + 1, filename_suffix=f".step{start:010d}.pid{os.getpid()}")

    def after_chunk(i: int, state: TrainState, metrics: dict, out_of_time: bool) -> None:
        metrics = {k: float(v) for k, v in metrics.items()}
        step = int(state.step)
        if not all(math.isfinite(v) for v in metrics.values()):
            bad = sorted(k for k, v in metrics.items() if not math.isfinite(v))
            tensors = nonfinite_leaves({"params": state.params})
            last = mngr.latest_step() if mngr is not None else None
            raise DivergedError(
                f"pretrain diverged in the chunk ending at step {step}: non-finite {bad}; "
                f"non-finite tensors: {tensors[:5] + (['...'] if len(tensors) > 5 else []) or 'none (the loss only)'}; "
                f"last good checkpoint: {last} (kept)"
            )
        if log is not None:
            log.write(json.dumps({"step": step, **metrics}) + "\n")
            log.flush()
            for k, v in metrics.items():
                board.add_scalar(k, v, step)
            board.flush()
        if mngr is not None and (step % cfg.checkpoint_every == 0 or step >= cfg.n_steps or out_of_time):
            ckpt.save(mngr, step, {"state": state, "normalizer": normalizer_payload(normalizer)}, meta)

    try:
        end = host_loop(lambda s: chunk(s, data, train_key), state, n_chunks,
                        progress_bar(cfg.n_steps, "pretrain", "step", enabled=progress, initial=start),
                        position=lambda s: int(s.step), postfix=lambda m: {"loss": f"{float(m['pretrain/loss']):.4f}"},
                        after_chunk=after_chunk, time_budget_s=time_budget_s, started=t_start, stop_after=stop_after_chunks)
    finally:
        if log is not None:
            log.close()
            board.close()
    if end.out_of_time:
        print(f"pretrain: time budget of {time_budget_s:.0f} s spent at step {int(end.state.step)} of {cfg.n_steps}"
              + ("; checkpoint saved, run again to continue" if mngr is not None else ""), flush=True)
    state = end.state
    return state, normalizer


def run_meta(run_dir: str | Path) -> dict | None:
    """The meta of the latest checkpoint under <run_dir>/checkpoints (configs, dataset facts, normaliser kind and
    fit's run_info), or None when there is none; reads only."""
    ck = Path(run_dir) / "checkpoints"
    if not ck.is_dir():
        return None
    mngr = ckpt.manager(ck, create=False)
    return None if mngr.latest_step() is None else ckpt.read_meta(mngr)[1]


def recorded_datasets(meta: dict) -> list[str]:
    """The dataset a run's checkpoint meta records, most specific first: the absolute path `ple-jax pretrain` stores
    (run.dataset_path), then (runs from before it did) the dataset name fit recorded."""
    return [p for p in ((meta.get("run") or {}).get("dataset_path"), (meta.get("dataset") or {}).get("name")) if isinstance(p, str) and p]


def stored_dataset(meta: dict) -> str | None:
    """The first recorded dataset that exists as a file from here (None: none does)."""
    return next((p for p in recorded_datasets(meta) if Path(p).exists()), None)


@dataclasses.dataclass(frozen=True)
class Pretrained:
    """A finished (or interrupted) pretraining run, ready for adaptation and sampling."""

    trainer: Pretrainer
    state: TrainState
    normalizer: Normalizer
    meta: dict
    step: int

    @property
    def params(self) -> Params:
        """EMA parameters (what the planner uses)."""
        return self.state.ema_params


def load_pretrained(run_dir: str | Path, step: int | None = None) -> Pretrained:
    """Load <run_dir>/checkpoints at `step` (default: latest). Errors name the directory."""
    run_dir = Path(run_dir)
    ck = run_dir / "checkpoints" if (run_dir / "checkpoints").is_dir() else run_dir
    mngr = ckpt.manager(ck, create=False)
    step, meta = ckpt.read_meta(mngr, step)
    try:
        mcfg = from_dict(ModelConfig, meta["model"])
        dcfg = from_dict(DiffusionConfig, meta["diffusion"])
        pcfg = from_dict(PretrainConfig, meta["pretrain"])
    except (KeyError, TypeError, PleInputError) as e:
        raise PleInputError(f"{ck}/{step}: checkpoint meta is missing or has bad config fields ({e})") from None
    trainer = make_pretrain(mcfg, dcfg, pcfg)
    state, n = restore_state(trainer, mngr, step, meta)
    norm = Normalizer(n["a"], n["b"], n["quantiles"], meta["normalizer"]["kind"])
    return Pretrained(trainer, state, norm, meta, step)
