"""`ple-jax demo`: the whole method on an embedded task, on a laptop CPU.

Tasks: 'pointmass' (default; demo/pointmass.py) and 'halfcheetah-gaits' (demo/gaits.py).
dataset (controller family rolled out in MJX, cached HDF5) → pretrain (pretrain/) → simulated users label query pairs
(data/teacher.py, data/users.py) → adapt every user in one call per method (adapt/) → receding-horizon rollouts in MJX
(evaluate/) → table, results JSON and plot under out_dir.

Arms, each rolled out from the same `eval_starts` start states with the same `eval_draws` sampling-noise streams
(common random numbers: arm differences are paired):
    unadapted    ε(∅), the pretrained planner with no user information
    paper        PLE from the paper's inversion objective in the box [0, 1]^{d_e} (`paper_adapt`, the reference)
    label-mean   z_w, z_l = the mean f(τ_full) of the winners' / losers' episodes (no inversion; a baseline)
    adapted      PLE from the contrastive objective on the simplex of dataset embeddings (`adapt`, our extension), its β and
                 loser weight u chosen per run by cross-validated held-out label accuracy (`select_*`; adapt/select.py)
    oracle       z = the mean f(τ_full) of the controller family the user's utility rates highest (the reach of z)
`se_diff` is the s.e. of the paired difference adapted − unadapted over the eval_starts × eval_draws rows. The
paper arm keeps the paper's u (`sample.u`); label-mean and adapted use the selected u. With eval_draws ≥ 2,
`<arm>_replicate_diff` is the arm's mean over noise draw 0 minus draw 1 on the same starts (how far a replicate of
the arm moves); `per_episode[arm]` holds every episode's utility, start-major.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax import checkpoint as ckpt
from ple_jax.adapt import adapt_users, cross_validate, dataset_anchors, label_mean_ple, make_adapt
from ple_jax.config import AdaptConfig, DiffusionConfig, ModelConfig, PretrainConfig, SampleConfig
from ple_jax.data.episodes import dataset_identity
from ple_jax.data.labels import save_labels, to_winner_loser, user_ids
from ple_jax.data.teacher import sample_query_pairs
from ple_jax.data.users import label_pairs, per_user_labels, utility
from ple_jax.demo import common, gaits, pointmass
from ple_jax.evaluate import PLEState, diffusion_agent, make_evaluate, ple_eps_builder
from ple_jax.pretrain import fit, make_pretrain, prepare_data


TASKS = {t.name: t for t in (pointmass.TASK, gaits.TASK)}
ARMS = ("unadapted", "paper", "label-mean", "adapted", "oracle")
# the paper's inversion, as the demo has always run it: the reference arm
PAPER_ADAPT = AdaptConfig(n_steps=300, batch_size=16, chunk_size=100, lr=2e-2)
# our extension: contrastive objective, z on the simplex of the dataset's embeddings (β chosen on held-out labels:
# experiments/results/efficacy/README.md)
CONTRASTIVE_ADAPT = AdaptConfig(n_steps=300, batch_size=16, chunk_size=100, lr=0.1, objective="contrastive", space="simplex", beta=100.0)


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Everything `make demo` runs; defaults finish in a few minutes on 2 CPU cores.

    task 'halfcheetah-gaits' is the harder, slower alternative; its measured outcome is in docs/RESULTS.md, §2.
    eval_starts × eval_draws episodes per user and arm (paired across arms).
    """

    out_dir: str = "runs/demo"
    task: Literal["pointmass", "halfcheetah-gaits"] = "pointmass"
    seed: int = 0
    episodes_per_family: int = 8
    episode_length: int = 60
    n_queries: int = 40
    temperature: float = 0.1
    eval_starts: int = 16
    eval_draws: int = 2
    eval_steps: int = 40
    replan_every: int = 2
    model: ModelConfig = ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=32, dim_mults=(1, 2), d_e=8)
    diffusion: DiffusionConfig = DiffusionConfig(n_steps=20)
    pretrain: PretrainConfig = PretrainConfig(n_steps=2000, batch_size=64, chunk_size=100, checkpoint_every=500, lr=1e-3, ema_start=500)
    adapt: AdaptConfig = CONTRASTIVE_ADAPT
    paper_adapt: AdaptConfig = PAPER_ADAPT
    sample: SampleConfig = SampleConfig(n_steps=10, u=0.02, v=1.0)
    # held-out selection of the adapted arm's β and u (cross-validation over each user's labels); off: adapt.beta, select_u[0]
    select: bool = True
    select_beta: tuple[float, ...] = (30.0, 100.0, 300.0)
    select_u: tuple[float, ...] = (0.02, 0.1, 0.5)
    select_folds: int = 3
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
    adapt=CONTRASTIVE_ADAPT.replace(n_steps=400),
    paper_adapt=PAPER_ADAPT.replace(n_steps=400, lr=3e-2),
    sample=SampleConfig(n_steps=10, u=0.02, v=1.5),
)


def oracle_ple(task, anchors: np.ndarray, family: np.ndarray, episode_utility: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Per user, the mean embedding of the family whose episodes it rates highest on average.
    anchors [E, d_e], family [E], episode_utility [U, E] -> z [U, d_e], family names [U]."""
    fams = np.unique(family)
    fam_u = np.stack([[episode_utility[i][family == g].mean() for g in fams] for i in range(episode_utility.shape[0])])
    best = fams[fam_u.argmax(1)]
    z = np.stack([anchors[family == g].mean(0) for g in best])
    return z.astype(np.float32), [list(task.families)[g] for g in best]


def select_adapted(cfg: DemoConfig, trainer, params, diffused, pairs, ids, key, anchors, log) -> dict:
    """β and u of the adapted arm by cross_validate's held-out label accuracy (log-likelihood breaks ties), over
    every user's labels; {'beta', 'u', 'table' (every candidate's held-out scores), 'seconds'}."""
    if not cfg.select:
        return {"beta": float(cfg.adapt.beta), "u": float(cfg.select_u[0]), "table": [], "seconds": 0.0}
    t0 = time.time()
    log(f"choosing the adapted arm's β ∈ {list(cfg.select_beta)} and u ∈ {list(cfg.select_u)} on held-out labels ({cfg.select_folds}-fold)")
    adapter = make_adapt(cfg.adapt, trainer.planner, trainer.schedule)
    res = cross_validate(adapter, params, diffused, pairs, ids, key, grid={"beta": list(cfg.select_beta)}, u_values=cfg.select_u,
                         n_folds=cfg.select_folds, anchors=anchors if cfg.adapt.space == "simplex" else None, progress=cfg.progress)
    best = res.best()
    log(f"held out: β = {best['beta']:g}, u = {best['u']:g} (accuracy {best['heldout_accuracy']:.3f})")
    return {"beta": best["beta"], "u": best["u"], "table": res.table(), "seconds": time.time() - t0}


def paired_summary(arm: np.ndarray, base: np.ndarray) -> tuple[float, float, float]:
    """Per-row utilities of an arm and the unadapted arm [n] -> (mean, s.e. of the mean, s.e. of the paired difference)."""
    n = len(arm)
    se = lambda x: float(np.std(x, ddof=1) / np.sqrt(n)) if n > 1 else 0.0
    return float(arm.mean()), se(arm), se(arm - base)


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

    def lap(name):
        timings[name] = time.time() - t0 - sum(timings.values())

    task = TASKS[cfg.task]
    log(f"{task.name} dataset ({len(task.families)} controller families on MJX, cached)")
    episodes, family = common.load_or_generate(task, out / "cache", cfg.seed, cfg.episodes_per_family, cfg.episode_length)
    lap("dataset_s")

    log(f"pretraining on {episodes.num_episodes} episodes × {episodes.max_length} steps")
    trainer = make_pretrain(cfg.model, cfg.diffusion, cfg.pretrain)
    state, norm = fit(trainer, episodes, k_pre, run_dir=out / "pretrain", dataset_name=task.name, progress=cfg.progress)
    params = state.ema_params
    lap("pretrain_s")

    names, users = common.make_users(task, cfg.temperature)
    u_n = len(names)
    h = cfg.model.horizon
    features = common.feature_scaler(task, episodes, h)
    pairs = sample_query_pairs(k_pairs, episodes.lengths, cfg.n_queries, h)
    labels = label_pairs(k_label, users, episodes.observations, episodes.actions, pairs, h, features)
    per_user = per_user_labels(pairs, labels)
    save_labels(out / "labels.json", dict(zip(names, per_user)), h, dataset=dataset_identity(episodes))
    log(f"{u_n} simulated users labelled {cfg.n_queries} query pairs each → {out / 'labels.json'}")

    data = prepare_data(episodes, cfg.model, norm)
    anchors = dataset_anchors(trainer.planner, params, data.context)
    wl = to_winner_loser(per_user)
    ids = jnp.asarray(user_ids(names, "demo users"))  # each user's inversion keyed by its name, as `ple-jax adapt` keys it
    selection = select_adapted(cfg, trainer, params, data.diffused, wl, ids, k_adapt, anchors, log)
    adapted_cfg = cfg.adapt.replace(beta=selection["beta"])
    ple = {}
    for arm, acfg in (("paper", cfg.paper_adapt), ("adapted", adapted_cfg)):
        adapter = make_adapt(acfg, trainer.planner, trainer.schedule)
        z, history = adapt_users(adapter, params, data.diffused, wl, ids, k_adapt, progress=cfg.progress,
                                 anchors=anchors if acfg.space == "simplex" else None)
        ple[arm] = (np.asarray(z.z_w), np.asarray(z.z_l), history[-1])
    ple["label-mean"] = (*label_mean_ple(anchors, wl), None)
    phi_episodes = features(episodes.observations, episodes.actions)  # whole episodes [E, F]
    episode_utility = np.asarray(jax.vmap(lambda usr: utility(usr, phi_episodes))(users))  # [U, E]
    z_oracle, oracle_family = oracle_ple(task, np.asarray(anchors), family, episode_utility)
    lap("adapt_s")

    per = cfg.eval_starts * cfg.eval_draws
    log(f"rollouts: {len(ARMS)} arms × {u_n} users × {per} episodes × {cfg.eval_steps} steps, paired")
    z_w = {"unadapted": z_oracle, "oracle": z_oracle, **{a: ple[a][0] for a in ple}}
    z_l = {"unadapted": z_oracle, "oracle": z_oracle, **{a: ple[a][1] for a in ple}}
    u = {"unadapted": 0.0, "oracle": 0.0, "paper": cfg.sample.u, "label-mean": selection["u"], "adapted": selection["u"]}
    v = {a: (-1.0 if a == "unadapted" else cfg.sample.v) for a in ARMS}  # u = 0, v = −1: ε̂ = ε(∅)
    states = PLEState(
        jnp.asarray(np.concatenate([z_w[a] for a in ARMS]), jnp.float32),
        jnp.asarray(np.concatenate([z_l[a] for a in ARMS]), jnp.float32),
        jnp.asarray(np.repeat([u[a] for a in ARMS], u_n), jnp.float32),
        jnp.asarray(np.repeat([v[a] for a in ARMS], u_n), jnp.float32),
    )  # rows: arm · U + user
    env = task.make_env()
    agent = diffusion_agent(trainer.planner, params, trainer.schedule, cfg.sample, norm, ple_eps_builder(trainer.planner),
                            replan_every=cfg.replan_every)
    reset_keys = jnp.repeat(jax.random.split(jax.random.fold_in(k_eval, 0), cfg.eval_starts), cfg.eval_draws, axis=0)  # [per]
    row_keys = jax.random.split(jax.random.fold_in(k_eval, 1), per)  # one noise stream per (start, draw), shared by all rows
    keys = jnp.broadcast_to(row_keys, (len(ARMS) * u_n,) + row_keys.shape)
    tr = jax.jit(make_evaluate(env, cfg.eval_steps))(agent, states, keys, reset_keys)
    lap("rollout_s")

    phi = features(tr.obs, tr.actions)  # [arms·U, per, F]
    row_users = jax.tree_util.tree_map(lambda x: jnp.tile(x, (len(ARMS),) + (1,) * (x.ndim - 1)), users)
    util = np.asarray(jax.vmap(utility)(row_users, phi)).reshape(len(ARMS), u_n, per)
    raw = np.asarray(task.raw_features(tr.obs, tr.actions)).reshape(len(ARMS), u_n, per, -1)
    table = []
    for i, name in enumerate(names):
        base = util[ARMS.index("unadapted"), i]
        row = {"user": name, "criterion": task.users[name][1], "oracle_family": oracle_family[i]}
        for a_i, arm in enumerate(ARMS):
            mean, se, se_d = paired_summary(util[a_i, i], base)
            key_ = arm.replace("-", "_")
            row[key_], row[f"{key_}_se"] = mean, se
            if arm != "unadapted":
                row[f"{key_}_se_diff"] = se_d
            row[f"{key_}_features"] = dict(zip(task.features, raw[a_i, i].mean(0).tolist()))
            if cfg.eval_draws >= 2:  # the same arm on the same starts with other noise: how far a replicate moves
                row[f"{key_}_replicate_diff"] = float(util[a_i, i, 0 :: cfg.eval_draws].mean() - util[a_i, i, 1 :: cfg.eval_draws].mean())
            row.setdefault("per_episode", {})[arm] = util[a_i, i].tolist()  # [starts · draws], start-major
        row["se_diff"] = row["adapted_se_diff"]
        gain, gap = row["adapted"] - row["unadapted"], row["oracle"] - row["unadapted"]
        row["adapted_gain_in_se"] = gain / max(row["se_diff"], 1e-12)
        row["gap_closed"] = gain / gap if gap > 0 else float("nan")
        row["adapted_ahead"] = bool(gain > 0)
        table.append(row)
    timings["total_s"] = time.time() - t0
    results = {
        "format": "ple_jax.demo/2",
        "task": task.name,
        "arms": list(ARMS),
        "users_ahead": int(sum(r["adapted_ahead"] for r in table)),
        "users_ahead_3se": int(sum(r["adapted_gain_in_se"] >= 3 for r in table)),
        "num_users": u_n,
        "episodes_per_arm": per,
        "table": table,
        "adapt_final_loss": {a: ple[a][2].tolist() for a in ("paper", "adapted")},
        "selection": selection,
        "nan_actions": int(np.asarray(tr.nan_actions).sum()),
        "timings": timings,
        "device": str(jax.devices()[0]),
        "config": json.loads(json.dumps(dataclasses.asdict(cfg), default=str)),
        "z": {a: {"z_w": np.asarray(z_w[a]).tolist(), "z_l": np.asarray(z_l[a]).tolist()} for a in ARMS if a != "unadapted"},
    }
    ckpt.write_json_atomic(out / "results.json", results)
    plot(results, out / "demo.png")
    return results


def format_table(results: dict) -> str:
    arms = results["arms"]
    lines = [f"{'user':<12} {'criterion':<20} " + " ".join(f"{a:>14}" for a in arms) + "   gain/s.e.  gap closed", "-" * (36 + 15 * len(arms) + 24)]
    for r in results["table"]:
        cells = " ".join(f"{r[a.replace('-', '_')]:>7.2f} ± {r[a.replace('-', '_') + '_se']:<4.2f}" for a in arms)
        lines.append(f"{r['user']:<12} {r['criterion']:<20} {cells}   {r['adapted_gain_in_se']:>8.1f}  {r['gap_closed']:>9.0%}")
    lines.append("-" * (36 + 15 * len(arms) + 24))
    lines.append(f"adapted ahead of unadapted for {results['users_ahead']}/{results['num_users']} users, by ≥ 3 s.e. of the paired difference "
                 f"for {results['users_ahead_3se']}/{results['num_users']} (each user's own utility, standardised features; mean ± s.e. over "
                 f"{results['episodes_per_arm']} paired episodes)")
    return "\n".join(lines)


COLORS = {"unadapted": "#999", "paper": "#c84", "label-mean": "#88b", "adapted": "#2a7", "oracle": "#333"}


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, arms = results["table"], results["arms"]
    x = np.arange(len(t))
    w = 0.8 / len(arms)
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for j, a in enumerate(arms):
        k = a.replace("-", "_")
        ax.bar(x + (j - (len(arms) - 1) / 2) * w, [r[k] for r in t], w, yerr=[r[k + "_se"] for r in t], label=a, color=COLORS.get(a, None))
    ax.set_xticks(x, [f"{r['user']}\n{r['criterion']}" for r in t], fontsize=7)
    ax.set_ylabel("user's own utility (std. units; ± 1 s.e.)")
    ax.axhline(0, color="k", lw=0.5)
    ax.legend(fontsize=7, ncol=len(arms))
    ax.set_title(f"{results['task']}: adapted ≥ 3 s.e. ahead of unadapted for {results['users_ahead_3se']}/{results['num_users']} users "
                 f"({results['episodes_per_arm']} paired episodes per arm)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
