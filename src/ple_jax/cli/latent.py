"""`ple-jax latent`: the paper's latent-space analysis of a pretrained planner — f(τ_full) of up to 1000
dataset episodes, a t-SNE map coloured by normalized score, and how much of the score z carries
(analysis/latent.py: cross-validated linear-probe R² and k-NN score agreement, next to the pooled
features f reads and to f at initialisation).

    ple-jax latent --checkpoint runs/hopper-mr/pretrain --dataset runs/hopper-mr/hopper-medium-replay.hdf5 \
        --out results/latent-hopper-mr

Writes <out>/latent.json (report, per-episode returns, scores, z and t-SNE coordinates) and <out>/latent.png.

`ple-jax steer`: how far z moves the planner's plans toward each simulated person (analysis/steer.py), open loop:

    ple-jax steer --checkpoint runs/walker/pretrain --dataset runs/walker/walker2d-qd.hdf5 --labels people.json \
        --out results/steer --u-values 0.5 2

Writes <out>/steer.json, <out>/steer.png, <out>/clean-pairs.json (labels) and <out>/oracle-ple.json (a PLE file).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from ple_jax.config import AdaptConfig, SampleConfig
from ple_jax.errors import require

FORMAT = "ple_jax.latent/1"


@dataclasses.dataclass(frozen=True)
class Latent:
    """t-SNE of f(τ_full) over dataset episodes coloured by normalized score, with probe numbers."""

    checkpoint: Path
    dataset: Path
    out: Path
    task: str = "auto"
    """for the score reference: hopper | walker2d | halfcheetah; auto: from the dataset's file name"""
    max_episodes: int = 1000
    """episodes drawn (without replacement) when the dataset has more"""
    min_length: int = 0
    """skip episodes shorter than this (0: the checkpoint's horizon)"""
    perplexity: float = 30.0
    neighbours: int = 10
    seed: int = 0
    reference_random: float | None = None
    reference_expert: float | None = None
    step: int | None = None
    loss_batches: int = 16
    """minibatches (32 pairs each) of the conditioning-sensitivity check"""
    use_of_z_segments: int = 256
    """dataset segments per k bucket of the use-of-z check (matched z vs a shuffled z vs ε(∅); ple-jax diagnose's)"""


def conditioning_sensitivity(pre, episodes, z_dataset, seed: int, n_batches: int, n_random: int = 16) -> dict:
    """How much the planner's denoising loss depends on z: the inversion loss (adapt.paired_loss: winner
    segments under z_w, loser segments under z_l, the same minibatches for every candidate) of 50 scripted-
    teacher pairs' segments with z_w = z_l = the centre 0.5, = f(τ_full) of dataset episodes, = uniform random
    z. A planner that ignores its conditioning gives the same loss for all of them."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ple_jax.adapt.inversion import make_adapt, paired_loss
    from ple_jax.baselines.base import make_data
    from ple_jax.config import AdaptConfig
    from ple_jax.data.labels import to_winner_loser
    from ple_jax.data.teacher import scripted_teacher

    mcfg = pre.trainer.model_cfg
    pairs = to_winner_loser([scripted_teacher(seed, episodes, 50, mcfg.horizon)])
    data = make_data(pre, episodes)
    adapter = make_adapt(AdaptConfig(batch_size=32), pre.trainer.planner, pre.trainer.schedule)
    rng = np.random.default_rng(seed)
    pick = rng.choice(z_dataset.shape[0], size=min(n_random, z_dataset.shape[0]), replace=False)
    cands = {"centre": np.full((1, mcfg.d_e), 0.5), "dataset": z_dataset[pick], "random": rng.uniform(size=(n_random, mcfg.d_e))}
    key = jax.random.PRNGKey(seed + 1)
    loss = {k: np.asarray(paired_loss(adapter, pre.params, data.prepared.diffused, pairs, jnp.asarray(v, jnp.float32),
                                      jnp.asarray(v, jnp.float32), key, n_batches)) for k, v in cands.items()}
    every = np.concatenate(list(loss.values()))
    return {"pairs": int(np.asarray(pairs.valid).sum()), "z_centre": float(loss["centre"][0]),
            "z_dataset_mean": float(loss["dataset"].mean()), "z_dataset_min": float(loss["dataset"].min()), "z_dataset_max": float(loss["dataset"].max()),
            "z_random_mean": float(loss["random"].mean()), "z_random_max": float(loss["random"].max()),
            "relative_spread": float((every.max() - every.min()) / loss["centre"][0])}


def run_latent(c: Latent) -> dict:
    import jax
    import numpy as np

    from ple_jax.analysis.diagnose import use_of_z
    from ple_jax.analysis.latent import episode_embeddings, initial_encoder, latent_report, plot_latent, tsne_2d
    from ple_jax.checkpoint import write_json_atomic
    from ple_jax.data.sources import dataset_stem, load_dataset
    from ple_jax.data.episodes import episode_means
    from ple_jax.data.scores import normalized_score, task_name
    from ple_jax.evaluate.tasks import canonical_task, task_reference
    from ple_jax.pretrain import load_pretrained, prepare_data

    require(c.max_episodes >= 20, f"--max-episodes must be >= 20, got {c.max_episodes}")
    require(c.perplexity > 0 and c.neighbours >= 1 and c.min_length >= 0, "--perplexity must be > 0, --neighbours >= 1, --min-length >= 0")
    task = canonical_task(task_name(dataset_stem(c.dataset)) if c.task == "auto" else c.task)
    reference = task_reference(task, c.reference_random, c.reference_expert)
    require(reference is not None, f"task {task} has no score reference: pass --reference-random and --reference-expert")
    t0 = time.time()
    pre = load_pretrained(c.checkpoint, c.step)
    mcfg = pre.trainer.model_cfg
    d4rl, report = load_dataset(c.dataset, mcfg.horizon)
    ep = d4rl.episodes
    require(ep.observations.shape[-1] == mcfg.obs_dim and ep.actions.shape[-1] == mcfg.act_dim,
            f"{c.dataset}: observation/action sizes {ep.observations.shape[-1]}/{ep.actions.shape[-1]} but the checkpoint "
            f"{c.checkpoint} has {mcfg.obs_dim}/{mcfg.act_dim}")
    lengths = np.asarray(ep.lengths)
    keep = np.flatnonzero(lengths >= (c.min_length or mcfg.horizon))
    require(keep.size >= 20, f"{c.dataset}: only {keep.size} episodes of at least {c.min_length or mcfg.horizon} steps (need 20)")
    rng = np.random.default_rng(c.seed)
    chosen = np.sort(rng.choice(keep, size=min(c.max_episodes, keep.size), replace=False))
    ep = jax.tree_util.tree_map(lambda a: a[chosen], ep)  # every field is [E, ...]
    prepared = prepare_data(ep, mcfg, pre.normalizer)
    returns = np.asarray((ep.rewards * ep.mask).sum(-1), np.float64)
    scores = np.asarray(normalized_score(returns, reference=reference), np.float64)
    planner = pre.trainer.planner
    z = np.asarray(episode_embeddings(planner, pre.params, prepared))
    z0 = np.asarray(episode_embeddings(planner, initial_encoder(planner, prepared, jax.random.PRNGKey(c.seed)), prepared))
    pooled = np.asarray(episode_means(prepared.context))
    numbers = latent_report(z, scores, {"z_at_init": z0, "pooled_features": pooled}, k=c.neighbours)
    conditioning = conditioning_sensitivity(pre, d4rl.episodes, z, c.seed, c.loss_batches)
    # the matched z against ε(∅) and a shuffled z (the check above never compares the matched z with ε(∅))
    z_use = use_of_z(pre, prepared, jax.random.PRNGKey(c.seed + 2), c.use_of_z_segments, 4)
    xy = tsne_2d(z, seed=c.seed, perplexity=c.perplexity)
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    title = (f"{dataset_stem(c.dataset)}: f(τ_full) of {len(chosen)} episodes, t-SNE\n"
             f"checkpoint step {pre.step}; probe R² {numbers['z']['probe_r2']:.2f} (f at init {numbers['z_at_init']['probe_r2']:.2f})")
    plot_latent(xy, scores, out / "latent.png", title)
    doc = {
        "format": FORMAT,
        "task": task,
        "dataset": str(c.dataset),
        "checkpoint": str(c.checkpoint),
        "checkpoint_step": pre.step,
        "reference": {"random": reference.random, "expert": reference.expert, "source": reference.source},
        "episodes": chosen.tolist(),
        "skipped_short": int(lengths.size - keep.size),
        "returns": returns.tolist(),
        "scores": scores.tolist(),
        "score_mean": float(scores.mean()),
        "score_std": float(scores.std()),
        "z": z.tolist(),
        "tsne": xy.tolist(),
        "report": numbers,
        "conditioning": conditioning,
        "use_of_z": z_use,
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(c).items()},
        "seconds": time.time() - t0,
    }
    write_json_atomic(out / "latent.json", doc)
    print(f"{len(chosen)} episodes, scores {scores.mean():.1f} ± {scores.std():.1f} (min {scores.min():.1f}, max {scores.max():.1f})")
    print(f"{'features':<16} {'dims':>4} {'probe R²':>9} {'kNN ρ':>7}")
    for name, r in numbers.items():
        print(f"{name:<16} {r['dims']:>4} {r['probe_r2']:>9.3f} {r['knn_spearman']:>7.3f}")
    cd = conditioning
    print(f"denoising loss of {cd['pairs']} teacher pairs' segments under z: centre {cd['z_centre']:.5f}, dataset f(τ_full) "
          f"{cd['z_dataset_mean']:.5f} (range {cd['z_dataset_min']:.5f}–{cd['z_dataset_max']:.5f}), uniform random {cd['z_random_mean']:.5f}; "
          f"spread {100 * cd['relative_spread']:.2f} % of the centre's")
    for r in z_use:
        print(f"k {r['k_low']}-{r['k_high']}: denoising error with the matched z {r['matched']:.4f}, a shuffled z {r['shuffled']:.4f}, "
              f"ε(∅) {r['null']:.4f}; use of z {100 * r['use_of_z']:.1f} %")
    print(f"-> {out}/latent.json, {out}/latent.png")
    return doc


@dataclasses.dataclass(frozen=True)
class Steer:
    """How far z can steer the planner toward each simulated person (analysis/steer.py): plans under f(τ_full) of
    the episodes the person rates highest / lowest, the person's inverted PLE, a PLE inverted from clean pairs
    (written as <out>/clean-pairs.json) and the unadapted planner; <out>/oracle-ple.json holds each person's best
    episode's z as a PLE file."""

    checkpoint: Path
    dataset: Path
    labels: Path
    """simulated people's labels (`ple-jax label-export` of a label-simulate run); user names are people's names"""
    out: Path
    task: str = "auto"
    """the people's panel: walker2d | hopper | halfcheetah | pointmass; auto: from the dataset's file name"""
    top: int = 8
    plans: int = 128
    chain: int = 4
    seed: int = 0
    step: int | None = None
    sample: SampleConfig = SampleConfig(n_steps=10, u=0.02, v=1.0)
    adapt: AdaptConfig = AdaptConfig(n_steps=300, batch_size=16, chunk_size=100, lr=2e-2)
    u_values: tuple[float, ...] = ()
    """extra PLE conditions at these loser weights u (the same inverted z's and v)"""


def run_steer(c: Steer) -> dict:
    import numpy as np

    from ple_jax.analysis.steer import SteerConfig, clean_pair_labels, oracle_ple, plot_steer, steer_report
    from ple_jax.adapt.io import PLE_FORMAT
    from ple_jax.checkpoint import write_json_atomic
    from ple_jax.data.episodes import dataset_identity
    from ple_jax.data.labels import load_labels, save_labels, validate_labels
    from ple_jax.data.scores import task_name
    from ple_jax.data.sources import dataset_stem, load_dataset, resolve_dataset
    from ple_jax.pretrain import load_pretrained

    resolve_dataset(c.dataset)  # a missing dataset stops here, before the checkpoint loads
    require(Path(c.labels).is_file(), f"{c.labels}: labels file not found")
    task = task_name(dataset_stem(c.dataset)) if c.task == "auto" else c.task
    cfg = SteerConfig(top=c.top, plans=c.plans, chain=c.chain, seed=c.seed, sample=c.sample, adapt=c.adapt, u_values=c.u_values).validate()
    t0 = time.time()
    pre = load_pretrained(c.checkpoint, c.step)
    h = pre.trainer.model_cfg.horizon
    d4rl, _ = load_dataset(c.dataset, h)
    people, label_h = load_labels(c.labels)
    require(label_h == h, f"{c.labels}: labels of horizon {label_h}, the checkpoint's horizon is {h}")
    for name, lab in people.items():
        validate_labels(lab, np.asarray(d4rl.episodes.lengths), h, f"{c.labels} ({name})")
    doc = steer_report(pre, d4rl.episodes, people, task, cfg)
    doc.update(format="ple_jax.steer/1", task=task, checkpoint=str(c.checkpoint), checkpoint_step=pre.step,
               dataset=str(c.dataset), labels=str(c.labels), seconds=time.time() - t0)
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "steer.json", doc)
    save_labels(out / "clean-pairs.json", clean_pair_labels(doc), h, dataset={"path": str(c.dataset), **dataset_identity(d4rl.episodes)})
    write_json_atomic(out / "oracle-ple.json", {"format": PLE_FORMAT, "checkpoint": str(c.checkpoint), "checkpoint_step": pre.step,
                                                "source": "ple-jax steer: f(τ_full) of each person's best-rated episode", "users": oracle_ple(doc)})
    plot_steer(doc, out / "steer.png", f"{dataset_stem(c.dataset)}, checkpoint step {pre.step}: {c.plans} paired plans per bar "
               f"(oracle: f(τ_full) of each person's top / bottom {c.top} episodes; dotted: those episodes' own utility)")
    print(f"{'person':<14} " + " ".join(f"{k:>14}" for k in cfg.conditions) + f" {'reach':>14} {'PLE lift':>14}")
    for name, r in doc["people"].items():
        cells = [r["conditions"][k] for k in cfg.conditions] + [r["reach"], r["lift"]]
        print(f"{name:<14} " + " ".join(f"{x['mean']:>+7.2f} ± {x['se']:.2f}" for x in cells))
    print(f"-> {out}/steer.json, {out}/steer.png, {out}/clean-pairs.json (the clean pairs as labels, for `ple-jax compare --labels`), "
          f"{out}/oracle-ple.json (each person's best episode's z, for `ple-jax evaluate --ple --people-dataset`)")
    return doc


COMMANDS = {"latent": (Latent, run_latent), "steer": (Steer, run_steer)}
