"""Sweep grids: a sweep point is a dict of equal-length 1-D arrays (G points), and every (point, user) pair
becomes a row of one compiled call. `product_grid` builds the cartesian product of named value lists;
`grid_size` checks a grid's axes and returns G. The sweeps themselves live with what they sweep:
ple_jax.adapt.sweep_adapt (seed, lr, prior, beta) and ple_jax.diffusion.sweep_sample (seed, u, v).
"""

from __future__ import annotations

import itertools

import numpy as np

from ple_jax.errors import require


def product_grid(**axes) -> dict[str, np.ndarray]:
    """Cartesian product of named value lists -> {name: [G]} (G = Π lengths, last name fastest)."""
    names = list(axes)
    combos = list(itertools.product(*(list(axes[n]) for n in names)))
    return {n: np.asarray([c[i] for c in combos]) for i, n in enumerate(names)}


def grid_size(grid: dict, allowed: tuple[str, ...], what: str) -> int:
    """G of a grid {axis: [G]} whose axes are among `allowed` (refused otherwise, naming `what`)."""
    unknown = set(grid) - set(allowed)
    require(not unknown, f"{what}: unknown grid axes {sorted(unknown)} (known: {list(allowed)})")
    require(bool(grid), f"{what}: empty grid")
    sizes = {k: np.shape(v) for k, v in grid.items()}
    g = next(iter(sizes.values()))
    require(all(s == g for s in sizes.values()) and len(g) == 1, f"{what}: grid values must be 1-D arrays of one length, got shapes {sizes}")
    return int(g[0])


__all__ = ["grid_size", "product_grid"]
