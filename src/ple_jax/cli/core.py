"""`ple-jax pretrain | adapt | sample`: the three stages on files (see the package docstring for formats)."""

from __future__ import annotations

import dataclasses

from ple_jax.data.sources import dataset_dims
from ple_jax.experiments.configs import AdaptRunConfig, PretrainRunConfig, SampleRunConfig
from ple_jax.experiments.stages import adapt_from_files, pretrain_from_files, sample_from_files
from ple_jax.pretrain import run_meta, stored_dataset


@dataclasses.dataclass(frozen=True)
class Pretrain(PretrainRunConfig):
    """Pretrain a PLE planner on a D4RL-layout dataset; a run dir with checkpoints resumes (`--run-dir R` alone: with its own config and dataset).

    Defaults not given on the command line or in --config-file come from the inputs (derived_defaults): for a new
    run, model.obs_dim and model.act_dim are the dataset's; when --run-dir holds checkpoints, the dataset, model,
    diffusion, pretrain, normalizer and seed are the run's own (a different one given is refused, except a new
    --pretrain.n-steps)."""

    def derived_defaults(self) -> dict:
        """Defaults read from the inputs, under the command line and the config file (ple_jax.cli's second parse):
        the stored run's config and dataset when run_dir holds checkpoints, else the dataset's model sizes."""
        meta = run_meta(self.run_dir)
        if meta is not None:
            out = {part: meta[part] for part in ("model", "diffusion", "pretrain") if isinstance(meta.get(part), dict)}
            out["normalizer"] = meta.get("normalizer", {}).get("kind", self.normalizer)
            run = meta.get("run") or {}
            if isinstance(run.get("seed"), int):
                out["seed"] = run["seed"]
            dataset = stored_dataset(meta)
            if dataset is not None:
                out["dataset"] = dataset
            return out
        dims = dataset_dims(self.dataset) if self.dataset is not None else None
        return {} if dims is None else {"model": {"obs_dim": dims[0], "act_dim": dims[1]}}


@dataclasses.dataclass(frozen=True)
class Adapt(AdaptRunConfig):
    """Preference inversion for every user of a label file, in one compiled call.

    Each user's random stream is keyed by a stable id of its name (data.labels.user_id), so a user's z does
    not change when other users are added to, removed from or reordered in the label file."""


@dataclasses.dataclass(frozen=True)
class Sample(SampleRunConfig):
    """Generate plans for users of a PLE file from start states of the dataset's episodes."""


def run_pretrain(c: Pretrain) -> None:
    pretrain_from_files(c)


def run_adapt(c: Adapt) -> None:
    adapt_from_files(c)


def run_sample(c: Sample) -> None:
    sample_from_files(c)


COMMANDS = {"pretrain": (Pretrain, run_pretrain), "adapt": (Adapt, run_adapt), "sample": (Sample, run_sample)}
