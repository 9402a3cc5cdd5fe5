"""Pretraining throughput on CPU: steps/s and samples/s (= steps × batch) of
`make_pretrain(...).train_chunk` (jitted with the state donated, as `fit` does), compile time apart.

Models: demo (dim 32, mults 1-2-4, H 16) and diffuser (dim 32, mults 1-2-4-8, H 32); obs 17, act 6,
d_e 16, batch 64. With `--naive` the same trainer is also built on the nn.Conv U-Net of
benchmarks/naive_unet.py (NAIVE REFERENCE) and timed round-robin against ours.

    .venv/bin/python benchmarks/pretrain_cpu.py
    .venv/bin/python benchmarks/pretrain_cpu.py --quick
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import numpy as np

import ple_jax.pretrain.train as train_mod
from benchmarks.common import MODELS, block, compile_timed, interleaved, summarize, synthetic_episodes, write_result
from benchmarks.naive_unet import NaivePlanner
from ple_jax.config import DiffusionConfig, ModelConfig, PretrainConfig
from ple_jax.data.normalization import fit_normalizer
from ple_jax.models.planner import count_params

@contextlib.contextmanager
def naive_planner():
    """make_pretrain builds `Planner(cfg)` itself; swap in the nn.Conv planner while it does."""
    saved = train_mod.Planner
    train_mod.Planner = NaivePlanner
    try:
        yield
    finally:
        train_mod.Planner = saved


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke mode: tiny model, batch 8, chunk 2, 1 repeat")
    p.add_argument("--models", default=None, help="comma list of tiny,demo,diffuser (default demo,diffuser; tiny with --quick)")
    p.add_argument("--batch", type=int, default=None, help="default 64 (8 with --quick)")
    p.add_argument("--chunk", type=int, default=None, help="steps per compiled train_chunk (default 20; 2 with --quick)")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=None, help="timed chunks (default 5; 1 with --quick)")
    p.add_argument("--naive", action="store_true", help="also time the nn.Conv U-Net (naive reference)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rows", type=int, default=None, help="also time R seeds as rows of one program (fit_rows) against "
                   "R sequential chunks, first model only (default 4; 2 with --quick; 0: skip)")
    a = p.parse_args(argv)
    a.models = [m.strip() for m in (a.models or ("tiny" if a.quick else "demo,diffuser")).split(",")]
    a.batch = a.batch or (8 if a.quick else 64)
    a.chunk = a.chunk or (2 if a.quick else 20)
    a.repeats = a.repeats or (1 if a.quick else 5)
    a.rows = (2 if a.quick else 4) if a.rows is None else a.rows
    for m in a.models:
        if m not in MODELS:
            p.error(f"unknown model {m!r}")
    return a


def build(model_cfg: ModelConfig, batch: int, chunk: int, seed: int, naive: bool):
    """-> (trainer, state, data, key) on synthetic episodes of length 8H."""
    cfg = PretrainConfig(batch_size=batch, chunk_size=chunk, checkpoint_every=chunk)
    with naive_planner() if naive else contextlib.nullcontext():
        trainer = train_mod.make_pretrain(model_cfg, DiffusionConfig(), cfg)
    episodes = synthetic_episodes(128, 8 * model_cfg.horizon, model_cfg.obs_dim, model_cfg.act_dim, seed)
    feats = np.concatenate([np.asarray(episodes.observations), np.asarray(episodes.actions)], -1)
    data = train_mod.prepare_data(episodes, model_cfg, fit_normalizer(feats, np.asarray(episodes.mask), "cdf"))
    return trainer, trainer.init(jax.random.PRNGKey(seed)), data, jax.random.PRNGKey(seed + 1)


def bench_model(name: str, a) -> dict:
    model_cfg = ModelConfig(**MODELS[name]).validate()
    variants = ["ours"] + (["naive"] if a.naive else [])
    fns, states, out = {}, {}, {}
    for v in variants:
        trainer, state, data, key = build(model_cfg, a.batch, a.chunk, a.seed, v == "naive")
        fn, ct = compile_timed(trainer.train_chunk, state, data, key, donate_argnums=(0,))
        fns[v] = (fn, data, key)
        states[v] = state
        out[v] = {"compile": ct, "unet_params": count_params(state.params["unet"]), "params": count_params(state.params)}
        print(f"[pretrain] {name}/{v}: compiled in {ct['total_s']:.1f} s", flush=True)
    for _ in range(a.warmup):
        for v in variants:
            fn, data, key = fns[v]
            states[v] = block(fn(states[v], data, key))[0]
    times = {v: [] for v in variants}
    for _ in range(a.repeats):  # round-robin so load drift hits all variants alike
        for v in variants:
            fn, data, key = fns[v]
            t0 = time.perf_counter()
            states[v], metrics = block(fn(states[v], data, key))
            times[v].append(time.perf_counter() - t0)
    for v in variants:
        run = summarize(times[v])
        sps = a.chunk / run["median_s"]
        out[v].update({"run_per_chunk": run, "steps_per_s": sps, "samples_per_s": sps * a.batch, "ms_per_step": 1e3 / sps})
        print(f"[pretrain] {name}/{v}: {sps:.2f} steps/s, {sps * a.batch:,.0f} samples/s", flush=True)
    if a.naive:
        out["ratio_ours_vs_naive"] = {
            "steps_per_s": out["ours"]["steps_per_s"] / out["naive"]["steps_per_s"],
            "compile_s": out["ours"]["compile"]["total_s"] / out["naive"]["compile"]["total_s"],
        }
    return {"config": {**MODELS[name], "variant": model_cfg.variant}, **out}


def bench_rows(name: str, a) -> dict:
    """R seeds as rows of one vmapped train_chunk (Pretrainer.train_chunk_rows) against R calls of train_chunk, timed
    round-robin: rows/s of training each way and their ratio (what a seed sweep as a vmap buys on this machine)."""
    model_cfg = ModelConfig(**MODELS[name]).validate()
    trainer, state, data, key = build(model_cfg, a.batch, a.chunk, a.seed, False)
    keys = jax.random.split(key, a.rows)
    rows = trainer.init_rows(keys, jax.numpy.full((a.rows,), trainer.cfg.lr))
    f_rows, ct_rows = compile_timed(trainer.train_chunk_rows, rows, data, keys, donate_argnums=(0,))
    f_one, ct_one = compile_timed(trainer.train_chunk, state, data, key, donate_argnums=(0,))
    box = {"rows": rows, "one": [jax.tree_util.tree_map(lambda x: x[i], rows) for i in range(a.rows)]}

    def run_rows():
        box["rows"], m = f_rows(box["rows"], data, keys)
        return m

    def run_sequential():
        out = []
        for i in range(a.rows):
            box["one"][i], m = f_one(box["one"][i], data, keys[i])
            out.append(m)
        return out

    times = interleaved({"rows": run_rows, "sequential": run_sequential}, warmup=a.warmup, repeats=a.repeats)
    per = {k: a.rows * a.chunk / times[k]["median_s"] for k in times}  # row-steps per second
    print(f"[pretrain] {name} ×{a.rows} rows: {per['rows']:.2f} vs {per['sequential']:.2f} row-steps/s sequential "
          f"(x{per['rows'] / per['sequential']:.2f})", flush=True)
    return {"model": name, "rows": a.rows, "row_steps_per_s": per, "run_per_chunk": times,
            "compile_s": {"rows": ct_rows["total_s"], "one": ct_one["total_s"]}, "rows_vs_sequential": per["rows"] / per["sequential"]}


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parse(argv)
    payload = {
        "what": "make_pretrain(...).train_chunk, jit with donate_argnums=(0,); steps/s excludes compile",
        "batch_size": a.batch,
        "chunk_size": a.chunk,
        "models": {m: bench_model(m, a) for m in a.models},
    }
    if a.rows:
        payload["rows"] = bench_rows(a.models[0], a)
    write_result("pretrain_cpu", "pretrain_cpu.py", argv, a.quick, payload)
    return payload


if __name__ == "__main__":
    main()
