"""Pretraining at large batch and in bf16, side by side with the paper's batch 32 in float32 (issue 32).

Two sections, one process, one card:
- throughput: `train_chunk` steps/s and segments/s (= steps × batch) for every (batch, dtype) of the grid, timed
  round-robin, with each row's ratio to batch 32 float32.
- quality at equal segments seen: the reference run (batch 32, float32, lr 2e-4, no warm-up) and each candidate
  (batch B, dtype, lr scaled by (B/32)^p, linear warm-up) train on the same episodes for the same number of
  segments; every `--evals`-th of the way both are scored on held-out episodes (the last `--heldout` fraction, never
  trained on) with one fixed set of draws (segments, diffusion steps, noise), float32: the held-out denoising loss
  of the raw and the EMA parameters. The criterion: the candidate's final held-out loss within 2 % of the reference's.

    python benchmarks/pretrain_scale.py --out $OUT --dataset runs/gpu/hopper-me/hopper-medium-expert.hdf5   # GPU, ~9 min
    .venv/bin/python benchmarks/pretrain_scale.py --quick --out runs/scale-quick                                # CPU smoke

Writes <out>/pretrain_scale.json (rows, curves, ratios, machine facts) and <out>/pretrain_scale.png (the curves).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import numpy as np

from benchmarks.common import MODELS, block, compile_timed, interleaved, synthetic_episodes, write_result
from benchmarks.conv_lowering import CELL_MODEL
from ple_jax.config import DiffusionConfig, ModelConfig, PretrainConfig
from ple_jax.pretrain.train import episode_normalizer, make_pretrain, prepare_data

SIZES = {**MODELS, "cell": CELL_MODEL}
REFERENCE = (32, "float32")  # the paper's pretraining: batch 32 (Diffuser's), float32, lr 2e-4


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="folder for pretrain_scale.json and .png")
    p.add_argument("--dataset", default=None, help="a dataset file (D4RL layout); default synthetic episodes")
    p.add_argument("--model", default=None, help=f"one of {sorted(SIZES)} (default cell; tiny with --quick)")
    p.add_argument("--batches", default=None, help="throughput grid (default 32,256,1024,4096; 8,32 with --quick)")
    p.add_argument("--dtypes", default="float32,bfloat16")
    p.add_argument("--chunk", type=int, default=None, help="updates per compiled call (default 50; 5 with --quick)")
    p.add_argument("--repeats", type=int, default=None, help="timed calls per row (default 5; 2 with --quick)")
    p.add_argument("--candidates", default=None,
                   help="quality runs as batch:dtype pairs (default 1024:bfloat16,1024:float32; 32:bfloat16 with --quick)")
    p.add_argument("--segments", type=float, default=None, help="segments seen by every quality run (default 4e6; 4e4 with --quick)")
    p.add_argument("--lr-power", type=float, default=0.5, help="candidate lr = 2e-4 (B/32)^p (0.5: square-root scaling)")
    p.add_argument("--warmup-segments", type=float, default=None, help="warm-up length in segments (default 5 %% of --segments)")
    p.add_argument("--evals", type=int, default=10, help="held-out scores per quality run")
    p.add_argument("--heldout", type=float, default=0.1, help="fraction of episodes held out (the last ones)")
    p.add_argument("--eval-draws", type=int, default=16, help="held-out batches of 256 segments per score")
    p.add_argument("--sections", default="throughput,quality")
    p.add_argument("--quick", action="store_true", help="smoke: tiny model, small grid, 4e4 segments")
    a = p.parse_args(argv)
    a.model = a.model or ("tiny" if a.quick else "cell")
    a.batches = [int(b) for b in (a.batches or ("8,32" if a.quick else "32,256,1024,4096")).split(",")]
    a.dtypes = a.dtypes.split(",")
    a.chunk = a.chunk or (5 if a.quick else 50)
    a.repeats = a.repeats or (2 if a.quick else 5)
    a.candidates = [(int(c.split(":")[0]), c.split(":")[1]) for c in (a.candidates or ("32:bfloat16" if a.quick else "1024:bfloat16,1024:float32")).split(",")]
    a.segments = a.segments or (4e4 if a.quick else 4e6)
    a.sections = a.sections.split(",")
    if a.model not in SIZES:
        p.error(f"unknown model {a.model!r}")
    return a


def load_episodes(a, mcfg: ModelConfig):
    """(train, held-out) Episodes: the dataset's (or synthetic) episodes, the last --heldout fraction held out."""
    if a.dataset:
        from ple_jax.data.sources import load_dataset

        episodes = load_dataset(a.dataset, mcfg.horizon)[0].episodes
    else:
        episodes = synthetic_episodes(64 if a.quick else 512, 8 * mcfg.horizon, mcfg.obs_dim, mcfg.act_dim, seed=0)
    n = episodes.num_episodes
    cut = n - max(1, int(round(a.heldout * n)))
    take = lambda idx: jax.tree_util.tree_map(lambda x: x[idx], episodes)  # noqa: E731
    return take(np.arange(cut)), take(np.arange(cut, n))


def model_cfg(a, episodes) -> ModelConfig:
    size = dict(SIZES[a.model])
    if a.dataset:  # the dataset's own sizes
        size.update(obs_dim=episodes.obs_dim, act_dim=episodes.act_dim)
    return ModelConfig(**size).validate()


def throughput(a, mcfg, data) -> dict:
    calls, rows = {}, {}
    for b in a.batches:
        for d in a.dtypes:
            tr = make_pretrain(mcfg, DiffusionConfig(), PretrainConfig(batch_size=b, chunk_size=a.chunk, checkpoint_every=a.chunk, compute_dtype=d))
            state = tr.init(jax.random.PRNGKey(0))
            fn, ct = compile_timed(tr.train_chunk, state, data, jax.random.PRNGKey(1), donate_argnums=(0,))
            box = {"state": state}

            def call(fn=fn, box=box):
                box["state"], m = fn(box["state"], data, jax.random.PRNGKey(1))
                return m

            name = f"b{b}-{d}"
            calls[name], rows[name] = call, {"batch": b, "dtype": d, "compile_s": ct["total_s"]}
            print(f"[scale] {name}: compiled in {ct['total_s']:.1f} s", flush=True)
    times = interleaved(calls, warmup=1, repeats=a.repeats)
    for name, r in rows.items():
        steps = a.chunk / times[name]["median_s"]
        r.update(steps_per_s=steps, segments_per_s=steps * r["batch"], run=times[name])
    ref = rows.get(f"b{REFERENCE[0]}-{REFERENCE[1]}")
    for name, r in rows.items():
        if ref:
            r["segments_per_s_vs_reference"] = r["segments_per_s"] / ref["segments_per_s"]
        print(f"[scale] {name}: {r['steps_per_s']:.1f} steps/s = {r['segments_per_s']:,.0f} segments/s"
              + (f" (x{r['segments_per_s_vs_reference']:.2f} of batch 32 float32)" if ref else ""), flush=True)
    return rows


def heldout_scorer(mcfg, data, draws: int):
    """params -> float32 held-out denoising loss over `draws` fixed batches of 256 segments (the same for every run)."""
    tr = make_pretrain(mcfg, DiffusionConfig(), PretrainConfig(batch_size=256))
    keys = jax.random.split(jax.random.PRNGKey(12345), draws)
    score = jax.jit(lambda p: jax.lax.map(lambda k: tr.loss(p, data, k)[1]["pretrain/diffusion_loss"], keys).mean())
    return lambda params: float(score(params))


def quality_run(a, mcfg, train, score, batch: int, dtype: str) -> dict:
    """Train on `a.segments` segments at (batch, dtype); the held-out loss at a.evals points (raw and EMA params)."""
    ref = (batch, dtype) == REFERENCE
    lr = 2e-4 * (1.0 if ref else (batch / 32) ** a.lr_power)
    updates = int(math.ceil(a.segments / batch))
    warm = 0 if ref else int(round((a.warmup_segments if a.warmup_segments is not None else 0.05 * a.segments) / batch))
    chunk = max(1, min(a.chunk, updates // a.evals))
    # the EMA as the paper's in segments: from 2000 × 32 segments, every 10 × 32 (at least every update)
    ema_start = int(round(2000 * 32 / batch))
    ema_every = max(1, int(round(10 * 32 / batch)))
    cfg = PretrainConfig(batch_size=batch, chunk_size=chunk, checkpoint_every=chunk, lr=lr, compute_dtype=dtype,
                         warmup_steps=warm, ema_start=ema_start, ema_every=ema_every, n_steps=updates)
    tr = make_pretrain(mcfg, DiffusionConfig(), cfg)
    state = tr.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    marks = sorted({int(round(updates * (i + 1) / a.evals / chunk)) * chunk for i in range(a.evals)})
    curve, t_train, done = [], 0.0, 0
    for mark in marks:
        t0 = time.perf_counter()
        while done < mark:
            state, _ = tr.train_chunk(state, train, key)
            done += chunk
        block(state.params)
        t_train += time.perf_counter() - t0
        curve.append({"updates": done, "segments": done * batch, "heldout_loss": score(state.params),
                      "heldout_loss_ema": score(state.ema_params)})
        print(f"[scale] quality b{batch}-{dtype}: {done * batch:,} segments, held-out {curve[-1]['heldout_loss']:.4f} "
              f"(EMA {curve[-1]['heldout_loss_ema']:.4f})", flush=True)
    return {"batch": batch, "dtype": dtype, "lr": lr, "warmup_steps": warm, "ema_start": ema_start, "ema_every": ema_every,
            "updates": done, "segments": done * batch, "train_s": t_train, "curve": curve}


def quality(a, mcfg, train, heldout) -> dict:
    score = heldout_scorer(mcfg, heldout, a.eval_draws)
    runs = {"reference": quality_run(a, mcfg, train, score, *REFERENCE)}
    for b, d in a.candidates:
        runs[f"b{b}-{d}"] = quality_run(a, mcfg, train, score, b, d)
    final = lambda r, k: r["curve"][-1][k]  # noqa: E731
    for name, r in runs.items():
        if name != "reference":
            r["final_vs_reference"] = {k: final(r, k) / final(runs["reference"], k) - 1 for k in ("heldout_loss", "heldout_loss_ema")}
            r["within_2_percent"] = bool(r["final_vs_reference"]["heldout_loss_ema"] <= 0.02)
    return runs


def plot(runs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, key, title in zip(axes, ("heldout_loss", "heldout_loss_ema"), ("raw parameters", "EMA parameters")):
        for name, r in runs.items():
            ax.plot([c["segments"] for c in r["curve"]], [c[key] for c in r["curve"]], marker="o", ms=3,
                    label=f"{name} (batch {r['batch']}, {r['dtype']}, lr {r['lr']:.1e})")
        ax.set_xlabel("segments seen")
        ax.set_title(title)
        ax.set_xscale("log")
    axes[0].set_ylabel("held-out denoising loss")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parse(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    train_eps, heldout_eps = load_episodes(a, ModelConfig(**SIZES[a.model]))
    mcfg = model_cfg(a, train_eps)
    normalizer = episode_normalizer(train_eps)  # fitted on the training episodes only
    train, heldout = prepare_data(train_eps, mcfg, normalizer), prepare_data(heldout_eps, mcfg, normalizer)
    payload = {"model": {"name": a.model, "obs_dim": mcfg.obs_dim, "act_dim": mcfg.act_dim, "horizon": mcfg.horizon,
                         "dim": mcfg.dim, "dim_mults": list(mcfg.dim_mults)},
               "dataset": a.dataset or "synthetic", "episodes": {"train": int(train_eps.num_episodes), "heldout": int(heldout_eps.num_episodes)},
               "reference": {"batch": REFERENCE[0], "dtype": REFERENCE[1]}, "device_kind": jax.devices()[0].device_kind}
    if "throughput" in a.sections:
        payload["throughput"] = throughput(a, mcfg, train)
    if "quality" in a.sections:
        payload["quality"] = quality(a, mcfg, train, heldout)
        plot(payload["quality"], out / "pretrain_scale.png")
    write_result("pretrain_scale", "pretrain_scale.py", argv, a.quick, payload, out_dir=out)
    return payload


if __name__ == "__main__":
    main()
