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

from ple_jax.experiments.configs import LatentConfig, SteerPeopleConfig
from ple_jax.experiments.latent import latent
from ple_jax.experiments.steer import steer


@dataclasses.dataclass(frozen=True)
class Latent(LatentConfig):
    """t-SNE of f(τ_full) over dataset episodes coloured by normalized score, with probe numbers."""


def run_latent(c: Latent) -> dict:
    return latent(c)


@dataclasses.dataclass(frozen=True)
class Steer(SteerPeopleConfig):
    """How far z can steer the planner toward each simulated person (analysis/steer.py): plans under f(τ_full) of
    the episodes the person rates highest / lowest, the person's inverted PLE, a PLE inverted from clean pairs
    (written as <out>/clean-pairs.json) and the unadapted planner; <out>/oracle-ple.json holds each person's best
    episode's z as a PLE file."""


def run_steer(c: Steer) -> dict:
    return steer(c)


COMMANDS = {"latent": (Latent, run_latent), "steer": (Steer, run_steer)}
