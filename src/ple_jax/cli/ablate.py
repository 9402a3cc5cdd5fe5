"""`ple-jax ablate`: the paper's PLE ablations on one task — prior × adaptation seed × N_adapt in compiled
adaptation sweeps (adapt.sweep_adapt: grid points are rows of one program), then every adapted PLE pair
under every guidance weight u, all rows in ONE compiled rollout.

    ple-jax ablate --checkpoint runs/hopper-mr/pretrain --dataset runs/hopper-mr/hopper-medium-replay.hdf5 \
        --task hopper --teacher-queries 100 --n-query 50 --out results/ablate-hopper-mr

Rows are (prior, seed, n_adapt, u). The main grid is priors × seeds at --n-adapt with every u of --u;
--n-adapt-sweep adds (default prior, every seed, each N, the default u) rows. Every row is evaluated with the
same environment starts and the same sampling noise (the rollout's user id is 0 for all rows), so rows differ
only by their hyper-parameters (paired comparison). The d_e ablation needs one pretraining per d_e: run this
command on each checkpoint. --people scores every row with the label file's user as a simulated person (their own
utility of the executed episodes, as `compare --people`) instead of the return: how much one person's result
depends on the inversion's prior and seed, and whether the inversion loss tells the better rows apart.

Writes <out>/ablate.json (every row's episodes, summary and inverted z_w, z_l), <out>/ablate.md (tables: mean ± s.e. over seeds)
and <out>/ablate.png (score vs u per prior; score vs N_adapt).
"""

from __future__ import annotations

import dataclasses

from ple_jax.experiments.ablate import ablate
from ple_jax.experiments.configs import AblateConfig


@dataclasses.dataclass(frozen=True)
class Ablate(AblateConfig):
    """PLE ablations on one task: priors, seeds, N_adapt and u, in compiled sweeps; one table and one plot."""


def run_ablate(c: Ablate) -> dict:
    return ablate(c)


COMMANDS = {"ablate": (Ablate, run_ablate)}
