"""Scale, generically: memory-budget chunking over rows, device sharding (jax.sharding), sweep grids.

  memory    plan_rows / device_budget: rows per compiled call from XLA's memory analysis
  sharding  user_mesh, put, to_host, initialize_distributed (multi-host via jax.distributed)
  grid      product_grid, grid_size: a sweep's points, each (point, user) pair a row
The runners that use them live with what they run: ple_jax.adapt (adapt_users, sweep_adapt; mesh=,
memory_budget_bytes=, hyper=) and ple_jax.diffusion (sample_users, sweep_sample).
"""

from ple_jax.parallel.grid import grid_size, product_grid
from ple_jax.parallel.memory import ChunkPlan, device_budget, plan_rows, program_bytes
from ple_jax.parallel.sharding import initialize_distributed, put, to_host, user_mesh

__all__ = ["ChunkPlan", "device_budget", "plan_rows", "program_bytes", "initialize_distributed", "put", "to_host", "user_mesh",
           "grid_size", "product_grid"]
