"""Choosing an inversion's hyper-parameters on held-out labels, never on the utility a result reports.

The frozen planner turns a PLE pair into a preference over segments. With d(x, c) = m(x, c) − m(x, ∅) (the
per-element denoising error under context c minus that under ε(∅), the same k and ε for both segments of a
pair; < 0 where c explains x better than the unconditional model),

    Δ(z) = d(x^l, z) − d(x^w, z)                     (> 0: z favours the pair's winner)
    M(u) = (1+u) Δ(z_w) − u Δ(z_l)                    (the guided sampler's log-ratio to ε(∅), up to the factor 1+v)

and the predicted label is 1[M(u) > 0], its probability σ(β M(u)). `pair_margins` estimates Δ(z_w), Δ(z_l) of
every pair with `n_draws` shared (k, ε) draws (the same draws for every candidate: differences between
candidates are paired). `cross_validate` splits each user's decided pairs into folds, adapts every
(fold, grid point, user) row in ONE adapt_users call (rows with their own seed, lr, prior, β), and scores
each row on its fold's held-out pairs: accuracy and mean log-likelihood. v only scales M, so neither score
can choose it; u can.

    res = cross_validate(adapter, params, diffused, pairs, user_ids, key, grid={"beta": [30, 100, 300]}, u_values=(0, 0.02))
    res.best()   # the grid point and u with the highest held-out accuracy over all users (log-likelihood breaks ties)
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.adapt.inversion import ROW_AXES, Adapter, RowHyper, adapt_users, default_hyper, prior_index
from ple_jax.data.episodes import gather_segments
from ple_jax.data.labels import WinnerLoser
from ple_jax.diffusion.losses import denoising_error
from ple_jax.errors import require
from ple_jax.types import Array, Params, PRNGKey


def pair_margins(adapter: Adapter, params: Params, diffused: Array, pairs: WinnerLoser, z_w: Array, z_l: Array,
                 key: PRNGKey, n_draws: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Rows r with PLEs z_w, z_l [R, d_e] and pairs [R, N] -> Δ(z_w), Δ(z_l) [R, N] (mean over n_draws draws of
    (k, ε); draw j of pair n is the same for every row). Rows are mapped one at a time (memory: 6·N·n_draws
    segments per U-Net call)."""
    planner, schedule = adapter.planner, adapter.schedule
    h, s = planner.cfg.horizon, planner.cfg.obs_dim
    n, d = pairs.valid.shape[1], diffused.shape[-1]
    k_key, e_key = jax.random.split(key)
    k = jax.random.randint(k_key, (n, n_draws), 0, schedule.n_steps).reshape(-1)
    noise = jax.random.normal(e_key, (n * n_draws, h, d))

    def one(row):
        zw, zl, ew, sw, el, sl = row
        rep = lambda a: jnp.repeat(a, n_draws, axis=0)
        x_w, x_l = rep(gather_segments(diffused, ew, sw, h)), rep(gather_segments(diffused, el, sl, h))
        b = x_w.shape[0]
        ctx = jnp.concatenate([jnp.broadcast_to(c, (2 * b, zw.shape[-1])) for c in (zw, zl)] + [jnp.zeros((2 * b, zw.shape[-1]))])
        use = jnp.concatenate([jnp.ones((4 * b,), bool), jnp.zeros((2 * b,), bool)])
        x0 = jnp.concatenate([x_w, x_l] * 3)
        err = denoising_error(lambda x, kk: planner.eps(params, x, kk, ctx, use), schedule, x0, jnp.tile(k, 6), jnp.tile(noise, (6, 1, 1)), s)
        m = err.reshape(6, n, n_draws).mean(-1)  # [w|z_w, l|z_w, w|z_l, l|z_l, w|∅, l|∅]
        d_w, d_l = (m[0] - m[4], m[1] - m[5]), (m[2] - m[4], m[3] - m[5])
        return d_w[1] - d_w[0], d_l[1] - d_l[0]

    rows = (jnp.asarray(z_w), jnp.asarray(z_l), pairs.episode_w, pairs.start_w, pairs.episode_l, pairs.start_l)
    dw, dl = jax.jit(lambda r: jax.lax.map(one, r))(rows)
    return np.asarray(dw), np.asarray(dl)


def label_loglik(d_w: np.ndarray, d_l: np.ndarray, valid: np.ndarray, u: float, beta: float) -> np.ndarray:
    """pair_margins' Δ(z_w), Δ(z_l) [R, N] and valid [R, N] -> each row's mean log σ(β M(u)) over its decided pairs [R]."""
    m = (1.0 + u) * np.asarray(d_w) - u * np.asarray(d_l)
    valid = np.asarray(valid, bool)
    return np.where(valid, -np.logaddexp(0.0, -beta * m), 0.0).sum(-1) / np.maximum(valid.sum(-1), 1)


def best_restarts(adapter: Adapter, params: Params, diffused: Array, pairs: WinnerLoser, z_w: Array, z_l: Array, restarts: int,
                  key: PRNGKey, u: float, n_draws: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Rows j·U + i (restart j of user i; pairs [R·U, N], z [R·U, d_e]) -> (the row of each user's restart whose z give
    its labels the highest likelihood [U], every row's likelihood [R, U]). The likelihood is label_loglik at the
    config's β and the sampler's u, with n_draws shared (k, ε) draws per pair (the same for every restart)."""
    d_w, d_l = pair_margins(adapter, params, diffused, pairs, z_w, z_l, key, n_draws)
    ll = label_loglik(d_w, d_l, pairs.valid, u, float(adapter.cfg.beta)).reshape(restarts, -1)  # [R, U]
    u_n = ll.shape[1]
    return ll.argmax(0) * u_n + np.arange(u_n), ll


def fold_of_pairs(valid: np.ndarray, user_ids: np.ndarray, n_folds: int, seed: int = 0) -> np.ndarray:
    """valid [U, N] -> fold [U, N] int (−1 where not decided): each user's decided pairs dealt round-robin over
    n_folds in an order shuffled by (seed, user id) only, so a user's folds do not depend on who else is in the file."""
    valid = np.asarray(valid, bool)
    fold = np.full(valid.shape, -1, np.int64)
    for i, uid in enumerate(np.asarray(user_ids)):
        idx = np.flatnonzero(valid[i])
        order = np.random.default_rng([seed, int(uid)]).permutation(idx.size)
        fold[i, idx[order]] = np.arange(idx.size) % n_folds
    return fold


@dataclasses.dataclass(frozen=True)
class CVResult:
    """Held-out scores of every (grid point g, u value j, user i): accuracy, loglik [G, J, U] (means over the
    user's held-out pairs), n_pairs [U]; grid {axis: [G]}, u_values [J]."""

    grid: dict
    u_values: tuple
    accuracy: np.ndarray
    loglik: np.ndarray
    n_pairs: np.ndarray

    def table(self) -> list[dict]:
        """One row per (grid point, u): the grid values, u, pair-weighted held-out accuracy and log-likelihood over users."""
        w = self.n_pairs / self.n_pairs.sum()
        rows = []
        for g in range(self.accuracy.shape[0]):
            for j, u in enumerate(self.u_values):
                rows.append({**{k: float(v[g]) if np.ndim(v) else v for k, v in self.grid.items()}, "u": float(u),
                             "heldout_accuracy": float((self.accuracy[g, j] * w).sum()), "heldout_loglik": float((self.loglik[g, j] * w).sum())})
        return rows

    def best(self) -> dict:
        """The (grid point, u) row of `table` with the highest held-out accuracy (then log-likelihood)."""
        return max(self.table(), key=lambda r: (round(r["heldout_accuracy"], 9), r["heldout_loglik"]))


def cross_validate(adapter: Adapter, params: Params, diffused: Array, pairs: WinnerLoser, user_ids: Array, key: PRNGKey, *,
                   grid: dict | None = None, u_values: tuple[float, ...] = (0.02,), n_folds: int = 5, n_draws: int = 16,
                   anchors: Array | None = None, fold_seed: int = 0, progress: bool = False, **adapt_kwargs) -> CVResult:
    """Adapt on all but one fold of each user's decided pairs, for every grid point, and score the held-out fold.

    grid: {'seed' | 'lr' | 'prior' | 'beta': [G]} (ROW_AXES, the adapt sweep's axes; empty: the config alone).
    Rows are (fold, grid point, user), one adapt_users call; scoring uses `key`'s fold_in(·, 1) draws for all rows.
    """
    cfg = adapter.cfg
    grid = {k: np.asarray(v) for k, v in (grid or {}).items()}
    unknown = set(grid) - set(ROW_AXES)
    require(not unknown, f"cross_validate: unknown grid axes {sorted(unknown)} (known: {list(ROW_AXES)})")
    g_n = len(next(iter(grid.values()))) if grid else 1
    require(all(len(v) == g_n for v in grid.values()), "cross_validate: grid axes must have one length")
    require(n_folds >= 2, f"cross_validate: n_folds must be >= 2, got {n_folds}")
    require(len(u_values) >= 1 and all(u >= 0 for u in u_values), f"cross_validate: u_values must be >= 0, got {u_values}")
    valid = np.asarray(pairs.valid, bool)
    u_n = valid.shape[0]
    require(bool((valid.sum(1) >= n_folds).all()), f"cross_validate: every user needs >= {n_folds} decided pairs")
    ids = np.asarray(user_ids, np.int32)
    fold = fold_of_pairs(valid, ids, n_folds, fold_seed)  # [U, N]
    base = default_hyper(cfg, g_n)
    point = {
        "seed": np.asarray(grid.get("seed", base.seed), np.int32),
        "lr": np.asarray(grid.get("lr", base.lr), np.float32),
        "prior": prior_index(grid["prior"]) if "prior" in grid else base.prior,
        "beta": np.asarray(grid.get("beta", base.beta), np.float32),
    }
    # rows: (fold f, point g, user i) -> f·G·U + g·U + i
    rep_rows = lambda a: np.tile(np.asarray(a), (n_folds * g_n,) + (1,) * (np.ndim(a) - 1))
    train_valid = np.concatenate([np.tile(valid & (fold != f), (g_n, 1)) for f in range(n_folds)])
    rows = WinnerLoser(rep_rows(pairs.episode_w), rep_rows(pairs.start_w), rep_rows(pairs.episode_l), rep_rows(pairs.start_l), jnp.asarray(train_valid))
    hyper = RowHyper(**{k: np.tile(np.repeat(v, u_n), n_folds) for k, v in point.items()})
    state, _ = adapt_users(adapter, params, diffused, rows, rep_rows(ids), key, hyper=hyper, anchors=anchors, progress=progress, **adapt_kwargs)
    d_w, d_l = pair_margins(adapter, params, diffused, rows, state.z_w, state.z_l, jax.random.fold_in(key, 1), n_draws)
    d_w, d_l = d_w.reshape(n_folds, g_n, u_n, -1), d_l.reshape(n_folds, g_n, u_n, -1)
    test = np.stack([valid & (fold == f) for f in range(n_folds)])[:, None]  # [F, 1, U, N]
    beta = point["beta"][None, :, None, None]
    n_pairs = valid.sum(1)
    acc, ll = [], []
    for u in u_values:
        m = (1.0 + u) * d_w - u * d_l
        correct = np.where(test, (m > 0).astype(np.float64), 0.0).sum((0, 3))  # [G, U]
        logp = np.where(test, -np.logaddexp(0.0, -beta * m), 0.0).sum((0, 3))
        acc.append(correct / n_pairs)
        ll.append(logp / n_pairs)
    return CVResult({k: v for k, v in point.items() if k in grid}, tuple(u_values),
                    np.stack(acc, 1), np.stack(ll, 1), n_pairs)
