"""Plan generation on CPU: plans/s of DDIM (10 and 20 steps) with PLE guidance, demo-size U-Net, batch 64.

ε variants per DDIM step, timed round-robin in one process on one params pytree:
  stacked      ple_jax.diffusion.ple_guided_eps: ONE U-Net call on the [3B] batch (z_w ‖ z_l ‖ ∅)
  three_calls  three U-Net calls of batch B (z_w, z_l, ∅), then combine_guidance
  null_only    reference (first step count only): the unguided ε(∅), one call of batch B

    .venv/bin/python benchmarks/sampling_cpu.py
    .venv/bin/python benchmarks/sampling_cpu.py --quick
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

from benchmarks.common import MODELS, compile_timed, interleaved, write_result
from ple_jax.config import ModelConfig, SampleConfig
from ple_jax.diffusion.sampling import combine_guidance, null_eps, ple_guided_eps, sample
from ple_jax.diffusion.schedule import cosine_schedule
from ple_jax.models.planner import Planner


def three_call_eps(planner: Planner, params, z_w, z_l, u, v):
    """The same ε̂ as ple_guided_eps, from three U-Net calls of batch B."""
    b = z_w.shape[0]
    on, off = jnp.ones((b,), bool), jnp.zeros((b,), bool)

    def eps_fn(x, k):
        e_w = planner.eps(params, x, k, z_w, on)
        e_l = planner.eps(params, x, k, z_l, on)
        e_null = planner.eps(params, x, k, jnp.zeros_like(z_w), off)
        return combine_guidance(e_w, e_l, e_null, u, v)

    return eps_fn


def sampling_inputs(mcfg: ModelConfig, batch: int):
    """-> (planner, params, key, x_cond [B, D], z_w [B, d_e], z_l [B, d_e]): a fresh planner and random inputs."""
    planner = Planner(mcfg)
    params = planner.init(jax.random.PRNGKey(0))
    ks = jax.random.split(jax.random.PRNGKey(1), 4)
    x_cond = jax.random.normal(ks[0], (batch, mcfg.transition_dim))
    z_w, z_l = jax.random.uniform(ks[1], (batch, mcfg.d_e)), jax.random.uniform(ks[2], (batch, mcfg.d_e))
    return planner, params, ks[3], x_cond, z_w, z_l


def make_plan_fn(planner: Planner, scfg: SampleConfig, variant: str):
    mcfg = planner.cfg
    schedule = cosine_schedule(50)

    def plan(params, key, x_cond, z_w, z_l):
        if variant == "stacked":
            eps_fn = ple_guided_eps(planner, params, z_w, z_l, scfg.u, scfg.v)
        elif variant == "three_calls":
            eps_fn = three_call_eps(planner, params, z_w, z_l, scfg.u, scfg.v)
        else:
            eps_fn = null_eps(planner, params, mcfg.d_e)
        return sample(eps_fn, schedule, scfg, key, x_cond, mcfg.horizon, mcfg.obs_dim)

    return plan


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke mode: tiny model, batch 8, 10 steps, 2 repeats")
    p.add_argument("--model", choices=sorted(MODELS), default=None, help="default demo (tiny with --quick)")
    p.add_argument("--batch", type=int, default=None, help="plans per call (default 64; 8 with --quick)")
    p.add_argument("--steps", default=None, help="comma list of DDIM step counts (default 10,20; 10 with --quick)")
    p.add_argument("--warmup", type=int, default=0, help="extra untimed calls (the agreement check is already one)")
    p.add_argument("--repeats", type=int, default=None, help="default 7 (2 with --quick)")
    a = p.parse_args(argv)
    batch = a.batch or (8 if a.quick else 64)
    steps = [int(s) for s in (a.steps or ("10" if a.quick else "10,20")).split(",")]
    repeats = a.repeats or (2 if a.quick else 7)
    model = a.model or ("tiny" if a.quick else "demo")
    mcfg = ModelConfig(**MODELS[model]).validate()
    planner, params, key, x_cond, z_w, z_l = sampling_inputs(mcfg, batch)

    rows = {}
    for n in steps:
        scfg = SampleConfig(n_steps=n, method="ddim")
        calls, comp, outs = {}, {}, {}
        for variant in ("stacked", "three_calls") + (("null_only",) if n == steps[0] else ()):
            fn, ct = compile_timed(make_plan_fn(planner, scfg, variant), params, key, x_cond, z_w, z_l)
            calls[variant] = (lambda fn=fn: fn(params, key, x_cond, z_w, z_l))
            comp[variant] = ct
            outs[variant] = np.asarray(calls[variant]())
        timing = interleaved(calls, a.warmup, repeats)
        res = {v: {"compile": comp[v], "run": timing[v], "plans_per_s": batch / timing[v]["median_s"],
                   "ms_per_call": 1e3 * timing[v]["median_s"]} for v in calls}
        res["stacked_vs_three_calls"] = {
            "speedup": timing["three_calls"]["median_s"] / timing["stacked"]["median_s"],
            "max_abs_diff": float(np.abs(outs["stacked"] - outs["three_calls"]).max()),
        }
        if "null_only" in timing:
            res["stacked_cost_in_null_calls"] = timing["stacked"]["median_s"] / timing["null_only"]["median_s"]
        rows[f"ddim_{n}"] = res
        print(f"[sample] DDIM {n}: stacked {res['stacked']['plans_per_s']:,.1f} plans/s, three calls "
              f"{res['three_calls']['plans_per_s']:,.1f} plans/s (x{res['stacked_vs_three_calls']['speedup']:.2f})"
              + (f", null only {res['null_only']['plans_per_s']:,.1f} plans/s" if "null_only" in res else ""), flush=True)

    payload = {
        "what": "jitted sample(...) DDIM (η = 0) with PLE-guided ε; plans/s = batch / median call time",
        "model": {"size": model, "config": {**MODELS[model], "variant": mcfg.variant}},
        "batch": batch,
        "guidance": {"u": 0.02, "v": 0.2},
        "results": rows,
    }
    write_result("sampling_cpu", "sampling_cpu.py", argv, a.quick, payload)
    return payload


if __name__ == "__main__":
    main()
