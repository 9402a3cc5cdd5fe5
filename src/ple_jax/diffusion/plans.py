"""Plans for many users in few compiled calls: rows (users, or users × sweep points) in chunks that
fit a memory budget, optionally sharded over a device mesh (ple_jax.parallel: memory planning, sharding).

Row r gets key ``fold_in(seed_key(key, seed_r), user_id_r)`` (seed_key(key, 0) = key,
seed_key(key, s) = fold_in(key, s); seeds default to 0), its own z_w, z_l and guidance weights u_r, v_r, and N start states, so its plans do
not depend on the chunking, the mesh or the other rows (tests/scale/test_batching.py).

`sweep_sample`: seed s, u, v of a grid point (ple_jax.parallel.product_grid) give the plans of
``sample_users(..., u=u, v=v, key=fold_in(key, s))``, every (point, user) a row of the same program.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from ple_jax.config import SampleConfig
from ple_jax.diffusion.sampling import ple_guided_eps, sample
from ple_jax.diffusion.schedule import Schedule
from ple_jax.errors import require
from ple_jax.models.planner import Planner
from ple_jax.parallel.grid import grid_size
from ple_jax.parallel.memory import ChunkPlan, device_budget, plan_rows, row_chunks
from ple_jax.parallel.sharding import mesh_axis, put, to_host
from ple_jax.progress import progress_iter
from ple_jax.rng import seed_key
from ple_jax.types import Array, Params, PRNGKey

SAMPLE_AXES = ("seed", "u", "v")


def make_sample_rows(planner: Planner, cfg: SampleConfig, clip: bool = True, shared_starts: bool = False) -> Callable:
    """-> rows_fn(params, schedule, key, user_ids [R], seeds [R], z_w, z_l [R, d_e], u, v [R],
    x_cond [R, N, D'] (or [N, D'] with shared_starts)) -> plans [R, N, H, D]."""
    cfg = cfg.validate()
    h, s = planner.cfg.horizon, planner.cfg.obs_dim

    def one(params, schedule, key, zw, zl, u, v, x_cond):
        n = x_cond.shape[0]
        eps = ple_guided_eps(planner, params, jnp.broadcast_to(zw, (n, zw.shape[-1])), jnp.broadcast_to(zl, (n, zl.shape[-1])), u, v)
        return sample(eps, schedule, cfg, key, x_cond, h, s, clip=clip)

    def rows_fn(params, schedule, key, user_ids, seeds, z_w, z_l, u, v, x_cond):
        keys = jax.vmap(lambda sd, uid: jax.random.fold_in(seed_key(key, sd), uid))(seeds, user_ids)
        x_axis = None if shared_starts else 0
        return jax.vmap(one, in_axes=(None, None, 0, 0, 0, 0, 0, x_axis))(params, schedule, keys, z_w, z_l, u, v, x_cond)

    return rows_fn


@functools.lru_cache(maxsize=32)
def _program(planner: Planner, cfg: SampleConfig, clip: bool, shared_starts: bool, mesh) -> Callable:
    """jit (or jit of shard_map over the mesh's rows) of (shared, rows) -> plans; cached, so repeated
    calls with one configuration reuse the compiled program."""
    rows_fn = make_sample_rows(planner, cfg, clip, shared_starts)

    def call(sh, rows):
        x = sh["x_cond"] if shared_starts else rows["x_cond"]
        return rows_fn(sh["params"], sh["schedule"], sh["key"], rows["user_ids"], rows["seeds"], rows["z_w"], rows["z_l"], rows["u"], rows["v"], x)

    if mesh is None:
        return jax.jit(call)
    axis = mesh_axis(mesh)
    return jax.jit(jax.shard_map(call, mesh=mesh, in_specs=(P(), P(axis)), out_specs=P(axis)))


@dataclasses.dataclass(frozen=True)
class SamplePlan:
    chunk: ChunkPlan
    run: Callable
    compile_s: float


def sample_users(
    planner: Planner,
    params: Params,
    schedule: Schedule,
    cfg: SampleConfig,
    z_w: Array,
    z_l: Array,
    x_cond: Array,
    key: PRNGKey,
    *,
    user_ids: Array | None = None,
    u: Array | float | None = None,
    v: Array | float | None = None,
    seeds: Array | None = None,
    clip: bool = True,
    mesh=None,
    max_users_per_call: int | None = None,
    memory_budget_bytes: int | None = None,
    progress: bool = False,
    return_plan: bool = False,
    plan: SamplePlan | None = None,
):
    """N plans for each of U rows -> numpy [U, N, H, D] (normalised space).

    z_w, z_l [U, d_e]; x_cond [U, N, D'] per-row start states or [N, D'] shared; user_ids [U]
    (default 0..U−1); u, v scalars or [U] (default cfg.u, cfg.v); seeds scalar or [U] (default 0; see
    the module docstring). Rows per call:
    ≤ max_users_per_call / cfg.max_users_per_call and within the memory budget (per device with a
    mesh; see ple_jax.parallel.memory). With return_plan, returns (plans, SamplePlan); passing that
    plan back (same shapes, mesh and config) skips planning and compiling.
    """
    z_w, z_l = np.asarray(z_w, np.float32), np.asarray(z_l, np.float32)
    n_rows = z_w.shape[0]
    require(z_w.ndim == 2 and z_l.shape == z_w.shape, f"sample_users: z_w, z_l must both be [U, d_e], got {z_w.shape}, {z_l.shape}")
    x_cond = np.asarray(x_cond, np.float32)
    shared_starts = x_cond.ndim == 2
    require(shared_starts or (x_cond.ndim == 3 and x_cond.shape[0] == n_rows),
            f"sample_users: x_cond must be [N, D'] or [U={n_rows}, N, D'], got {x_cond.shape}")
    full = lambda a, d: np.broadcast_to(np.asarray(d if a is None else a, np.float32), (n_rows,)).copy()
    rows_all = {
        "user_ids": np.arange(n_rows, dtype=np.int32) if user_ids is None else np.asarray(user_ids, np.int32),
        "seeds": np.zeros(n_rows, np.int32) if seeds is None else np.broadcast_to(np.asarray(seeds, np.int32), (n_rows,)).copy(),
        "z_w": z_w, "z_l": z_l, "u": full(u, float(cfg.u)), "v": full(v, float(cfg.v)),
        "x_cond": None if shared_starts else x_cond,
    }
    axis = None if mesh is None else mesh_axis(mesh)
    shared = put({"params": params, "schedule": schedule, "key": key, "x_cond": x_cond if shared_starts else None}, mesh)
    program = _program(planner, cfg, clip, shared_starts, mesh)
    take = lambda idx: put(jax.tree_util.tree_map(lambda a: a[idx], rows_all), mesh, None if mesh is None else P(axis))

    if plan is None:
        caps = [c for c in (max_users_per_call, cfg.max_users_per_call) if c is not None]
        budget = memory_budget_bytes or cfg.memory_budget_bytes or device_budget()
        t0 = time.perf_counter()
        compile_at = lambda size: program.lower(shared, take(np.minimum(np.arange(size), n_rows - 1))).compile()
        chunk, compiled = plan_rows(compile_at, n_rows, budget, cap=min(caps) if caps else None,
                                    multiple=1 if mesh is None else int(mesh.devices.size))
        plan = SamplePlan(chunk, compiled, time.perf_counter() - t0)
    out = []
    for idx, n_real in progress_iter(row_chunks(n_rows, plan.chunk.rows_per_call), "sample", "call", enabled=progress):
        out.append(to_host(plan.run(shared, take(idx)))[:n_real])
    plans = np.concatenate(out)
    return (plans, plan) if return_plan else plans


def sweep_sample(planner, params, schedule, cfg, z_w: Array, z_l: Array, x_cond: Array, key: PRNGKey, grid: dict, **sample_kwargs) -> np.ndarray:
    """Plans for every user at every grid point -> [G, U, N, H, D].

    z_w, z_l [U, d_e] (one PLE pair per user; for per-point PLEs, e.g. from adapt.sweep_adapt, call
    sample_users on the flattened rows); x_cond [N, D'] or [U, N, D']; grid {'seed', 'u', 'v'}.
    """
    g = grid_size(grid, SAMPLE_AXES, "sweep_sample")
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


__all__ = ["SAMPLE_AXES", "SamplePlan", "make_sample_rows", "sample_users", "sweep_sample"]
