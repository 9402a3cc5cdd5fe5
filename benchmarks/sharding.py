"""Adaptation sharded over devices: the same users on a 1-device mesh and on an n-device mesh.

Paper setting as benchmarks/adapt_gpu.py (Diffuser-size U-Net, 64 pairs = 128 segments per user per
step), variant fold + bf16 by default. For each mesh: plan + compile seconds, then adapt_users for
--steps steps (timed apart from the compile), samples/s; the speed-up n-device / 1-device and the
largest |Δz| between the two (they must agree to float rounding). Also sample_users on both meshes.
On a machine with one device it runs the 1-device mesh only and says so.

    python benchmarks/sharding.py --out /tmp/sharding                  # every visible GPU vs one
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python benchmarks/sharding.py --out /tmp/q --quick   # CPU smoke
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import jax
import numpy as np

from benchmarks.adapt_gpu import Bench, device_memory
from benchmarks.common import QUICK_RESULTS, RESULTS, machine_facts


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=None, help="directory for the JSON (default benchmarks/results[/quick])")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--users", type=int, default=2048, help="users (a multiple of the device count)")
    p.add_argument("--steps", type=int, default=50, help="Adam steps timed per mesh")
    p.add_argument("--steps-per-call", type=int, default=10)
    p.add_argument("--variant", default="fold-bf16")
    p.add_argument("--plans", type=int, default=16)
    a = p.parse_args(argv)
    # fields Bench reads
    a.batch, a.n_query, a.plans = (4, 8, 2) if a.quick else (64, 100, a.plans)
    if a.quick:
        a.users, a.steps, a.steps_per_call = 8, 4, 2
    return a


def run_mesh(b: Bench, a, mesh, pairs) -> dict:
    from ple_jax.adapt import adapt_users, plan_adapt
    from ple_jax.config import SampleConfig
    from ple_jax.models.planner import Planner
    from ple_jax.diffusion import sample_users

    ad = b.adapter(a.variant, a.steps_per_call, n_steps=a.steps)
    ids = np.arange(a.users, dtype=np.int32)
    t0 = time.perf_counter()
    plan = plan_adapt(ad, b.params, b.diffused, pairs, ids, b.key, mesh=mesh)
    t1 = time.perf_counter()
    state, hist = adapt_users(ad, b.params, b.diffused, pairs, ids, b.key, progress=False, plan=plan)
    jax.block_until_ready(state.z_w)
    t2 = time.perf_counter()
    steps = -(-a.steps // a.steps_per_call) * a.steps_per_call
    rng = np.random.default_rng(0)
    x_cond = rng.normal(0, 0.5, (a.plans, b.mcfg.obs_dim)).astype(np.float32)
    cfg = SampleConfig(n_steps=10)
    _, splan = sample_users(Planner(b.mcfg), b.params, b.schedule, cfg, np.asarray(state.z_w), np.asarray(state.z_l), x_cond, b.key,
                            mesh=mesh, return_plan=True)  # compile
    t3 = time.perf_counter()
    plans = sample_users(Planner(b.mcfg), b.params, b.schedule, cfg, np.asarray(state.z_w), np.asarray(state.z_l), x_cond, b.key,
                         mesh=mesh, plan=splan)
    t4 = time.perf_counter()
    return {"devices": int(mesh.devices.size), "plan_and_compile_s": t1 - t0, "run_s": t2 - t1, "n_steps_run": steps,
            "samples_per_s": a.users * a.batch * 2 * steps / (t2 - t1), "chunk_plan": plan.chunk.to_dict(),
            "sample_plans_per_s": a.users * a.plans / (t4 - t3), "sample_s": t4 - t3, "final_loss_mean": float(hist[-1].mean()),
            "device_memory_after": device_memory(), "_z": (np.asarray(state.z_w), np.asarray(state.z_l)), "_plans": plans}


def main(argv=None) -> dict:
    from ple_jax.parallel import initialize_distributed, user_mesh

    argv = list(sys.argv[1:] if argv is None else argv)
    initialize_distributed()
    a = parse(argv)
    jax.config.update("jax_compilation_cache_dir", os.environ.get("PLE_JAX_BENCH_CACHE", "/tmp/ple_jax_bench_cache"))
    b = Bench(a)
    devices = jax.devices()
    pairs = b.pairs(a.users, seed=1)
    meshes = [user_mesh(devices[:1])] + ([user_mesh(devices)] if len(devices) > 1 else [])
    runs = []
    for mesh in meshes:
        print(f"[sharding] {mesh.devices.size} device(s) ...", flush=True)
        runs.append(run_mesh(b, a, mesh, pairs))
        print(f"[sharding] {runs[-1]['devices']} device(s): {runs[-1]['samples_per_s']:,.0f} samples/s, "
              f"compile {runs[-1]['plan_and_compile_s']:.1f} s", flush=True)
    doc = {"benchmark": "sharding", "command": " ".join(["python", "benchmarks/sharding.py", *argv]), "quick": a.quick,
           "machine": machine_facts(), "device_kind": devices[0].device_kind, "n_devices": len(devices), "process_count": jax.process_count(),
           "users": a.users, "variant": a.variant, "model": b.model,
           "runs": [{k: v for k, v in r.items() if not k.startswith("_")} for r in runs]}
    if len(runs) == 2:
        one, many = runs
        doc["speedup_samples_per_s"] = many["samples_per_s"] / one["samples_per_s"]
        doc["speedup_sample_plans_per_s"] = many["sample_plans_per_s"] / one["sample_plans_per_s"]
        doc["max_abs_dz_n_vs_1"] = float(max(np.abs(x - y).max() for x, y in zip(one["_z"], many["_z"])))
        doc["max_abs_dplan_n_vs_1"] = float(np.abs(one["_plans"] - many["_plans"]).max())
        print(f"[sharding] speed-up x{doc['speedup_samples_per_s']:.2f} on {len(devices)} devices, max |dz| {doc['max_abs_dz_n_vs_1']:.2e}")
    else:
        doc["note"] = "one device visible: no multi-device run"
    out = Path(a.out) if a.out else (QUICK_RESULTS if a.quick else RESULTS)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sharding.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    print(f"wrote {out / 'sharding.json'}")
    return doc


if __name__ == "__main__":
    main()
