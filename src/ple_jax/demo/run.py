"""`ple-jax demo`: the whole method on an embedded task, on a laptop CPU.

Tasks: 'pointmass' (default; demo/pointmass.py) and 'halfcheetah-gaits' (demo/gaits.py).
dataset (controller family rolled out in MJX, cached HDF5) → pretrain (pretrain/) → simulated users label query pairs
(data/teacher.py, data/users.py) → adapt every user in one call (adapt/) → receding-horizon rollouts
of unadapted and adapted planners in MJX (evaluate/) → table, results JSON and plot under out_dir.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Literal
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax import checkpoint as ckpt
from ple_jax.adapt import adapt_users, make_adapt
from ple_jax.config import AdaptConfig, DiffusionConfig, ModelConfig, PretrainConfig, SampleConfig, to_dict
from ple_jax.data.labels import save_labels, to_winner_loser
from ple_jax.data.teacher import sample_query_pairs
from ple_jax.data.users import label_pairs, per_user_labels, utility
from ple_jax.demo import common, gaits, pointmass
from ple_jax.evaluate import make_rollout, ple_plan_fn, unadapted_weights
from ple_jax.pretrain import fit, make_pretrain, prepare_data


TASKS = {t.name: t for t in (pointmass.TASK, gaits.TASK)}


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Everything `make demo` runs; defaults finish in a few minutes on 2 CPU cores.

    task 'halfcheetah-gaits' is the harder, slower alternative; its measured outcome is in the README.
    """

    out_dir: str = "runs/demo"
    task: Literal["pointmass", "halfcheetah-gaits"] = "pointmass"
    seed: int = 0
    episodes_per_family: int = 8
    episode_length: int = 60
    n_queries: int = 40
    temperature: float = 0.1
    eval_episodes: int = 4
    eval_steps: int = 40
    replan_every: int = 2
    model: ModelConfig = ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=32, dim_mults=(1, 2), d_e=8)
    diffusion: DiffusionConfig = DiffusionConfig(n_steps=20)
    pretrain: PretrainConfig = PretrainConfig(n_steps=2000, batch_size=64, chunk_size=100, checkpoint_every=500, lr=1e-3, ema_start=500)
    adapt: AdaptConfig = AdaptConfig(n_steps=300, batch_size=16, chunk_size=100, lr=2e-2)
    sample: SampleConfig = SampleConfig(n_steps=10, u=0.02, v=1.0)
    progress: bool = True


HALFCHEETAH = DemoConfig(
    task="halfcheetah-gaits",
    episode_length=200,
    n_queries=60,
    eval_steps=100,
    replan_every=4,
    # joint variant: the states-only variant's inverse dynamics kept the cheetah nearly still in closed loop
    model=ModelConfig(obs_dim=17, act_dim=6, horizon=16, dim=32, dim_mults=(1, 2, 4), d_e=8, variant="joint"),
    diffusion=DiffusionConfig(n_steps=50),
    pretrain=PretrainConfig(n_steps=3000, batch_size=64, chunk_size=100, checkpoint_every=500, lr=1e-3, ema_start=500),
    adapt=AdaptConfig(n_steps=400, batch_size=16, chunk_size=100, lr=3e-2),
    sample=SampleConfig(n_steps=10, u=0.02, v=1.5),
)


def run_demo(cfg: DemoConfig) -> dict:
    t0 = time.time()
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    key = jax.random.PRNGKey(cfg.seed)
    k_pre, k_pairs, k_label, k_adapt, k_eval = (jax.random.fold_in(key, i) for i in range(5))
    timings = {}

    def log(msg):
        if cfg.progress:
            print(f"[{time.time() - t0:6.1f}s] {msg}", flush=True)

    task = TASKS[cfg.task]
    log(f"{task.name} dataset ({len(task.families)} controller families on MJX, cached)")
    episodes, family = common.load_or_generate(task, out / "cache", cfg.seed, cfg.episodes_per_family, cfg.episode_length)
    timings["dataset_s"] = time.time() - t0

    log(f"pretraining on {episodes.num_episodes} episodes × {episodes.max_length} steps")
    trainer = make_pretrain(cfg.model, cfg.diffusion, cfg.pretrain)
    state, norm = fit(trainer, episodes, k_pre, run_dir=out / "pretrain", dataset_name=task.name, progress=cfg.progress)
    params = state.ema_params
    timings["pretrain_s"] = time.time() - t0 - sum(timings.values())

    names, users = common.make_users(task, cfg.temperature)
    h = cfg.model.horizon
    features = common.feature_scaler(task, episodes, h)
    pairs = sample_query_pairs(k_pairs, episodes.lengths, cfg.n_queries, h)
    labels = label_pairs(k_label, users, episodes.observations, episodes.actions, pairs, h, features)
    per_user = per_user_labels(pairs, labels)
    save_labels(out / "labels.json", dict(zip(names, per_user)), h)
    log(f"{len(names)} simulated users labelled {cfg.n_queries} query pairs each → {out / 'labels.json'}")

    data = prepare_data(episodes, cfg.model, norm)
    adapter = make_adapt(cfg.adapt, trainer.planner, trainer.schedule)
    z, history = adapt_users(adapter, params, data.diffused, to_winner_loser(per_user), jnp.arange(len(names)), k_adapt, progress=cfg.progress)
    timings["adapt_s"] = time.time() - t0 - sum(timings.values())

    log(f"rollouts: {len(names)} users × {cfg.eval_episodes} episodes × {cfg.eval_steps} steps, adapted and unadapted")
    env = task.make_env()
    u_n, e_n = len(names), cfg.eval_episodes
    rows = 2 * u_n * e_n  # [unadapted | adapted] × users × episodes
    z_w = jnp.tile(jnp.repeat(z.z_w, e_n, 0), (2, 1))
    z_l = jnp.tile(jnp.repeat(z.z_l, e_n, 0), (2, 1))
    u0, v0 = unadapted_weights(u_n * e_n)
    u = jnp.concatenate([u0, jnp.full((u_n * e_n,), cfg.sample.u)])
    v = jnp.concatenate([v0, jnp.full((u_n * e_n,), cfg.sample.v)])
    reset_keys = jnp.tile(jax.random.split(k_eval, e_n), (2 * u_n, 1))  # same starts for both arms
    rollout = make_rollout(env, trainer.planner, norm, cfg.eval_steps, cfg.replan_every)
    plan_fn = lambda p: ple_plan_fn(trainer.planner, p, trainer.schedule, cfg.sample, z_w, z_l, u, v, clip=norm.bounded)
    result = jax.jit(lambda p, k, r: rollout(plan_fn(p), p, k, r))(params, k_eval, reset_keys)
    timings["rollout_s"] = time.time() - t0 - sum(timings.values())

    phi = features(jnp.swapaxes(result.obs, 0, 1), jnp.swapaxes(result.actions, 0, 1))  # [rows, F]
    util = jax.vmap(utility)(jax.tree_util.tree_map(lambda x: jnp.tile(jnp.repeat(x, e_n, 0), (2,) + (1,) * (x.ndim - 1)), users), phi)
    util = np.asarray(util).reshape(2, u_n, e_n)
    raw = np.asarray(task.raw_features(jnp.swapaxes(result.obs, 0, 1), jnp.swapaxes(result.actions, 0, 1))).reshape(2, u_n, e_n, -1)
    returns = np.asarray(result.rewards.sum(0)).reshape(2, u_n, e_n)
    table = []
    for i, name in enumerate(names):
        se = lambda x: float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0
        table.append(
            {
                "user": name,
                "criterion": task.users[name][1],
                "unadapted": float(util[0, i].mean()),
                "unadapted_se": se(util[0, i]),
                "adapted": float(util[1, i].mean()),
                "adapted_se": se(util[1, i]),
                "adapted_ahead": bool(util[1, i].mean() > util[0, i].mean()),
                "unadapted_features": dict(zip(task.features, raw[0, i].mean(0).tolist())),
                "adapted_features": dict(zip(task.features, raw[1, i].mean(0).tolist())),
                "unadapted_return": float(returns[0, i].mean()),
                "adapted_return": float(returns[1, i].mean()),
            }
        )
    timings["total_s"] = time.time() - t0
    results = {
        "format": "ple_jax.demo/1",
        "task": task.name,
        "users_ahead": int(sum(r["adapted_ahead"] for r in table)),
        "num_users": u_n,
        "table": table,
        "adapt_final_loss": history[-1].tolist(),
        "nan_actions": int(np.asarray(result.nan_actions).sum()),
        "timings": timings,
        "device": str(jax.devices()[0]),
        "config": json.loads(json.dumps(dataclasses.asdict(cfg), default=str)),
        "z_w": np.asarray(z.z_w).tolist(),
        "z_l": np.asarray(z.z_l).tolist(),
    }
    ckpt.write_json_atomic(out / "results.json", results)
    plot(results, out / "demo.png")
    return results


def format_table(results: dict) -> str:
    lines = [
        f"{'user':<12} {'criterion':<30} {'unadapted':>16} {'adapted':>16}  ahead",
        "-" * 84,
    ]
    for r in results["table"]:
        lines.append(
            f"{r['user']:<12} {r['criterion']:<30} {r['unadapted']:>8.2f} ± {r['unadapted_se']:<5.2f} {r['adapted']:>8.2f} ± {r['adapted_se']:<5.2f}  {'yes' if r['adapted_ahead'] else 'no'}"
        )
    lines.append("-" * 84)
    lines.append(f"adapted planner ahead for {results['users_ahead']}/{results['num_users']} users "
                 f"(each user's own utility, standardised features; mean ± s.e. over episodes)")
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = results["table"]
    x = np.arange(len(t))
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.bar(x - 0.2, [r["unadapted"] for r in t], 0.4, yerr=[r["unadapted_se"] for r in t], label="unadapted (ε(∅))", color="#999")
    ax.bar(x + 0.2, [r["adapted"] for r in t], 0.4, yerr=[r["adapted_se"] for r in t], label="adapted PLE", color="#2a7")
    ax.set_xticks(x, [f"{r['user']}\n{r['criterion']}" for r in t], fontsize=7)
    ax.set_ylabel("user's own utility (std. units)")
    ax.axhline(0, color="k", lw=0.5)
    ax.legend(fontsize=8)
    ax.set_title(f"{results['task']}: adapted ahead for {results['users_ahead']}/{results['num_users']} users", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
