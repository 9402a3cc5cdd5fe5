"""Inversion restarts for one teacher: R adaptations of the same labels that differ only by their minibatch
keys (rows with RowHyper seeds 0..R-1; seed 0 is the plain run), each scored on the labels it was fitted to
(mean log-likelihood σ(β M(u)) and accuracy, `pair_margins` with shared draws; --score: other runs' z scored with
the same draws) and placed against an oracle
z (distance to the top-decile episodes' mean embedding). Does the labels' likelihood pick the restart that
lands where the preference is? Nothing here sees a return.

    python experiments/efficacy/restarts.py --checkpoint runs/gpu/hopper-me-582k/pretrain \
        --dataset runs/gpu/hopper-me-582k/hopper-medium-expert.hdf5 --teacher-seed 1 --seed 1 \
        --select experiments/results/efficacy/hopper-medium-expert-gpu-582k/select-seed1.json \
        --oracle experiments/results/efficacy/hopper-medium-expert-gpu-582k/oracle-seed0-v0/oracle.json \
        --restarts 8 --out experiments/results/efficacy/hopper-medium-expert-gpu-582k/restarts-seed1.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax import checkpoint as ckpt
from ple_jax.adapt import adapt_users, label_loglik, make_adapt, pair_margins
from ple_jax.adapt.inversion import default_hyper
from ple_jax.data.labels import to_winner_loser, user_ids
from ple_jax.demo.run import CONTRASTIVE_ADAPT
from ple_jax.experiments.teacher import load_teacher_run, teacher_arguments


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    teacher_arguments(ap)
    ap.add_argument("--seed", type=int, default=0, help="the adaptation key (compare's --seed)")
    ap.add_argument("--select", required=True, help="select_hparams.py's file: its best β and u")
    ap.add_argument("--oracle", help="oracle_ple.py's oracle.json (the top-decile z)")
    ap.add_argument("--restarts", type=int, default=8, help="0: only score the --score files")
    ap.add_argument("--n-adapt", type=int, default=1000)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--draws", type=int, default=64, help="(k, ε) draws per pair for the likelihood")
    ap.add_argument("--score", nargs="*", default=[], help="PLE files (e.g. a compare's adapted-ple.json) whose z are scored beside the restarts")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    best = json.loads(open(a.select).read())["best"]
    beta, u = float(best["beta"]), float(best["u"])
    run = load_teacher_run(a)
    pre, labels, data, anchors = run.pre, run.labels, run.prepared, run.anchors
    cfg = CONTRASTIVE_ADAPT.replace(n_steps=a.n_adapt, batch_size=a.batch_size, chunk_size=100, beta=beta)
    adapter = make_adapt(cfg, pre.trainer.planner, pre.trainer.schedule)
    one = to_winner_loser([labels])
    r = a.restarts
    tile = lambda x: jnp.tile(jnp.asarray(x), (r,) + (1,) * (jnp.ndim(x) - 1))
    rows = jax.tree_util.tree_map(tile, one)
    hyper = default_hyper(cfg, r).replace(seed=np.arange(r, dtype=np.int32))
    t0 = time.time()
    if r:
        state, hist = adapt_users(adapter, pre.params, data.diffused, rows, tile(jnp.asarray(user_ids(["teacher"]))),
                                  jax.random.PRNGKey(a.seed), hyper=hyper, anchors=anchors, progress=False)
        z_w_r, z_l_r, final = np.asarray(state.z_w), np.asarray(state.z_l), np.asarray(hist[-1]).tolist()
    else:  # --restarts 0: only score the --score files
        z_w_r = z_l_r = np.zeros((0, adapter.d_e), np.float32)
        final = []
    extra = [next(iter(json.loads(open(f).read())["users"].values())) for f in a.score]  # each file's one user
    z_w = np.concatenate([z_w_r] + [np.asarray(e["z_w"], np.float32)[None] for e in extra])
    z_l = np.concatenate([z_l_r] + [np.asarray(e["z_l"], np.float32)[None] for e in extra])
    n_rows = r + len(extra)
    scored = jax.tree_util.tree_map(lambda x: jnp.tile(jnp.asarray(x), (n_rows,) + (1,) * (jnp.ndim(x) - 1)), one)
    d_w, d_l = pair_margins(adapter, pre.params, data.diffused, scored, z_w, z_l, jax.random.PRNGKey(10_000 + a.seed), a.draws)
    valid = np.asarray(scored.valid, bool)
    loglik = label_loglik(d_w, d_l, valid, u, beta)  # what compare's restarts choose by
    acc = np.where(valid, (1.0 + u) * d_w - u * d_l > 0, False).sum(1) / valid.sum(1)
    out = {"format": "ple_jax.efficacy.restarts/1", "beta": beta, "u": u, "n_adapt": a.n_adapt, "restarts": r,
           "label_loglik": loglik.tolist(), "label_accuracy": acc.tolist(), "final_loss": final,
           "rows": [f"restart {i}" for i in range(r)] + list(a.score), "z_w": z_w.tolist(), "z_l": z_l.tolist(),
           "best_restart_by_loglik": int(np.argmax(loglik[:r])) if r else None,
           "seconds": round(time.time() - t0, 1), "device": str(jax.devices()[0]),
           "command": "python experiments/efficacy/restarts.py " + " ".join(sys.argv[1:])}
    if a.oracle:
        o = json.loads(open(a.oracle).read())["users"]["top-decile"]
        out["z_w_to_top_decile"] = np.linalg.norm(z_w - np.asarray(o["z_w"]), axis=1).tolist()
        out["z_w_to_bottom_decile"] = np.linalg.norm(z_w - np.asarray(o["z_l"]), axis=1).tolist()
    ckpt.write_json_atomic(a.out, out)
    for i, name in enumerate(out["rows"]):
        print(f"{name}: loglik {loglik[i]:.4f} acc {acc[i]:.2f}" + (f"  to top {out['z_w_to_top_decile'][i]:.2f}" if a.oracle else ""))


if __name__ == "__main__":
    main()
