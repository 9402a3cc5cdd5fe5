"""Seed and hyper-parameter sweeps as rows of one compiled call.

A sweep point is a dict of equal-length 1-D arrays (G points; `product_grid` builds the cartesian
product). Every (point, user) pair becomes a row with its own traced hyper-parameters, so the whole
sweep is one program, compiled once for any grid values, and reuses adapt_users' / sample_users'
memory-budget chunking and device sharding. Row semantics (tests/scale/test_sweep.py):

* adapt: seed s, lr, prior p, beta b of a point give the z of
  ``adapt_users(make_adapt(cfg.replace(lr=lr, prior=p, beta=b)), ..., key=fold_in(key, s))``;
* sample: seed s, u, v of a point give the plans of
  ``sample_users(..., u=u, v=v, key=fold_in(key, s))``;
with seed 0 meaning `key` itself (ple_jax.adapt.rng.seed_key). Missing axes default to seed 0 and
the config's lr / prior / beta / u / v. A plain run and a sweep use the same compiled program.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.adapt.inversion import PRIORS, ROW_AXES, Adapter, AdaptState, RowHyper, adapt_users, prior_index
from ple_jax.data.labels import WinnerLoser
from ple_jax.errors import require
from ple_jax.types import Array, Params, PRNGKey

ADAPT_AXES = ROW_AXES
SAMPLE_AXES = ("seed", "u", "v")


def product_grid(**axes) -> dict[str, np.ndarray]:
    """Cartesian product of named value lists -> {name: [G]} (G = Π lengths, last name fastest)."""
    names = list(axes)
    combos = list(itertools.product(*(list(axes[n]) for n in names)))
    return {n: np.asarray([c[i] for c in combos]) for i, n in enumerate(names)}


def _grid_size(grid: dict, allowed: tuple[str, ...], what: str) -> int:
    unknown = set(grid) - set(allowed)
    require(not unknown, f"{what}: unknown grid axes {sorted(unknown)} (known: {list(allowed)})")
    require(bool(grid), f"{what}: empty grid")
    sizes = {k: np.shape(v) for k, v in grid.items()}
    g = next(iter(sizes.values()))
    require(all(s == g for s in sizes.values()) and len(g) == 1, f"{what}: grid values must be 1-D arrays of one length, got shapes {sizes}")
    return int(g[0])


def sweep_adapt(
    adapter: Adapter,
    params: Params,
    diffused: Array,
    pairs: WinnerLoser,
    user_ids: Array,
    key: PRNGKey,
    grid: dict,
    **adapt_kwargs,
) -> tuple[AdaptState, np.ndarray]:
    """Adapt every user at every grid point -> (state with leading [G, U], loss history [n_chunks, G, U]).

    grid: {'seed': [G] int, 'lr': [G] float, 'prior': [G] names or indices, 'beta': [G] float}, any subset.
    adapt_kwargs go to adapt_users (mesh, max_users_per_call, memory_budget_bytes, progress).
    """
    g = _grid_size(grid, ADAPT_AXES, "sweep_adapt")
    cfg = adapter.cfg
    u = int(np.shape(user_ids)[0])
    per_point = {
        "seed": np.asarray(grid.get("seed", np.zeros(g)), np.int32),
        "lr": np.asarray(grid.get("lr", np.full(g, float(cfg.lr))), np.float32),
        "prior": prior_index(grid["prior"]) if "prior" in grid else np.full(g, PRIORS.index(cfg.prior), np.int32),
        "beta": np.asarray(grid.get("beta", np.full(g, float(cfg.beta))), np.float32),
    }
    require(bool((per_point["lr"] > 0).all()), f"sweep_adapt: lr must be > 0, got {per_point['lr']}")
    require(bool((per_point["beta"] > 0).all()), f"sweep_adapt: beta must be > 0, got {per_point['beta']}")
    hyper = RowHyper(**{k: np.repeat(v, u) for k, v in per_point.items()})  # row = point·U + user
    tile = lambda a: np.tile(np.asarray(a), (g,) + (1,) * (np.ndim(a) - 1))
    tiled = WinnerLoser(*(tile(getattr(pairs, f.name)) for f in dataclasses.fields(WinnerLoser)))
    state, hist = adapt_users(adapter, params, diffused, tiled, tile(user_ids), key, hyper=hyper, **adapt_kwargs)
    unflat = lambda a: jnp.reshape(a, (g, u) + a.shape[1:]) if jnp.ndim(a) else a
    return jax.tree_util.tree_map(unflat, state), hist.reshape(hist.shape[0], g, u)


def sweep_sample(planner, params, schedule, cfg, z_w: Array, z_l: Array, x_cond: Array, key: PRNGKey, grid: dict, **sample_kwargs) -> np.ndarray:
    """Plans for every user at every grid point -> [G, U, N, H, D].

    z_w, z_l [U, d_e] (one PLE pair per user; for per-point PLEs, e.g. from sweep_adapt, call
    sample_users on the flattened rows); x_cond [N, D'] or [U, N, D']; grid {'seed', 'u', 'v'}.
    """
    from ple_jax.parallel.sample import sample_users

    g = _grid_size(grid, SAMPLE_AXES, "sweep_sample")
    z_w, z_l = np.asarray(z_w), np.asarray(z_l)
    u = z_w.shape[0]
    user_ids = np.asarray(sample_kwargs.pop("user_ids", np.arange(u)), np.int32)
    rep = lambda name, d: np.repeat(np.asarray(grid.get(name, np.full(g, d)), np.float32), u)
    x = np.asarray(x_cond)
    plans = sample_users(planner, params, schedule, cfg, np.tile(z_w, (g, 1)), np.tile(z_l, (g, 1)),
                         x if x.ndim == 2 else np.tile(x, (g, 1, 1)), key, user_ids=np.tile(user_ids, g),
                         u=rep("u", float(cfg.u)), v=rep("v", float(cfg.v)),
                         seeds=np.repeat(np.asarray(grid.get("seed", np.zeros(g)), np.int32), u), **sample_kwargs)
    return plans.reshape((g, u) + plans.shape[1:])
