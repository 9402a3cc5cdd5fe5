"""Pretraining runs as rows of one compiled program: R seeds (and learning rates) of one model on one dataset.

    states, normalizer = fit_rows(trainer, episodes, keys, lrs=None, run_dir="runs/seeds")   # keys [R, 2], lrs [R]
    save_row(trainer, states, 2, normalizer, "runs/seed2", episodes)    # row 2 as a run dir every command reads

Row r is `fit(make_pretrain(..., cfg.replace(lr=lrs[r])), episodes, keys[r])`: the same init key fold_in(keys[r], 0),
per-step keys from fold_in(keys[r], 1) and encoder calibration, so it equals that run to float rounding (the rows'
matrix products are batched), not bit for bit. Rows are independent: a row whose loss turns non-finite (too large a
learning rate) is listed in the metrics and leaves the others alone. With run_dir, every `checkpoint_every` steps
the stacked state is an Orbax checkpoint (`<run_dir>/checkpoints`, meta with the rows' keys and learning rates) and
`<run_dir>/metrics.jsonl` gets one line per chunk with a list of R values per metric; the same call again resumes.
Host loop, not jittable.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ple_jax import checkpoint as ckpt
from ple_jax.data.episodes import Episodes
from ple_jax.data.normalization import Normalizer
from ple_jax.errors import require
from ple_jax.pretrain.train import (
    Pretrainer,
    TrainState,
    calibrate_state,
    check_dataset,
    episode_normalizer,
    normalizer_payload,
    normalizer_template,
    prepare_data,
    truncate_metrics,
)
from ple_jax.progress import host_loop, progress_bar


def _rows_meta(trainer: Pretrainer, facts: dict, normalizer: Normalizer, keys: np.ndarray, lrs: np.ndarray) -> dict:
    return {**trainer.meta(facts, normalizer), "rows": {"keys": keys.tolist(), "lrs": [float(x) for x in lrs]}}


def fit_rows(
    trainer: Pretrainer,
    episodes: Episodes,
    keys,
    lrs=None,
    run_dir: str | Path | None = None,
    normalizer_kind: str = "cdf",
    dataset_name: str = "dataset",
    progress: bool = True,
    time_budget_s: float | None = None,
    stop_after_chunks: int | None = None,
) -> tuple[TrainState, Normalizer]:
    """Train R rows (keys [R, 2] uint32 PRNG keys, lrs [R], default cfg.lr) to cfg.n_steps -> (states [R, ...], normalizer)."""
    t_start = time.perf_counter()
    cfg = trainer.cfg
    keys = np.asarray(keys, np.uint32)
    require(keys.ndim == 2 and keys.shape[1] == 2 and keys.shape[0] >= 1, f"fit_rows: keys must be [R, 2] PRNG keys, got {keys.shape}")
    r = keys.shape[0]
    lrs = np.full(r, float(cfg.lr), np.float32) if lrs is None else np.asarray(lrs, np.float32)
    require(lrs.shape == (r,) and bool((lrs > 0).all()), f"fit_rows: lrs must be [{r}] positive rates, got {lrs}")
    facts = {**check_dataset(episodes, trainer.model_cfg, dataset_name), "name": dataset_name}
    normalizer = episode_normalizer(episodes, normalizer_kind)  # a resume checks its meta against it, then restores it
    init_keys = jax.vmap(lambda k: jax.random.fold_in(k, 0))(jnp.asarray(keys))
    train_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(jnp.asarray(keys))
    meta = _rows_meta(trainer, facts, normalizer, keys, lrs)
    mngr = state = None
    if run_dir is not None:
        run_dir = Path(run_dir)
        mngr = ckpt.manager(run_dir / "checkpoints")
        if mngr.latest_step() is not None:  # resume: the same rows, configs and dataset only
            step, old = ckpt.read_meta(mngr)
            for part in ("model", "diffusion", "pretrain", "dataset", "rows"):
                ckpt.check_same(old[part], meta[part], f"{mngr.directory}/{step} [{part}]", ignore=("n_steps",) if part == "pretrain" else ())
            template = {"state": jax.eval_shape(trainer.init_rows, init_keys, jnp.asarray(lrs)), "normalizer": normalizer_template(meta)}
            restored = ckpt.restore(mngr, step, template)
            state, n = restored["state"], restored["normalizer"]
            normalizer = Normalizer(n["a"], n["b"], n["quantiles"], normalizer_kind)
    data = prepare_data(episodes, trainer.model_cfg, normalizer)
    if state is None:
        state = calibrate_state(trainer.init_rows(init_keys, jnp.asarray(lrs)), data, rows=True)
    start = int(np.asarray(state.step)[0])
    n_chunks = max(0, math.ceil((cfg.n_steps - start) / cfg.chunk_size))
    log = None
    if run_dir is not None:
        truncate_metrics(run_dir / "metrics.jsonl", start)
        log = open(run_dir / "metrics.jsonl", "a")

    def after_chunk(i: int, state: TrainState, metrics: dict, out_of_time: bool) -> None:
        step = int(np.asarray(state.step)[0])
        rows = {k: np.asarray(v, np.float64).reshape(r).tolist() for k, v in metrics.items()}
        rows["diverged_rows"] = [int(j) for j in np.flatnonzero(~np.isfinite(np.asarray(metrics["pretrain/loss"]).reshape(r)))]
        if log is not None:
            log.write(json.dumps({"step": step, **rows}) + "\n")
            log.flush()
        if mngr is not None and (step % cfg.checkpoint_every == 0 or step >= cfg.n_steps or out_of_time):
            ckpt.save(mngr, step, {"state": state, "normalizer": normalizer_payload(normalizer)}, meta)

    def postfix(m: dict) -> dict:
        loss = np.asarray(m["pretrain/loss"]).reshape(r)
        ok = loss[np.isfinite(loss)]
        return {"loss": f"{ok.min():.4f}…{ok.max():.4f}" if ok.size else "nan", "rows": r}

    try:
        end = host_loop(lambda s: trainer.train_chunk_rows(s, data, train_keys), state, n_chunks,
                        progress_bar(cfg.n_steps, f"pretrain ×{r}", "step", enabled=progress, initial=start),
                        position=lambda s: int(np.asarray(s.step)[0]), postfix=postfix, after_chunk=after_chunk,
                        time_budget_s=time_budget_s, started=t_start, stop_after=stop_after_chunks)
    finally:
        if log is not None:
            log.close()
    return end.state, normalizer


def row_state(states: TrainState, row: int) -> TrainState:
    """Row `row` of a stacked TrainState [R, ...] as a plain TrainState."""
    return jax.tree_util.tree_map(lambda x: x[row], states)


def save_row(trainer: Pretrainer, states: TrainState, row: int, normalizer: Normalizer, run_dir: str | Path,
             episodes: Episodes, dataset_name: str = "dataset") -> Path:
    """Write row `row` as an ordinary pretraining run dir (load_pretrained, `ple-jax adapt`, `evaluate` read it); its
    meta records the row's own learning rate, read off its optimiser state."""
    state = row_state(states, row)
    facts = {**check_dataset(episodes, trainer.model_cfg, dataset_name), "name": dataset_name}
    meta = trainer.meta(facts, normalizer)
    meta["pretrain"]["lr"] = float(optax.tree_utils.tree_get(state.opt_state, "learning_rate"))
    mngr = ckpt.manager(Path(run_dir) / "checkpoints")
    ckpt.save(mngr, int(state.step), {"state": state, "normalizer": normalizer_payload(normalizer)}, meta)
    return Path(run_dir)


__all__ = ["fit_rows", "row_state", "save_row"]
