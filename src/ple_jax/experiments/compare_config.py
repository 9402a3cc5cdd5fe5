"""The config of `ple_jax.experiments.compare` and its input checks (apart from configs.py: it needs every method's config,
and so imports the baselines; `ple-jax compare --help` loads this module, not the experiment)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ple_jax.baselines.dpo import DPOConfig
from ple_jax.baselines.iql import IQLConfig
from ple_jax.baselines.preference_transformer import PTConfig
from ple_jax.baselines.registry import METHOD_NAMES
from ple_jax.baselines.reward_model import GuidanceConfig, RewardConfig
from ple_jax.config import AdaptConfig, SampleConfig
from ple_jax.errors import require
from ple_jax.tasks import canonical_name


@dataclasses.dataclass(frozen=True)
class CompareConfig:
    """Run every method on one task and N_query and print one table (normalized score, cost per user)."""

    checkpoint: Path
    dataset: Path
    task: str
    out: Path
    labels: Path | None = None
    """label file (ple_jax.labels/1) over --dataset; or use --teacher-queries"""
    teacher_queries: int = 0
    """without --labels: N pairs from PT's scripted teacher (true rewards; one user 'teacher')"""
    teacher_seed: int = 0
    n_query: int = 0
    """use the first N pairs of every user (nested subsets); 0: all"""
    users: tuple[str, ...] = ()
    """users of the label file (default: all)"""
    allow_dataset_mismatch: bool = False
    """use a label file whose recorded dataset (its "dataset" fingerprint) is not --dataset"""
    methods: tuple[str, ...] = METHOD_NAMES
    n_adapt: int = 5000
    """updates for ple, guided, dpo and lora (the paper's N_adapt; `ple-jax adapt` defaults to 500 for interactive use)"""
    episodes: int = 10
    """evaluation episodes per seed and user"""
    seeds: int = 1
    n_steps: int = 0
    """env steps per episode (0: the task's time limit)"""
    replan_every: int = 1
    chunk_episodes: int = 0
    sample: SampleConfig = SampleConfig()
    """sampling of every diffusion method (u, v: PLE's guidance)"""
    adapt: AdaptConfig = AdaptConfig()
    reward: RewardConfig = RewardConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    dpo: DPOConfig = DPOConfig()
    lora: DPOConfig = DPOConfig(lr=1e-4)
    lora_rank: int = 8
    pt: PTConfig = PTConfig()
    """Preference Transformer (obs/act sizes and query length are taken from the data and labels)"""
    iql: IQLConfig = IQLConfig()
    iql_steps: int = 100_000
    """IQL updates (PT and IQL train 1e6; fewer by default here, recorded in the table)"""
    reference_random: float | None = None
    reference_expert: float | None = None
    step: int | None = None
    """checkpoint step (default: latest)"""
    people: bool = False
    """users of --labels are simulated people (label/people.py, by name): also score each user's executed
    episodes with that person's own utility (closed loop; the 'people_utility' of each row)"""
    seed: int = 0
    """evaluation seed (start states and sampling noise); also the adaptation seed unless --adapt-seed"""
    adapt_seed: int | None = None
    """seed of every method's adaptation (PLE's z initialisation, minibatches); default --seed"""
    progress: bool = True


def check_compare(c: CompareConfig) -> None:
    """Every check of a compare config that needs no file (bad input stops here, before any work)."""
    canonical_name(c.task)
    unknown = [m for m in c.methods if m not in METHOD_NAMES]
    require(not unknown, f"--methods: unknown {unknown}; known methods: {', '.join(METHOD_NAMES)}")
    require(len(c.methods) > 0 and len(set(c.methods)) == len(c.methods), f"--methods must be distinct and non-empty, got {c.methods}")
    require((c.labels is None) != (c.teacher_queries == 0), "give exactly one of --labels FILE or --teacher-queries N")
    require(c.teacher_queries >= 0 and c.n_query >= 0, "--teacher-queries and --n-query must be >= 0")
    require(c.n_adapt > 0 and c.iql_steps > 0, "--n-adapt and --iql-steps must be > 0")
    require(c.episodes >= 1 and c.seeds >= 1 and c.n_steps >= 0, "--episodes, --seeds must be >= 1 and --n-steps >= 0")
    require((c.reference_random is None) == (c.reference_expert is None), "give both --reference-random and --reference-expert, or neither")
    require(c.iql_steps <= c.iql.chunk_size or c.iql_steps % c.iql.chunk_size == 0,
            f"--iql-steps={c.iql_steps} must be a multiple of --iql.chunk-size={c.iql.chunk_size} (or at most one chunk)")
    require(c.pt.n_steps <= c.pt.chunk_size or c.pt.n_steps % c.pt.chunk_size == 0,
            f"--pt.n-steps={c.pt.n_steps} must be a multiple of --pt.chunk-size={c.pt.chunk_size} (or at most one chunk)")
    c.sample.validate()
