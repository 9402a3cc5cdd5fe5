"""Cost per user of adapting with each method, measured side by side on one device: compile seconds,
steady wall seconds per update (all users), XLA's memory analysis of the compiled update chunk, and
trainable parameters / bytes per user; per-user figures are slopes between the smallest and the largest
user count, so the shared part (the frozen planner, the data) is not charged to users.

    python -m ple_jax.baselines.cost --out results/ --size diffuser --users 1 4
    python -m ple_jax.baselines.cost --out results/ --size dd --users 1 8 32      # one GPU

The planner is random (host-drawn parameters, `evaluate.synthetic.random_params`) and the data are random
segments: only shapes matter for cost. Every method runs the exact program `Method.adapt` runs
(`Method.program`). PT+IQL is not measured here (its training is one program per stage; `ple-jax
compare` reports its wall time).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.baselines.base import BaselineData, per_user_size
from ple_jax.baselines.dpo import DPOConfig
from ple_jax.baselines.registry import get_method
from ple_jax.baselines.reward_model import RewardConfig
from ple_jax.config import AdaptConfig, DiffusionConfig, ModelConfig, PretrainConfig
from ple_jax.data.episodes import from_arrays
from ple_jax.data.labels import WinnerLoser
from ple_jax.data.normalization import fit_normalizer
from ple_jax.evaluate.synthetic import random_params
from ple_jax.models.planner import count_params
from ple_jax.pretrain import Pretrained, TrainState, make_pretrain, prepare_data

SIZES = {
    # hopper sizes; U-Nets of the paper's and Diffuser's sizes
    "tiny": ModelConfig(obs_dim=11, act_dim=3, horizon=8, dim=8, dim_mults=(1,), d_e=16),
    "diffuser": ModelConfig(obs_dim=11, act_dim=3, horizon=32, dim=32, dim_mults=(1, 2, 4, 8), d_e=16),
    "dd": ModelConfig(obs_dim=11, act_dim=3, horizon=100 - 100 % 4, dim=128, dim_mults=(1, 4, 8), d_e=16),
}


def synthetic_setup(model_cfg: ModelConfig, n_users: int, n_pairs: int = 50, episodes: int = 64, length: int = 200,
                    diffusion_steps: int = 200, seed: int = 0):
    """(pre, data, pairs [U, N]) with a random planner and random data of the model's sizes."""
    trainer = make_pretrain(model_cfg, DiffusionConfig(n_steps=diffusion_steps), PretrainConfig())
    params = random_params(trainer.planner, seed)
    pre = Pretrained(trainer, TrainState(jnp.zeros((), jnp.int32), params, params, None), None, {}, 0)
    rng = np.random.default_rng(seed)
    ep = from_arrays(rng.normal(size=(episodes, length, model_cfg.obs_dim)), rng.uniform(-1, 1, (episodes, length, model_cfg.act_dim)))
    feats = np.concatenate([np.asarray(ep.observations), np.asarray(ep.actions)], -1)
    norm = fit_normalizer(feats, np.asarray(ep.mask), "gaussian")
    pre = Pretrained(trainer, pre.state, norm, {}, 0)
    data = BaselineData(prepare_data(ep, model_cfg, norm), ep)
    h = model_cfg.horizon
    idx = lambda: jnp.asarray(rng.integers(0, episodes, (n_users, n_pairs)), jnp.int32)
    start = lambda: jnp.asarray(rng.integers(0, length - h + 1, (n_users, n_pairs)), jnp.int32)
    pairs = WinnerLoser(idx(), start(), idx(), start(), jnp.ones((n_users, n_pairs), bool))
    return pre, data, pairs


def method_for(name: str, chunk_size: int, batch_size: int):
    n = 10**6  # never run to the end here
    cfgs = {
        "ple": dict(adapt_cfg=AdaptConfig(n_steps=n, chunk_size=chunk_size, batch_size=batch_size)),
        "guided": dict(reward=RewardConfig(n_steps=n, chunk_size=chunk_size, batch_size=batch_size)),
        "dpo": dict(dpo=DPOConfig(n_steps=n, chunk_size=chunk_size, batch_size=batch_size)),
        "lora": dict(dpo=DPOConfig(n_steps=n, chunk_size=chunk_size, batch_size=batch_size, lr=1e-4)),
    }
    return get_method(name, progress=False, **cfgs[name])


def trainable_of(name: str, state):
    return {"ple": lambda s: (s.z_w, s.z_l), "guided": lambda s: s.params}.get(name, lambda s: s.trainable)(state)


def measure(name: str, pre, data, pairs, chunk_size: int, batch_size: int, n_chunks: int = 3) -> dict:
    """Compile seconds, steady s/update (median over n_chunks chunks), XLA memory analysis, size per user."""
    u = int(pairs.valid.shape[0])
    method = method_for(name, chunk_size, batch_size)
    prog = method.program(pre, data, pairs, jax.random.PRNGKey(0))
    state = jax.device_put(prog.state, jax.devices()[0])
    t0 = time.perf_counter()
    compiled = prog.fn.lower(state, *prog.args).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    memory = None
    if mem is not None:
        memory = {k: int(getattr(mem, k)) for k in ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes", "alias_size_in_bytes")}
        memory["peak_estimate_bytes"] = memory["argument_size_in_bytes"] + memory["output_size_in_bytes"] + memory["temp_size_in_bytes"] - memory["alias_size_in_bytes"]
    times = []
    for _ in range(n_chunks):
        t0 = time.perf_counter()
        state, metrics = compiled(state, *prog.args)
        jax.block_until_ready((state, metrics))
        times.append(time.perf_counter() - t0)
    params, nbytes = per_user_size(trainable_of(name, state), u)
    return {
        "method": name,
        "users": u,
        "compile_s": compile_s,
        "chunk_s": times,
        "s_per_update": float(np.median(times)) / chunk_size,
        "memory": memory,
        "trainable_params_per_user": params,
        "bytes_per_user": nbytes,
        "finite": bool(all(np.isfinite(np.asarray(v)).all() for v in jax.tree_util.tree_leaves(metrics))),
    }


def per_user_slopes(rows: list[dict]) -> dict:
    """Per-user cost between the smallest and largest U: Δ(s/update)/ΔU and Δ(peak bytes)/ΔU."""
    lo, hi = min(rows, key=lambda r: r["users"]), max(rows, key=lambda r: r["users"])
    du = hi["users"] - lo["users"]
    out = {"s_per_update_per_user_alone": lo["s_per_update"] / lo["users"]}
    if du > 0:
        out["s_per_update_per_extra_user"] = (hi["s_per_update"] - lo["s_per_update"]) / du
        if lo["memory"] and hi["memory"]:
            out["peak_bytes_per_extra_user"] = (hi["memory"]["peak_estimate_bytes"] - lo["memory"]["peak_estimate_bytes"]) / du
    return out


def measure_costs(size: str, users=(1, 4), methods=("ple", "guided", "dpo", "lora"), chunk_size: int = 20, batch_size: int = 32,
                  n_chunks: int = 3, progress: bool = True) -> dict:
    model_cfg = SIZES[size]
    results = {}
    for name in methods:
        rows = []
        for u in users:
            pre, data, pairs = synthetic_setup(model_cfg, u)
            r = measure(name, pre, data, pairs, chunk_size, batch_size, n_chunks)
            rows.append(r)
            if progress:
                mem = r["memory"]["peak_estimate_bytes"] / 2**20 if r["memory"] else float("nan")
                print(f"{name:7s} U={u:3d}  compile {r['compile_s']:6.1f} s  {r['s_per_update'] * 1e3:8.2f} ms/update  "
                      f"peak {mem:8.1f} MiB  {r['trainable_params_per_user']:,} params/user", flush=True)
        results[name] = {"rows": rows, **per_user_slopes(rows)}
    pre, _, _ = synthetic_setup(model_cfg, 1)
    return {
        "format": "ple_jax.baselines_cost/1",
        "size": size,
        "model": {k: (list(v) if isinstance(v, tuple) else v) for k, v in model_cfg.__dict__.items()},
        "unet_params": count_params(pre.params["unet"]),
        "users": list(users),
        "chunk_size": chunk_size,
        "batch_size": batch_size,
        "methods": results,
        "device": str(jax.devices()[0]),
        "backend": jax.default_backend(),
        "machine": platform.processor() or platform.machine(),
        "jax_version": jax.__version__,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--size", choices=sorted(SIZES), default="diffuser")
    ap.add_argument("--users", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--methods", nargs="+", default=["ple", "guided", "dpo", "lora"])
    ap.add_argument("--chunk-size", type=int, default=20)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--n-chunks", type=int, default=3)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    doc = measure_costs(a.size, tuple(a.users), tuple(a.methods), a.chunk_size, a.batch_size, a.n_chunks)
    doc["command"] = "python -m ple_jax.baselines.cost " + " ".join(argv if argv is not None else __import__("sys").argv[1:])
    doc["wall_s"] = time.perf_counter() - t0
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / f"baselines_cost_{a.size}_{doc['backend']}.json"
    path.write_text(json.dumps(doc, indent=1))
    print(f"-> {path} ({doc['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
