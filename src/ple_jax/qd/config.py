"""The MAP-Elites run's configuration (ple_jax.qd.map_elites), apart from the run so that `ple-jax qd --help` parses
it without loading MJX, the behaviour policies or QDax."""

from __future__ import annotations

import dataclasses

from ple_jax.errors import require


@dataclasses.dataclass(frozen=True)
class QDConfig:
    """iterations: MAP-Elites generations (batch_size offspring each) · grid: cells per descriptor axis ·
    episode_length: env steps per evaluation (gymnasium's limit: 1000) · policies / snapshot: the seed policy."""

    task: str = "walker2d"
    policies: str = ""
    """behaviour-policy directory (default: the checkout's experiments/behavior_policies/<task>)"""
    snapshot: str = "expert"
    iterations: int = 500
    batch_size: int = 256
    grid: int = 16
    episode_length: int = 1000
    init_sigma: float = 0.02
    iso_sigma: float = 0.005
    line_sigma: float = 0.05
    contact_height: float = 0.08
    """ankle height (m) below which a foot counts as touching the ground (flat foot: ≈ 0.05–0.06)"""
    checkpoint_every: int = 25
    seed: int = 0

    def validate(self) -> "QDConfig":
        require(self.task == "walker2d", f"qd: only walker2d has a gait descriptor (feet contact), got task {self.task!r}")
        require(self.iterations >= 0 and self.batch_size >= 1 and self.grid >= 2, "qd: iterations >= 0, batch_size >= 1, grid >= 2")
        require(self.episode_length >= 1 and self.checkpoint_every >= 1, "qd: episode_length and checkpoint_every must be >= 1")
        require(min(self.init_sigma, self.iso_sigma, self.line_sigma) >= 0, "qd: init_sigma, iso_sigma, line_sigma must be >= 0")
        require(self.contact_height > 0, f"qd: contact_height must be > 0, got {self.contact_height}")
        return self

    def identity(self) -> dict:
        """What a resumed run must share with the checkpoint (iterations and checkpoint_every may change)."""
        d = dataclasses.asdict(self)
        for k in ("iterations", "checkpoint_every"):
            d.pop(k)
        return d
