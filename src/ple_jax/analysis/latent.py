"""The paper's latent-space analysis: f(τ_full) of whole dataset episodes, a t-SNE map coloured by
normalized score, and numbers that say how much of the score the latent space carries.

    z = episode_embeddings(pre, prepared)                # [E, d_e]: f of each whole episode
    report = latent_report(z, scores, baselines={...})   # probe R², neighbour agreement (below)
    xy = tsne_2d(z, seed=0)                              # [E, 2] (scikit-learn's TSNE)
    plot_latent(xy, scores, "latent.png", title)

A t-SNE picture alone is easy to over-read, so the report also gives, for z and for reference features:
  probe_r2         5-fold cross-validated R² of a ridge regression score ~ features (scikit-learn)
  knn_spearman     Spearman correlation between an episode's score and the mean score of its k nearest
                   neighbours in the feature space (k = 10, the episode itself excluded)
Reference features: the pooled, standardised τ_full features f sees (an affine-sigmoid map of them can not
carry more than they do linearly) and z of the same encoder at initialisation (calibrated the same way): the
pretrained z should beat the random one if pretraining taught f something about the behaviour.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ple_jax.adapt.inversion import dataset_anchors
from ple_jax.data.episodes import episode_means
from ple_jax.errors import require
from ple_jax.models.encoder import calibrate_encoder
from ple_jax.types import Array, Params


def episode_embeddings(planner, params: Params, prepared) -> Array:
    """f(τ_full) of each whole episode -> z [E, d_e] (the encoder of `params`; prepared: pretrain.PretrainData)."""
    return dataset_anchors(planner, params, prepared.context)


def initial_encoder(planner, prepared, key) -> Params:
    """Params whose encoder is f at initialisation, calibrated on `prepared` as pretraining does."""
    params = planner.init(key)
    return {**params, "encoder": calibrate_encoder(params["encoder"], episode_means(prepared.context))}


def _standardise(x: np.ndarray) -> np.ndarray:
    return (x - x.mean(0)) / np.maximum(x.std(0), 1e-8)


def probe_r2(features: np.ndarray, target: np.ndarray, folds: int = 5, seed: int = 0) -> float:
    """Cross-validated R² of ridge regression target ~ features (features standardised)."""
    from sklearn.linear_model import RidgeCV
    from sklearn.model_selection import KFold, cross_val_score

    cv = KFold(n_splits=folds, shuffle=True, random_state=seed)
    return float(cross_val_score(RidgeCV(alphas=np.logspace(-3, 3, 13)), _standardise(features), target, cv=cv, scoring="r2").mean())


def knn_spearman(features: np.ndarray, target: np.ndarray, k: int = 10) -> float:
    """Spearman ρ between target and the mean target of each point's k nearest neighbours (itself excluded)."""
    from scipy.stats import spearmanr
    from sklearn.neighbors import NearestNeighbors

    x = _standardise(features)
    idx = NearestNeighbors(n_neighbors=k + 1).fit(x).kneighbors(x, return_distance=False)[:, 1:]  # column 0: the point itself
    return float(spearmanr(target, target[idx].mean(1)).statistic)


def latent_report(z: np.ndarray, scores: np.ndarray, baselines: dict[str, np.ndarray] | None = None, k: int = 10) -> dict:
    """{name: {probe_r2, knn_spearman, dims}} for 'z' and every baseline feature set [E, F]."""
    z, scores = np.asarray(z, np.float64), np.asarray(scores, np.float64)
    require(z.ndim == 2 and scores.shape == (z.shape[0],), f"latent_report: z [E, d] and scores [E], got {z.shape} and {scores.shape}")
    require(z.shape[0] > max(k + 1, 10), f"latent_report: need more than {max(k + 1, 10)} episodes, got {z.shape[0]}")
    require(bool(np.isfinite(z).all() and np.isfinite(scores).all()), "latent_report: z and scores must be finite")
    sets = {"z": z, **{n: np.asarray(f, np.float64) for n, f in (baselines or {}).items()}}
    return {n: {"probe_r2": probe_r2(f, scores), "knn_spearman": knn_spearman(f, scores, k), "dims": int(f.shape[1])} for n, f in sets.items()}


def tsne_2d(z: np.ndarray, seed: int = 0, perplexity: float = 30.0) -> np.ndarray:
    """t-SNE of z [E, d] -> [E, 2] (scikit-learn, PCA initialisation; perplexity capped below E/3)."""
    from sklearn.manifold import TSNE

    z = np.asarray(z, np.float64)
    p = float(min(perplexity, max(2.0, (z.shape[0] - 1) / 3.0)))
    return TSNE(n_components=2, perplexity=p, init="pca", random_state=seed).fit_transform(z)


def plot_latent(xy: np.ndarray, scores: np.ndarray, path: str | Path, title: str, label: str = "normalized score") -> None:
    """Scatter of the t-SNE map coloured by score -> PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    sc = ax.scatter(xy[:, 0], xy[:, 1], c=scores, s=9, cmap="viridis")
    fig.colorbar(sc, ax=ax, label=label)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
