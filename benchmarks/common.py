"""Shared benchmark helpers: machine facts, compile/run timing, JSON results, synthetic data.

Timing protocol (every script): compile with `jax.jit(f).lower(*args).compile()` and report lower
(trace) and compile seconds separately; then `warmup` untimed calls; then `repeats` timed calls, each
ending in `block_until_ready`; report the median (and min/max) of the repeats. The machine is shared,
so compare alternatives measured in the same process, as ratios.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import shlex
import statistics
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
RESULTS = BENCH_DIR / "results"
QUICK_RESULTS = RESULTS / "quick"

# Model sizes: demo and Diffuser-size are what the numbers are about; tiny keeps --quick fast.
DEMO_MODEL = dict(obs_dim=17, act_dim=6, horizon=16, dim=32, dim_mults=(1, 2, 4), d_e=16)
DIFFUSER_MODEL = dict(obs_dim=17, act_dim=6, horizon=32, dim=32, dim_mults=(1, 2, 4, 8), d_e=16)
TINY_MODEL = dict(obs_dim=17, act_dim=6, horizon=8, dim=16, dim_mults=(1, 2), d_e=16)  # --quick smoke runs only
MODELS = {"tiny": TINY_MODEL, "demo": DEMO_MODEL, "diffuser": DIFFUSER_MODEL}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_facts() -> dict[str, Any]:
    """CPU, cores, load, library versions, backend, date and git revision of this run."""
    import flax
    import jaxlib
    import optax

    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    return {
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
        "numpy": np.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty_src": bool(_git("status", "--porcelain", "--", "src")),
    }


def command_line(script: str, argv: Sequence[str]) -> str:
    """The exact command that reproduces a result, from the repo root."""
    return " ".join([".venv/bin/python", f"benchmarks/{script}", *map(shlex.quote, argv)])


def write_result(name: str, script: str, argv: Sequence[str], quick: bool, payload: dict, out_dir: Path | None = None) -> Path:
    """Write <out_dir>/<name>.json ({command, quick, machine, **payload}); out_dir defaults to results/ (quick
    runs: results/quick/)."""
    out_dir = Path(out_dir) if out_dir is not None else (QUICK_RESULTS if quick else RESULTS)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.json"
    doc = {"benchmark": name, "command": command_line(script, argv), "quick": quick, "machine": machine_facts(), **payload}
    path.write_text(json.dumps(doc, indent=1, default=_json_default) + "\n")
    print(f"wrote {path.relative_to(REPO) if path.is_relative_to(REPO) else path}")
    return path


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o))


def block(tree):
    return jax.tree_util.tree_map(lambda a: a.block_until_ready() if hasattr(a, "block_until_ready") else a, tree)


def compile_timed(fn: Callable, *args, **jit_kwargs) -> tuple[Any, dict[str, float]]:
    """jit(fn).lower(*args).compile(), timed: -> (compiled, {lower_s, compile_s, total_s, *_cpu_s}).

    *_cpu_s is this process's CPU time (all threads): XLA:CPU compiles mostly on one thread, so on a
    shared machine it moves far less with other people's load than wall time does."""
    c0, t0 = time.process_time(), time.perf_counter()
    lowered = jax.jit(fn, **jit_kwargs).lower(*args)
    c1, t1 = time.process_time(), time.perf_counter()
    compiled = lowered.compile()
    c2, t2 = time.process_time(), time.perf_counter()
    return compiled, {"lower_s": t1 - t0, "compile_s": t2 - t1, "total_s": t2 - t0,
                      "lower_cpu_s": c1 - c0, "compile_cpu_s": c2 - c1, "total_cpu_s": c2 - c0}


def summarize(times: Sequence[float]) -> dict[str, Any]:
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "repeats": len(times), "all_s": list(times)}


def time_calls(call: Callable[[], Any], warmup: int, repeats: int) -> dict[str, Any]:
    """Median wall time of `call()` (its result blocked on) over `repeats`, after `warmup` calls."""
    for _ in range(warmup):
        block(call())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        block(call())
        times.append(time.perf_counter() - t0)
    return summarize(times)


def time_carried(step: Callable[[Any], Any], state: Any, warmup: int, repeats: int) -> tuple[dict[str, Any], Any]:
    """Like time_calls for a function whose output is its next input (donated train states)."""
    for _ in range(warmup):
        state = block(step(state))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state = block(step(state))
        times.append(time.perf_counter() - t0)
    return summarize(times), state


def interleaved(calls: dict[str, Callable[[], Any]], warmup: int, repeats: int, budget_s: float | None = None,
                min_repeats: int = 3) -> dict[str, dict[str, Any]]:
    """Time several alternatives round-robin (A B C A B C ...) so load drift hits them alike.

    With budget_s, stop after the first round that ends past budget_s once min_repeats rounds are done."""
    for _ in range(warmup):
        for c in calls.values():
            block(c())
    times = {k: [] for k in calls}
    start = time.perf_counter()
    for i in range(repeats):
        for k, c in calls.items():
            t0 = time.perf_counter()
            block(c())
            times[k].append(time.perf_counter() - t0)
        if budget_s is not None and i + 1 >= min_repeats and time.perf_counter() - start > budget_s:
            break
    return {k: summarize(v) for k, v in times.items()}


def synthetic_episodes(n_episodes: int, length: int, obs_dim: int, act_dim: int, seed: int = 0):
    """Smooth random-walk episodes [E, L, S] / [E, L, A] with lengths in [L/2, L] (content does not
    affect speed; shapes and the sampler's work do)."""
    from ple_jax.data.episodes import from_arrays

    rng = np.random.default_rng(seed)
    act = rng.normal(0, 1, (n_episodes, length, act_dim)).astype(np.float32)
    drift = rng.normal(0, 0.1, (n_episodes, 1, obs_dim))
    obs = np.cumsum(rng.normal(0, 0.1, (n_episodes, length, obs_dim)) + drift, axis=1).astype(np.float32)
    lengths = rng.integers(length // 2, length + 1, n_episodes)
    return from_arrays(obs, act, lengths=lengths)


def random_pairs(n_users: int, n_pairs: int, lengths: np.ndarray, horizon: int, seed: int = 0):
    """WinnerLoser [U, N] of random valid segment pairs from episodes long enough for `horizon`."""
    from ple_jax.data.labels import WinnerLoser

    rng = np.random.default_rng(seed)
    lengths = np.asarray(lengths)
    usable = np.flatnonzero(lengths >= horizon)

    def side():
        ep = rng.choice(usable, (n_users, n_pairs))
        st = rng.integers(0, lengths[ep] - horizon + 1)
        return jnp.asarray(ep, jnp.int32), jnp.asarray(st, jnp.int32)

    (ew, sw), (el, sl) = side(), side()
    return WinnerLoser(ew, sw, el, sl, valid=jnp.ones((n_users, n_pairs), bool))


def fmt_rate(x: float) -> str:
    return f"{x:,.1f}"
