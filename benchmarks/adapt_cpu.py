"""Batched preference inversion on CPU: adapt samples/s and compile time of `make_adapt(...).adapt_chunk`.

Variants, all on one params pytree and one AdaptData, timed round-robin in one process:
  fold        library, batching='fold' (all users in one U-Net batch of U·2B)
  vmap        library, batching='vmap' (per-user loss vmapped over users)
  naive_vmap  NAIVE REFERENCE: per-user loss vmapped over users, U-Net with flax.linen.Conv /
              ConvTranspose (benchmarks/naive_unet.py) — the issue's "naive vmap" baseline
  naive_fold  (optional) nn.Conv U-Net with batching='fold': separates conv lowering from batching
samples per step = U × batch_size × 2 (winner and loser segment); ratios are ours / naive_vmap.

    .venv/bin/python benchmarks/adapt_cpu.py            # 16 users, Diffuser-size U-Net, B = 64
    .venv/bin/python benchmarks/adapt_cpu.py --quick    # smoke: 2 users, tiny U-Net, B = 8
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import MODELS, compile_timed, interleaved, random_pairs, synthetic_episodes, write_result
from benchmarks.naive_unet import NaivePlanner, check_same_function
from ple_jax.adapt.inversion import AdaptData, make_adapt
from ple_jax.config import AdaptConfig, ModelConfig
from ple_jax.data.normalization import fit_normalizer
from ple_jax.diffusion.schedule import cosine_schedule
from ple_jax.models.planner import Planner, count_params
from ple_jax.pretrain.train import prepare_data

VARIANTS = {  # name -> (planner class, batching)
    "fold": (Planner, "fold"),
    "vmap": (Planner, "vmap"),
    "naive_vmap": (NaivePlanner, "vmap"),
    "naive_fold": (NaivePlanner, "fold"),
}


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke mode: tiny sizes, 1 repeat")
    p.add_argument("--model", choices=sorted(MODELS), default=None, help="default: diffuser (tiny with --quick)")
    p.add_argument("--users", type=int, default=None, help="U (default 16; 2 with --quick)")
    p.add_argument("--batch", type=int, default=None, help="segment pairs per user per step (default 64; 8 with --quick)")
    p.add_argument("--chunk", type=int, default=1, help="adapt steps per compiled call (lax.scan length)")
    p.add_argument("--variants", default="fold,vmap,naive_vmap", help=f"comma list of {sorted(VARIANTS)}")
    p.add_argument("--warmup", type=int, default=0, help="extra untimed calls (the agreement check is already one)")
    p.add_argument("--repeats", type=int, default=None, help="timed calls per variant (default 3; 1 with --quick)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    a.model = a.model or ("tiny" if a.quick else "diffuser")
    a.users = a.users or (2 if a.quick else 16)
    a.batch = a.batch or (8 if a.quick else 64)
    a.repeats = a.repeats or (1 if a.quick else 3)
    a.variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    unknown = set(a.variants) - set(VARIANTS)
    if unknown:
        p.error(f"unknown variants {sorted(unknown)}")
    return a


def setup(model_cfg: ModelConfig, n_users: int, seed: int):
    """params of a fresh planner, AdaptData for n_users on synthetic episodes, and the schedule."""
    key = jax.random.PRNGKey(seed)
    episodes = synthetic_episodes(64, 4 * model_cfg.horizon, model_cfg.obs_dim, model_cfg.act_dim, seed)
    feats = np.concatenate([np.asarray(episodes.observations), np.asarray(episodes.actions)], -1)
    normalizer = fit_normalizer(feats, np.asarray(episodes.mask), "gaussian")
    data = prepare_data(episodes, model_cfg, normalizer)
    pairs = random_pairs(n_users, 32, np.asarray(episodes.lengths), model_cfg.horizon, seed)
    adata = AdaptData(diffused=data.diffused, pairs=pairs, user_ids=jnp.arange(n_users, dtype=jnp.int32))
    params = Planner(model_cfg).init(key)
    return params, adata, cosine_schedule(50)


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parse(argv)
    model_cfg = ModelConfig(**MODELS[a.model]).validate()
    same_fn_err = check_same_function(model_cfg)
    params, adata, schedule = setup(model_cfg, a.users, a.seed)
    key = jax.random.PRNGKey(a.seed + 1)
    samples_per_call = a.users * a.batch * 2 * a.chunk

    compiled, compile_times, states, calls = {}, {}, {}, {}
    for name in a.variants:
        planner_cls, batching = VARIANTS[name]
        adapter = make_adapt(AdaptConfig(batch_size=a.batch, chunk_size=a.chunk, batching=batching), planner_cls(model_cfg), schedule)
        state = adapter.init(key, adata.user_ids)
        fn, ct = compile_timed(adapter.adapt_chunk, state, params, adata, key)
        compiled[name], compile_times[name], states[name] = fn, ct, state
        try:  # XLA's own count; a while loop's body is counted once, so chunk = 1 gives flops per step
            ct["xla_flops_per_call"] = float(fn.cost_analysis()["flops"])
        except Exception:  # cost analysis is best-effort across jax versions
            pass
        calls[name] = (lambda fn=fn, st=state: fn(st, params, adata, key))
        print(f"[adapt] {name}: compiled in {ct['total_s']:.1f} s", flush=True)

    # Same answer from every variant (one chunk from the same state); doubles as the warm-up call.
    outs = {n: calls[n]() for n in a.variants}
    ref = outs[a.variants[0]][0]
    agree = {n: float(max(jnp.abs(o[0].z_w - ref.z_w).max(), jnp.abs(o[0].z_l - ref.z_l).max())) for n, o in outs.items()}

    timing = interleaved(calls, a.warmup, a.repeats)
    results = {}
    for name in a.variants:
        med = timing[name]["median_s"]
        results[name] = {
            "batching": VARIANTS[name][1],
            "conv": "flax.linen.Conv" if VARIANTS[name][0] is NaivePlanner else "im2col einsum (ple_jax.models.layers)",
            "compile": compile_times[name],
            "run": timing[name],
            "samples_per_s": samples_per_call / med,
            "steps_per_s": a.chunk / med,
            "achieved_gflop_per_s": compile_times[name].get("xla_flops_per_call", float("nan")) / med / 1e9,
            "max_abs_dz_vs_" + a.variants[0]: agree[name],
        }
        print(f"[adapt] {name}: {samples_per_call / med:,.1f} samples/s  compile {compile_times[name]['total_s']:.1f} s", flush=True)
    ratios = {}
    if "naive_vmap" in results:
        base = results["naive_vmap"]
        for name, r in results.items():
            if name != "naive_vmap":
                ratios[name] = {
                    "samples_per_s_ratio_vs_naive_vmap": r["samples_per_s"] / base["samples_per_s"],
                    "compile_s_ratio_vs_naive_vmap": r["compile"]["total_s"] / base["compile"]["total_s"],
                    "compile_speedup_vs_naive_vmap": base["compile"]["total_s"] / r["compile"]["total_s"],
                }
    payload = {
        "what": "adapt_chunk (preference inversion) throughput; samples = users × batch_size × 2 segments per step",
        "model": {"config": {**MODELS[a.model], "variant": model_cfg.variant},
                  "size": a.model, "unet_params": count_params(params["unet"])},
        "users": a.users, "batch_size": a.batch, "chunk_size": a.chunk, "samples_per_call": samples_per_call,
        "naive_unet_max_abs_diff": same_fn_err,
        "variants": results,
        "ratios": ratios,
    }
    write_result("adapt_cpu", "adapt_cpu.py", argv, a.quick, payload)
    return payload


if __name__ == "__main__":
    main()
