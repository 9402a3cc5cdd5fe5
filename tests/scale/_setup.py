"""One tiny setup shared by the scale tests and their subprocess (tests/scale/test_sharding.py)."""

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.config import AdaptConfig, ModelConfig, SampleConfig
from ple_jax.data.labels import WinnerLoser
from ple_jax.diffusion import cosine_schedule
from ple_jax.models import Planner

MODEL = ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=8, dim_mults=(1,), d_e=4)
ADAPT = AdaptConfig(n_steps=8, chunk_size=8, batch_size=4, lr=5e-2)
SAMPLE = SampleConfig(n_steps=3, u=0.02, v=0.5)
N_USERS, N_PAIRS, N_PLANS = 6, 8, 3
KEY = jax.random.PRNGKey(3)


def numpy_params(planner: Planner, seed: int = 0):
    """Parameters of the planner's shapes drawn with numpy (kernels N(0, 1/fan_in), scales 1, biases
    0): Flax's own init is one more XLA program, ~25 s to compile on the loaded 2-core CPU."""
    rng = np.random.default_rng(seed)
    shapes = jax.eval_shape(planner._init, jax.random.PRNGKey(0))

    def one(path, leaf):
        name = path[-1].key
        if name == "kernel":
            fan_in = int(np.prod(leaf.shape[:-1]))
            return jnp.asarray(rng.normal(0, fan_in**-0.5, leaf.shape), jnp.float32)
        return jnp.full(leaf.shape, 1.0 if name == "scale" else 0.0, jnp.float32)

    return jax.tree_util.tree_map_with_path(one, shapes)


def build():
    """-> planner, params, schedule, diffused [16, 24, 4], pairs [6, 8] (some invalid), x_cond [3, 4]."""
    planner = Planner(MODEL)
    params = numpy_params(planner)
    rng = np.random.default_rng(0)
    diffused = jnp.asarray(rng.normal(0, 0.5, (16, 24, 4)), jnp.float32)
    side = lambda: (rng.integers(0, 16, (N_USERS, N_PAIRS)), rng.integers(0, 24 - 8 + 1, (N_USERS, N_PAIRS)))
    (ew, sw), (el, sl) = side(), side()
    valid = rng.random((N_USERS, N_PAIRS)) < 0.7
    valid[:, 0] = True
    pairs = WinnerLoser(*(jnp.asarray(a, jnp.int32) for a in (ew, sw, el, sl)), valid=jnp.asarray(valid))
    x_cond = jnp.asarray(rng.normal(0, 0.5, (N_PLANS, 4)), jnp.float32)
    return planner, params, cosine_schedule(20), diffused, pairs, x_cond


# Plans of differently batched calls agree to rounding, not bit for bit: XLA:CPU rounds a row differently at
# different batch sizes (~1e-6), and the guided DDIM steps through the tiny random U-Net amplify it unevenly.
# Most elements stay within PLAN_ROUNDING; a few grow (measured up to 3.7e-4 in one plan of 36 on an AMD EPYC
# CPU, 7.5e-5 on another). A mixed-up user, key or row moves every plan by far more than PLAN_AMPLIFIED
# (test_sample_users_chunking_and_rows checks that rows are that far apart).
PLAN_ROUNDING = 2e-5
PLAN_AMPLIFIED = 2e-3


def assert_plans_agree(actual, desired):
    """[..., H, D] plans of two differently batched calls: the bulk to rounding, every element to its amplification."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    assert actual.shape == desired.shape, (actual.shape, desired.shape)
    err = np.abs(actual - desired)
    assert np.median(err) <= PLAN_ROUNDING and np.quantile(err, 0.9) <= PLAN_ROUNDING and err.max() <= PLAN_AMPLIFIED, (
        f"median {np.median(err):.2e}, 90 % {np.quantile(err, 0.9):.2e}, max {err.max():.2e}")
