"""Oracle and label-mean PLE files for a real task's positive control: can *any* z steer this planner to a higher
return? (The question the demo's oracle arm answers, asked of a D4RL-layout dataset.)

    python experiments/efficacy/oracle_ple.py --checkpoint runs/R/pretrain --dataset F.hdf5 --teacher-seed 0 --out DIR
    ple-jax evaluate --checkpoint runs/R/pretrain --task hopper --ple DIR/oracle.json ...   # then each file closed loop

Writes DIR/oracle.json with users
  top-decile: z_w = mean f(τ_full) of the episodes in the top 10 % by return, z_l = that of the bottom 10 %;
  top-half:   the same for the upper and lower halves;
and DIR/label-mean.json: `teacher`, z_w / z_l = mean f(τ_full) of the episodes of the scripted teacher's winners /
losers (ple_jax.adapt.label_mean_ple; the labels `ple-jax compare --teacher-seed S --n-query N` draws). The oracle
sees returns (it is an upper reference, never a method); the label-mean sees only the labels.
With --prior-draws N, also DIR/prior.json: users prior-00 … with z_w = z_l = f(τ_full) of N dataset episodes drawn
uniformly without replacement (--prior-seed): a planner that imitates its data samples z from the data's own
embeddings instead of conditioning on ε(∅); it sees neither labels nor returns. Evaluate it at u 0 (z_l unused).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ple_jax.adapt import label_mean_ple
from ple_jax.adapt.io import write_ple
from ple_jax.data.episodes import dataset_identity
from ple_jax.data.labels import to_winner_loser
from ple_jax.experiments.teacher import load_teacher_run, teacher_arguments


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    teacher_arguments(ap)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--prior-draws", type=int, default=0, help="also prior.json: this many dataset episodes' z (0: none)")
    ap.add_argument("--prior-seed", type=int, default=0)
    a = ap.parse_args()
    run = load_teacher_run(a)
    pre, episodes, anchors = run.pre, run.episodes, np.asarray(run.anchors)  # anchors [E, d_e]
    returns = np.asarray((episodes.rewards * episodes.mask).sum(-1))  # [E]
    order = np.argsort(returns)
    e = len(order)
    groups = {"top-decile": (order[-max(1, e // 10):], order[: max(1, e // 10)]), "top-half": (order[e // 2:], order[: e // 2])}
    names = list(groups)
    z_w = np.stack([anchors[w].mean(0) for w, _ in groups.values()])
    z_l = np.stack([anchors[l].mean(0) for _, l in groups.values()])
    a.out.mkdir(parents=True, exist_ok=True)
    ident = {"path": str(a.dataset), **dataset_identity(episodes)}
    write_ple(a.out / "oracle.json", a.checkpoint, pre.step, "returns (oracle)", {"kind": "oracle: mean f(τ_full) by return"}, 0, names,
              z_w, z_l, np.zeros(len(names)), dataset=ident)
    labels = run.labels
    lw, ll = label_mean_ple(anchors, to_winner_loser([labels]))
    write_ple(a.out / "label-mean.json", a.checkpoint, pre.step, f"scripted teacher seed {a.teacher_seed}, {a.n_query} pairs",
              {"kind": "label-mean"}, a.teacher_seed, ["teacher"], lw, ll, np.zeros(1), dataset=ident)
    if a.prior_draws:
        pick = np.random.default_rng(a.prior_seed).choice(e, size=min(a.prior_draws, e), replace=False)
        write_ple(a.out / "prior.json", a.checkpoint, pre.step, "none (the dataset's embeddings)",
                  {"kind": f"prior: f(τ_full) of {pick.size} episodes drawn uniformly, seed {a.prior_seed}", "episodes": pick.tolist(),
                   "episode_returns": returns[pick].tolist(), "dataset_return_median": float(np.median(returns))},
                  a.prior_seed, [f"prior-{i:02d}" for i in range(pick.size)], anchors[pick], anchors[pick], np.zeros(pick.size), dataset=ident)
        print(f"prior: {pick.size} episodes, their mean return {returns[pick].mean():.0f} (dataset {returns.mean():.0f})")
    for n, i in zip(names, range(len(names))):
        print(f"{n}: returns of z_w's episodes {returns[groups[n][0]].mean():.0f}, z_l's {returns[groups[n][1]].mean():.0f}")
    print(f"wrote {a.out / 'oracle.json'} and {a.out / 'label-mean.json'}")


if __name__ == "__main__":
    main()
