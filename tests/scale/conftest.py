"""Session fixtures of the scale tests: one tiny planner, one adapt and one sample run on a single
device (6 users in one call) that the chunking, precision, sweep and sharding tests compare against."""

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

import _setup  # noqa: E402

from ple_jax.adapt import adapt_users, make_adapt, plan_adapt  # noqa: E402
from ple_jax.diffusion import sample_users  # noqa: E402


@pytest.fixture(scope="session")
def scale_setup():
    return _setup.build()


@pytest.fixture(scope="session")
def adapter(scale_setup):
    planner, _, schedule, *_ = scale_setup
    return make_adapt(_setup.ADAPT, planner, schedule)


@pytest.fixture(scope="session")
def base_adapt(scale_setup, adapter):
    """(plan, state, history) of all 6 users in one call."""
    _, params, _, diffused, pairs, _ = scale_setup
    ids = jnp.arange(_setup.N_USERS)
    plan = plan_adapt(adapter, params, diffused, pairs, ids, _setup.KEY)
    state, hist = adapt_users(adapter, params, diffused, pairs, ids, _setup.KEY, progress=False, plan=plan)
    return plan, state, hist


@pytest.fixture(scope="session")
def base_ples(base_adapt):
    _, state, _ = base_adapt
    return np.asarray(state.z_w), np.asarray(state.z_l)


@pytest.fixture(scope="session")
def base_plans(scale_setup, base_ples):
    """[6, 3, H, D] plans of the base PLEs, all rows in one call."""
    planner, params, schedule, _, _, x_cond = scale_setup
    z_w, z_l = base_ples
    plans, plan = sample_users(planner, params, schedule, _setup.SAMPLE, z_w, z_l, x_cond, _setup.KEY, return_plan=True)
    assert plan.chunk.n_calls == 1
    return plans
