"""Held-out label selection: which objective, search space, β and u predict each user's held-out labels best
(k-fold cross-validation over every user's decided pairs, ple_jax.adapt.cross_validate). Nothing here sees a
utility or a return.

    python experiments/efficacy/select_hparams.py --run runs/demo --all-candidates --out experiments/results/efficacy/demo-select-seed0.json
    python experiments/efficacy/select_hparams.py --checkpoint runs/R/pretrain --dataset F.hdf5 --teacher-queries 100 --n-query 50 \
        --teacher-seed 0 --folds 3 --n-adapt 300 --out select.json      # PT's scripted teacher, as `ple-jax compare` draws it
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from ple_jax import checkpoint as ckpt
from ple_jax.adapt import cross_validate, dataset_anchors, make_adapt
from ple_jax.data.labels import load_labels, to_winner_loser, user_ids
from ple_jax.demo import common
from ple_jax.demo.run import CONTRASTIVE_ADAPT, PAPER_ADAPT, TASKS, DemoConfig
from ple_jax.pretrain import load_pretrained, prepare_data

CANDIDATES = {  # --all-candidates; otherwise only the extension ("contrastive-simplex")
    # name: (adapt config, grid over β); u is scored on U_VALUES for each
    "paper-box": (PAPER_ADAPT, None),
    "paper-simplex": (PAPER_ADAPT.replace(space="simplex", lr=0.1), None),
    "contrastive-box": (CONTRASTIVE_ADAPT.replace(space="box", lr=2e-2), {"beta": [30.0, 100.0, 300.0, 1000.0]}),
    "contrastive-simplex": (CONTRASTIVE_ADAPT, {"beta": [30.0, 100.0, 300.0, 1000.0]}),
}
U_VALUES = (0.0, 0.02, 0.1, 0.5)


def load_setup(a):
    """(pre, episodes, labels {name: PreferenceLabels}) from a demo run folder or a checkpoint + dataset + labels/teacher."""
    from ple_jax.data.d4rl import load_d4rl
    from ple_jax.data.teacher import scripted_teacher

    if a.run is not None:
        run = Path(a.run)
        cfg = DemoConfig(**{k: v for k, v in json.loads((run / "results.json").read_text())["config"].items()
                            if k in ("task", "seed", "episodes_per_family", "episode_length")})
        pre = load_pretrained(run / "pretrain")
        episodes, _ = common.load_or_generate(TASKS[cfg.task], run / "cache", cfg.seed, cfg.episodes_per_family, cfg.episode_length)
        labels, _ = load_labels(run / "labels.json")
        return pre, episodes, labels
    pre = load_pretrained(a.checkpoint)
    h = pre.trainer.model_cfg.horizon
    episodes = load_d4rl(a.dataset, horizon=h)[0].episodes
    if a.labels is not None:
        labels, _ = load_labels(a.labels)
    else:
        labels = {"teacher": scripted_teacher(a.teacher_seed, episodes, a.teacher_queries, h).take(a.n_query or a.teacher_queries)}
    return pre, episodes, labels


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", help="a finished `ple-jax demo` out_dir (pretrain/, cache/, labels.json)")
    ap.add_argument("--checkpoint", help="a pretraining run (instead of --run)")
    ap.add_argument("--dataset", help="the D4RL-layout file the checkpoint was trained on")
    ap.add_argument("--labels", help="a label file over --dataset (or --teacher-queries)")
    ap.add_argument("--teacher-queries", type=int, default=100)
    ap.add_argument("--n-query", type=int, default=0, help="the first N teacher pairs (nested, as compare's --n-query); 0: all")
    ap.add_argument("--teacher-seed", type=int, default=0)
    ap.add_argument("--n-adapt", type=int, default=0, help="inversion steps per fold (0: the candidate's own)")
    ap.add_argument("--all-candidates", action="store_true", help="also the paper's objective and the box space")
    ap.add_argument("--out", required=True)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0, help="adaptation and scoring key")
    a = ap.parse_args()
    assert (a.run is None) != (a.checkpoint is None), "give --run or --checkpoint (with --dataset)"
    pre, episodes, labels = load_setup(a)
    data = prepare_data(episodes, pre.trainer.model_cfg, pre.normalizer)
    anchors = dataset_anchors(pre.trainer.planner, pre.params, data.context)
    names = list(labels)
    pairs = to_winner_loser([labels[n] for n in names])
    ids = jnp.asarray(user_ids(names))  # keyed by name, as `ple-jax adapt` keys users
    key = jax.random.PRNGKey(a.seed)
    rows, t0 = [], time.time()
    chosen = CANDIDATES if a.all_candidates else {"contrastive-simplex": CANDIDATES["contrastive-simplex"]}
    for name, (acfg, grid) in chosen.items():
        if a.n_adapt:
            acfg = acfg.replace(n_steps=a.n_adapt, chunk_size=min(acfg.chunk_size, a.n_adapt))
        adapter = make_adapt(acfg, pre.trainer.planner, pre.trainer.schedule)
        res = cross_validate(adapter, pre.params, data.diffused, pairs, ids, key, grid=grid, u_values=U_VALUES, n_folds=a.folds,
                             anchors=anchors if acfg.space == "simplex" else None)
        for r in res.table():
            rows.append({"candidate": name, **r})
            print(f"{name:<20} " + " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()), flush=True)
    best = max(rows, key=lambda r: (round(r["heldout_accuracy"], 9), r["heldout_loglik"]))
    import sys

    doc = {"format": "ple_jax.efficacy.select/1", "users": names, "folds": a.folds, "seed": a.seed,
           "candidates": {k: dataclasses.asdict(c) for k, (c, _) in chosen.items()}, "u_values": list(U_VALUES),
           "rows": rows, "best": best, "seconds": time.time() - t0, "device": str(jax.devices()[0]),
           "command": "python experiments/efficacy/select_hparams.py " + " ".join(sys.argv[1:])}
    ckpt.write_json_atomic(a.out, doc)
    print("best:", best)


if __name__ == "__main__":
    main()
