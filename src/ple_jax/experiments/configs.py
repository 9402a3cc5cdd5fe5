"""The configs of the library's experiments (`ple_jax.experiments.compare`, `.ablate`, `.latent`) and their input checks.

Kept apart from the experiments themselves, which import jax, MJX and every method: the CLI builds its flags from
these types (`ple-jax compare --help` loads only this module) and runs the experiment when the command runs.
"""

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

PRIORS = ("uniform", "gaussian", "fixed")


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


@dataclasses.dataclass(frozen=True)
class AblateConfig:
    """PLE ablations on one task: priors, seeds, N_adapt and u, in compiled sweeps; one table and one plot."""

    checkpoint: Path
    dataset: Path
    task: str
    out: Path
    labels: Path | None = None
    """label file (ple_jax.labels/1) over --dataset with ONE user (--users picks it); or use --teacher-queries"""
    users: tuple[str, ...] = ()
    allow_dataset_mismatch: bool = False
    """use a label file whose recorded dataset (its "dataset" fingerprint) is not --dataset"""
    teacher_queries: int = 0
    teacher_seed: int = 0
    n_query: int = 0
    """use the first N pairs (0: all)"""
    priors: tuple[str, ...] = PRIORS
    seeds: int = 2
    """adaptation seeds per grid point"""
    n_adapt: int = 5000
    """updates per row (the paper's N_adapt; `ple-jax adapt` defaults to 500 for interactive use)"""
    n_adapt_sweep: tuple[int, ...] = ()
    """extra N_adapt values, run with the default prior (--adapt.prior) and u (--sample.u)"""
    u: tuple[float, ...] = (0.0, 0.01, 0.02, 0.05, 0.1)
    """guidance weights u of the winner/loser formula (v from --sample.v)"""
    loss_batches: int = 16
    """minibatches (of --adapt.batch-size pairs) on which every row's final PLE pair is scored (paired_loss)"""
    episodes: int = 10
    eval_seed: int = 0
    n_steps: int = 0
    """env steps per episode (0: the task's time limit)"""
    replan_every: int = 1
    chunk_episodes: int = 0
    adapt: AdaptConfig = AdaptConfig()
    sample: SampleConfig = SampleConfig()
    reference_random: float | None = None
    reference_expert: float | None = None
    step: int | None = None
    people: bool = False
    """the user of --labels is a simulated person (label/people.py, by name): score rows by their own utility"""
    seed: int = 0
    progress: bool = True


def check_ablate(c: AblateConfig) -> None:
    """Every check of an ablate config that needs no file (bad input stops here, before any work)."""
    canonical_name(c.task)
    require((c.labels is None) != (c.teacher_queries == 0), "give exactly one of --labels FILE or --teacher-queries N")
    require(not c.people or c.labels is not None, "--people needs --labels from simulated people (e.g. `ple-jax label-export` of a label-simulate run)")
    unknown = [p for p in c.priors if p not in PRIORS]
    require(not unknown and len(c.priors) > 0 and len(set(c.priors)) == len(c.priors), f"--priors must be distinct names of {PRIORS}, got {list(c.priors)}")
    require(c.seeds >= 1 and c.n_adapt >= 1 and all(n >= 1 for n in c.n_adapt_sweep), "--seeds, --n-adapt and --n-adapt-sweep values must be >= 1")
    require(len(c.u) > 0 and all(u >= 0 for u in c.u), f"--u must be non-empty and >= 0, got {list(c.u)}")
    require(c.loss_batches >= 1, f"--loss-batches must be >= 1, got {c.loss_batches}")
    require(c.episodes >= 1 and c.n_steps >= 0 and c.chunk_episodes >= 0, "--episodes must be >= 1, --n-steps and --chunk-episodes >= 0")
    require((c.reference_random is None) == (c.reference_expert is None), "give both --reference-random and --reference-expert, or neither")
    c.adapt.replace(n_steps=c.n_adapt).validate()
    c.sample.validate()


@dataclasses.dataclass(frozen=True)
class LatentConfig:
    """t-SNE of f(τ_full) over dataset episodes coloured by normalized score, with probe numbers."""

    checkpoint: Path
    dataset: Path
    out: Path
    task: str = "auto"
    """for the score reference: hopper | walker2d | halfcheetah; auto: from the dataset's file name"""
    max_episodes: int = 1000
    """episodes drawn (without replacement) when the dataset has more"""
    min_length: int = 0
    """skip episodes shorter than this (0: the checkpoint's horizon)"""
    perplexity: float = 30.0
    neighbours: int = 10
    seed: int = 0
    reference_random: float | None = None
    reference_expert: float | None = None
    step: int | None = None
    loss_batches: int = 16
    """minibatches (32 pairs each) of the conditioning-sensitivity check"""
    use_of_z_segments: int = 256
    """dataset segments per k bucket of the use-of-z check (matched z vs a shuffled z vs ε(∅); ple-jax diagnose's)"""


@dataclasses.dataclass(frozen=True)
class SteerPeopleConfig:
    """How far z can steer the planner toward each simulated person (analysis/steer.py): plans under f(τ_full) of
    the episodes the person rates highest / lowest, the person's inverted PLE, a PLE inverted from clean pairs
    (written as <out>/clean-pairs.json) and the unadapted planner; <out>/oracle-ple.json holds each person's best
    episode's z as a PLE file."""

    checkpoint: Path
    dataset: Path
    labels: Path
    """simulated people's labels (`ple-jax label-export` of a label-simulate run); user names are people's names"""
    out: Path
    task: str = "auto"
    """the people's panel: walker2d | hopper | halfcheetah | pointmass; auto: from the dataset's file name"""
    top: int = 8
    plans: int = 128
    chain: int = 4
    seed: int = 0
    step: int | None = None
    sample: SampleConfig = SampleConfig(n_steps=10, u=0.02, v=1.0)
    adapt: AdaptConfig = AdaptConfig(n_steps=300, batch_size=16, chunk_size=100, lr=2e-2)
    u_values: tuple[float, ...] = ()
    """extra PLE conditions at these loser weights u (the same inverted z's and v)"""
