"""Compile and run time of pretraining's train_chunk in three layouts of the optimiser step: 'adam_flat' (the
library's: Adam on the gradient raveled into one vector [P], the update unraveled into per-leaf adds, EMA per
leaf), 'per_leaf' (Adam, EMA and norms per parameter leaf: the layout up to session 7) and 'raveled' (params,
gradient and EMA all raveled each step).

The other two steps are rebuilt here from the trainer's own loss and optimiser, so the programs differ only in
the layout. Each variant compiles in a fresh child process (no persistent cache, no shared XLA state), the
three alternating `--repeats` times so load drift hits both alike; then each runs `--run-chunks` chunks.

    .venv/bin/python benchmarks/optimizer_layout_cpu.py                 # tiny (the tests' U-Net) and demo models
    .venv/bin/python benchmarks/optimizer_layout_cpu.py --quick         # tiny model, one repeat
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import REPO, write_result

LAYOUTS = ("raveled", "per_leaf", "adam_flat")


def variant_chunk(tr, layout: str):
    """train_chunk in one of the two layouts the library does not use (the same arithmetic as tr.train_chunk
    up to the global norm's summation order): 'per_leaf' (Adam, EMA and norms per leaf, up to session 7) or
    'raveled' (params, gradient and EMA all raveled to [P] each step, then unraveled)."""
    import jax
    import jax.numpy as jnp
    import optax
    from jax.flatten_util import ravel_pytree

    cfg = tr.cfg
    ema_of = lambda e, p, n: jnp.where(n < cfg.ema_start, p, jnp.where(n % cfg.ema_every == 0, cfg.ema_decay * e + (1 - cfg.ema_decay) * p, e))  # noqa: E731

    def step(state, data, key):
        (_, metrics), grads = jax.value_and_grad(tr.loss, has_aux=True)(state.params, data, jax.random.fold_in(key, state.step))
        n = state.step + 1
        if layout == "per_leaf":
            updates, opt_state = tr.optimizer.update(grads, state.opt_state, state.params)
            params = optax.apply_updates(state.params, updates)
            ema = jax.tree_util.tree_map(lambda e, p: ema_of(e, p, n), state.ema_params, params)
            norms = optax.global_norm(grads), optax.global_norm(updates), optax.global_norm(params)
        else:
            p, unravel = ravel_pytree(state.params)
            g, e = ravel_pytree(grads)[0], ravel_pytree(state.ema_params)[0]
            updates, opt_state = tr.optimizer.update(g, state.opt_state)
            p = p + updates
            params, ema = unravel(p), unravel(ema_of(e, p, n))
            norms = jnp.linalg.norm(g), jnp.linalg.norm(updates), jnp.linalg.norm(p)
        metrics = {**metrics, **dict(zip(("pretrain/grad_norm", "pretrain/update_norm", "pretrain/param_norm"), norms))}
        return state.replace(step=n, params=params, ema_params=ema, opt_state=opt_state), metrics

    def chunk(state, data, key):
        state, m = jax.lax.scan(lambda s, _: step(s, data, key), state, None, length=cfg.chunk_size)
        return state, jax.tree_util.tree_map(jnp.mean, m)

    return chunk


def child(model: str, layout: str, batch: int, chunk: int, run_chunks: int) -> dict:
    import jax
    import numpy as np

    from benchmarks.common import MODELS, compile_timed, synthetic_episodes
    from ple_jax.config import DiffusionConfig, ModelConfig, PretrainConfig
    from ple_jax.data.normalization import fit_normalizer
    from ple_jax.pretrain.train import make_pretrain, prepare_data

    mcfg = ModelConfig(**MODELS[model]).validate()
    tr = make_pretrain(mcfg, DiffusionConfig(n_steps=20), PretrainConfig(batch_size=batch, chunk_size=chunk))
    ep = synthetic_episodes(32, 4 * mcfg.horizon, mcfg.obs_dim, mcfg.act_dim)
    feats = np.concatenate([np.asarray(ep.observations), np.asarray(ep.actions)], -1)
    data = prepare_data(ep, mcfg, fit_normalizer(feats, np.asarray(ep.mask), "cdf"))
    key = jax.random.PRNGKey(0)
    state = tr.init(key)
    if layout == "adam_flat":  # the library's layout
        fn = tr.train_chunk
    else:
        if layout == "per_leaf":
            state = state.replace(opt_state=tr.optimizer.init(state.params))
        fn = variant_chunk(tr, layout)
    compiled, ct = compile_timed(fn, state, data, key)
    state, m = compiled(state, data, key)
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    for _ in range(run_chunks):
        state, m = compiled(state, data, key)
    jax.block_until_ready(state)
    run_s = time.perf_counter() - t0
    leaves = len(jax.tree_util.tree_leaves(state.params))
    return {**ct, "ms_per_step": 1000 * run_s / (run_chunks * chunk), "param_leaves": leaves, "final_loss": float(m["pretrain/loss"])}


def run_child(args: list[str]) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    out = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True, text=True, cwd=REPO, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny model, one repeat, 5 chunks")
    p.add_argument("--models", default=None, help="comma-separated of tiny, demo, diffuser (default tiny,demo)")
    p.add_argument("--repeats", type=int, default=None, help="compiles per layout, alternating (default 3)")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--chunk", type=int, default=10)
    p.add_argument("--run-chunks", type=int, default=None, help="timed chunks after the compile (default 20)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--model", default=None, help=argparse.SUPPRESS)
    p.add_argument("--layout", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    run_chunks = a.run_chunks or (5 if a.quick else 20)
    if a.child:
        print(json.dumps(child(a.model, a.layout, a.batch, a.chunk, run_chunks)))
        return {}
    models = (a.models or ("tiny" if a.quick else "tiny,demo")).split(",")
    repeats = a.repeats or (1 if a.quick else 3)
    results = {}
    for model in models:
        runs = {layout: [] for layout in LAYOUTS}
        for r in range(repeats):
            for layout in LAYOUTS:
                t = run_child(["--model", model, "--layout", layout, "--batch", str(a.batch), "--chunk", str(a.chunk),
                               "--run-chunks", str(run_chunks)])
                runs[layout].append(t)
                print(f"[optimizer layout] {model} {layout} #{r}: compile {t['compile_s']:.1f} s (cpu {t['compile_cpu_s']:.1f} s), "
                      f"{t['ms_per_step']:.2f} ms/step", flush=True)
        med = {layout: {k: statistics.median(t[k] for t in runs[layout]) for k in ("compile_s", "compile_cpu_s", "ms_per_step")}
               for layout in LAYOUTS}
        results[model] = {"runs": runs, "median": med, "param_leaves": runs["raveled"][0]["param_leaves"],
                          "over_per_leaf": {layout: {"compile": med[layout]["compile_s"] / med["per_leaf"]["compile_s"],
                                                     "step_time": med[layout]["ms_per_step"] / med["per_leaf"]["ms_per_step"]}
                                            for layout in LAYOUTS}}
        for layout, r in results[model]["over_per_leaf"].items():
            print(f"[optimizer layout] {model} {layout} / per_leaf: compile x{r['compile']:.2f}, step time x{r['step_time']:.2f}", flush=True)
    payload = {"what": "pretraining train_chunk, optimiser/EMA/norms on one raveled vector vs per leaf: XLA compile and step time",
               "batch_size": a.batch, "chunk_size": a.chunk, "run_chunks": run_chunks, "repeats": repeats, "results": results}
    write_result("optimizer_layout_cpu", "optimizer_layout_cpu.py", argv, a.quick, payload)
    return payload


if __name__ == "__main__":
    main()
