"""Preference inversion: per user, optimise a winner and a loser PLE (z_w, z_l) ∈ [0,1]^{d_e}
with θ and f frozen. Two objectives (`AdaptConfig.objective`) and two search spaces (`AdaptConfig.space`):

objective 'paper' (the reference, the paper's eq. for L_inversion):
    L(z_w, z_l) = E_{k, ε, pair} ||ε − ε_θ(x^w_k, z_w, k)||² + ||ε − ε_θ(x^l_k, z_l, k)||².
  It fits z_w to the winners alone. When a user's winners mix several behaviours, the z that best
  reconstructs all of them is an average, ε(∅)-like context, and the planner hardly moves
  (docs/RESULTS.md, "Preference inversion").
objective 'contrastive' (our extension; Diffusion-DPO's form applied to z, with ε(∅) as the reference):
    m(x, c) = ||ε − ε_θ(x_k, c, k)||² (per-element mean, the same k and ε for a pair's two segments),
    d(x, c) = m(x, c) − m(x, ∅)                  (< 0: c explains x better than the unconditional model),
    L(z_w, z_l) = E_pair [ −log σ(β (d(x^l, z_w) − d(x^w, z_w))) − log σ(β (d(x^w, z_l) − d(x^l, z_l))) ]:
  z_w must make each winner more likely than its loser (relative to ε(∅)), z_l the reverse. β (traced)
  converts per-element errors into logits.
space 'box': z itself is free in [0, 1]^{d_e} (clipped after each step when cfg.project), as in the paper.
space 'simplex': z = softmax(a) · anchors, a ∈ R^M free, anchors [M, d_e] the dataset episodes' f(τ_full)
  (`dataset_anchors`): z stays on the convex hull of embeddings the planner was trained on. Starts at
  a = 0 (the anchors' mean); restarts differ by their minibatches.

Many users in one compiled call. A user's result does not depend on who else is in the batch:
its prior draw and every minibatch, k and ε come from `fold_in(key, user_id)` (one
`jax.random.bits` draw per row and step, `ple_jax.rng`: far faster to compile), and Adam is
elementwise, so adapting user i alone or among 63 others gives the same z up to float rounding
(tests/test_adapt.py). `make_adapt` is the factory; `adapt_users` is the host loop with a progress
bar, user chunks sized to a memory budget (`ple_jax.parallel.memory`) and optional sharding over a
device mesh (`ple_jax.parallel.sharding`).

Rows: a "row" is one independent inversion with its own hyper-parameters `RowHyper` (seed, lr,
prior, β), all traced: `adapt_users` fills them from the config (seed 0), sweeps
(`ple_jax.adapt.sweep`) and cross-validation (`ple_jax.adapt.select`) from a grid, so users × grid points run as rows of the same compiled
program a plain run uses. A row's key is fold_in(seed_key(key, seed), user_id), where seed_key(key, 0)
= key and seed_key(key, s) = fold_in(key, s): a row with seed s equals a plain run with key
fold_in(key, s), its own lr and prior.

Mixed precision (`AdaptConfig.compute_dtype='bfloat16'`, `ple_jax.models.precision`): the frozen params and
the U-Net's inputs and activations in bf16, GroupNorm statistics and ε̂'s error in float32; z, its gradient and
Adam's moments are float32 throughout.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from ple_jax import rng
from ple_jax.config import AdaptConfig
from ple_jax.data.episodes import episode_means, gather_segments
from ple_jax.data.labels import WinnerLoser
from ple_jax.diffusion.losses import denoising_error
from ple_jax.diffusion.schedule import Schedule
from ple_jax.errors import require
from ple_jax.models.planner import Planner
from ple_jax.models.precision import cast_params, compute_dtype, make_eps_fn
from ple_jax.parallel.memory import device_budget, plan_rows, row_chunks
from ple_jax.parallel.sharding import mesh_axis, put, row_spec, to_host
from ple_jax.progress import host_loop, progress_bar
from ple_jax.types import Array, Metrics, Params, PRNGKey

PRIORS = ("uniform", "gaussian", "fixed")


SPACES = ("box", "simplex")
ROW_AXES = ("seed", "lr", "prior", "beta")  # RowHyper's fields: what a sweep or a cross-validation grid may vary
OBJECTIVES = ("paper", "contrastive")


@struct.dataclass
class AdaptState:
    """step scalar · z_w, z_l [U, d_e] (the current PLEs) · a_w, a_l: what Adam moves ([U, d_e] = z in the
    box space, logits [U, M] over the anchors in the simplex space) · opt_state (Adam moments shaped like
    (a_w, a_l), count scalar) · lr [U], beta [U] (each row's learning rate and contrastive β: cfg's, or
    the sweep's; in the state, so new values need no new program)."""

    step: Array
    z_w: Array
    z_l: Array
    a_w: Array
    a_l: Array
    opt_state: optax.OptState
    lr: Array
    beta: Array


@struct.dataclass
class RowHyper:
    """Per-row hyper-parameters: seed [U] int32 (0: the call's key; s: fold_in(key, s)), lr [U]
    float32, prior [U] int32 (index into PRIORS), beta [U] float32 (the contrastive objective's β)."""

    seed: Array
    lr: Array
    prior: Array
    beta: Array


@struct.dataclass
class AdaptData:
    """diffused [E, L, D]: the normalised dataset the labels index · pairs [U, N] · user_ids [U] ·
    hyper: per-row RowHyper [U] (only its seeds are read here) or None (= seeds 0) · anchors [M, d_e]:
    the simplex space's embeddings (None in the box space)."""

    diffused: Array
    pairs: WinnerLoser
    user_ids: Array
    hyper: RowHyper | None = None
    anchors: Array | None = None


def prior_from_bits(b: Array, prior: str) -> Array:
    """uint32 words [n] -> [n] draws: uniform U(0,1) | gaussian N(0.5, (0.5/3)²) clipped to [0,1] | fixed 0.5."""
    if prior == "uniform":
        return rng.to_uniform(b)
    if prior == "gaussian":
        return jnp.clip(0.5 + (0.5 / 3.0) * rng.to_normal(b), 0.0, 1.0)
    return jnp.full(b.shape, 0.5, jnp.float32)


def draw_prior(key: PRNGKey, prior: str, shape: tuple[int, ...]) -> Array:
    """uniform U(0,1) | gaussian N(0.5, (0.5/3)²) clipped to [0,1] | fixed 0.5, of `shape`."""
    return prior_from_bits(rng.bits(key, math.prod(shape)), prior).reshape(shape)


def prior_index(values) -> np.ndarray:
    """Prior names or indices -> int32 indices into PRIORS."""
    out = []
    for p in np.asarray(values).tolist():
        if isinstance(p, str):
            require(p in PRIORS, f"prior must be one of {PRIORS}, got {p!r}")
            out.append(PRIORS.index(p))
        else:
            require(0 <= int(p) < len(PRIORS), f"prior index must be in [0, {len(PRIORS)}), got {p}")
            out.append(int(p))
    return np.asarray(out, np.int32)


def default_hyper(cfg: AdaptConfig, n: int) -> RowHyper:
    """Rows of a plain run: seed 0, cfg.lr, cfg.prior, cfg.beta (host arrays [n])."""
    return RowHyper(seed=np.zeros(n, np.int32), lr=np.full(n, float(cfg.lr), np.float32), prior=np.full(n, PRIORS.index(cfg.prior), np.int32),
                    beta=np.full(n, float(cfg.beta), np.float32))


def dataset_anchors(planner: Planner, params: Params, context) -> Array:
    """f(τ_full) of every dataset episode, [E, d_e]: the simplex space's anchors. context: the
    ContextTable of the normalised dataset (PretrainData.context)."""
    return jax.jit(planner.encode_pooled)(params, episode_means(context))


def anchors_for(cfg: AdaptConfig, planner: Planner, params: Params, context) -> Array | None:
    """What adapt_users' `anchors` should be for this config: the dataset's episode embeddings in the simplex
    space, None in the box space. context: PretrainData.context of the dataset the labels index."""
    return dataset_anchors(planner, params, context) if cfg.space == "simplex" else None


def label_mean_ple(anchors: Array, pairs: WinnerLoser) -> tuple[np.ndarray, np.ndarray]:
    """The label-only estimate (a baseline, no inversion): z_w = mean f(τ_full) of the episodes the user's
    winners come from, z_l the same for the losers. anchors [E, d_e], pairs [U, N] -> z_w, z_l [U, d_e]."""
    a = np.asarray(anchors)
    valid = np.asarray(pairs.valid, np.float32)  # [U, N]
    n = np.maximum(valid.sum(1, keepdims=True), 1.0)
    z_w = np.einsum("un,und->ud", valid, a[np.asarray(pairs.episode_w)]) / n
    z_l = np.einsum("un,und->ud", valid, a[np.asarray(pairs.episode_l)]) / n
    return z_w.astype(np.float32), z_l.astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Adapter:
    """init(key, user_ids [U], hyper=None, anchors=None) -> AdaptState; adapt_chunk(state, params, data, key) ->
    (state, {'adapt/loss': [U]}) runs cfg.chunk_size steps; user_loss(params, z_w, z_l, batch);
    draw_batch(key, diffused, pairs, row) -> one row's minibatch (what user_loss takes); the frozen planner
    and its schedule (not part of equality: the programs are)."""

    cfg: AdaptConfig
    init: Callable[..., AdaptState]
    adapt_chunk: Callable[[AdaptState, Params, AdaptData, PRNGKey], tuple[AdaptState, Metrics]]
    user_loss: Callable[..., Array]
    draw_batch: Callable[..., tuple]
    planner: Planner = dataclasses.field(compare=False)
    schedule: Schedule = dataclasses.field(compare=False)

    @property
    def d_e(self) -> int:
        return self.planner.cfg.d_e


def paired_loss(adapter: Adapter, params: Params, diffused: Array, pairs: WinnerLoser, z_w: Array, z_l: Array, key: PRNGKey,
                n_batches: int = 8) -> Array:
    """The inversion loss of R candidate PLE pairs z_w, z_l [R, d_e] of ONE user (pairs row 0), every
    candidate on the same n_batches minibatches (same pairs, steps and noise) -> [R]. Compares
    hyper-parameter settings without the minibatch noise of their training-loss histories."""
    batches = jax.vmap(lambda i: adapter.draw_batch(jax.random.fold_in(key, i), diffused, pairs, 0))(jnp.arange(n_batches))
    per = jax.vmap(lambda zw, zl: jax.vmap(lambda b: adapter.user_loss(params, zw, zl, b))(batches).mean())
    return jax.jit(per)(jnp.asarray(z_w), jnp.asarray(z_l))


def make_adapt(cfg: AdaptConfig, planner: Planner, schedule: Schedule) -> Adapter:
    cfg = cfg.validate()
    mcfg = planner.cfg
    d_e, h, s = mcfg.d_e, mcfg.horizon, mcfg.obs_dim
    dtype = compute_dtype(cfg.compute_dtype)
    adam = optax.scale_by_adam()  # lr applied per row below: optax.adam = scale_by_adam, then × −lr
    simplex = cfg.space == "simplex"
    contrastive = cfg.objective == "contrastive"

    def row_keys(key: PRNGKey, user_ids: Array, hyper: RowHyper | None) -> Array:
        """[U] keys fold_in(seed_key(key, seed), user_id) (seed 0 without hyper)."""
        if hyper is None:
            return jax.vmap(lambda uid: jax.random.fold_in(key, uid))(user_ids)
        return jax.vmap(lambda sd, uid: jax.random.fold_in(rng.seed_key(key, sd), uid))(hyper.seed, user_ids)

    def to_z(a_w: Array, a_l: Array, anchors: Array | None) -> tuple[Array, Array]:
        """What Adam moves -> the PLEs [U, d_e] (identity in the box space)."""
        if not simplex:
            return a_w, a_l
        return jax.nn.softmax(a_w, -1) @ anchors, jax.nn.softmax(a_l, -1) @ anchors

    def init(key: PRNGKey, user_ids: Array, hyper: RowHyper | None = None, anchors: Array | None = None) -> AdaptState:
        n = user_ids.shape[0]
        if simplex:
            require(anchors is not None, "adapt: space='simplex' needs anchors (dataset_anchors)")
            a_w = a_l = jnp.zeros((n, anchors.shape[0]), jnp.float32)
        else:
            b = jax.vmap(lambda k: rng.bits(jax.random.fold_in(k, 0), 2 * d_e))(row_keys(key, user_ids, hyper))  # [U, 2 d_e]
            if hyper is None:
                z = prior_from_bits(b, cfg.prior)
            else:
                z = jnp.stack([prior_from_bits(b, p) for p in PRIORS])[hyper.prior, jnp.arange(b.shape[0])]
            a_w, a_l = z[:, :d_e], z[:, d_e:]
        z_w, z_l = to_z(a_w, a_l, anchors)
        lr = jnp.full((n,), cfg.lr, jnp.float32) if hyper is None else hyper.lr.astype(jnp.float32)
        beta = jnp.full((n,), cfg.beta, jnp.float32) if hyper is None else hyper.beta.astype(jnp.float32)
        return AdaptState(jnp.zeros((), jnp.int32), z_w, z_l, a_w, a_l, adam.init((a_w, a_l)), lr, beta)

    def draw_batch(key: PRNGKey, diffused: Array, pairs: WinnerLoser, row: Array):
        """One user's minibatch from one bits draw: x_w, x_l [B, H, D] of B decided pairs picked
        uniformly with replacement, steps k_w, k_l [B] and noise n_w, n_l [B, H, D] (the contrastive
        objective uses k_w, n_w for both segments of a pair)."""
        bsz, d = cfg.batch_size, diffused.shape[-1]
        words = rng.bits(key, 3 * bsz + 2 * bsz * h * d)
        pick = rng.pick_valid(words[:bsz], pairs.valid[row])
        k = rng.to_index(words[bsz : 3 * bsz], schedule.n_steps)
        noise = rng.to_normal(words[3 * bsz :]).reshape(2, bsz, h, d)
        x_w = gather_segments(diffused, pairs.episode_w[row, pick], pairs.start_w[row, pick], h)
        x_l = gather_segments(diffused, pairs.episode_l[row, pick], pairs.start_l[row, pick], h)
        return x_w, x_l, k[:bsz], noise[0], k[bsz:], noise[1]

    def row_losses(params: Params, z_w: Array, z_l: Array, beta: Array, batches) -> Array:
        """R rows in one U-Net call: z_w, z_l [R, d_e], beta [R], batches with leading [R, B] -> loss [R]
        (params in compute dtype). paper: mean_B(err_w + err_l) on a [2RB] batch; contrastive: the six
        errors m(x^w|x^l, z_w|z_l|∅) of each pair on a [6RB] batch."""
        x_w, x_l, k_w, n_w, k_l, n_l = batches
        r, b = x_w.shape[:2]
        flat = lambda a: a.reshape((r * b,) + a.shape[2:])
        rep = lambda z: jnp.repeat(z, b, axis=0)
        if not contrastive:
            x0 = jnp.concatenate([flat(x_w), flat(x_l)])
            ctx = jnp.concatenate([rep(z_w), rep(z_l)])
            eps_fn = make_eps_fn(planner, params, ctx, jnp.ones((2 * r * b,), bool), dtype)
            err = denoising_error(eps_fn, schedule, x0, jnp.concatenate([flat(k_w), flat(k_l)]), jnp.concatenate([flat(n_w), flat(n_l)]), s)
            return err.reshape(2, r, b).sum(0).mean(-1)
        xw, xl, k, noise = flat(x_w), flat(x_l), flat(k_w), flat(n_w)
        zero = jnp.zeros((r * b, d_e), rep(z_w).dtype)
        x0 = jnp.concatenate([xw, xl, xw, xl, xw, xl])
        ctx = jnp.concatenate([rep(z_w), rep(z_w), rep(z_l), rep(z_l), zero, zero])
        use = jnp.concatenate([jnp.ones((4 * r * b,), bool), jnp.zeros((2 * r * b,), bool)])
        eps_fn = make_eps_fn(planner, params, ctx, use, dtype)
        err = denoising_error(eps_fn, schedule, x0, jnp.tile(k, 6), jnp.tile(noise, (6, 1, 1)), s).reshape(6, r, b)
        m_ww, m_lw, m_wl, m_ll = err[0], err[1], err[2], err[3]
        m_w0, m_l0 = jax.lax.stop_gradient(err[4]), jax.lax.stop_gradient(err[5])
        bt = beta[:, None]
        # z_w: winner more likely than loser, relative to ε(∅); z_l: the reverse
        loss_w = -jax.nn.log_sigmoid(bt * ((m_lw - m_l0) - (m_ww - m_w0)))
        loss_l = -jax.nn.log_sigmoid(bt * ((m_wl - m_w0) - (m_ll - m_l0)))
        return (loss_w + loss_l).mean(-1)

    def user_loss(params: Params, z_w: Array, z_l: Array, batch, beta: Array | float = cfg.beta) -> Array:
        """One user: z_w, z_l [d_e], one minibatch (draw_batch) -> scalar loss. params in compute dtype."""
        one = jax.tree_util.tree_map(lambda a: a[None], batch)
        return row_losses(params, z_w[None], z_l[None], jnp.reshape(jnp.asarray(beta, jnp.float32), (1,)), one)[0]

    def loss_of_params(a, params: Params, beta: Array, batches, anchors) -> tuple[Array, Array]:
        """fold: all rows in one U-Net call; returns (Σ_u L_u, L [U]). The gradient of the sum w.r.t. the
        stacked parameters is exactly the stack of per-row gradients."""
        z_w, z_l = to_z(a[0], a[1], anchors)
        per_user = row_losses(params, z_w, z_l, beta, batches)
        return per_user.sum(), per_user

    def step(state: AdaptState, params: Params, data: AdaptData, step_keys: Array) -> tuple[AdaptState, Array]:
        """One Adam step for every row; step_keys [U] are the rows' fold_in(row key, 1)."""
        rows = jnp.arange(data.user_ids.shape[0])
        keys = jax.vmap(lambda k: jax.random.fold_in(k, state.step))(step_keys)
        batches = jax.vmap(lambda k, r: draw_batch(k, data.diffused, data.pairs, r))(keys, rows)
        a = (state.a_w, state.a_l)
        if cfg.batching == "fold":
            (_, per_user), grads = jax.value_and_grad(loss_of_params, has_aux=True)(a, params, state.beta, batches, data.anchors)
        else:
            def one(aw, al, bt, batch):
                z_w, z_l = to_z(aw[None], al[None], data.anchors)
                return user_loss(params, z_w[0], z_l[0], batch, bt)

            per_user, grads = jax.vmap(jax.value_and_grad(one, argnums=(0, 1)))(state.a_w, state.a_l, state.beta, batches)
        direction, opt_state = adam.update(grads, state.opt_state, a)
        a_w, a_l = optax.apply_updates(a, jax.tree_util.tree_map(lambda d: -state.lr[:, None] * d, direction))
        if cfg.project and not simplex:
            a_w, a_l = jnp.clip(a_w, 0.0, 1.0), jnp.clip(a_l, 0.0, 1.0)
        z_w, z_l = to_z(a_w, a_l, data.anchors)
        return state.replace(step=state.step + 1, z_w=z_w, z_l=z_l, a_w=a_w, a_l=a_l, opt_state=opt_state), per_user

    def adapt_chunk(state: AdaptState, params: Params, data: AdaptData, key: PRNGKey) -> tuple[AdaptState, Metrics]:
        """cfg.chunk_size inversion steps; metrics: adapt/loss [U] averaged over the chunk."""
        params = cast_params(jax.lax.stop_gradient(params), dtype)
        step_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(row_keys(key, data.user_ids, data.hyper))
        state, losses = jax.lax.scan(lambda st, _: step(st, params, data, step_keys), state, None, length=cfg.chunk_size)
        return state, {"adapt/loss": losses.mean(0)}

    return Adapter(cfg, jax.jit(init), jax.jit(adapt_chunk), user_loss, draw_batch, planner, schedule)


def check_pairs(pairs: WinnerLoser, names: list[str] | None = None) -> None:
    """Every user needs at least one decided (non-tie) pair."""
    counts = np.asarray(pairs.valid).sum(-1)
    empty = np.flatnonzero(counts == 0)
    if empty.size:
        who = [names[i] for i in empty] if names else empty.tolist()
        require(False, f"labels: users {who[:5]} have no decided pair (all ties or none)")


def check_anchors(cfg: AdaptConfig, anchors: Array | None, d_e: int) -> Array | None:
    """The simplex space needs anchors [M ≥ 1, d_e] in [0, 1]; the box space takes none."""
    if cfg.space == "box":
        require(anchors is None, "adapt: anchors are only used with adapt.space='simplex'")
        return None
    require(anchors is not None, "adapt.space='simplex' needs anchors: the dataset episodes' f(τ_full) (adapt.dataset_anchors)")
    a = jnp.asarray(anchors, jnp.float32)
    require(a.ndim == 2 and a.shape[0] >= 1 and a.shape[1] == d_e, f"adapt: anchors must be [M, d_e={d_e}], got shape {tuple(a.shape)}")
    require(bool(jnp.isfinite(a).all()), "adapt: anchors contain NaN or inf")
    return a


# ---------------------------------------------------------------------------------------------
# Host loop: user chunks within a memory budget, optionally sharded over a device mesh.


def _take(tree: Any, idx: np.ndarray) -> Any:
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], tree)


@functools.lru_cache(maxsize=32)
def _sharded_program(adapter: Adapter, mesh, name: str, with_hyper: bool, n_anchors: int | None) -> Callable:
    """jit(shard_map(adapter.init | adapter.adapt_chunk)) over the mesh's row axis; cached, so
    repeated adapt_users calls reuse the compiled program (as jit does for one device)."""
    from jax.sharding import PartitionSpec as P

    ax = mesh_axis(mesh)
    hspec = P(ax) if with_hyper else None
    one = jnp.zeros((1,), jnp.int32)
    hyper = RowHyper(one, jnp.zeros((1,)), one, jnp.zeros((1,))) if with_hyper else None
    anchors = None if n_anchors is None else jnp.zeros((n_anchors, adapter.d_e))
    aspec = None if n_anchors is None else P()
    state_shape = jax.eval_shape(adapter.init, jax.random.PRNGKey(0), one, hyper, anchors)
    sspec = row_spec(state_shape, ax)
    if name == "init":
        return jax.jit(jax.shard_map(adapter.init, mesh=mesh, in_specs=(P(), P(ax), hspec, aspec), out_specs=sspec))
    dspec = AdaptData(diffused=P(), pairs=P(ax), user_ids=P(ax), hyper=hspec, anchors=aspec)
    return jax.jit(jax.shard_map(adapter.adapt_chunk, mesh=mesh, in_specs=(sspec, P(), dspec, P()), out_specs=(sspec, {"adapt/loss": P(ax)})))


class _Runner:
    """Placement and programs for one device (mesh None) or a 1-D mesh over rows (shard_map of the
    same functions: rows split over devices, params / dataset / key replicated)."""

    def __init__(self, adapter: Adapter, mesh, params: Params, diffused: Array, key: PRNGKey, anchors: Array | None = None):
        self.adapter, self.mesh = adapter, mesh
        self.axis = None if mesh is None else mesh_axis(mesh)
        self.params, self.diffused, self.key, self.anchors = put((params, diffused, key, anchors), mesh)

    def rows(self, ids: np.ndarray, pairs: WinnerLoser, hyper: RowHyper | None) -> tuple[Array, WinnerLoser, RowHyper | None]:
        from jax.sharding import PartitionSpec as P

        return put((ids, pairs, hyper), self.mesh, None if self.mesh is None else P(self.axis))

    def _sharded(self, name: str, with_hyper: bool):
        n_anchors = None if self.anchors is None else int(self.anchors.shape[0])
        return _sharded_program(self.adapter, self.mesh, name, with_hyper, n_anchors)

    def start(self, ids: Array, pairs: WinnerLoser, hyper: RowHyper | None) -> tuple[AdaptState, AdaptData]:
        init = self.adapter.init if self.mesh is None else self._sharded("init", hyper is not None)
        return init(self.key, ids, hyper, self.anchors), AdaptData(self.diffused, pairs, ids, hyper, self.anchors)

    def chunk_program(self, state: AdaptState, data: AdaptData):
        return self.adapter.adapt_chunk if self.mesh is None else self._sharded("chunk", data.hyper is not None)


@dataclasses.dataclass(frozen=True)
class AdaptPlan:
    """How adapt_users runs: `chunk.rows_per_call` rows per compiled call (a
    ple_jax.parallel.memory.ChunkPlan), the compiled step-chunk, the mesh (None: one device) and the
    seconds spent compiling."""

    chunk: Any
    run_chunk: Callable
    mesh: Any
    compile_s: float


def plan_adapt(
    adapter: Adapter,
    params: Params,
    diffused: Array,
    pairs: WinnerLoser,
    user_ids: Array,
    key: PRNGKey,
    *,
    hyper: RowHyper | None = None,
    anchors: Array | None = None,
    mesh=None,
    max_users_per_call: int | None = None,
    memory_budget_bytes: int | None = None,
) -> AdaptPlan:
    """hyper: per-row RowHyper [U] (default: seed 0, cfg.lr, cfg.prior). Choose rows per call (≤ max_users_per_call and cfg.max_users_per_call; within the budget:
    the argument, else cfg.memory_budget_bytes, else ple_jax.parallel.memory.device_budget()) and
    compile the step-chunk at that size. With a mesh, sizes are multiples of its device count and
    the budget is per device."""
    cfg = adapter.cfg
    u = int(np.shape(user_ids)[0])
    hyper = default_hyper(cfg, u) if hyper is None else hyper
    caps = [c for c in (max_users_per_call, cfg.max_users_per_call) if c is not None]
    budget = memory_budget_bytes or cfg.memory_budget_bytes or device_budget()
    n_dev = 1 if mesh is None else int(mesh.devices.size)
    anchors = check_anchors(cfg, anchors, adapter.d_e)
    runner = _Runner(adapter, mesh, params, diffused, key, anchors)
    ids_all = np.asarray(user_ids, np.int32)
    t0 = time.perf_counter()

    def compile_at(size: int):
        idx = np.minimum(np.arange(size), u - 1)
        state, data = runner.start(*runner.rows(ids_all[idx], _take(pairs, idx), _take(hyper, idx)))
        return runner.chunk_program(state, data).lower(state, runner.params, data, runner.key).compile()

    chunk, compiled = plan_rows(compile_at, u, budget, cap=min(caps) if caps else None, multiple=n_dev)
    return AdaptPlan(chunk, compiled, mesh, time.perf_counter() - t0)


def adapt_users(
    adapter: Adapter,
    params: Params,
    diffused: Array,
    pairs: WinnerLoser,
    user_ids: Array,
    key: PRNGKey,
    max_users_per_call: int | None = None,
    progress: bool = True,
    *,
    hyper: RowHyper | None = None,
    anchors: Array | None = None,
    mesh=None,
    memory_budget_bytes: int | None = None,
    plan: AdaptPlan | None = None,
) -> tuple[AdaptState, np.ndarray]:
    """Adapt U users (rows) to cfg.n_steps (rounded up to whole chunks); returns the final state and
    the [n_chunks, U] loss history. Users run in calls of `plan.chunk.rows_per_call` rows (see
    plan_adapt; the last call is padded by repeating a row), optionally sharded over `mesh`; results
    do not depend on the chunking or the mesh. anchors [M, d_e]: the simplex space's embeddings
    (`dataset_anchors`; required there, refused in the box space). Host loop, not jittable.
    """
    cfg = adapter.cfg
    require(cfg.restarts == 1, f"adapt.restarts {cfg.restarts}: restarts are chosen by compare's and ablate's PLE method "
            "(baselines PLEMethod.adapt); adapt_users (ple-jax adapt, sweeps, cross-validation) runs one inversion per row")
    check_pairs(pairs)
    u = int(np.shape(user_ids)[0])
    hyper = default_hyper(cfg, u) if hyper is None else hyper
    anchors = check_anchors(cfg, anchors, adapter.d_e)
    if plan is None:
        plan = plan_adapt(adapter, params, diffused, pairs, user_ids, key, hyper=hyper, anchors=anchors, mesh=mesh,
                          max_users_per_call=max_users_per_call, memory_budget_bytes=memory_budget_bytes)
    runner = _Runner(adapter, plan.mesh, params, diffused, key, anchors)
    ids_all = np.asarray(user_ids, np.int32)
    n_chunks = -(-cfg.n_steps // cfg.chunk_size)
    states, history = [], []
    bar = progress_bar(n_chunks * cfg.chunk_size * u, "adapt", "user·step", enabled=progress)
    for idx, n_real in row_chunks(u, plan.chunk.rows_per_call):
        state, data = runner.start(*runner.rows(ids_all[idx], _take(pairs, idx), _take(hyper, idx)))
        end = host_loop(lambda st: plan.run_chunk(st, runner.params, data, runner.key), state, n_chunks, bar,
                        units_per_chunk=cfg.chunk_size * n_real, fetch=to_host, close_bar=False,
                        postfix=lambda m: {"loss": f"{float(np.mean(m['adapt/loss'][:n_real])):.4f}"})
        states.append(jax.tree_util.tree_map(lambda a: a[:n_real] if np.ndim(a) else a, to_host(end.state)))
        history.append(np.stack([m["adapt/loss"][:n_real] for m in end.metrics]))
    bar.close()
    cat = lambda *xs: np.concatenate(xs) if np.ndim(xs[0]) else xs[0]
    merged = jax.tree_util.tree_map(cat, *states)
    return jax.tree_util.tree_map(jnp.asarray, merged), np.concatenate(history, axis=1)
