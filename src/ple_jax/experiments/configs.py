"""The configs of the library's experiments (`ple_jax.experiments.stages`, `.ablate`, `.evaluate`, `.diagnose`, `.latent`,
`.steer`;
compare's, which needs the methods' configs, is in compare_config.py) and their input checks.

Kept apart from the experiments themselves, which import jax, MJX and every method: the CLI builds its flags from
these types (`ple-jax compare --help` loads only this module) and runs the experiment when the command runs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ple_jax.config import AdaptConfig, DiagnoseConfig, DiffusionConfig, ModelConfig, PretrainConfig, SampleConfig
from ple_jax.errors import require
from ple_jax.tasks import canonical_name

PRIORS = ("uniform", "gaussian", "fixed")
EVALUATE_METHODS = ("diffuser", "ple")
"""Methods `evaluate_checkpoint` evaluates from files; the other baselines are evaluated through the Python API
(ple_jax.evaluate.run_evaluation with the method's agent)."""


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


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """Evaluate a pretrained checkpoint on an MJX task (hopper, walker2d, halfcheetah, pointmass)."""

    checkpoint: Path
    task: str
    out: Path
    method: str = ""
    """'ple' (needs --ple) or 'diffuser' (the unadapted planner, ε(∅)); default: ple when --ple is given."""
    ple: Path | None = None
    users: tuple[str, ...] = ()
    """users of the PLE file to evaluate (default: all)"""
    episodes: int = 10
    """episodes per seed and user"""
    seeds: int = 1
    """number of seeds: first_seed, first_seed + 1, ..."""
    first_seed: int = 0
    n_steps: int = 0
    """env steps per episode (0: the task's time limit, 1000)"""
    replan_every: int = 1
    sample: SampleConfig = SampleConfig()
    chunk_episodes: int = 0
    """episode rows (seed × episode) per compiled call; 0: all at once"""
    reference_random: float | None = None
    """our own return for score 0 (with --reference-expert); default: D4RL's references"""
    reference_expert: float | None = None
    expert_policy: Path | None = None
    """behaviour-policy snapshot directory (ple_jax.behavior): measure random and expert returns on the same episodes"""
    n_query: int | None = None
    """recorded in the results (for score-vs-N_query plots)"""
    people_dataset: Path | None = None
    """users are simulated people (label/people.py, by name): also score each user's episodes with that person's
    own utility, its features standardised over this dataset's segments (as when they labelled)"""
    step: int | None = None
    """checkpoint step (default: latest)"""
    gif: Path | None = None
    """directory for GIFs of the first --gif-episodes episodes of every user"""
    gif_episodes: int = 1
    gif_every: int = 0
    """draw every k-th step (0: about 30 frames per simulated second)"""
    html: bool = False
    """also write brax's HTML viewer next to each GIF"""
    progress: bool = True


def check_evaluate(c: EvaluateConfig) -> str:
    """Checks of an evaluate config that need no files; returns the method name."""
    canonical_name(c.task)
    method = c.method or ("ple" if c.ple is not None else "diffuser")
    require(method in EVALUATE_METHODS, f"--method: unknown method {method!r}; known methods: {', '.join(EVALUATE_METHODS)} "
            "(other baselines: ple_jax.evaluate.run_evaluation with the method's agent)")
    require(method != "ple" or c.ple is not None, "--method ple needs --ple FILE (a PLE file from `ple-jax adapt`)")
    require(c.episodes >= 1 and c.seeds >= 1, f"--episodes and --seeds must be >= 1, got {c.episodes}, {c.seeds}")
    require(c.n_steps >= 0 and c.chunk_episodes >= 0, "--n-steps and --chunk-episodes must be >= 0")
    require(c.gif_episodes >= 1 and c.gif_every >= 0, "--gif-episodes must be >= 1 and --gif-every >= 0")
    require((c.reference_random is None) == (c.reference_expert is None), "give both --reference-random and --reference-expert, or neither")
    require(c.expert_policy is None or c.reference_random is None, "--expert-policy measures the reference: don't also give --reference-*")
    require(c.people_dataset is None or method == "ple", "--people-dataset scores a PLE file's users: give --ple")
    c.sample.validate()
    return method


@dataclasses.dataclass(frozen=True)
class DiagnoseRunConfig:
    """Does the planner use z, and does the inversion find a stable, predictive z (JSON + plot)."""

    checkpoint: Path
    dataset: Path
    out: Path
    labels: Path | None = None
    """a label file (ple_jax.labels/1); without it only the use-of-z check runs"""
    oracle_ple: Path | None = None
    """a PLE file whose z_w per user is the reference point (e.g. `ple-jax steer`'s oracle-ple.json)"""
    config: DiagnoseConfig = DiagnoseConfig()
    step: int | None = None


@dataclasses.dataclass(frozen=True)
class PretrainRunConfig:
    """Pretrain a PLE planner on a D4RL-layout dataset; a run dir with checkpoints resumes (`--run-dir R` alone: with its own config and dataset).

    Defaults not given on the command line or in --config-file come from the inputs (derived_defaults): for a new
    run, model.obs_dim and model.act_dim are the dataset's; when --run-dir holds checkpoints, the dataset, model,
    diffusion, pretrain, normalizer and seed are the run's own (a different one given is refused, except a new
    --pretrain.n-steps)."""

    run_dir: Path
    dataset: Path | None = None
    """a path or a d4rl:/minari:/ple: name; default: the run's own when --run-dir holds checkpoints"""
    model: ModelConfig = ModelConfig()
    """the planner; obs_dim and act_dim default to the dataset's (the run's own when resuming)"""
    diffusion: DiffusionConfig = DiffusionConfig()
    pretrain: PretrainConfig = PretrainConfig()
    normalizer: str = "cdf"
    """gaussian | cdf | limits: per-feature normalisation before diffusion (Diffuser's is cdf)"""
    seed: int = 0
    max_minutes: float | None = None
    """stop at the next chunk after this much wall time, with a checkpoint; rerun to continue"""
    progress: bool = True


@dataclasses.dataclass(frozen=True)
class AdaptRunConfig:
    """Preference inversion for every user of a label file, in one compiled call.

    Each user's random stream is keyed by a stable id of its name (data.labels.user_id), so a user's z does
    not change when other users are added to, removed from or reordered in the label file."""

    checkpoint: Path
    dataset: Path
    labels: Path
    out: Path
    adapt: AdaptConfig = AdaptConfig()
    max_users_per_call: int | None = None
    seed: int = 0
    # Users per resumable group: each finished group is saved under <out>.partial/ (atomic), and a
    # rerun of the same command after a crash skips the groups already done (results equal to float rounding).
    resume_group: int = 256
    allow_dataset_mismatch: bool = False
    """use a label file whose recorded dataset (its "dataset" fingerprint) is not --dataset"""
    progress: bool = True


@dataclasses.dataclass(frozen=True)
class SampleRunConfig:
    """Generate plans for users of a PLE file from start states of the dataset's episodes."""

    checkpoint: Path
    ple: Path
    dataset: Path
    out: Path
    users: tuple[str, ...] = ()
    n: int = 8
    sample: SampleConfig = SampleConfig()
    seed: int = 0
