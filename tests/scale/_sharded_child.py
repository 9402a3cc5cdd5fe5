"""Run by test_sharding.py in a fresh process with 4 virtual CPU devices (XLA_FLAGS must be set
before jax starts): adapt and sample the shared tiny setup sharded over a 4-device mesh and save
the results to argv[1] (.npz)."""

import os
import sys

assert "--xla_force_host_platform_device_count=4" in os.environ.get("XLA_FLAGS", ""), "XLA_FLAGS must give 4 CPU devices"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
import _setup  # noqa: E402

from ple_jax.adapt import adapt_users, make_adapt, plan_adapt  # noqa: E402
from ple_jax.diffusion import sample_users  # noqa: E402
from ple_jax.parallel import initialize_distributed, user_mesh  # noqa: E402


def main(out: str) -> None:
    assert initialize_distributed() is False  # one process: nothing to initialise
    assert jax.device_count() == 4, jax.devices()
    mesh = user_mesh()
    planner, params, schedule, diffused, pairs, x_cond = _setup.build()
    adapter = make_adapt(_setup.ADAPT, planner, schedule)
    ids = jnp.arange(_setup.N_USERS)
    plan = plan_adapt(adapter, params, diffused, pairs, ids, _setup.KEY, mesh=mesh)
    z_sharding = plan.run_chunk.input_shardings[0][0].z_w
    state, hist = adapt_users(adapter, params, diffused, pairs, ids, _setup.KEY, progress=False, plan=plan)
    plans = sample_users(planner, params, schedule, _setup.SAMPLE, np.asarray(state.z_w), np.asarray(state.z_l), x_cond, _setup.KEY, mesh=mesh)
    np.savez(out, z_w=np.asarray(state.z_w), z_l=np.asarray(state.z_l), hist=hist, plans=plans,
             rows_per_call=plan.chunk.rows_per_call, n_devices_z=len(z_sharding.device_set), z_spec=str(z_sharding.spec))


if __name__ == "__main__":
    main(sys.argv[1])
