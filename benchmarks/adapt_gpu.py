"""Preference inversion on a GPU at the paper setting: users/s, samples/s, FLOP/s, compile, memory.

Setting (issue 6): Diffuser-size U-Net (dim 32, mults 1-2-4-8, H 32, ≈ 4 M U-Net params), N_query
100 pairs per user, 64 pairs (= 128 segments) per user per Adam step, N_adapt 5000 steps. One
"sample" is one segment through the U-Net forward + backward (samples/step = U × 64 × 2).

Sections, run as: table (first two variants), e2e, big, table (the other variants), sample; each
skipped once --budget-s is spent (and said so in the JSON):
  table  adapt_chunk of --steps-per-call steps for U in --users and each variant (fold|vmap ×
         fp32|bf16; conv lowering of ple_jax.models.layers: im2col = 'einsum', cudnn = 'xla'): lower / compile s,
         XLA memory analysis per user, XLA cost analysis FLOP per step, samples/s, users/s at
         N_adapt (= U / (5000 × s per step)), achieved FLOP/s (model FLOPs: rate_fields) and the
         fraction of the GPU's dense peak
  e2e    adapt_users for --e2e-users (1024) users, --n-adapt steps, the first variant: wall time incl.
         planning/compile; extrapolated to 5000 steps when --n-adapt < 5000
  big    adapt_users for --big-users (10 000) users, --big-n-adapt steps, memory-budget chunking:
         the chosen users per call, wall, extrapolation, device peak memory
  sample sample_users: DDIM 10 steps, --plans plans per user, 1024 users: plans/s

    python benchmarks/adapt_gpu.py --out /tmp/adapt_gpu                 # full, < 5 min on an H100
    python benchmarks/adapt_gpu.py --out /tmp/adapt_gpu --n-adapt 5000  # the real 1024-user run
    python benchmarks/adapt_gpu.py --out /tmp/q --quick                 # smoke (CPU ok): tiny sizes
    python benchmarks/adapt_gpu.py --rescore benchmarks/results/adapt_gpu.json   # FLOP/s fields only

Peaks (dense, no sparsity): H100 SXM / H200 bf16 989.4 TFLOP/s, TF32 494.7, FP32 (no tensor cores)
66.9; H100 PCIe 756 / 378 / 51.2. JAX's default matmul precision lets XLA:GPU use TF32 tensor cores
for float32 dots, so the fp32 variants are reported against both the TF32 and the FP32 peak.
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
import jax.numpy as jnp
import numpy as np

from benchmarks.common import MODELS, QUICK_RESULTS, RESULTS, machine_facts, random_pairs, synthetic_episodes

PAPER_N_ADAPT = 5000
PEAKS_TFLOPS = {  # device_kind substring -> dense peaks (TFLOP/s)
    "H100 PCIe": {"bf16": 756.0, "tf32": 378.0, "fp32": 51.2},
    "H100": {"bf16": 989.4, "tf32": 494.7, "fp32": 66.9},
    "H200": {"bf16": 989.4, "tf32": 494.7, "fp32": 66.9},
}
VARIANTS = {  # name -> (batching, compute dtype, conv)
    "fold-bf16": ("fold", "bfloat16", "im2col"),
    "fold-fp32": ("fold", "float32", "im2col"),
    "vmap-bf16": ("vmap", "bfloat16", "im2col"),
    "vmap-fp32": ("vmap", "float32", "im2col"),
    "fold-bf16-cudnn": ("fold", "bfloat16", "cudnn"),
    "fold-fp32-cudnn": ("fold", "float32", "cudnn"),
}


def use_lowering(variant: str) -> None:
    """The library's conv lowering for a variant (read when a U-Net is traced): im2col = 'einsum', cudnn = 'xla'."""
    os.environ["PLE_JAX_CONV"] = {"im2col": "einsum", "cudnn": "xla"}[VARIANTS[variant][2]]


def rate_fields(row: dict, fwd_flops: float | None, peaks: dict | None) -> dict:
    """FLOP/s of a timed table row from the model's FLOPs: 2 × forward × segments per step (the forward and
    its input gradient; θ is frozen, so no weight gradients). XLA's own count of the compiled step is kept as
    `xla_counted_tflop_per_s` but undercounts: it counts a loop body once (0.41 × one forward per segment for
    the im2col step) and convolutions lowered to cuDNN custom calls not at all (0.05 ×)."""
    if not row.get("s_per_step") or not fwd_flops:
        return row
    seg = row["segments_per_step"] if "segments_per_step" in row else row["samples_per_s"] * row["s_per_step"]
    row["model_flops_per_step"] = 2.0 * fwd_flops * seg
    row["achieved_tflop_per_s"] = row["model_flops_per_step"] / row["s_per_step"] / 1e12
    if row.get("xla_flops_per_step"):
        row["xla_counted_tflop_per_s"] = row["xla_flops_per_step"] / row["s_per_step"] / 1e12
    if peaks:
        t = row["achieved_tflop_per_s"]
        row["fraction_of_peak"] = ({"bf16_dense": t / peaks["bf16"]} if VARIANTS[row["variant"]][1] == "bfloat16"
                                   else {"tf32_dense": t / peaks["tf32"], "fp32_non_tensor": t / peaks["fp32"]})
    return row


FLOPS_RULE = " ".join(rate_fields.__doc__.split(" XLA's")[0].split())


def rescore(path: Path) -> None:
    """Recompute the FLOP/s fields of a stored adapt_gpu.json in place (same rule as a fresh run)."""
    doc = json.loads(path.read_text())
    for row in doc["table"]:
        rate_fields(row, doc.get("xla_forward_flops_per_segment"), doc.get("peaks_tflops"))
    doc["flops_rule"] = FLOPS_RULE
    path.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    for row in doc["table"]:
        if "achieved_tflop_per_s" in row:
            print(f"{path.name}: {row['variant']} U={row['users']}: {row['achieved_tflop_per_s']:.1f} TFLOP/s "
                  f"({row.get('fraction_of_peak')}), XLA-counted {row.get('xla_counted_tflop_per_s', float('nan')):.1f}")


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=None, help="directory for adapt_gpu.json (default benchmarks/results[/quick])")
    p.add_argument("--quick", action="store_true", help="smoke: tiny model, few users and steps")
    p.add_argument("--users", default=None, help="U values of the table (default 1,64,1024)")
    p.add_argument("--variants", default="fold-bf16,fold-fp32,vmap-bf16,vmap-fp32,fold-bf16-cudnn", help=f"of {sorted(VARIANTS)}; the first drives e2e/big")
    p.add_argument("--vmap-users", default=None, help="U values at which vmap and cudnn variants run (default 64,1024; fold runs at all --users)")
    p.add_argument("--batch", type=int, default=None, help="pairs per user per step, 2 segments each (default 64)")
    p.add_argument("--n-query", type=int, default=None, help="labelled pairs per user (default 100)")
    p.add_argument("--steps-per-call", type=int, default=None, help="Adam steps per compiled call, lax.scan (default 10)")
    p.add_argument("--repeats", type=int, default=None, help="timed calls per table row (default 3)")
    p.add_argument("--n-adapt", type=int, default=None, help="steps actually run in e2e (default 500; the paper: 5000; less is extrapolated)")
    p.add_argument("--e2e-users", type=int, default=None, help="default 1024")
    p.add_argument("--big-users", type=int, default=None, help="default 10000")
    p.add_argument("--big-n-adapt", type=int, default=None, help="steps actually run for the big run (default 20)")
    p.add_argument("--plans", type=int, default=None, help="plans per user in the sample section (default 16)")
    p.add_argument("--sections", default="table,e2e,big,sample")
    p.add_argument("--budget-s", type=float, default=270.0, help="skip what is left after this many seconds")
    p.add_argument("--rescore", type=Path, default=None, help="only recompute the FLOP/s fields of this stored adapt_gpu.json")
    a = p.parse_args(argv)
    full = dict(users="1,64,1024", vmap_users="64,1024", batch=64, n_query=100, steps_per_call=10, repeats=3, n_adapt=500,
                e2e_users=1024, big_users=10000, big_n_adapt=20, plans=16)
    quick = dict(users="1,4", vmap_users="4", batch=4, n_query=8, steps_per_call=2, repeats=1, n_adapt=4, e2e_users=8, big_users=40,
                 big_n_adapt=2, plans=2)
    for k, v in (quick if a.quick else full).items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    a.users = [int(x) for x in a.users.split(",") if x]
    a.vmap_users = {int(x) for x in a.vmap_users.split(",") if x}
    a.variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    a.sections = {s.strip() for s in a.sections.split(",") if s.strip()}
    bad = set(a.variants) - set(VARIANTS)
    if bad:
        p.error(f"unknown variants {sorted(bad)}")
    return a


def peaks() -> dict | None:
    kind = jax.devices()[0].device_kind
    for k, v in PEAKS_TFLOPS.items():
        if k in kind:
            return {"device_kind": kind, "matched": k, **v}
    return None


def device_memory() -> dict | None:
    try:
        s = jax.devices()[0].memory_stats()
    except Exception:
        return None
    return None if not s else {k: s[k] for k in ("bytes_in_use", "peak_bytes_in_use", "bytes_limit") if k in s}


class Bench:
    def __init__(self, a):
        from ple_jax.config import ModelConfig
        from ple_jax.data.normalization import fit_normalizer
        from ple_jax.diffusion.schedule import cosine_schedule
        from ple_jax.models.planner import Planner, count_params
        from ple_jax.pretrain.train import prepare_data

        self.a = a
        self.t0 = time.perf_counter()
        self.model = MODELS["tiny" if a.quick else "diffuser"]
        self.mcfg = ModelConfig(**self.model).validate()
        episodes = synthetic_episodes(64, 4 * self.mcfg.horizon, self.mcfg.obs_dim, self.mcfg.act_dim, 0)
        feats = np.concatenate([np.asarray(episodes.observations), np.asarray(episodes.actions)], -1)
        data = prepare_data(episodes, self.mcfg, fit_normalizer(feats, np.asarray(episodes.mask), "gaussian"))
        self.diffused = data.diffused
        self.lengths = np.asarray(episodes.lengths)
        self.params = Planner(self.mcfg).init(jax.random.PRNGKey(0))
        self.unet_params = count_params(self.params["unet"])
        self.schedule = cosine_schedule(200)  # Decision Diffuser's K (cost does not depend on K)
        self.key = jax.random.PRNGKey(1)
        self.peaks = peaks()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def pairs(self, n_users: int, seed: int = 0):
        return random_pairs(n_users, self.a.n_query, self.lengths, self.mcfg.horizon, seed)

    def adapter(self, variant: str, chunk: int, **cfg_kw):
        from ple_jax.adapt import make_adapt
        from ple_jax.config import AdaptConfig
        from ple_jax.models.planner import Planner

        batching, dtype, conv = VARIANTS[variant]
        use_lowering(variant)
        planner = Planner(self.mcfg)
        cfg = AdaptConfig(batch_size=self.a.batch, chunk_size=chunk, batching=batching, compute_dtype=dtype, **cfg_kw)
        return make_adapt(cfg, planner, self.schedule)

    def fwd_flops_per_segment(self) -> float | None:
        """XLA's FLOP count of one U-Net forward per segment (a yardstick for the per-step count)."""
        from ple_jax.models.planner import Planner

        use_lowering("fold-fp32")  # the einsum form: XLA counts its FLOPs (cuDNN custom calls are not counted)
        b = 64
        x = jnp.zeros((b, self.mcfg.horizon, self.mcfg.transition_dim))
        f = jax.jit(lambda p, x: Planner(self.mcfg).eps(p, x, jnp.zeros((b,), jnp.int32), jnp.zeros((b, self.mcfg.d_e)), jnp.ones((b,), bool)))
        try:
            return float(f.lower(self.params, x).compile().cost_analysis()["flops"]) / b
        except Exception:
            return None

    # -- table -----------------------------------------------------------------------------
    def table_row(self, variant: str, u: int, fwd_flops: float | None) -> dict:
        from ple_jax.adapt import AdaptData
        from ple_jax.adapt.inversion import default_hyper
        from ple_jax.parallel.memory import device_budget, program_bytes

        a = self.a
        ad = self.adapter(variant, a.steps_per_call)  # sets the conv lowering for the traces below
        hyper = jax.tree_util.tree_map(jnp.asarray, default_hyper(ad.cfg, u))
        ids = jnp.arange(u, dtype=jnp.int32)
        data = AdaptData(self.diffused, self.pairs(u), ids, hyper)
        state = ad.init(self.key, ids, hyper)
        t0 = time.perf_counter()
        lowered = ad.adapt_chunk.lower(state, self.params, data, self.key)
        t1 = time.perf_counter()
        compiled = lowered.compile()
        t2 = time.perf_counter()
        row = {"variant": variant, "users": u, "lower_s": t1 - t0, "compile_s": t2 - t1}
        nbytes = program_bytes(compiled)
        budget = device_budget()
        row.update(program_bytes=nbytes, program_bytes_per_user=None if nbytes is None else nbytes / u, budget_bytes=budget)
        try:
            flops = float(compiled.cost_analysis()["flops"])  # XLA counts a while-loop body once: = per step
        except Exception:
            flops = None
        seg = u * a.batch * 2
        row["xla_flops_per_step"] = flops
        row["segments_per_step"] = seg
        if flops and fwd_flops:
            row["flops_per_step_over_forward"] = flops / (fwd_flops * seg)  # ≈ 2–3 if the body is counted once
        if nbytes is not None and nbytes > budget:
            row["skipped"] = f"needs {nbytes:,} bytes > budget {budget:,}: run it chunked (see e2e / big)"
            return row
        st = state
        st, _ = compiled(st, self.params, data, self.key)  # warm-up
        jax.block_until_ready(st.z_w)
        times = []
        for _ in range(a.repeats):
            t = time.perf_counter()
            st, m = compiled(st, self.params, data, self.key)
            jax.block_until_ready((st.z_w, m))
            times.append(time.perf_counter() - t)
        med = float(np.median(times))
        per_step = med / a.steps_per_call
        row.update(call_s=times, median_call_s=med, s_per_step=per_step, samples_per_s=seg / per_step,
                   users_per_s_at_paper_n_adapt=u / (per_step * PAPER_N_ADAPT), seconds_for_paper_n_adapt=per_step * PAPER_N_ADAPT,
                   finite=bool(np.isfinite(np.asarray(st.z_w)).all()))
        rate_fields(row, fwd_flops, self.peaks)
        row["device_memory_after"] = device_memory()
        return row

    # -- end to end --------------------------------------------------------------------------
    def run_users(self, variant: str, n_users: int, n_steps: int, chunk: int, **plan_kw) -> dict:
        from ple_jax.adapt import adapt_users, plan_adapt

        ad = self.adapter(variant, chunk, n_steps=n_steps)
        pairs = self.pairs(n_users, seed=1)
        ids = np.arange(n_users, dtype=np.int32)
        t0 = time.perf_counter()
        plan = plan_adapt(ad, self.params, self.diffused, pairs, ids, self.key, **plan_kw)
        t1 = time.perf_counter()
        state, hist = adapt_users(ad, self.params, self.diffused, pairs, ids, self.key, progress=not self.a.quick, plan=plan)
        jax.block_until_ready(state.z_w)
        t2 = time.perf_counter()
        steps = -(-n_steps // chunk) * chunk
        run_s = t2 - t1
        out = {"variant": variant, "users": n_users, "n_steps_run": steps, "plan_and_compile_s": t1 - t0, "run_s": run_s,
               "wall_s": t2 - t0, "chunk_plan": plan.chunk.to_dict(), "samples_per_s": n_users * self.a.batch * 2 * steps / run_s,
               "users_per_s_at_paper_n_adapt": n_users / (run_s * PAPER_N_ADAPT / steps),
               "extrapolated_wall_s_at_paper_n_adapt": (t1 - t0) + run_s * PAPER_N_ADAPT / steps,
               "final_loss_mean": float(hist[-1].mean()), "finite": bool(np.isfinite(np.asarray(state.z_w)).all()),
               "device_memory_after": device_memory()}
        return out

    def sample(self, variant_dtype: str, n_users: int) -> dict:
        from ple_jax.config import SampleConfig
        from ple_jax.models.planner import Planner
        from ple_jax.diffusion import sample_users

        rng = np.random.default_rng(0)
        z = rng.random((2, n_users, self.mcfg.d_e)).astype(np.float32)
        x_cond = rng.normal(0, 0.5, (self.a.plans, self.mcfg.obs_dim)).astype(np.float32)
        cfg = SampleConfig(n_steps=10)
        t0 = time.perf_counter()
        plans, plan = sample_users(Planner(self.mcfg), self.params, self.schedule, cfg, z[0], z[1], x_cond, self.key, return_plan=True)
        t1 = time.perf_counter()
        plans2 = sample_users(Planner(self.mcfg), self.params, self.schedule, cfg, z[0], z[1], x_cond, jax.random.PRNGKey(2), plan=plan)
        t2 = time.perf_counter()
        n_plans = n_users * self.a.plans
        return {"users": n_users, "plans_per_user": self.a.plans, "ddim_steps": 10, "first_call_s_incl_compile": t1 - t0,
                "compile_s": plan.compile_s, "second_call_s": t2 - t1, "plans_per_s": n_plans / (t2 - t1),
                "unet_evals_per_s": n_plans * 3 * 10 / (t2 - t1), "chunk_plan": plan.chunk.to_dict(),
                "finite": bool(np.isfinite(plans).all() and np.isfinite(plans2).all())}


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parse(argv)
    if a.rescore:
        return rescore(a.rescore)
    out_dir = Path(a.out) if a.out else (QUICK_RESULTS if a.quick else RESULTS)
    out_dir.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", os.environ.get("PLE_JAX_BENCH_CACHE", "/tmp/ple_jax_bench_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    b = Bench(a)
    doc = {"benchmark": "adapt_gpu", "command": " ".join(["python", "benchmarks/adapt_gpu.py", *argv]), "quick": a.quick,
           "machine": machine_facts(), "device_kind": jax.devices()[0].device_kind, "peaks_tflops": b.peaks,
           "setting": {"model": b.model, "unet_params": b.unet_params, "n_query": a.n_query, "pairs_per_user_per_step": a.batch,
                       "segments_per_user_per_step": 2 * a.batch, "paper_n_adapt": PAPER_N_ADAPT, "diffusion_steps": 200,
                       "steps_per_call": a.steps_per_call},
           "table": [], "skipped": [], "flops_rule": FLOPS_RULE}
    path = out_dir / "adapt_gpu.json"

    def save():
        doc["elapsed_s"] = b.elapsed()
        path.write_text(json.dumps(doc, indent=1, default=float) + "\n")

    def over(what: str) -> bool:
        if b.elapsed() > a.budget_s:
            doc["skipped"].append(f"{what}: time budget {a.budget_s:.0f} s spent")
            print(f"[adapt_gpu] skip {what} (budget)", flush=True)
            return True
        return False

    print(f"[adapt_gpu] {doc['device_kind']}, U-Net params {b.unet_params:,}", flush=True)
    fwd = b.fwd_flops_per_segment() if "table" in a.sections else None
    doc["xla_forward_flops_per_segment"] = fwd
    jobs = [(v, u) for v in a.variants for u in a.users if (VARIANTS[v][0] == "fold" and VARIANTS[v][2] == "im2col") or u in a.vmap_users]
    first = [j for j in jobs if a.variants.index(j[0]) < 2]  # the first two variants, then e2e and big, then the rest

    def table(rows):
        for v, u in rows:
            if over(f"table {v} U={u}"):
                continue
            try:
                row = b.table_row(v, u, fwd)
            except Exception as e:  # an OOM or a compile failure is a result too
                row = {"variant": v, "users": u, "error": f"{type(e).__name__}: {str(e)[:500]}"}
            doc["table"].append(row)
            print(f"[adapt_gpu] {v} U={u}: " + (f"{row['samples_per_s']:,.0f} samples/s, {row['users_per_s_at_paper_n_adapt']:.2f} users/s @5000, "
                                                f"compile {row['compile_s']:.1f} s, {row.get('achieved_tflop_per_s', float('nan')):.1f} TFLOP/s"
                                                if "samples_per_s" in row else row.get("skipped") or row.get("error")), flush=True)
            save()

    if "table" in a.sections:
        table(first)
    if "e2e" in a.sections and not over("e2e"):
        try:
            doc["e2e"] = b.run_users(a.variants[0], a.e2e_users, a.n_adapt, a.steps_per_call)
            print(f"[adapt_gpu] e2e {a.e2e_users} users × {doc['e2e']['n_steps_run']} steps: {doc['e2e']['wall_s']:.1f} s "
                  f"(5000 steps ≈ {doc['e2e']['extrapolated_wall_s_at_paper_n_adapt']:.0f} s)", flush=True)
        except Exception as e:
            doc["e2e"] = {"error": f"{type(e).__name__}: {str(e)[:500]}"}
        save()
    if "big" in a.sections and not over("big"):
        try:
            doc["big"] = b.run_users(a.variants[0], a.big_users, a.big_n_adapt, a.big_n_adapt)
            print(f"[adapt_gpu] big {a.big_users} users × {doc['big']['n_steps_run']} steps: {doc['big']['wall_s']:.1f} s, "
                  f"{doc['big']['chunk_plan']['rows_per_call']} users per call", flush=True)
        except Exception as e:
            doc["big"] = {"error": f"{type(e).__name__}: {str(e)[:500]}"}
        save()
    if "table" in a.sections:
        table([j for j in jobs if j not in first])
    if "sample" in a.sections and not over("sample"):
        try:
            use_lowering(a.variants[0])
            doc["sample"] = b.sample("float32", a.e2e_users)
            print(f"[adapt_gpu] sample {a.e2e_users} users: {doc['sample']['plans_per_s']:,.0f} plans/s", flush=True)
        except Exception as e:
            doc["sample"] = {"error": f"{type(e).__name__}: {str(e)[:500]}"}
    save()
    print(f"wrote {path} ({b.elapsed():.0f} s)")
    return doc


if __name__ == "__main__":
    main()
