"""Typed, frozen configs. Sizes and counts are static (pytree_node=False); continuous
hyper-parameters (learning rates, dropout, guidance weights) are traced so a sweep over them is a vmap.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Literal

from flax import struct

from ple_jax.errors import require


@struct.dataclass
class ModelConfig:
    """Temporal U-Net + PLE encoder + inverse dynamics.

    variant: 'states' diffuses [H, S] and reads actions from the inverse-dynamics MLP (Decision
    Diffuser, default); 'joint' diffuses [H, S + A] and takes the plan's first action (Diffuser).
    encoder_features: what f pools over τ_full's steps. 'linear' (the paper): the normalised
    [s ‖ a] itself, so z sees only first moments (mean state and action); 'quadratic' (our
    extension): [s ‖ a] and every product of two of its entries, so z also sees correlations such as
    v_x·a_y − v_y·a_x (turning sense), which two circles of opposite sense share no first moment of.
    conditioning: how the [time ‖ context] embedding enters each residual block: 'add' (Diffuser: a shift)
    or 'film' (our option: a scale and a shift of the block's features).
    """

    obs_dim: int = struct.field(pytree_node=False, default=17)
    act_dim: int = struct.field(pytree_node=False, default=6)
    horizon: int = struct.field(pytree_node=False, default=16)
    dim: int = struct.field(pytree_node=False, default=32)
    dim_mults: tuple[int, ...] = struct.field(pytree_node=False, default=(1, 2, 4))
    d_e: int = struct.field(pytree_node=False, default=16)
    variant: Literal["states", "joint"] = struct.field(pytree_node=False, default="states")
    kernel_size: int = struct.field(pytree_node=False, default=5)
    groups: int = struct.field(pytree_node=False, default=8)
    inv_hidden: int = struct.field(pytree_node=False, default=256)
    encoder_features: Literal["linear", "quadratic"] = struct.field(pytree_node=False, default="linear")
    conditioning: Literal["add", "film"] = struct.field(pytree_node=False, default="add")

    @property
    def transition_dim(self) -> int:
        """D: features diffused per timestep."""
        return self.obs_dim + (self.act_dim if self.variant == "joint" else 0)

    @property
    def context_dim(self) -> int:
        """Features f pools per step of τ_full: F = S + A ('linear') or F + F(F+1)/2 ('quadratic')."""
        f = self.obs_dim + self.act_dim
        return f + (f * (f + 1) // 2 if self.encoder_features == "quadratic" else 0)

    def validate(self) -> "ModelConfig":
        require(self.obs_dim > 0 and self.act_dim > 0, f"model: obs_dim and act_dim must be > 0, got {self.obs_dim}, {self.act_dim}")
        require(self.d_e > 0, f"model.d_e must be > 0, got {self.d_e}")
        require(self.variant in ("states", "joint"), f"model.variant must be 'states' or 'joint', got {self.variant!r}")
        require(self.encoder_features in ("linear", "quadratic"), f"model.encoder_features must be linear|quadratic, got {self.encoder_features!r}")
        require(self.conditioning in ("add", "film"), f"model.conditioning must be add|film, got {self.conditioning!r}")
        require(self.dim > 0 and self.dim % self.groups == 0, f"model.dim={self.dim} must be a positive multiple of groups={self.groups}")
        require(len(self.dim_mults) >= 1 and all(isinstance(m, int) and m >= 1 for m in self.dim_mults),
                f"model.dim_mults must be positive integers, got {self.dim_mults}")
        require(self.kernel_size >= 1 and self.kernel_size % 2 == 1, f"model.kernel_size must be odd and >= 1, got {self.kernel_size}")
        require(self.groups >= 1 and self.inv_hidden >= 1, f"model: groups and inv_hidden must be >= 1, got {self.groups}, {self.inv_hidden}")
        factor = 2 ** (len(self.dim_mults) - 1)
        require(self.horizon > 1 and self.horizon % factor == 0,
                f"model.horizon={self.horizon} must be > 1 and divisible by 2^(len(dim_mults)-1)={factor}")
        return self


@struct.dataclass
class DiffusionConfig:
    """K-step cosine-schedule ε-prediction diffusion (Decision Diffuser)."""

    n_steps: int = struct.field(pytree_node=False, default=50)
    p_drop: float = 0.25
    clip_x0: bool = struct.field(pytree_node=False, default=True)

    def validate(self) -> "DiffusionConfig":
        require(self.n_steps >= 2, f"diffusion.n_steps must be >= 2, got {self.n_steps}")
        require(0.0 <= float(self.p_drop) < 1.0, f"diffusion.p_drop must be in [0, 1), got {self.p_drop}")
        return self


@struct.dataclass
class PretrainConfig:
    """Adam, batch, EMA (Decision Diffuser: 0.995 every 10 steps from step 2000), chunking, checkpoints.

    compute_dtype 'bfloat16' (extension, for large batches on a GPU): the U-Net's forward and backward pass in bf16
    with float32 master weights, Adam moments, EMA and loss (ple_jax.models.precision); the encoder f and inverse
    dynamics stay float32. warmup_steps W > 0: the learning rate ramps linearly over the first W updates (what a
    large-batch run with a scaled-up lr wants); 0 keeps the paper's constant rate and its optimiser state.
    """

    n_steps: int = struct.field(pytree_node=False, default=2000)
    batch_size: int = struct.field(pytree_node=False, default=64)
    chunk_size: int = struct.field(pytree_node=False, default=100)
    checkpoint_every: int = struct.field(pytree_node=False, default=500)
    ema_start: int = struct.field(pytree_node=False, default=200)
    ema_every: int = struct.field(pytree_node=False, default=10)
    lr: float = 2e-4
    ema_decay: float = 0.995
    inv_weight: float = 1.0
    grad_clip: float = 1.0
    compute_dtype: Literal["float32", "bfloat16"] = struct.field(pytree_node=False, default="float32")
    warmup_steps: int = struct.field(pytree_node=False, default=0)

    def validate(self) -> "PretrainConfig":
        require(self.n_steps > 0 and self.batch_size > 0 and self.chunk_size > 0, "pretrain: n_steps, batch_size, chunk_size must be > 0")
        require(self.checkpoint_every % self.chunk_size == 0,
                f"pretrain.checkpoint_every={self.checkpoint_every} must be a multiple of chunk_size={self.chunk_size}")
        require(float(self.lr) > 0, f"pretrain.lr must be > 0, got {self.lr}")
        require(0.0 <= float(self.ema_decay) < 1.0, f"pretrain.ema_decay must be in [0, 1), got {self.ema_decay}")
        require(self.checkpoint_every > 0, f"pretrain.checkpoint_every must be > 0, got {self.checkpoint_every}")
        require(self.ema_start >= 0 and self.ema_every >= 1, f"pretrain: ema_start must be >= 0 and ema_every >= 1, got {self.ema_start}, {self.ema_every}")
        require(float(self.inv_weight) >= 0, f"pretrain.inv_weight must be >= 0, got {self.inv_weight}")
        require(float(self.grad_clip) > 0, f"pretrain.grad_clip must be > 0, got {self.grad_clip}")
        require(self.compute_dtype in ("float32", "bfloat16"), f"pretrain.compute_dtype must be float32|bfloat16, got {self.compute_dtype!r}")
        require(self.warmup_steps >= 0, f"pretrain.warmup_steps must be >= 0, got {self.warmup_steps}")
        return self


@struct.dataclass
class AdaptConfig:
    """Preference inversion: Adam on (z_w, z_l) per user, θ frozen. Paper: N_adapt = 5000.

    project: clip z to [0, 1] after each step (the range f's sigmoid gave the model in pretraining).
    objective: 'paper' (the reference: each z fits its own segments' denoising error) or 'contrastive'
    (our extension: z_w makes winners more likely than losers relative to ε(∅), Diffusion-DPO's form;
    beta converts per-element errors to logits). space: 'box' (z free in [0, 1]^{d_e}, the paper) or
    'simplex' (z a convex combination of the dataset episodes' f(τ_full); its logits want lr ≈ 0.1).
    See ple_jax.adapt.inversion; measured A/B in docs/RESULTS.md.
    batching: 'fold' puts all users into one U-Net batch (the gradient of Σ_u L_u w.r.t. the stacked
    z is exactly the stack of per-user gradients); 'vmap' maps the per-user loss over users.
    """

    n_steps: int = struct.field(pytree_node=False, default=500)
    """inversion updates: 500 for interactive use (`ple-jax adapt`); the paper's N_adapt 5000 is compare's and ablate's --n-adapt"""
    batch_size: int = struct.field(pytree_node=False, default=32)
    chunk_size: int = struct.field(pytree_node=False, default=100)
    prior: Literal["uniform", "gaussian", "fixed"] = struct.field(pytree_node=False, default="uniform")
    project: bool = struct.field(pytree_node=False, default=True)
    batching: Literal["fold", "vmap"] = struct.field(pytree_node=False, default="fold")
    objective: Literal["paper", "contrastive"] = struct.field(pytree_node=False, default="paper")
    space: Literal["box", "simplex"] = struct.field(pytree_node=False, default="box")
    lr: float = 1e-2
    beta: float = 100.0
    restarts: int = struct.field(pytree_node=False, default=1)
    """inversions per user that differ only by their minibatches (extension; the paper runs 1): compare's and ablate's
    PLE method keeps the one whose (z_w, z_l) give the user's own labels the highest mean log σ(β M(u)) (ple_jax.adapt.select)"""
    # Scale (ple_jax.parallel): users per compiled call ≤ max_users_per_call and within
    # memory_budget_bytes per device (None: 85 % of the device's free memory; CPU: half the RAM);
    # compute_dtype 'bfloat16' runs the frozen U-Net in bf16 (z and Adam state stay float32).
    max_users_per_call: int | None = struct.field(pytree_node=False, default=None)
    memory_budget_bytes: int | None = struct.field(pytree_node=False, default=None)
    compute_dtype: Literal["float32", "bfloat16"] = struct.field(pytree_node=False, default="float32")

    def validate(self) -> "AdaptConfig":
        require(self.prior in ("uniform", "gaussian", "fixed"), f"adapt.prior must be uniform|gaussian|fixed, got {self.prior!r}")
        require(self.n_steps > 0 and self.batch_size > 0 and self.chunk_size > 0, "adapt: n_steps, batch_size, chunk_size must be > 0")
        require(self.batching in ("fold", "vmap"), f"adapt.batching must be fold|vmap, got {self.batching!r}")
        require(float(self.lr) > 0, f"adapt.lr must be > 0, got {self.lr}")
        require(self.objective in ("paper", "contrastive"), f"adapt.objective must be paper|contrastive, got {self.objective!r}")
        require(self.space in ("box", "simplex"), f"adapt.space must be box|simplex, got {self.space!r}")
        require(float(self.beta) > 0, f"adapt.beta must be > 0, got {self.beta}")
        require(self.restarts >= 1, f"adapt.restarts must be >= 1, got {self.restarts}")
        require(self.max_users_per_call is None or self.max_users_per_call > 0, f"adapt.max_users_per_call must be > 0, got {self.max_users_per_call}")
        require(self.memory_budget_bytes is None or self.memory_budget_bytes > 0, f"adapt.memory_budget_bytes must be > 0, got {self.memory_budget_bytes}")
        require(self.compute_dtype in ("float32", "bfloat16"), f"adapt.compute_dtype must be float32|bfloat16, got {self.compute_dtype!r}")
        return self


@struct.dataclass
class SampleConfig:
    """Generation: ε̂ = (1+v)[(1+u) ε(z_w) − u ε(z_l)] − v ε(∅). Paper: u = 0.02."""

    n_steps: int = struct.field(pytree_node=False, default=10)
    method: Literal["ddim", "ddpm"] = struct.field(pytree_node=False, default="ddim")
    u: float = 0.02
    """loser weight (the paper's best, 0.02)"""
    v: float = 0.2
    """guidance strength: 0.2 ≙ Decision Diffuser's w = 1.2, the paper's setting (sample, evaluate, compare, ablate);
    the demo and the labelling app use 1.0, under which their small planners visibly follow z (docs/RESULTS.md §1)"""
    noise_scale: float = 0.5
    """DDIM/DDPM start noise ×, Diffuser's 0.5 (near-mode plans; 1.0 samples the data's spread)"""
    # Scale (ple_jax.diffusion.sample_users): users per compiled call, as in AdaptConfig.
    max_users_per_call: int | None = struct.field(pytree_node=False, default=None)
    memory_budget_bytes: int | None = struct.field(pytree_node=False, default=None)

    def validate(self) -> "SampleConfig":
        require(self.method in ("ddim", "ddpm"), f"sample.method must be ddim|ddpm, got {self.method!r}")
        require(self.max_users_per_call is None or self.max_users_per_call > 0, f"sample.max_users_per_call must be > 0, got {self.max_users_per_call}")
        require(self.memory_budget_bytes is None or self.memory_budget_bytes > 0, f"sample.memory_budget_bytes must be > 0, got {self.memory_budget_bytes}")
        require(self.n_steps >= 1, f"sample.n_steps must be >= 1, got {self.n_steps}")
        require(float(self.u) >= 0, f"sample.u must be >= 0, got {self.u}")
        require(float(self.v) >= 0, f"sample.v must be >= 0, got {self.v}")
        require(float(self.noise_scale) >= 0, f"sample.noise_scale must be >= 0, got {self.noise_scale}")
        return self


# The config of ple_jax.analysis.diagnose (`ple-jax diagnose --config.*`).
@dataclasses.dataclass(frozen=True)
class DiagnoseConfig:
    """segments: dataset segments per k bucket for the use-of-z check · buckets: ranges of k · restarts: inversion
    seeds per user · folds: cross-validation folds of each user's decided pairs · u: the loser weight the held-out
    accuracy scores · seed · adapt: the inversion to diagnose (default: the paper's, as `ple-jax adapt` runs it)."""

    segments: int = 512
    buckets: int = 4
    restarts: int = 4
    folds: int = 5
    u: float = 0.02
    seed: int = 0
    adapt: AdaptConfig = AdaptConfig(n_steps=300, batch_size=16, chunk_size=100, lr=2e-2)

    def validate(self) -> "DiagnoseConfig":
        require(self.segments >= 2 and self.buckets >= 1, f"segments must be >= 2 and buckets >= 1, got {self.segments}, {self.buckets}")
        require(self.restarts >= 1 and self.folds >= 2, f"restarts must be >= 1 and folds >= 2, got {self.restarts}, {self.folds}")
        require(self.u >= 0, f"u must be >= 0, got {self.u}")
        self.adapt.validate()
        return self


def to_dict(cfg) -> dict:
    """A config as plain JSON-able data (tuples become lists)."""
    return dataclasses.asdict(cfg)


def jsonable(x):
    """x as plain JSON data: configs (any dataclass) through to_dict, what JSON cannot hold as its str."""
    return json.loads(json.dumps(x, default=lambda o: to_dict(o) if dataclasses.is_dataclass(o) else str(o)))


def fit_chunk(cfg, n_steps: int):
    """A trainer config (n_steps, chunk_size: AdaptConfig, the baselines' RewardConfig, DPOConfig, PTConfig) with
    n_steps and a chunk no longer than the run, so N updates below the default chunk run N, not a whole chunk."""
    return cfg.replace(n_steps=n_steps, chunk_size=min(cfg.chunk_size, n_steps))


def from_dict(cls, d: dict):
    """Inverse of to_dict; unknown keys are an error naming the config class."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(d) - set(names)
    require(not unknown, f"{cls.__name__}: unknown fields {sorted(unknown)}")
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
    for k, v in kw.items():
        default = names[k].default
        if default is None:  # optional counts
            ok = v is None or (isinstance(v, int) and not isinstance(v, bool))
        elif isinstance(default, bool):
            ok = isinstance(v, bool)
        elif isinstance(default, int):
            ok = isinstance(v, int) and not isinstance(v, bool)
        elif isinstance(default, float):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        elif isinstance(default, tuple):
            ok = isinstance(v, tuple) and all(isinstance(x, type(default[0])) and not isinstance(x, bool) for x in v) if default else isinstance(v, tuple)
        else:
            ok = isinstance(v, type(default))
        require(ok, f"{cls.__name__}.{k}: expected {type(default).__name__ if default is not None else 'int or null'}, got {v!r}")
    return cls(**kw)
