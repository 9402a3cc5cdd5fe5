"""Candidate conv layers at model level on CPU (evidence for a library change; src/ untouched).

For each layer set of benchmarks/candidates.py (same function, same params pytree), swapped into
ple_jax's TemporalUnet while jit lowers: compile time (wall and CPU) and throughput of
  adapt     make_adapt(fold).adapt_chunk, Diffuser-size U-Net, 16 users × 64 pairs (as adapt_cpu.py)
  pretrain  make_pretrain(...).train_chunk, demo-size model, batch 64 (as pretrain_cpu.py)
  scan      the U-Net's parameter gradient (demo, batch 64) as one call vs each of 10 iterations of a
            lax.scan: XLA:CPU's own conv (hybrid sets) slows down inside while loops, einsum does not
timed round-robin in one process; ratios are vs the current library layers.

    .venv/bin/python benchmarks/layers_cpu.py
    .venv/bin/python benchmarks/layers_cpu.py --quick
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import jax.numpy as jnp

from benchmarks import adapt_cpu, pretrain_cpu
from benchmarks.candidates import LAYER_SETS, unet_layers
from benchmarks.common import DEMO_MODEL, DIFFUSER_MODEL, TINY_MODEL, block, compile_timed, interleaved, summarize, write_result
from ple_jax.adapt.inversion import make_adapt
from ple_jax.config import AdaptConfig, ModelConfig
from ple_jax.models.planner import Planner

DEFAULT_SETS = "library,im2col_vjp,toeplitz_small,polyphase_up,toeplitz_small+polyphase_up,im2col_vjp+toeplitz_small+polyphase_up,hybrid_conv+lax_up"


def with_ratios(res: dict, rate_key: str) -> dict:
    base = res["library"]
    for name, r in res.items():
        r["ratio_vs_library"] = {
            rate_key: r[rate_key] / base[rate_key],
            "compile_wall": r["compile"]["total_s"] / base["compile"]["total_s"],
            "compile_cpu": r["compile"]["total_cpu_s"] / base["compile"]["total_cpu_s"],
        }
    return res


def bench_adapt(sets, model: dict, users: int, batch: int, warmup: int, repeats: int, seed: int = 0) -> dict:
    model_cfg = ModelConfig(**model).validate()
    params, adata, schedule = adapt_cpu.setup(model_cfg, users, seed)
    key = jax.random.PRNGKey(seed + 1)
    calls, comp, outs = {}, {}, {}
    for name in sets:
        # A fresh adapter per set: jit caches traces by function object, so reusing one would
        # silently reuse the first set's program.
        adapter = make_adapt(AdaptConfig(batch_size=batch, chunk_size=1, batching="fold"), Planner(model_cfg), schedule)
        state = adapter.init(key, adata.user_ids)
        with unet_layers(name):
            fn, comp[name] = compile_timed(adapter.adapt_chunk, state, params, adata, key)
        calls[name] = (lambda fn=fn, state=state: fn(state, params, adata, key))
        outs[name] = calls[name]()[0].z_w
        print(f"[layers/adapt] {name}: compile {comp[name]['total_s']:.1f} s wall, {comp[name]['total_cpu_s']:.1f} s CPU", flush=True)
    timing = interleaved(calls, warmup, repeats)
    samples = users * batch * 2
    res = {n: {"compile": comp[n], "run": timing[n], "samples_per_s": samples / timing[n]["median_s"],
               "max_abs_dz_vs_library": float(jnp.abs(outs[n] - outs["library"]).max())} for n in sets}
    for n in sets:
        print(f"[layers/adapt] {n}: {res[n]['samples_per_s']:,.1f} samples/s", flush=True)
    return {"model": model, "users": users, "batch_size": batch, "variants": with_ratios(res, "samples_per_s")}


def bench_pretrain(sets, model: dict, batch: int, chunk: int, warmup: int, repeats: int, seed: int = 0) -> dict:
    model_cfg = ModelConfig(**model).validate()
    fns, states, comp = {}, {}, {}
    for name in sets:  # a fresh trainer per set (see bench_adapt)
        trainer, state0, data, key = pretrain_cpu.build(model_cfg, batch, chunk, seed, naive=False)
        with unet_layers(name):
            fns[name], comp[name] = compile_timed(trainer.train_chunk, state0, data, key, donate_argnums=(0,))
        states[name] = state0
        print(f"[layers/pretrain] {name}: compile {comp[name]['total_s']:.1f} s wall, {comp[name]['total_cpu_s']:.1f} s CPU", flush=True)
    for _ in range(warmup):
        for n in sets:
            states[n] = block(fns[n](states[n], data, key))[0]
    times = {n: [] for n in sets}
    for _ in range(repeats):
        for n in sets:
            t0 = time.perf_counter()
            states[n] = block(fns[n](states[n], data, key))[0]
            times[n].append(time.perf_counter() - t0)
    res = {}
    for n in sets:
        run = summarize(times[n])
        res[n] = {"compile": comp[n], "run_per_chunk": run, "steps_per_s": chunk / run["median_s"]}
        print(f"[layers/pretrain] {n}: {res[n]['steps_per_s']:.2f} steps/s", flush=True)
    return {"model": model, "batch_size": batch, "chunk_size": chunk, "variants": with_ratios(res, "steps_per_s")}


def bench_scan(sets, model: dict, batch: int, length: int, warmup: int, repeats: int, seed: int = 0) -> dict:
    """ms per U-Net parameter gradient, alone and as one of `length` lax.scan iterations."""
    cfg = ModelConfig(**model).validate()
    planner = Planner(cfg)
    params = planner.init(jax.random.PRNGKey(seed))
    x = jax.random.normal(jax.random.PRNGKey(seed + 1), (batch, cfg.horizon, cfg.transition_dim))
    k, c, u = jnp.zeros((batch,), jnp.int32), jnp.full((batch, cfg.d_e), 0.5), jnp.ones((batch,), bool)
    calls = {}
    for name in sets:
        grad = lambda p, x: jax.grad(lambda p: jnp.sum(planner.eps(p, x, k, c, u) ** 2))(p)

        def scanned(p, x, grad=grad):
            body = lambda p, _: (jax.tree_util.tree_map(lambda a, g: a - 1e-6 * g, p, grad(p, x)), None)
            return jax.lax.scan(body, p, None, length=length)[0]

        with unet_layers(name):
            one, _ = compile_timed(lambda p, x, grad=grad: grad(p, x), params, x)
            many, _ = compile_timed(scanned, params, x)
        calls[(name, "single")] = (lambda f=one: f(params, x))
        calls[(name, "scan")] = (lambda f=many: f(params, x))
    t = interleaved(calls, warmup, repeats)
    res = {}
    for name in sets:
        single, scan = 1e3 * t[(name, "single")]["median_s"], 1e3 * t[(name, "scan")]["median_s"] / length
        res[name] = {"ms_single_call": single, "ms_per_scan_iteration": scan, "scan_slowdown": scan / single}
        print(f"[layers/scan] {name}: {single:.1f} ms alone, {scan:.1f} ms per scan iteration (x{scan / single:.2f})", flush=True)
    return {"model": model, "batch_size": batch, "scan_length": length, "variants": res}


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke mode: demo model, 2 users, tiny batches, 1 repeat")
    p.add_argument("--sets", default=DEFAULT_SETS, help=f"comma list of {sorted(LAYER_SETS)} (must include library)")
    p.add_argument("--skip", default="", help="comma list of parts to skip: adapt,pretrain,scan")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=None, help="default 3 (1 with --quick)")
    a = p.parse_args(argv)
    sets = [s.strip() for s in a.sets.split(",") if s.strip()]
    if "library" not in sets or set(sets) - set(LAYER_SETS):
        p.error(f"--sets must include 'library' and name only {sorted(LAYER_SETS)}")
    sets = ["library"] + [s for s in sets if s != "library"]
    skip = {s.strip() for s in a.skip.split(",") if s.strip()}
    repeats = a.repeats or (1 if a.quick else 3)
    payload = {"what": "candidate conv layers swapped into the library U-Net: compile and throughput vs the current layers",
               "layer_sets": {n: [c.__doc__.strip().split("\n")[0] for c in LAYER_SETS[n]] for n in sets}}
    if "adapt" not in skip:
        payload["adapt_fold"] = (bench_adapt(sets, TINY_MODEL, 2, 8, a.warmup, repeats) if a.quick
                                 else bench_adapt(sets, DIFFUSER_MODEL, 16, 64, a.warmup, repeats))
    if "pretrain" not in skip:
        payload["pretrain"] = (bench_pretrain(sets, TINY_MODEL, 8, 2, a.warmup, repeats) if a.quick
                               else bench_pretrain(sets, DEMO_MODEL, 64, 20, a.warmup, repeats))
    if "scan" not in skip:
        payload["scan"] = bench_scan(sets, TINY_MODEL if a.quick else DEMO_MODEL, 8 if a.quick else 64, 2 if a.quick else 10, a.warmup, repeats)
    write_result("layers_cpu", "layers_cpu.py", argv, a.quick, payload)
    return payload


if __name__ == "__main__":
    main()
