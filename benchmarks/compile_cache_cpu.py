"""Compile time of the batched adapt with JAX's persistent compilation cache: cold vs warm.

Runs a child process twice on one fresh cache directory (JAX_COMPILATION_CACHE_DIR): the first compiles
`make_adapt(fold).adapt_chunk` (Diffuser-size U-Net, 16 users × 64 pairs, as adapt_cpu.py) and writes
the cache, the second starts a new interpreter and reads it. Also times a child without the cache.
Evidence for turning the cache on in the CLI (a second `ple-jax adapt` skips XLA compilation).

    .venv/bin/python benchmarks/compile_cache_cpu.py
    .venv/bin/python benchmarks/compile_cache_cpu.py --quick
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import REPO, write_result


def child(model: str, users: int, batch: int) -> dict:
    """Compile the fold adapt once in this process; -> compile timings."""
    import jax

    from benchmarks import adapt_cpu
    from benchmarks.common import MODELS, compile_timed
    from ple_jax.adapt.inversion import make_adapt
    from ple_jax.config import AdaptConfig, ModelConfig
    from ple_jax.models.planner import Planner

    cfg = ModelConfig(**MODELS[model]).validate()
    params, adata, schedule = adapt_cpu.setup(cfg, users, 0)
    key = jax.random.PRNGKey(1)
    adapter = make_adapt(AdaptConfig(batch_size=batch, chunk_size=1, batching="fold"), Planner(cfg), schedule)
    state = adapter.init(key, adata.user_ids)
    _, t = compile_timed(adapter.adapt_chunk, state, params, adata, key)
    return t


def run_child(args: list[str], cache_dir: str | None) -> dict:
    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if cache_dir is not None:
        env["JAX_COMPILATION_CACHE_DIR"] = cache_dir
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", *args], cwd=REPO, env=env,
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke mode: tiny model, 2 users, batch 8")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--model", default=None)
    p.add_argument("--users", type=int, default=None)
    p.add_argument("--batch", type=int, default=None)
    a = p.parse_args(argv)
    model = a.model or ("tiny" if a.quick else "diffuser")
    users = a.users or (2 if a.quick else 16)
    batch = a.batch or (8 if a.quick else 64)
    if a.child:
        print(json.dumps(child(model, users, batch)))
        return {}
    args = ["--model", model, "--users", str(users), "--batch", str(batch)]
    with tempfile.TemporaryDirectory(prefix="jax_cache_") as d:
        no_cache = run_child(args, None)
        cold = run_child(args, d)
        warm = run_child(args, d)
        n_files = sum(1 for _ in Path(d).rglob("*") if _.is_file())
    for name, t in (("no cache", no_cache), ("cold cache", cold), ("warm cache", warm)):
        print(f"[cache] {name}: lower {t['lower_s']:.1f} s + compile {t['compile_s']:.1f} s = {t['total_s']:.1f} s", flush=True)
    payload = {
        "what": "make_adapt(fold).adapt_chunk compile in fresh processes: no cache, cold and warm persistent cache",
        "model": model, "users": users, "batch_size": batch, "cache_entries": n_files,
        "no_cache": no_cache, "cold_cache": cold, "warm_cache": warm,
        "warm_vs_no_cache_total": warm["total_s"] / no_cache["total_s"],
    }
    write_result("compile_cache_cpu", "compile_cache_cpu.py", argv, a.quick, payload)
    return payload


if __name__ == "__main__":
    main()
