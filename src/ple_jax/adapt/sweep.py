"""Seed and hyper-parameter sweeps of preference inversion as rows of one compiled call.

A sweep point is a dict of equal-length 1-D arrays (G points; ple_jax.parallel.product_grid builds the
cartesian product). Every (point, user) pair becomes a row with its own traced hyper-parameters, so the
whole sweep is one program, compiled once for any grid values, and reuses adapt_users' memory-budget
chunking and device sharding. Seed s, lr, prior p, beta b of a point give the z of
``adapt_users(make_adapt(cfg.replace(lr=lr, prior=p, beta=b)), ..., key=fold_in(key, s))``, with seed 0
meaning `key` itself (ple_jax.rng.seed_key); missing axes default to seed 0 and the config's lr / prior /
beta. A plain run and a sweep use the same compiled program (tests/scale/test_batching.py).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.adapt.inversion import PRIORS, ROW_AXES, Adapter, AdaptState, RowHyper, adapt_users, prior_index
from ple_jax.data.labels import WinnerLoser
from ple_jax.errors import require
from ple_jax.parallel.grid import grid_size
from ple_jax.types import Array, Params, PRNGKey

ADAPT_AXES = ROW_AXES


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
    g = grid_size(grid, ADAPT_AXES, "sweep_adapt")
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


__all__ = ["ADAPT_AXES", "sweep_adapt"]
