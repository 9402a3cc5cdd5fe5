"""Both convolution lowerings of `ple_jax.models.layers` side by side, in one process, for the workloads
other than batched inversion: pretraining steps and PLE-guided DDIM sampling at the sizes the experiments
use (issue 6). XLA's convolution (cuDNN) is 1.7x the im2col einsum for inversion at U = 1024 (`adapt_gpu.py`)
but 0.59x for pretraining at batch 32 (one H200, benchmarks/results/h200-s7/), which is why `'auto'` picks by
the number of rows (`ple_jax.models.layers.AUTO_XLA_MIN_ROWS`).

    python benchmarks/conv_lowering.py --out $OUT                  # GPU: about 2 minutes
    .venv/bin/python benchmarks/conv_lowering.py --quick --out /tmp/q

Rows per model (cell: the compare cell's U-Net, dim 32, mults 1-2-4, H 32, states variant on hopper sizes;
diffuser: dim 32, mults 1-2-4-8, H 32): pretraining steps/s at each --pretrain-batch, DDIM plans/s at each
--sample-batch; for each, einsum and xla timed round-robin, and xla / einsum.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import numpy as np

from benchmarks.common import MODELS, compile_timed, interleaved, write_result
from benchmarks.pretrain_cpu import build as build_pretrain
from benchmarks.sampling_cpu import make_plan_fn, sampling_inputs
from ple_jax.config import ModelConfig, SampleConfig

LOWERINGS = ("einsum", "xla")
CELL_MODEL = dict(obs_dim=11, act_dim=3, horizon=32, dim=32, dim_mults=(1, 2, 4), d_e=16)
SIZES = {**MODELS, "cell": CELL_MODEL}


def with_lowering(lowering: str, fn):
    """Trace and compile `fn()` under PLE_JAX_CONV=lowering (the layers read it when a U-Net is traced)."""
    saved = os.environ.get("PLE_JAX_CONV")
    os.environ["PLE_JAX_CONV"] = lowering
    try:
        return fn()
    finally:
        if saved is None:
            os.environ.pop("PLE_JAX_CONV", None)
        else:
            os.environ["PLE_JAX_CONV"] = saved


def pretrain_rows(model: str, batch: int, a) -> dict:
    """Pretraining steps/s of both lowerings (train_chunk of a.chunk steps, state donated as fit does)."""
    mcfg = ModelConfig(**SIZES[model]).validate()
    calls, out = {}, {}
    for low in LOWERINGS:
        trainer, state, data, key = build_pretrain(mcfg, batch, a.chunk, 0, naive=False)
        fn, ct = with_lowering(low, lambda: compile_timed(trainer.train_chunk, state, data, key, donate_argnums=(0,)))
        box = {"state": state}

        def step(fn=fn, box=box, data=data, key=key):
            box["state"], m = fn(box["state"], data, key)
            return m

        calls[low] = step
        out[low] = {"compile": ct}
    timing = interleaved(calls, a.warmup, a.repeats)
    for low in LOWERINGS:
        sps = a.chunk / timing[low]["median_s"]
        out[low].update({"run_per_chunk": timing[low], "steps_per_s": sps, "samples_per_s": sps * batch})
    out["xla_over_einsum"] = out["xla"]["steps_per_s"] / out["einsum"]["steps_per_s"]
    print(f"[lowering] pretrain {model} batch {batch}: einsum {out['einsum']['steps_per_s']:.1f}, xla "
          f"{out['xla']['steps_per_s']:.1f} steps/s (xla/einsum {out['xla_over_einsum']:.2f})", flush=True)
    return out


def sample_rows(model: str, batch: int, a) -> dict:
    """PLE-guided DDIM plans/s of both lowerings (one stacked U-Net call per denoising step)."""
    mcfg = ModelConfig(**SIZES[model]).validate()
    planner, params, key, x_cond, z_w, z_l = sampling_inputs(mcfg, batch)
    scfg = SampleConfig(n_steps=a.ddim_steps, method="ddim")
    calls, out, plans = {}, {}, {}
    for low in LOWERINGS:
        fn, ct = with_lowering(low, lambda: compile_timed(make_plan_fn(planner, scfg, "stacked"), params, key, x_cond, z_w, z_l))
        calls[low] = lambda fn=fn: fn(params, key, x_cond, z_w, z_l)
        plans[low] = np.asarray(calls[low]())
        out[low] = {"compile": ct}
    timing = interleaved(calls, a.warmup, a.repeats)
    for low in LOWERINGS:
        out[low].update({"run": timing[low], "plans_per_s": batch / timing[low]["median_s"]})
    out["xla_over_einsum"] = out["xla"]["plans_per_s"] / out["einsum"]["plans_per_s"]
    out["max_abs_diff"] = float(np.abs(plans["xla"] - plans["einsum"]).max())  # same plans up to rounding
    print(f"[lowering] sample {model} batch {batch}: einsum {out['einsum']['plans_per_s']:,.0f}, xla "
          f"{out['xla']['plans_per_s']:,.0f} plans/s (xla/einsum {out['xla_over_einsum']:.2f}, max |Δ| {out['max_abs_diff']:.1e})", flush=True)
    return out


def batches(arg: str | None, default: str) -> list[int]:
    """A comma list of batch sizes; `none` runs no rows of that kind."""
    arg = default if arg is None else arg
    return [] if arg == "none" else [int(b) for b in arg.split(",")]


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=None, help="directory for conv_lowering.json (default benchmarks/results[/quick])")
    p.add_argument("--quick", action="store_true", help="smoke: tiny model, small batches, 2 repeats")
    p.add_argument("--models", default=None, help=f"comma list of {sorted(SIZES)} (default cell,diffuser; tiny with --quick)")
    p.add_argument("--pretrain-batch", default=None, help="comma list (default 32,256; none: skip)")
    p.add_argument("--sample-batch", default=None, help="comma list of plans per call (default 100,1000; none: skip)")
    p.add_argument("--chunk", type=int, default=None, help="pretraining steps per timed call (default 50)")
    p.add_argument("--ddim-steps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=None, help="default 5 (2 with --quick)")
    a = p.parse_args(argv)
    models = (a.models or ("tiny" if a.quick else "cell,diffuser")).split(",")
    for m in models:
        if m not in SIZES:
            p.error(f"unknown model {m!r} (of {sorted(SIZES)})")
    pre_b = batches(a.pretrain_batch, "8" if a.quick else "32,256")
    smp_b = batches(a.sample_batch, "8" if a.quick else "100,1000")
    a.chunk = a.chunk or (2 if a.quick else 50)
    a.repeats = a.repeats or (2 if a.quick else 5)
    print(f"[lowering] {jax.devices()[0].device_kind} ({jax.default_backend()})", flush=True)
    results = {m: {"config": SIZES[m],
                   "pretrain": {str(b): pretrain_rows(m, b, a) for b in pre_b},
                   "sample": {str(b): sample_rows(m, b, a) for b in smp_b}} for m in models}
    payload = {"what": "pretraining steps/s and PLE-guided DDIM plans/s with each conv lowering (PLE_JAX_CONV), timed round-robin",
               "device_kind": jax.devices()[0].device_kind, "backend": jax.default_backend(), "chunk": a.chunk,
               "ddim_steps": a.ddim_steps, "results": results}
    write_result("conv_lowering", "conv_lowering.py", argv, a.quick, payload, out_dir=a.out)
    return payload


if __name__ == "__main__":
    main()
