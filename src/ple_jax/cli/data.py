"""`ple-jax data build | info`: D4RL-style datasets from the behaviour policies (ple_jax.data.build)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Annotated, Union

import tyro
from ple_jax.data.build import BuildConfig, build_dataset, dataset_info
from ple_jax.errors import require


@dataclasses.dataclass(frozen=True)
class Build:
    """Build one of the 15 datasets {hopper,walker2d,halfcheetah}-{random,medium,medium-replay,medium-expert,expert}."""

    name: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="NAME")]
    """dataset name, e.g. hopper-medium-replay"""
    out: Path | None = None
    """output HDF5 file (default data/<name>.hdf5)"""
    seed: int = 0
    policies: Path | None = None
    """policy run directory (default experiments/behavior_policies/<task>); unused for random"""
    medium_policies: Path | None = None
    """a separate medium run for medium, medium-replay and medium-expert (default <task>-medium beside the
    default policies when --policies is not given and it exists)"""
    size: int | None = None
    """total transitions (default D4RL's: 1M, medium-expert 2M, medium-replay 402k/302k/202k)"""
    overwrite: bool = False
    num_envs: int | None = None
    """env slots stepped together (default 32 on CPU, 2048 on GPU; part of the dataset's identity)"""
    chunk_steps: int | None = None
    """env steps per compiled call (default 100 on CPU, 500 on GPU; part of the dataset's identity)"""
    episode_length: int = 1000
    """time limit per episode (D4RL and gymnasium: 1000)"""
    snapshot: tuple[str, ...] = ()
    """pin labels to snapshots, LABEL=NAME ..., e.g. --snapshot medium=step_000207872 expert=step_000806912 (medium |
    expert, space-separated after one flag): rebuild a dataset of record after its policy run was resumed"""
    progress: bool = True


@dataclasses.dataclass(frozen=True)
class Info:
    """Print the build summary (policy snapshots, sizes, mean return) stored in a built dataset; for any other
    D4RL-layout file (a `qd export`, D4RL's own), the counts and returns read from it and its provenance attrs."""

    path: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="FILE")]


def run_data(c: Build | Info) -> None:
    if isinstance(c, Info):
        doc = dataset_info(c.path)
        print(json.dumps(doc, indent=1, sort_keys=True))
        return
    out = c.out if c.out is not None else Path("data") / f"{c.name}.hdf5"
    cfg = BuildConfig.for_backend(num_envs=c.num_envs, chunk_steps=c.chunk_steps, episode_length=c.episode_length)
    bad = [p for p in c.snapshot if p.count("=") != 1 or not all(p.split("="))]
    require(not bad, f"--snapshot takes LABEL=NAME (e.g. expert=step_000806912), got {bad}")
    pins = dict(p.split("=") for p in c.snapshot)
    s = build_dataset(c.name, out, seed=c.seed, policies=c.policies, medium_policies=c.medium_policies, size=c.size, overwrite=c.overwrite,
                      config=cfg, progress=c.progress, snapshots=pins)
    mean = "n/a" if s["return_mean"] is None else f"{s['return_mean']:.1f}"
    score = "n/a" if s["normalized_score_d4rl"] is None else f"{s['normalized_score_d4rl']:.1f}"
    print(f"{s['name']}: {s['num_transitions']} transitions, {s['num_episodes']} episodes "
          f"({s['complete_episodes']} complete), mean return {mean} (D4RL-normalized {score}) -> {out}")


DataCommand = Union[Annotated[Build, tyro.conf.subcommand("build")], Annotated[Info, tyro.conf.subcommand("info")]]

COMMANDS = {"data": (DataCommand, run_data)}
