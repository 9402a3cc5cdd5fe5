"""latent: the paper's latent-space analysis of a pretrained planner — f(τ_full) of up to 1000 dataset episodes, a
t-SNE map coloured by normalized score, and how much of the score z carries (analysis/latent.py: cross-validated
linear-probe R² and k-NN score agreement, next to the pooled features f reads and to f at initialisation), with
the conditioning checks (`ple-jax latent` parses its flags).

    doc = latent(LatentConfig(checkpoint=run, dataset=data, out=out))

Writes <out>/latent.json (FORMAT: report, per-episode returns, scores, z and t-SNE coordinates) and <out>/latent.png.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.adapt.inversion import make_adapt, paired_loss
from ple_jax.analysis.diagnose import use_of_z
from ple_jax.analysis.latent import episode_embeddings, initial_encoder, latent_report, plot_latent, tsne_2d
from ple_jax.baselines.base import make_data
from ple_jax.checkpoint import write_json_atomic
from ple_jax.config import AdaptConfig
from ple_jax.data.episodes import episode_means
from ple_jax.data.labels import to_winner_loser
from ple_jax.data.scores import normalized_score, task_name
from ple_jax.data.sources import dataset_stem, load_dataset
from ple_jax.data.teacher import scripted_teacher
from ple_jax.errors import require
from ple_jax.evaluate.tasks import canonical_task, task_reference
from ple_jax.experiments.configs import LatentConfig
from ple_jax.pretrain import load_pretrained, prepare_data

FORMAT = "ple_jax.latent/1"


def conditioning_sensitivity(pre, episodes, z_dataset, seed: int, n_batches: int, n_random: int = 16) -> dict:
    """How much the planner's denoising loss depends on z: the inversion loss (adapt.paired_loss: winner
    segments under z_w, loser segments under z_l, the same minibatches for every candidate) of 50 scripted-
    teacher pairs' segments with z_w = z_l = the centre 0.5, = f(τ_full) of dataset episodes, = uniform random
    z. A planner that ignores its conditioning gives the same loss for all of them."""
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


def latent(c: LatentConfig) -> dict:
    """f(τ_full) of the dataset's episodes, the probes, the use-of-z and conditioning checks; writes <out>/latent.json and
    <out>/latent.png -> latent.json's document."""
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
