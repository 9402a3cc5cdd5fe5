"""Preference Transformer (Kim et al., ICLR 2023): a non-Markovian reward model learnt from preferences.

Architecture, following csmile-1006/PreferenceTransformer (`TransRewardModel`, `use_weighted_sum=True`,
and its README's command line: embd 256, 1 layer, 4 heads, batch 256, query length 100, 10000 epochs):

1. Tokens. Per step t of a segment: e_s = Dense(s_t) + E(t), e_a = Dense(a_t) + E(t) with a learnt
   timestep embedding E over the *relative* timesteps 1..H of the segment (0 = padding; there is no
   positional embedding beyond that). The 2H tokens are interleaved, LayerNorm'd and run through a causal
   GPT-2 (pre-LN blocks: causal multi-head self-attention, MLP 4·embd with ReLU as PT's `activations`
   flag sets it, dropout 0.1 on embeddings/attention/residuals, final LayerNorm).
   As in PT, each step is ordered (a_t, s_t) and x_t is the output at the state token: it sees a_≤t,
   s_≤t, and s_t reaches it through the residual stream. The order matters: reading the action token of
   (s_t, a_t) instead, s_t arrives only through attention, and on a toy with a state reward (tests) the
   held-out accuracy dropped from ≈ 0.89 to ≈ 0.80 and the per-step correlation from 0.81 to 0.65.
2. Preference attention. A Dense layer maps x_t to a query q_t, key k_t (pref_attn_dim each) and a scalar
   value r̂_t, the non-Markovian per-step reward. One bidirectional attention head over the segment gives
   z_t = Σ_j softmax_j(q_t·k_j / √d) r̂_j, and the segment score is mean_t z_t (PT's train_type "mean")
   = Σ_j w_j r̂_j with importance weights w_j = mean_t a_tj (they sum to 1 over the real steps).
   Deviation: PT's code scales the logits by 1/√(value dim) = 1, i.e. not at all; we scale by 1/√d as
   the standard dot-product attention does (with d = 256 unscaled logits saturate the softmax at init).
3. Loss. P(σ¹ ≻ σ²) = softmax(score¹, score²)₀, cross-entropy against the (soft) label y = P(σ¹ ≻ σ²):
   1 for a decided pair, 0.5 for "equally preferred" (PT's label_type 1 keeps those as [0.5, 0.5]).
4. Optimiser (PT): AdamW (optax default weight decay 1e-4), lr warms up linearly from lr to 10·lr over
   the first 10 % of the steps, then cosine-decays back to lr.
   Minibatches: PT shuffles the N pairs every epoch into ⌈N/B⌉ batches; with N ≤ B (always, for N_query
   ≤ 256) that is one full-batch step per epoch, which is what we do. For N > B each step takes a uniform
   random subset of B valid pairs (no epoch bookkeeping), so `n_steps` counts steps, not epochs.

Relabelling (PT's `reward_from_preference_transformer`, default `label_mode="last"`, `use_diff=False`):
the reward of step t is r̂ at the LAST token of the window of `window` (= query_len by default) steps
ending at t; windows that would start before the episode are left-padded (masked, timestep 0) and the
real steps get timesteps 1..t+1, exactly as PT builds them. `mode="mean"` instead averages r̂ over the
window's real steps (PT's `label_mode="mean"`). Then, before IQL, PT normalises the relabelled rewards:
r ← r · max_episode_steps / (R_max − R_min) (+ 0.5 on the locomotion tasks), R the per-episode returns of
the relabelled rewards; `normalize_rewards` does that on our episodes (PT computes R on D4RL's
qlearning split, which drops the last step of timed-out episodes; we use all real steps).

Observations and actions go in unnormalised, as in PT (the token LayerNorm absorbs the scale).

Implementation notes. The stored PT code's default is `use_weighted_sum=False` (a plain MLP head); the
preference-attention model above is the paper's and what we build. Attention is written out (GPT-2's
c_attn/c_proj) and every dropout mask of a step, like the initial parameters (Flax's default scales;
normal, not truncated normal), comes from ONE random-bits call: XLA:CPU compiles each threefry instance
slowly. With the raveled optimiser (`_pt_train`) this took the tests' training program from ≈ 37 s to
≈ 25 s of compile (2-core CPU, shared, load ≈ 11).
Sample efficiency, measured on the tests' toy (smooth AR(1) segments, H = 8, reward w·s_t, scripted
labels, dropout 0.1): 256 pairs ranked ≈ 0.91 of held-out pairs, 768 pairs ≈ 0.96, where a Markovian
MLP reward reached ≈ 0.98 from 256: the non-Markovian trunk needs more labels than the paper's
N_query = 10..100 give it; expect a weak baseline at small N_query.

`train_pt` / `train_pt_users` validate on the host, then run ONE compiled program (init + lax.scan over
all steps); `train_pt_users` vmaps it over users (pairs [U, N, ...], pad with weight 0), and
`pt_relabel_users` vmaps the relabelling.
"""

from __future__ import annotations

import functools
import math
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import flax.linen as nn
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from ple_jax import rng
from ple_jax.data.episodes import Episodes, gather_segments
from ple_jax.data.labels import PreferenceLabels, WinnerLoser
from ple_jax.errors import require
from ple_jax.progress import progress_iter
from ple_jax.types import Array, Metrics, Params, PRNGKey

# ----------------------------------------------------------------------------------------------------
# config


@struct.dataclass
class PTConfig:
    """Preference Transformer sizes (static) and optimiser settings (lr, weight_decay traced).

    Defaults are PT's: embd 256, 1 layer, 4 heads, preference-attention dim 256, dropout 0.1, query
    length 100, batch 256, lr 1e-4 (peak 10×), 10000 steps (= PT's 10000 epochs when N ≤ batch).
    """

    obs_dim: int = struct.field(pytree_node=False, default=17)
    act_dim: int = struct.field(pytree_node=False, default=6)
    query_len: int = struct.field(pytree_node=False, default=100)
    embd_dim: int = struct.field(pytree_node=False, default=256)
    n_layer: int = struct.field(pytree_node=False, default=1)
    n_head: int = struct.field(pytree_node=False, default=4)
    pref_attn_dim: int = struct.field(pytree_node=False, default=256)
    dropout: float = struct.field(pytree_node=False, default=0.1)
    batch_size: int = struct.field(pytree_node=False, default=256)
    n_steps: int = struct.field(pytree_node=False, default=10000)
    chunk_size: int = struct.field(pytree_node=False, default=500)
    warmup_frac: float = struct.field(pytree_node=False, default=0.1)
    lr: float = 1e-4
    weight_decay: float = 1e-4

    @property
    def warmup_steps(self) -> int:
        return int(self.warmup_frac * self.n_steps)

    def validate(self) -> "PTConfig":
        require(self.obs_dim > 0 and self.act_dim > 0, f"pt: obs_dim and act_dim must be > 0, got {self.obs_dim}, {self.act_dim}")
        require(self.query_len >= 1, f"pt.query_len must be >= 1, got {self.query_len}")
        require(self.embd_dim > 0 and self.n_head > 0 and self.embd_dim % self.n_head == 0,
                f"pt.embd_dim={self.embd_dim} must be a positive multiple of pt.n_head={self.n_head}")
        require(self.n_layer >= 1, f"pt.n_layer must be >= 1, got {self.n_layer}")
        require(self.pref_attn_dim > 0, f"pt.pref_attn_dim must be > 0, got {self.pref_attn_dim}")
        require(0.0 <= self.dropout < 1.0, f"pt.dropout must be in [0, 1), got {self.dropout}")
        require(self.batch_size > 0 and self.n_steps > 0 and self.chunk_size > 0, "pt: batch_size, n_steps, chunk_size must be > 0")
        require(self.n_steps % self.chunk_size == 0, f"pt.n_steps={self.n_steps} must be a multiple of pt.chunk_size={self.chunk_size}")
        require(0.0 <= self.warmup_frac < 1.0, f"pt.warmup_frac must be in [0, 1), got {self.warmup_frac}")
        require(float(self.lr) > 0, f"pt.lr must be > 0, got {self.lr}")
        require(float(self.weight_decay) >= 0, f"pt.weight_decay must be >= 0, got {self.weight_decay}")
        return self


# ----------------------------------------------------------------------------------------------------
# model


def _dropout(x: Array, u: Array | None, rate: float) -> Array:
    """Inverted dropout from pre-drawn uniforms u (same shape as x); u None = eval mode."""
    if u is None or rate == 0.0:
        return x
    return jnp.where(u < 1.0 - rate, x / (1.0 - rate), 0.0)


class _Block(nn.Module):
    """GPT-2 block, pre-LN: x + Drop(Attn(LN x)), then x + Drop(MLP(LN x)); x [B, T, D], mask [B, T, T].

    noise: None (eval) or uniforms {"attn" [B, h, T, T], "resid_attn" [B, T, D], "resid_mlp" [B, T, D]}.
    Attention is written out (GPT-2's c_attn/c_proj) so that every dropout mask can come from one
    random-bits draw per step (see `_noise`)."""

    embd_dim: int
    n_head: int
    dropout: float

    @nn.compact
    def __call__(self, x: Array, mask: Array, noise: dict | None) -> Array:
        b, t, d = x.shape
        hd = d // self.n_head
        h = nn.LayerNorm(epsilon=1e-5)(x)
        qkv = nn.Dense(3 * d, name="c_attn")(h).reshape(b, t, 3, self.n_head, hd)
        q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
        logits = jnp.einsum("bqhd,bkhd->bhqk", q, k) / math.sqrt(hd)
        attn = jax.nn.softmax(jnp.where(mask[:, None], logits, jnp.finfo(logits.dtype).min), axis=-1)
        attn = _dropout(attn, None if noise is None else noise["attn"], self.dropout)
        h = nn.Dense(d, name="c_proj")(jnp.einsum("bhqk,bkhd->bqhd", attn, v).reshape(b, t, d))
        x = x + _dropout(h, None if noise is None else noise["resid_attn"], self.dropout)
        h = nn.LayerNorm(epsilon=1e-5)(x)
        h = nn.Dense(d, name="c_proj_mlp")(nn.relu(nn.Dense(4 * d, name="c_fc")(h)))
        return x + _dropout(h, None if noise is None else noise["resid_mlp"], self.dropout)


class PTNet(nn.Module):
    """obs [B, T, S], act [B, T, A], timesteps [B, T] int (1..H, 0 = padding), mask [B, T] bool, noise
    (None in eval mode) -> (r̂ [B, T] per-step rewards, attention [B, T, T] preference-attention weights)."""

    cfg: PTConfig

    @nn.compact
    def __call__(self, obs: Array, act: Array, timesteps: Array, mask: Array, noise: dict | None = None):
        c = self.cfg
        b, t = obs.shape[:2]
        emb_t = nn.Embed(c.query_len + 1, c.embd_dim, name="timestep")(timesteps)
        e_s = nn.Dense(c.embd_dim, name="embed_state")(obs) + emb_t
        e_a = nn.Dense(c.embd_dim, name="embed_action")(act) + emb_t
        x = jnp.stack([e_a, e_s], axis=2).reshape(b, 2 * t, c.embd_dim)  # a_1, s_1, a_2, s_2, ... (PT's order)
        x = nn.LayerNorm(epsilon=1e-5)(x)
        x = _dropout(x, None if noise is None else noise["embed"], c.dropout)
        tok = jnp.repeat(mask, 2, axis=1)
        attn_mask = tok[:, None, :] & jnp.tril(jnp.ones((2 * t, 2 * t), bool))[None]  # causal, no padded keys
        for i in range(c.n_layer):
            x = _Block(c.embd_dim, c.n_head, c.dropout, name=f"block_{i}")(x, attn_mask, None if noise is None else noise[f"block_{i}"])
        x = nn.LayerNorm(epsilon=1e-5)(x)
        h = x.reshape(b, t, 2, c.embd_dim)[:, :, 1]  # state-token outputs: each sees a_<=t, s_<=t
        qkv = nn.Dense(2 * c.pref_attn_dim + 1, name="pref_attn")(h)
        q, k, v = jnp.split(qkv, [c.pref_attn_dim, 2 * c.pref_attn_dim], axis=-1)
        logits = jnp.einsum("btd,bsd->bts", q, k) / math.sqrt(c.pref_attn_dim)
        logits = jnp.where(mask[:, None, :], logits, jnp.finfo(logits.dtype).min)
        return v[..., 0], jax.nn.softmax(logits, axis=-1)


def _noise(cfg: PTConfig, key: PRNGKey, b: int, t: int) -> dict:
    """All dropout uniforms of one forward pass of b segments of t steps from ONE random-bits call.

    Why: every jax.random / Flax Dropout call is its own threefry instance, and XLA:CPU compiles each
    slowly (ple_jax.rng measured 3.5 s for one jax.random.normal on this machine)."""
    d, n, T = cfg.embd_dim, cfg.n_head, 2 * t
    shapes = {"embed": (b, T, d)}
    for i in range(cfg.n_layer):
        shapes.update({f"block_{i}/attn": (b, n, T, T), f"block_{i}/resid_attn": (b, T, d), f"block_{i}/resid_mlp": (b, T, d)})
    u = rng.to_uniform(rng.bits(key, sum(math.prod(sh) for sh in shapes.values())))
    out: dict = {}
    off = 0
    for name, sh in shapes.items():
        size = math.prod(sh)
        part = u[off: off + size].reshape(sh)
        off += size
        if "/" in name:
            blk, site = name.split("/")
            out.setdefault(blk, {})[site] = part
        else:
            out[name] = part
    return out


def _init_tree(key: PRNGKey, shapes: Params) -> Params:
    """Flax's default initialisation for these layers, from ONE random-bits call (compile time, as in
    `_noise`): Dense kernels ~ N(0, 1/fan_in) (Flax truncates the normal; we do not), embeddings
    ~ N(0, 1/features), LayerNorm scales 1, biases 0."""
    flat, tree = jax.tree_util.tree_flatten_with_path(shapes)
    names = [str(getattr(p[-1], "key", p[-1])) for p, _ in flat]
    random = [n in ("kernel", "embedding") for n in names]
    total = sum(math.prod(l.shape) for (_, l), r in zip(flat, random) if r)
    z = rng.to_normal(rng.bits(key, max(total, 1)))
    leaves, off = [], 0
    for (_, leaf), name in zip(flat, names):
        size = math.prod(leaf.shape)
        if name in ("kernel", "embedding"):
            fan = leaf.shape[-1] if name == "embedding" else math.prod(leaf.shape[:-1])
            leaves.append((z[off: off + size] / math.sqrt(fan)).reshape(leaf.shape).astype(leaf.dtype))
            off += size
        else:
            leaves.append(jnp.full(leaf.shape, 1.0 if name == "scale" else 0.0, leaf.dtype))
    return jax.tree_util.tree_unflatten(tree, leaves)


@struct.dataclass
class PTParams:
    """A trained Preference Transformer: Flax variables (leading [U] for several users) and its config."""

    variables: Params
    cfg: PTConfig = struct.field(pytree_node=False)


class PTOutput(NamedTuple):
    """rewards [B, T]: r̂_t (0 on padding) · weights [B, T]: w_t = mean over real queries of a_qt · score [B] = Σ_t w_t r̂_t."""

    rewards: Array
    weights: Array
    score: Array


def _forward(cfg: PTConfig, variables: Params, obs, act, timesteps, mask, deterministic=True, key=None) -> PTOutput:
    noise = None if deterministic or cfg.dropout == 0.0 else _noise(cfg, key, *obs.shape[:2])
    r_hat, attn = PTNet(cfg).apply(variables, obs, act, timesteps, mask, noise)
    m = mask.astype(r_hat.dtype)
    weights = (attn * m[..., None]).sum(1) / jnp.maximum(m.sum(1, keepdims=True), 1.0)
    r_hat = r_hat * m
    return PTOutput(r_hat, weights, (weights * r_hat).sum(-1))


_forward_jit = jax.jit(_forward, static_argnames=("deterministic",))


def segment_timesteps(horizon: int) -> Array:
    """[H] int32: the relative timesteps 1..H PT gives the steps of a query segment."""
    return jnp.arange(1, horizon + 1, dtype=jnp.int32)


def _init_variables(cfg: PTConfig, key: PRNGKey) -> Params:
    h = cfg.query_len
    shapes = jax.eval_shape(lambda: PTNet(cfg).init(
        jax.random.PRNGKey(0), jnp.zeros((1, h, cfg.obs_dim)), jnp.zeros((1, h, cfg.act_dim)), segment_timesteps(h)[None],
        jnp.ones((1, h), bool)))
    return _init_tree(key, shapes)


def init_pt(cfg: PTConfig, key: PRNGKey) -> PTParams:
    """Fresh parameters (PT trains from scratch on each user's labels)."""
    cfg = cfg.validate()
    return PTParams(_init_variables(cfg, key), cfg)


def pt_outputs(params: PTParams, obs: Array, act: Array, mask: Array | None = None) -> PTOutput:
    """obs [..., H, S], act [..., H, A], optional mask [..., H] -> PTOutput with leading [...] (eval mode).

    Segments get timesteps 1..H; with a mask, real steps must be a suffix (left padding, as in
    relabelling windows) or a prefix: the real steps are numbered 1..n in order either way.
    """
    lead, h = obs.shape[:-2], obs.shape[-2]
    require(act.shape[:-1] == obs.shape[:-1], f"pt: actions {act.shape} and observations {obs.shape} disagree on [..., H]")
    require(h <= params.cfg.query_len, f"pt: segments of {h} steps exceed query_len={params.cfg.query_len} (timestep embedding size)")
    obs = obs.reshape((-1, h, obs.shape[-1]))
    act = act.reshape((-1, h, act.shape[-1]))
    if mask is None:
        mask = jnp.ones(obs.shape[:2], bool)
    else:
        mask = mask.reshape((-1, h)).astype(bool)
    timesteps = jnp.where(mask, jnp.cumsum(mask, axis=-1), 0).astype(jnp.int32)
    out = _forward_jit(params.cfg, params.variables, obs, act, timesteps, mask)
    return PTOutput(*(x.reshape(lead + x.shape[1:]) for x in out))


def pt_rewards(params: PTParams, obs: Array, act: Array) -> Array:
    """obs [..., H, S], act [..., H, A] -> per-step rewards r̂ [..., H] (the preference attention's values)."""
    return pt_outputs(params, obs, act).rewards


# ----------------------------------------------------------------------------------------------------
# labelled pairs


@struct.dataclass
class PTPairs:
    """N labelled segment pairs: obs_1, obs_2 [N, H, S] · act_1, act_2 [N, H, A] · label [N] = P(1 ≻ 2)
    (soft labels allowed) · weight [N] (1 for a real pair, 0 for padding)."""

    obs_1: Array
    act_1: Array
    obs_2: Array
    act_2: Array
    label: Array
    weight: Array

    @property
    def num_pairs(self) -> int:
        return int(self.label.shape[-1])


def make_pairs(obs_1, act_1, obs_2, act_2, label=None, weight=None, source: str = "pt pairs") -> PTPairs:
    """Check shapes and build PTPairs; label defaults to 1 (segment 1 preferred), weight to 1."""
    obs_1, act_1, obs_2, act_2 = (jnp.asarray(x, jnp.float32) for x in (obs_1, act_1, obs_2, act_2))
    require(obs_1.ndim >= 3 and act_1.ndim == obs_1.ndim, f"{source}: observations must be [..., N, H, S] and actions [..., N, H, A], got {obs_1.shape}, {act_1.shape}")
    require(obs_2.shape == obs_1.shape, f"{source}: segment-2 observations {obs_2.shape} differ from segment-1 {obs_1.shape}")
    require(act_2.shape == act_1.shape, f"{source}: segment-2 actions {act_2.shape} differ from segment-1 {act_1.shape}")
    require(act_1.shape[:-1] == obs_1.shape[:-1], f"{source}: actions {act_1.shape} and observations {obs_1.shape} disagree on [..., N, H]")
    lead = obs_1.shape[:-2]
    label = jnp.ones(lead, jnp.float32) if label is None else jnp.asarray(label, jnp.float32)
    weight = jnp.ones(lead, jnp.float32) if weight is None else jnp.asarray(weight, jnp.float32)
    require(label.shape == lead, f"{source}: label must be {lead} (one per pair), got {label.shape}")
    require(weight.shape == lead, f"{source}: weight must be {lead} (one per pair), got {weight.shape}")
    lab = np.asarray(label)
    require(bool(((lab >= 0) & (lab <= 1)).all()), f"{source}: labels must be probabilities in [0, 1]")
    return PTPairs(obs_1, act_1, obs_2, act_2, label, weight)


def pairs_from_labels(episodes: Episodes, labels: PreferenceLabels, horizon: int) -> PTPairs:
    """PreferenceLabels (label 1 / 0 / 0.5) over `episodes` -> PTPairs [N]; ties stay 0.5, as PT keeps them."""
    g = lambda x, e, s: gather_segments(x, jnp.asarray(e), jnp.asarray(s), horizon)
    return make_pairs(
        g(episodes.observations, labels.episode_1, labels.start_1), g(episodes.actions, labels.episode_1, labels.start_1),
        g(episodes.observations, labels.episode_2, labels.start_2), g(episodes.actions, labels.episode_2, labels.start_2),
        labels.label, source="pt labels",
    )


def pairs_from_winner_loser(episodes: Episodes, pairs: WinnerLoser, horizon: int) -> PTPairs:
    """WinnerLoser [U, N] -> PTPairs [U, N, ...] with label 1 (winner first) and weight = valid (ties dropped)."""
    g = lambda x, e, s: gather_segments(x, e, s, horizon)
    return make_pairs(
        g(episodes.observations, pairs.episode_w, pairs.start_w), g(episodes.actions, pairs.episode_w, pairs.start_w),
        g(episodes.observations, pairs.episode_l, pairs.start_l), g(episodes.actions, pairs.episode_l, pairs.start_l),
        None, pairs.valid.astype(jnp.float32), source="pt winner/loser pairs",
    )


# ----------------------------------------------------------------------------------------------------
# training


def pt_loss(variables: Params, cfg: PTConfig, batch: PTPairs, key: PRNGKey | None = None, deterministic: bool = True) -> tuple[Array, Metrics]:
    """Weighted cross-entropy of softmax(score_1, score_2) against (label, 1 − label); batch [B]."""
    b, h = batch.obs_1.shape[:2]
    obs = jnp.concatenate([batch.obs_1, batch.obs_2])
    act = jnp.concatenate([batch.act_1, batch.act_2])
    ts = jnp.broadcast_to(segment_timesteps(h), (2 * b, h))
    out = _forward(cfg, variables, obs, act, ts, jnp.ones((2 * b, h), bool), deterministic, key)
    s1, s2 = out.score[:b], out.score[b:]
    logits = jnp.stack([s1, s2], -1)
    ce = optax.softmax_cross_entropy(logits, jnp.stack([batch.label, 1.0 - batch.label], -1))
    w = batch.weight
    n = jnp.maximum(w.sum(), 1e-8)
    decided = w * (batch.label != 0.5)
    correct = (s1 > s2) == (batch.label > 0.5)
    metrics = {
        "pt/loss": (ce * w).sum() / n,
        "pt/accuracy": (correct * decided).sum() / jnp.maximum(decided.sum(), 1e-8),
        "pt/score_gap": (jnp.abs(s1 - s2) * w).sum() / n,
    }
    return metrics["pt/loss"], metrics


@struct.dataclass
class PTTrainState:
    """Scan carry. theta [P]: all parameters raveled into one vector (see _pt_train)."""

    step: Array
    theta: Array
    opt_state: optax.OptState


def pt_schedule(cfg: PTConfig) -> optax.Schedule:
    """PT's "CosineDecay": lr -> 10·lr linearly over the warmup steps, then cosine back to lr at n_steps.

    Written out (same values as optax.warmup_cosine_decay_schedule) because optax's version branches
    on the peak value in Python and so cannot take a traced lr.
    """
    warm, total = cfg.warmup_steps, cfg.n_steps
    lr = cfg.lr

    def schedule(count):
        count = jnp.asarray(count, jnp.float32)
        up = lr * (1.0 + 9.0 * count / max(warm, 1))
        frac = jnp.clip((count - warm) / max(total - warm, 1), 0.0, 1.0)
        down = lr * (1.0 + 9.0 * 0.5 * (1.0 + jnp.cos(jnp.pi * frac)))
        return jnp.where(count < warm, up, down)

    return schedule


def _optimizer(cfg: PTConfig) -> optax.GradientTransformation:
    return optax.adamw(pt_schedule(cfg), weight_decay=cfg.weight_decay)


def _select(pairs: PTPairs, key: PRNGKey, batch_size: int) -> PTPairs:
    """All N pairs when N ≤ batch_size, else a uniform random subset of batch_size valid pairs."""
    n = pairs.label.shape[0]
    if n <= batch_size:
        return pairs
    u = jax.random.uniform(key, (n,)) + 2.0 * (pairs.weight > 0)
    _, idx = jax.lax.top_k(u, batch_size)
    return jax.tree_util.tree_map(lambda x: x[idx], pairs)


def _print_progress(tag: str, chunk, n_chunks: int, metrics: Metrics) -> None:
    """Host callback: one line per chunk (the device loop itself stays one compiled program)."""
    vals = " ".join(f"{k.split('/')[-1]}={np.asarray(v).mean():.4g}" for k, v in sorted(metrics.items()))
    print(f"[{tag}] chunk {int(np.asarray(chunk).max()) + 1}/{n_chunks} {vals}", flush=True)


def _pt_train(cfg: PTConfig, pairs: PTPairs, eval_pairs: PTPairs | None, key: PRNGKey, progress: bool = False) -> tuple[Params, Metrics]:
    """Init + cfg.n_steps AdamW steps as one program: an outer lax.scan over chunks of cfg.chunk_size.

    Step i draws its minibatch and dropout from fold_in(k_train, i). Returns (variables, metrics
    [n_chunks]) with chunk means of the training metrics, plus the eval_pairs metrics after each chunk.
    The optimiser runs on the parameters raveled into one vector (same AdamW, applied elementwise):
    one fused update instead of one per leaf took the train step's XLA:CPU compile from 25.7 s to 14.3 s
    (2-core CPU, shared).
    """
    k_init, k_train = jax.random.split(key)
    flat, unravel = ravel_pytree(_init_variables(cfg, k_init))
    opt = _optimizer(cfg)
    n_chunks = cfg.n_steps // cfg.chunk_size
    loss = lambda theta, batch, k, det: pt_loss(unravel(theta), cfg, batch, k, det)

    def step(st: PTTrainState, _):
        k_batch, k_drop = jax.random.split(jax.random.fold_in(k_train, st.step))
        batch = _select(pairs, k_batch, cfg.batch_size)
        (_, metrics), grads = jax.value_and_grad(loss, has_aux=True)(st.theta, batch, k_drop, cfg.dropout == 0.0)
        updates, opt_state = opt.update(grads, st.opt_state, st.theta)
        metrics = {**metrics, "pt/grad_norm": jnp.linalg.norm(grads)}
        return PTTrainState(st.step + 1, st.theta + updates, opt_state), metrics

    def chunk(st: PTTrainState, c):
        st, metrics = jax.lax.scan(step, st, None, length=cfg.chunk_size)
        metrics = jax.tree_util.tree_map(jnp.mean, metrics)
        if eval_pairs is not None:
            ev = loss(st.theta, eval_pairs, None, True)[1]
            metrics.update({k.replace("pt/", "pt/eval_"): v for k, v in ev.items()})
        if progress:
            jax.debug.callback(functools.partial(_print_progress, "pt", n_chunks=n_chunks), c, metrics)
        return st, metrics

    state = PTTrainState(jnp.zeros((), jnp.int32), flat, opt.init(flat))
    state, metrics = jax.lax.scan(chunk, state, jnp.arange(n_chunks))
    return unravel(state.theta), metrics


_pt_train_jit = jax.jit(_pt_train, static_argnames=("progress",))


def _pt_train_users(cfg, pairs, eval_pairs, keys, progress=False):
    return jax.vmap(lambda p, e, k: _pt_train(cfg, p, e, k, progress))(pairs, eval_pairs, keys)


_pt_train_users_jit = jax.jit(_pt_train_users, static_argnames=("progress",))


def _check_pairs(cfg: PTConfig, pairs: PTPairs, lead: int, what: str = "pt pairs") -> None:
    shape = "[U, N, H, S]" if lead else "[N, H, S]"
    require(pairs.obs_1.ndim == 3 + lead, f"{what}: expected {shape} observations, got {pairs.obs_1.shape}")
    h, s, a = pairs.obs_1.shape[-2], pairs.obs_1.shape[-1], pairs.act_1.shape[-1]
    require(h == cfg.query_len, f"{what}: segments have {h} steps, pt.query_len={cfg.query_len}")
    require(s == cfg.obs_dim, f"{what}: observations have {s} features, pt.obs_dim={cfg.obs_dim}")
    require(a == cfg.act_dim, f"{what}: actions have {a} features, pt.act_dim={cfg.act_dim}")
    require(bool((np.asarray(pairs.weight).sum(-1) > 0).all()), f"{what}: every user needs at least one pair with weight > 0")


def _history(metrics: Metrics, cfg: PTConfig) -> dict[str, np.ndarray]:
    out = {k: np.asarray(v) for k, v in metrics.items()}
    out["pt/step"] = np.arange(1, cfg.n_steps // cfg.chunk_size + 1) * cfg.chunk_size
    return out


def train_pt(
    cfg: PTConfig, obs_w: Array, act_w: Array, obs_l: Array, act_l: Array, key: PRNGKey, *,
    label: Array | None = None, weight: Array | None = None, eval_pairs: PTPairs | None = None, progress: bool = False,
) -> tuple[PTParams, dict[str, np.ndarray]]:
    """Train one PT from scratch on N pairs: one compiled program (init + lax.scan over all steps).

    obs_w/obs_l [N, H, S], act_w/act_l [N, H, A]: segment 1 ("winner") and segment 2 of each pair;
    label [N]: P(segment 1 ≻ segment 2), default 1 (soft labels allowed); weight [N]: 0 drops a pair.
    eval_pairs: held-out PTPairs scored after every chunk. progress: print one line per chunk.
    Returns (PTParams, history): history {"pt/loss", "pt/accuracy", "pt/score_gap", "pt/grad_norm",
    ["pt/eval_loss", "pt/eval_accuracy", "pt/eval_score_gap"], "pt/step"}, one entry per chunk.
    """
    cfg = cfg.validate()
    pairs = make_pairs(obs_w, act_w, obs_l, act_l, label, weight)
    _check_pairs(cfg, pairs, 0)
    if eval_pairs is not None:
        _check_pairs(cfg, eval_pairs, 0, "pt eval pairs")
    variables, metrics = _pt_train_jit(cfg, pairs, eval_pairs, key, progress=progress)
    return PTParams(variables, cfg), _history(metrics, cfg)


def train_pt_users(cfg: PTConfig, pairs: PTPairs, keys: Array, eval_pairs: PTPairs | None = None,
                   progress: bool = False) -> tuple[PTParams, dict[str, np.ndarray]]:
    """U independent PTs in one vmapped program: pairs [U, N, ...] (pad with weight 0), keys [U].

    User u's result is `train_pt` on pairs[u] with key keys[u] (the same program, vmapped).
    Returns PTParams with variables [U, ...] and history entries [chunks, U].
    """
    cfg = cfg.validate()
    _check_pairs(cfg, pairs, 1)
    if eval_pairs is not None:
        _check_pairs(cfg, eval_pairs, 1, "pt eval pairs")
    require(keys.shape[0] == pairs.label.shape[0], f"train_pt_users: {keys.shape[0]} keys for {pairs.label.shape[0]} users")
    variables, metrics = _pt_train_users_jit(cfg, pairs, eval_pairs, keys, progress=progress)
    return PTParams(variables, cfg), {k: np.moveaxis(v, 0, 1) if k != "pt/step" else v for k, v in _history(metrics, cfg).items()}


# ----------------------------------------------------------------------------------------------------
# relabelling a dataset


RelabelMode = Literal["last", "mean"]


def _windows(x: Array, episode: Array, t: Array, window: int) -> Array:
    """x [E, L, F], episode/t [B] -> [B, W, F]: steps t − W + 1 .. t of each episode (clamped at 0)."""
    idx = jnp.maximum(t[:, None] - window + 1 + jnp.arange(window), 0)
    return x[episode[:, None], idx]


def _relabel_chunk(cfg: PTConfig, variables: Params, obs: Array, act: Array, episode: Array, t: Array, window: int, mode: str) -> Array:
    """Rewards [B] of steps (episode, t) from windows ending at t (PT's relabelling)."""
    pos = t[:, None] - window + 1 + jnp.arange(window)  # [B, W] episode step of each window slot
    mask = pos >= 0
    timesteps = jnp.where(mask, pos - jnp.maximum(t[:, None] - window + 1, 0) + 1, 0).astype(jnp.int32)
    o = _windows(obs, episode, t, window) * mask[..., None]
    a = _windows(act, episode, t, window) * mask[..., None]
    out = _forward(cfg, variables, o, a, timesteps, mask)
    if mode == "last":
        return out.rewards[:, -1]
    return out.rewards.sum(-1) / mask.sum(-1)


def _relabel_chunk_users(cfg, variables, obs, act, episode, t, window, mode):
    return jax.vmap(lambda v: _relabel_chunk(cfg, v, obs, act, episode, t, window, mode))(variables)


_relabel_jit = jax.jit(_relabel_chunk, static_argnames=("window", "mode"))
_relabel_users_jit = jax.jit(_relabel_chunk_users, static_argnames=("window", "mode"))


def _relabel(params: PTParams, episodes: Episodes, window, mode, chunk, progress, fn, lead):
    cfg = params.cfg
    window = cfg.query_len if window is None else int(window)
    require(1 <= window <= cfg.query_len, f"pt relabel: window={window} must be in [1, query_len={cfg.query_len}]")
    require(mode in ("last", "mean"), f"pt relabel: mode must be 'last' or 'mean', got {mode!r}")
    require(episodes.obs_dim == cfg.obs_dim and episodes.act_dim == cfg.act_dim,
            f"pt relabel: dataset has obs/act sizes {episodes.obs_dim}/{episodes.act_dim}, the PT {cfg.obs_dim}/{cfg.act_dim}")
    require(chunk > 0, f"pt relabel: chunk must be > 0, got {chunk}")
    mask = np.asarray(episodes.mask, bool)
    ep_idx, t_idx = np.nonzero(mask)
    m = ep_idx.shape[0]
    pad = (-m) % chunk
    ep_idx = np.concatenate([ep_idx, np.zeros(pad, ep_idx.dtype)]).astype(np.int32)
    t_idx = np.concatenate([t_idx, np.zeros(pad, t_idx.dtype)]).astype(np.int32)
    outs = []
    for i in progress_iter(range(0, m + pad, chunk), "pt relabel", "chunk", enabled=progress):
        outs.append(np.asarray(fn(cfg, params.variables, episodes.observations, episodes.actions,
                                  jnp.asarray(ep_idx[i:i + chunk]), jnp.asarray(t_idx[i:i + chunk]), window=window, mode=mode)))
    flat = np.concatenate(outs, axis=-1)[..., :m]
    rewards = np.zeros(lead + mask.shape, np.float32)
    rewards[..., ep_idx[:m], t_idx[:m]] = flat
    return jnp.asarray(rewards)


def pt_relabel(params: PTParams, episodes: Episodes, window: int | None = None, mode: RelabelMode = "last",
               chunk: int = 1024, progress: bool = False) -> Array:
    """Per-step PT rewards [E, L] of a whole dataset (0 on padding); host loop over jitted chunks.

    Step t's reward is r̂ at the last token of the window of `window` (default query_len) steps ending
    at t ("last"), or the mean r̂ over that window's real steps ("mean"). `chunk` windows go through the
    transformer at once (memory ∝ chunk · (2·window)²; 1024 suits an H100 at window 100).
    """
    return _relabel(params, episodes, window, mode, chunk, progress, _relabel_jit, ())


def pt_relabel_users(params: PTParams, episodes: Episodes, window: int | None = None, mode: RelabelMode = "last",
                     chunk: int = 256, progress: bool = False) -> Array:
    """Like pt_relabel for PTParams with variables [U, ...] -> rewards [U, E, L] (one vmapped program)."""
    lead = jax.tree_util.tree_leaves(params.variables)[0].shape[:1]
    return _relabel(params, episodes, window, mode, chunk, progress, _relabel_users_jit, lead)


def normalize_rewards(rewards: Array, mask: Array, max_episode_steps: int = 1000, offset: float = 0.5) -> Array:
    """PT's normalisation before IQL: r · max_episode_steps / (R_max − R_min) + offset, on real steps.

    rewards [..., E, L], mask [E, L]; R = per-episode returns (over the E axis, per leading index).
    PT adds offset 0.5 on hopper/walker2d/halfcheetah (0 elsewhere). Padding stays 0. Jittable.
    """
    m = jnp.asarray(mask, rewards.dtype)
    returns = (rewards * m).sum(-1)
    valid = m.sum(-1) > 0
    r_max = jnp.where(valid, returns, -jnp.inf).max(-1, keepdims=True)
    r_min = jnp.where(valid, returns, jnp.inf).min(-1, keepdims=True)
    scale = max_episode_steps / jnp.maximum(r_max - r_min, 1e-8)
    return (rewards * scale[..., None] + offset) * m


__all__ = [
    "PTConfig",
    "PTNet",
    "PTParams",
    "PTOutput",
    "PTPairs",
    "init_pt",
    "pt_outputs",
    "pt_rewards",
    "segment_timesteps",
    "make_pairs",
    "pairs_from_labels",
    "pairs_from_winner_loser",
    "pt_loss",
    "pt_schedule",
    "train_pt",
    "train_pt_users",
    "pt_relabel",
    "pt_relabel_users",
    "normalize_rewards",
]
