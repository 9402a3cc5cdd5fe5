"""`ple-jax compare`: every method of the paper (PLE and its baselines) on one task and N_query, with the
same pretrained planner, the same labels and the same evaluation; one table.

    ple-jax compare --checkpoint runs/hopper-mr --dataset data/hopper-medium-replay.hdf5 \
        --labels labels.json --task hopper --n-query 50 --out results/compare-hopper-mr-50
    ple-jax compare ... --teacher-queries 100     # no label file: PT's scripted teacher on the dataset's rewards

Per method: adapt all users (baselines.METHODS, one compiled program per method), roll every user out
(evaluate.run_evaluation, all users × seeds × episodes in one program), and report normalized score,
adaptation wall time (total, first chunk incl. compilation, steady seconds per update), trainable
parameters per user, bytes kept per user and an estimate of the training-state bytes per user.
Writes <out>/compare.json, <out>/compare.md and <out>/results/<method>.json (evaluate's results format); with
ple among the methods also <out>/adapted-ple.json, the inverted z_w, z_l per user (a PLE file: `ple-jax evaluate
--ple`, `sample`, `label` take it). --adapt-seed draws the adaptation apart from the evaluation episodes (--seed).
"""

from __future__ import annotations

import dataclasses

from ple_jax.experiments.compare import compare
from ple_jax.experiments.compare_config import CompareConfig


@dataclasses.dataclass(frozen=True)
class Compare(CompareConfig):
    """Run every method on one task and N_query and print one table (normalized score, cost per user)."""


def run_compare(c: Compare) -> dict:
    return compare(c)


COMMANDS = {"compare": (Compare, run_compare)}
