"""`ple-jax diagnose`: why a PLE does or does not move a planner (analysis/diagnose.py) — does the planner read z
(matched vs shuffled vs null context, per range of the diffusion step), and does the inversion find a stable,
predictive z (restart spread, distance to the label-mean estimate and to an oracle PLE, held-out label accuracy).

    ple-jax diagnose --checkpoint runs/demo/pretrain --dataset runs/demo/cache/pointmass-*.hdf5 --labels runs/demo/labels.json \
        --out runs/diagnose --config.adapt.objective contrastive --config.adapt.space simplex --config.adapt.lr 0.1

Writes <out>/diagnose.json and <out>/diagnose.png.
"""

from __future__ import annotations

import dataclasses

from ple_jax.experiments.configs import DiagnoseRunConfig
from ple_jax.experiments.diagnose import diagnose_run


@dataclasses.dataclass(frozen=True)
class Diagnose(DiagnoseRunConfig):
    """Does the planner use z, and does the inversion find a stable, predictive z (JSON + plot)."""


def run_diagnose(c: Diagnose) -> dict:
    return diagnose_run(c)


COMMANDS = {"diagnose": (Diagnose, run_diagnose)}
