"""`ple-jax evaluate`: normalized scores of a pretrained planner (unadapted, or with users' PLE pairs)
in MJX, all episodes × seeds × users in one compiled rollout; results JSON, optional GIFs of episodes.

    ple-jax evaluate --checkpoint runs/hopper-mr --task hopper --episodes 100 --seeds 5 --out results.json
    ple-jax evaluate --checkpoint runs/hopper-mr --task hopper --ple ple.json --users alice bob \
        --replan-every 1 --sample.n-steps 20 --out ple.json --gif gifs/
"""

from __future__ import annotations

import dataclasses

from ple_jax.experiments.configs import EvaluateConfig
from ple_jax.experiments.evaluate import evaluate_checkpoint


@dataclasses.dataclass(frozen=True)
class Evaluate(EvaluateConfig):
    """Evaluate a pretrained checkpoint on an MJX task (hopper, walker2d, halfcheetah, pointmass)."""


def run_evaluate(c: Evaluate) -> dict:
    return evaluate_checkpoint(c)


COMMANDS = {"evaluate": (Evaluate, run_evaluate)}
