"""`ple-jax qd train | export | prune`: quality-diversity Walker2d gaits (QDax MAP-Elites over the SAC walker
policy, ple_jax.qd.map_elites) and their D4RL-layout dataset for the human-preference experiment.

    ple-jax qd train --run runs/qd-walker --iterations 500 --batch-size 256    # GPU: minutes; resumes
    ple-jax qd export --run runs/qd-walker --out data/walker2d-qd.hdf5 --episodes 800
    ple-jax qd prune --run runs/qd-walker --out experiments/qd_walker_elites   # only the exported elites: commit it
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Annotated, ClassVar, Union

import tyro

from ple_jax.checkpoint import write_json_atomic
from ple_jax.qd.config import QDConfig
from ple_jax.qd.map_elites import export_dataset, load_repertoire, plot_coverage, prune_repertoire, train_qd


@dataclasses.dataclass(frozen=True)
class Train:
    """Run (or resume) MAP-Elites; writes <run>/checkpoints, metrics.jsonl, coverage.png, summary.json."""

    OUTPUT_FIELDS: ClassVar[tuple[str, ...]] = ("run",)  # --run is this command's output folder (export's is an input)
    run: Path
    qd: QDConfig = QDConfig()
    max_minutes: float | None = None
    """stop cleanly (checkpoint, coverage plot, summary) after this many minutes; a rerun continues"""
    progress: bool = True


@dataclasses.dataclass(frozen=True)
class Export:
    """Roll the repertoire's elites out into a D4RL-layout HDF5 (infos/cell, infos/descriptor per step)."""

    run: Path
    out: Path
    episodes: int = 800
    min_return: float | None = None
    """elites below this return are left out (default: the median filled cell's return)"""
    seed: int = 0
    chunk_episodes: int = 1024
    """episodes rolled out per compiled call (≈ 0.2 MB of host memory per 1000-step episode)"""


@dataclasses.dataclass(frozen=True)
class Prune:
    """Copy the repertoire keeping only the genotypes `export` rolls out (the rest zeroed; fitnesses and
    descriptors kept, so `export` and the coverage plot of the copy equal the full run's)."""

    run: Path
    out: Path
    min_return: float | None = None
    """the export's floor (default: the median filled cell's return); the copy can't export below it"""


def run_qd(c: Train | Export | Prune) -> None:
    if isinstance(c, Prune):
        print(json.dumps(prune_repertoire(c.run, c.out, c.min_return)))
        return

    if isinstance(c, Train):
        s = train_qd(c.qd, c.run, progress=c.progress, max_minutes=c.max_minutes)
        payload, cfg, it = load_repertoire(c.run)
        plot_coverage(payload, cfg, Path(c.run) / "coverage.png", f"MAP-Elites walker2d, iteration {it}: {s['filled']}/{s['cells']} cells")
        write_json_atomic(Path(c.run) / "summary.json", {**s, "iteration": it})
        print(json.dumps({**s, "iteration": it}))
        return
    s = export_dataset(c.run, c.out, episodes=c.episodes, min_return=c.min_return, seed=c.seed, chunk_episodes=c.chunk_episodes)
    print(f"{s['episodes']} episodes from {s['elites']} elites (return ≥ {s['min_return']:.1f}): mean return {s['return_mean']:.1f} "
          f"± {s['return_std']:.1f}, {s['transitions']} transitions -> {s['out']}")


QDCommand = Union[Annotated[Train, tyro.conf.subcommand("train")], Annotated[Export, tyro.conf.subcommand("export")],
                  Annotated[Prune, tyro.conf.subcommand("prune")]]
COMMANDS = {"qd": (QDCommand, run_qd)}
