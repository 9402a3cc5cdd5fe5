"""Why a PLE does or does not move a planner: a diagnosis any user can run on a checkpoint, a dataset and labels.

Two questions, answered separately (the reach of z toward a person, the third, needs the person's utility:
`ple-jax steer` for simulated people, the demo's oracle arm closed loop):

use of z      Does the planner read its context? Dataset segments (the pretraining sampler's draws) are denoised
              under their own episode's z = f(τ_full outside the segment) ("matched"), under another segment's z
              ("shuffled") and under ε(∅) ("null"), with the same k and noise for the three, in `buckets` ranges of
              the diffusion step k. A planner that uses z has matched < shuffled; a planner whose shuffled ≈
              matched ignores it, and no inversion can steer it.
inversion     Does the inversion find a stable, predictive z? Per user: the spread of z_w over `restarts`
              inversion seeds (mean pairwise distance in [0, 1]^{d_e}), its distance to the label-mean estimate
              (the mean f(τ_full) of the winners' episodes) and to an oracle PLE when one is given, and the
              cross-validated held-out label accuracy of the PLE's implied preference (adapt/select.py).

    doc = diagnose(pre, prepared, labels={"alice": PreferenceLabels, ...}, cfg=DiagnoseConfig())
    plot_diagnosis(doc, "diagnose.png")
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.adapt.inversion import RowHyper, adapt_users, anchors_for, dataset_anchors, default_hyper, label_mean_ple, make_adapt
from ple_jax.adapt.select import cross_validate
from ple_jax.config import DiagnoseConfig
from ple_jax.data.episodes import gather_segments, sample_segments, segment_context
from ple_jax.data.labels import PreferenceLabels, to_winner_loser, user_ids
from ple_jax.diffusion.losses import denoising_error

FORMAT = "ple_jax.diagnose/1"


def use_of_z(pre, prepared, key, segments: int, buckets: int) -> list[dict]:
    """Denoising error of dataset segments under matched / shuffled / null contexts per k bucket -> one dict per
    bucket: k range, the three mean errors, their paired s.e.s, and shuffled − matched relative to shuffled."""
    planner, sched = pre.trainer.planner, pre.trainer.schedule
    h, s = planner.cfg.horizon, planner.cfg.obs_dim
    k_n = sched.n_steps
    edges = np.linspace(0, k_n, buckets + 1).round().astype(int)

    @jax.jit
    def errors(key, lo, hi):
        k_seg, k_k, k_e = jax.random.split(key, 3)
        ep, st = sample_segments(k_seg, prepared.index, segments)
        x0 = gather_segments(prepared.diffused, ep, st, h)
        pooled, has = segment_context(prepared.context, ep, st, h)
        z = planner.encode_pooled(pre.params, pooled)
        shuffled, has_shuffled = jnp.roll(z, 1, axis=0), jnp.roll(has, 1)  # the neighbouring draw's segment: another episode almost always
        k = jax.random.randint(k_k, (segments,), lo, hi)
        noise = jax.random.normal(k_e, x0.shape)
        ctx = jnp.concatenate([z, shuffled, jnp.zeros_like(z)])
        use = jnp.concatenate([has, has_shuffled, jnp.zeros_like(has)])
        err = denoising_error(lambda x, kk: planner.eps(pre.params, x, kk, ctx, use), sched, jnp.tile(x0, (3, 1, 1)), jnp.tile(k, 3),
                              jnp.tile(noise, (3, 1, 1)), s)
        return err.reshape(3, segments)

    out = []
    for b in range(buckets):
        m, sh, nu = np.asarray(errors(jax.random.fold_in(key, b), int(edges[b]), int(max(edges[b + 1], edges[b] + 1))))
        se = lambda x: float(np.std(x, ddof=1) / np.sqrt(len(x)))
        out.append({"k_low": int(edges[b]), "k_high": int(max(edges[b + 1], edges[b] + 1)) - 1,
                    "matched": float(m.mean()), "shuffled": float(sh.mean()), "null": float(nu.mean()),
                    "shuffled_minus_matched": float((sh - m).mean()), "shuffled_minus_matched_se": se(sh - m),
                    "null_minus_matched": float((nu - m).mean()), "null_minus_matched_se": se(nu - m),
                    "use_of_z": float((sh - m).mean() / max(sh.mean(), 1e-12))})
    return out


def _mean_pairwise(z: np.ndarray) -> float:
    """z [R, d] -> mean distance over the R(R−1)/2 pairs (0 for R = 1)."""
    r = z.shape[0]
    if r < 2:
        return 0.0
    d = np.linalg.norm(z[:, None] - z[None], axis=-1)
    return float(d[np.triu_indices(r, 1)].mean())


def inversion_quality(pre, prepared, labels: dict[str, PreferenceLabels], cfg: DiagnoseConfig, oracle: dict | None = None) -> list[dict]:
    """Per user: restart spread of z_w and z_l, distances to the label-mean (and oracle) z_w, held-out accuracy."""
    names = list(labels)
    pairs = to_winner_loser([labels[n] for n in names])
    planner, sched = pre.trainer.planner, pre.trainer.schedule
    adapter = make_adapt(cfg.adapt, planner, sched)
    anchors = anchors_for(cfg.adapt, planner, pre.params, prepared.context)
    key = jax.random.PRNGKey(cfg.seed)
    u_n, r = len(names), cfg.restarts
    tile = lambda a: np.tile(np.asarray(a), (r,) + (1,) * (np.ndim(a) - 1))
    rows = jax.tree_util.tree_map(tile, pairs)
    base = default_hyper(cfg.adapt, u_n * r)
    hyper = RowHyper(seed=np.repeat(np.arange(r, dtype=np.int32), u_n), lr=base.lr, prior=base.prior, beta=base.beta)
    ids = user_ids(names, "labels")  # [U]: keyed by the names (as `ple-jax adapt`), not by their order
    state, hist = adapt_users(adapter, pre.params, prepared.diffused, rows, tile(ids), key, hyper=hyper, anchors=anchors, progress=False)
    z_w, z_l = np.asarray(state.z_w).reshape(r, u_n, -1), np.asarray(state.z_l).reshape(r, u_n, -1)
    lm_w, _ = label_mean_ple(dataset_anchors(planner, pre.params, prepared.context), pairs)
    valid = np.asarray(pairs.valid)
    cv = None
    if (valid.sum(1) >= cfg.folds).all():
        cv = cross_validate(adapter, pre.params, prepared.diffused, pairs, jnp.arange(u_n), key, u_values=(cfg.u,), n_folds=cfg.folds,
                            anchors=anchors)
    out = []
    for i, n in enumerate(names):
        row = {"user": n, "decided_pairs": int(valid[i].sum()),
               "z_w_restart_spread": _mean_pairwise(z_w[:, i]), "z_l_restart_spread": _mean_pairwise(z_l[:, i]),
               "z_w_minus_z_l": float(np.linalg.norm(z_w[:, i] - z_l[:, i], axis=-1).mean()),
               "distance_to_label_mean": float(np.linalg.norm(z_w[:, i] - lm_w[i], axis=-1).mean()),
               "final_loss": [float(x) for x in np.asarray(hist[-1]).reshape(r, u_n)[:, i]],
               "z_w": z_w[0, i].tolist(), "z_l": z_l[0, i].tolist(),
               "heldout_accuracy": None if cv is None else float(cv.accuracy[0, 0, i])}
        if oracle is not None and n in oracle:
            row["distance_to_oracle"] = float(np.linalg.norm(z_w[:, i] - np.asarray(oracle[n]), axis=-1).mean())
        out.append(row)
    return out


def diagnose(pre, prepared, labels: dict[str, PreferenceLabels] | None, cfg: DiagnoseConfig, oracle: dict | None = None) -> dict:
    """The whole diagnosis as a JSON-able document (FORMAT)."""
    cfg = cfg.validate()
    doc = {"format": FORMAT, "config": dataclasses.asdict(cfg),
           "use_of_z": use_of_z(pre, prepared, jax.random.PRNGKey(cfg.seed), cfg.segments, cfg.buckets)}
    doc["inversion"] = inversion_quality(pre, prepared, labels, cfg, oracle) if labels else []
    return doc


def plot_diagnosis(doc: dict, path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    inv = doc["inversion"]
    fig, axes = plt.subplots(1, 2 if inv else 1, figsize=(10 if inv else 5, 3.6), squeeze=False)
    ax = axes[0, 0]
    buckets = doc["use_of_z"]
    x = np.arange(len(buckets))
    for j, (k, c) in enumerate((("matched", "#2a7"), ("shuffled", "#c84"), ("null", "#999"))):
        ax.bar(x + (j - 1) * 0.27, [b[k] for b in buckets], 0.27, label=f"{k} z" if k != "null" else "ε(∅)", color=c)
    ax.set_xticks(x, [f"k {b['k_low']}–{b['k_high']}" for b in buckets], fontsize=7)
    ax.set_ylabel("denoising error")
    ax.set_title("use of z: matched < shuffled means the planner reads z", fontsize=8)
    ax.legend(fontsize=7)
    if inv:
        ax = axes[0, 1]
        xi = np.arange(len(inv))
        acc = [r["heldout_accuracy"] if r["heldout_accuracy"] is not None else np.nan for r in inv]
        ax.bar(xi - 0.2, acc, 0.4, label="held-out label accuracy", color="#2a7")
        ax.bar(xi + 0.2, [r["z_w_restart_spread"] for r in inv], 0.4, label="z_w spread over restarts", color="#88b")
        ax.axhline(0.5, color="k", lw=0.5, ls=":")
        ax.set_xticks(xi, [r["user"] for r in inv], fontsize=7, rotation=20)
        ax.set_title(f"inversion ({doc['config']['adapt']['objective']}, {doc['config']['adapt']['space']})", fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
