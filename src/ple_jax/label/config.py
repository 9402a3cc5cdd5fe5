"""The labelling app's config and its built-in survey methods (kept apart from backend.py, which loads the planner:
`ple-jax label --help` imports only this module)."""

from __future__ import annotations

import dataclasses
from typing import Callable

from ple_jax.config import AdaptConfig, SampleConfig
from ple_jax.errors import require

# Built-in survey methods: name -> (u, v) of the guidance formula per row, sharing one compiled sampler.
# PLE uses the person's (z_w, z_l) and the app's SampleConfig; the unadapted Diffuser is ε(∅) (u = 0,
# v = −1, evaluate.unadapted_weights). Any other name is a diffusion method of ple_jax.baselines
# (guided, dpo, lora), adapted on the person's labels at their first survey item after each adaptation.
METHODS: dict[str, Callable[[SampleConfig], tuple[float, float]]] = {
    "ple": lambda s: (float(s.u), float(s.v)),
    "diffuser": lambda s: (0.0, -1.0),
}
BASELINES = ("guided", "dpo", "lora")


@dataclasses.dataclass(frozen=True)
class AppConfig:
    """pairs: query pairs per person · segment_length: steps each side of a pair shows (None: the planner's
    horizon H; at least H: adaptation uses its ⌊L/H⌋ H-step windows, store.segment_windows; Preference
    Transformer's people saw 100) · show: trajectories generated after "adapt" · chain: plans chained end to
    start into each shown trajectory (chain·(H−1)+1 frames) · methods: the survey's blind options · max_text:
    longest criterion accepted (characters)."""

    pairs: int = 100
    segment_length: int | None = None
    adapt: AdaptConfig = AdaptConfig(n_steps=200, batch_size=16, chunk_size=50, lr=2e-2)
    sample: SampleConfig = SampleConfig(n_steps=10, u=0.02, v=1.0)
    show: int = 4
    chain: int = 4
    methods: tuple[str, ...] = ("ple", "diffuser")
    seed: int = 0
    max_text: int = 4000

    def validate(self) -> "AppConfig":
        require(self.pairs > 0, f"pairs must be > 0, got {self.pairs}")
        require(self.segment_length is None or self.segment_length > 0, f"segment_length must be > 0, got {self.segment_length}")
        require(self.show > 0 and self.chain > 0, f"show and chain must be > 0, got {self.show}, {self.chain}")
        known = tuple(METHODS) + BASELINES
        unknown = [m for m in self.methods if m not in known]
        require(not unknown and len(set(self.methods)) == len(self.methods) >= 2 and "ple" in self.methods,
                f"methods must be 'ple' and ≥ 1 other of {list(known)}, each once, got {list(self.methods)}")
        require(self.max_text > 0, f"max_text must be > 0, got {self.max_text}")
        self.adapt.validate()
        self.sample.validate()
        return self
