"""Held-out label selection on a finished demo run: which objective, search space, β and u predict each user's
held-out labels best (5-fold cross-validation over every user's decided pairs). Nothing here sees a utility.

    python experiments/efficacy/select_demo.py --run runs/demo --out experiments/results/efficacy/demo-select-seed0.json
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
from ple_jax.data.labels import load_labels, to_winner_loser
from ple_jax.demo import common
from ple_jax.demo.run import PAPER_ADAPT, CONTRASTIVE_ADAPT, TASKS, DemoConfig
from ple_jax.pretrain import load_pretrained, prepare_data

CANDIDATES = {
    # name: (adapt config, grid over β); u is scored on U_VALUES for each
    "paper-box": (PAPER_ADAPT, None),
    "paper-simplex": (PAPER_ADAPT.replace(space="simplex", lr=0.1), None),
    "contrastive-box": (CONTRASTIVE_ADAPT.replace(space="box", lr=2e-2), {"beta": [30.0, 100.0, 300.0, 1000.0]}),
    "contrastive-simplex": (CONTRASTIVE_ADAPT, {"beta": [30.0, 100.0, 300.0, 1000.0]}),
}
U_VALUES = (0.0, 0.02, 0.1, 0.5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="runs/demo", help="a finished `ple-jax demo` out_dir (pretrain/, cache/, labels.json)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0, help="adaptation and scoring key (the demo's own is fold_in(seed, 3))")
    a = ap.parse_args()
    run = Path(a.run)
    cfg = DemoConfig(**{k: v for k, v in json.loads((run / "results.json").read_text())["config"].items()
                        if k in ("task", "seed", "episodes_per_family", "episode_length")})
    task = TASKS[cfg.task]
    pre = load_pretrained(run / "pretrain")
    episodes, _ = common.load_or_generate(task, run / "cache", cfg.seed, cfg.episodes_per_family, cfg.episode_length)
    data = prepare_data(episodes, pre.trainer.model_cfg, pre.normalizer)
    anchors = dataset_anchors(pre.trainer.planner, pre.params, data.context)
    labels, _ = load_labels(run / "labels.json")
    names = list(labels)
    pairs = to_winner_loser([labels[n] for n in names])
    ids = jnp.arange(len(names))
    key = jax.random.PRNGKey(a.seed)
    rows, t0 = [], time.time()
    for name, (acfg, grid) in CANDIDATES.items():
        adapter = make_adapt(acfg, pre.trainer.planner, pre.trainer.schedule)
        res = cross_validate(adapter, pre.params, data.diffused, pairs, ids, key, grid=grid, u_values=U_VALUES, n_folds=a.folds,
                             anchors=anchors if acfg.space == "simplex" else None)
        for r in res.table():
            rows.append({"candidate": name, **r})
            print(f"{name:<20} " + " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()), flush=True)
    best = max(rows, key=lambda r: (round(r["heldout_accuracy"], 9), r["heldout_loglik"]))
    doc = {"format": "ple_jax.efficacy.select/1", "run": str(run), "users": names, "folds": a.folds, "seed": a.seed,
           "candidates": {k: dataclasses.asdict(c) for k, (c, _) in CANDIDATES.items()}, "u_values": list(U_VALUES),
           "rows": rows, "best": best, "seconds": time.time() - t0, "device": str(jax.devices()[0]),
           "command": f"python experiments/efficacy/select_demo.py --run {a.run} --out {a.out} --folds {a.folds} --seed {a.seed}"}
    ckpt.write_json_atomic(a.out, doc)
    print("best:", best)


if __name__ == "__main__":
    main()
