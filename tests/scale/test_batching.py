"""Chunking over users within a memory budget, bf16 adaptation, and sweeps as one call: each against
the plain one-call / separate-call answer (tiny U-Net; see conftest.py)."""

import types

import _setup
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.adapt import PRIORS, AdaptData, adapt_users, make_adapt, plan_adapt, sweep_adapt
from ple_jax.adapt.inversion import default_hyper
from ple_jax.diffusion import ple_guided_eps, sample, sample_users, sweep_sample
from ple_jax.errors import PleInputError
from ple_jax.parallel import plan_rows, product_grid
from ple_jax.parallel.memory import row_chunks

IDS = jnp.arange(_setup.N_USERS)
# float32 rounding: XLA:CPU's matmul and reduction kernels round a row differently at different batch
# sizes (a [56,16]@[16,32] Dense differs from the [24,16] one by 7e-7 in the shared rows), so results
# of differently chunked calls agree to rounding, not bit for bit.
ROUNDING = 2e-6


# --- memory-budget planning: the linear model, with a fake "compiler" of known memory -----------

def fake_compiler(fixed, per_row, temp_fixed=0):
    stats = lambda s: types.SimpleNamespace(temp_size_in_bytes=temp_fixed + per_row * s, argument_size_in_bytes=fixed,
                                            output_size_in_bytes=0, alias_size_in_bytes=0)
    sizes = []

    def compile_at(s):
        sizes.append(s)
        return types.SimpleNamespace(memory_analysis=lambda: stats(s))

    return compile_at, sizes


def test_plan_rows_known_answers():
    compile_at, sizes = fake_compiler(fixed=1000, per_row=100)
    plan, _ = plan_rows(compile_at, 50, budget_bytes=1000 + 100 * 50)
    assert (plan.rows_per_call, sizes) == (50, [50])  # everything fits: one compile
    compile_at, sizes = fake_compiler(fixed=1000, per_row=100)
    plan, _ = plan_rows(compile_at, 50, budget_bytes=1000 + 100 * 17 + 50)
    assert (plan.rows_per_call, plan.n_calls, sizes) == (17, 3, [50, 22, 17])  # origin line, then the 2-point line
    assert (plan.fixed_bytes, plan.bytes_per_row) == (1000, 100)
    compile_at, sizes = fake_compiler(fixed=1000, per_row=100)
    plan, _ = plan_rows(compile_at, 50, budget_bytes=1000 + 100 * 17, multiple=4, cap=30)
    assert (plan.rows_per_call, sizes) == (16, [28, 16])  # cap rounded down to the device multiple
    compile_at, sizes = fake_compiler(fixed=1000, per_row=100, temp_fixed=600)
    plan, _ = plan_rows(compile_at, 50, budget_bytes=1000 + 100 * 17)
    assert (plan.rows_per_call, sizes) == (11, [50, 20, 11])
    # above probe_rows the first compile is a probe; the line then picks the size (within 5 %)
    compile_at, sizes = fake_compiler(fixed=1000, per_row=100)
    plan, _ = plan_rows(compile_at, 5000, budget_bytes=1000 + 100 * 3000, probe_rows=1000)
    assert (plan.rows_per_call, sizes) == (2980, [1000, 2980])
    compile_at, sizes = fake_compiler(fixed=1000, per_row=100)
    plan, _ = plan_rows(compile_at, 2500, budget_bytes=10**9, probe_rows=1000)
    assert (plan.rows_per_call, sizes) == (2500, [1000, 2500])
    with pytest.raises(PleInputError, match="over the budget"):
        plan_rows(fake_compiler(fixed=1000, per_row=100)[0], 50, budget_bytes=1050)


def test_row_chunks_pad_the_last_call():
    chunks = row_chunks(7, 3)
    assert [c.tolist() for c, _ in chunks] == [[0, 1, 2], [3, 4, 5], [6, 6, 6]]
    assert [n for _, n in chunks] == [3, 3, 1]


# --- adaptation: 1 call vs 3 calls; the budget picks the chunk; bf16 --------------------------

def test_adapt_one_call_equals_three_calls(scale_setup, adapter, base_adapt):
    _, params, _, diffused, pairs, _ = scale_setup
    plan1, one, hist1 = base_adapt
    assert plan1.chunk.rows_per_call == 6 and plan1.chunk.bytes_per_call > 0
    three, hist3 = adapt_users(adapter, params, diffused, pairs, IDS, _setup.KEY, max_users_per_call=2, progress=False)
    np.testing.assert_allclose(three.z_w, one.z_w, atol=ROUNDING, rtol=0)
    np.testing.assert_allclose(three.z_l, one.z_l, atol=ROUNDING, rtol=0)
    np.testing.assert_allclose(hist3, hist1, rtol=1e-5)
    prior = adapter.init(_setup.KEY, IDS)
    assert float(jnp.abs(one.z_w - prior.z_w).mean()) > 1e-2  # it did adapt


def test_memory_budget_sets_users_per_call(scale_setup, adapter, base_adapt):
    """With the memory line of the 6- and 2-user programs (their own XLA memory analyses), a budget
    of fixed + 2.5 users' worth gives 2 users per call, and the same z."""
    _, params, _, diffused, pairs, _ = scale_setup
    plan6, one, _ = base_adapt
    plan2 = plan_adapt(adapter, params, diffused, pairs, IDS, _setup.KEY, max_users_per_call=2)  # compiled by the 3-call test
    b6, b2 = plan6.chunk.bytes_per_call, plan2.chunk.bytes_per_call
    per_user = (b6 - b2) / 4
    fixed = b6 - 6 * per_user
    assert per_user > 0 and fixed >= 0
    budget = int(fixed + 2.5 * per_user)
    plan = plan_adapt(adapter, params, diffused, pairs, IDS, _setup.KEY, memory_budget_bytes=budget)
    assert plan.chunk.rows_per_call == 2 and plan.chunk.n_calls == 3
    assert [s for s, _ in plan.chunk.probes] == [6, 2] and plan.chunk.bytes_per_call <= budget
    budgeted, _ = adapt_users(adapter, params, diffused, pairs, IDS, _setup.KEY, progress=False, plan=plan)
    np.testing.assert_allclose(budgeted.z_w, one.z_w, atol=ROUNDING, rtol=0)


def test_bf16_adapt_agrees_with_fp32(scale_setup, base_adapt):
    """bf16 U-Net compute vs fp32, 8 Adam steps at lr 0.05 from the same prior and draws. Stated
    tolerance: mean |Δz| < 10 % of the mean distance fp32's z moved, 90th percentile |Δz| < 0.02,
    per-user losses within 0.5 %. (Not the max: on a coordinate whose gradient is ≈ 0 Adam's
    normalised step follows the sign of rounding noise; measured max 0.2 on 1 of 48 numbers, mean
    0.0076 vs moved 0.17.) Every matmul of the program is bf16; z and Adam's moments stay float32."""
    planner, params, schedule, diffused, pairs, _ = scale_setup
    _, fp32, hist32 = base_adapt
    ad = make_adapt(_setup.ADAPT.replace(compute_dtype="bfloat16"), planner, schedule)
    state = ad.init(_setup.KEY, IDS, default_hyper(ad.cfg, 6))
    hlo = ad.adapt_chunk.lower(state, params, AdaptData(diffused, pairs, IDS, default_hyper(ad.cfg, 6)), _setup.KEY).as_text()
    dots = [line for line in hlo.splitlines() if "stablehlo.dot_general" in line]
    assert dots and all("xf32>" not in line and "xbf16>" in line for line in dots), [d for d in dots if "xf32>" in d][:2]
    bf16, hist16 = adapt_users(ad, params, diffused, pairs, IDS, _setup.KEY, progress=False)
    moved = float(np.abs(np.concatenate([fp32.z_w - state.z_w, fp32.z_l - state.z_l])).mean())
    dz = np.abs(np.concatenate([bf16.z_w - fp32.z_w, bf16.z_l - fp32.z_l]))
    assert dz.mean() < 0.1 * moved and np.quantile(dz, 0.9) < 0.02, (dz.max(), dz.mean(), moved)
    np.testing.assert_allclose(hist16, hist32, rtol=5e-3)
    assert bf16.z_w.dtype == jnp.float32 and bf16.opt_state.mu[0].dtype == jnp.float32


# --- sampling: 1 call vs 3 calls, and a row equals the library's own sample() -----------------

def test_sample_users_chunking_and_rows(scale_setup, base_ples, base_plans):
    planner, params, schedule, _, _, x_cond = scale_setup
    z_w, z_l = base_ples
    three = sample_users(planner, params, schedule, _setup.SAMPLE, z_w, z_l, x_cond, _setup.KEY, max_users_per_call=2)
    assert three.shape == (6, _setup.N_PLANS, 8, 4)
    _setup.assert_plans_agree(three, base_plans)
    cfg, r = _setup.SAMPLE, 4
    eps = ple_guided_eps(planner, params, jnp.repeat(z_w[r : r + 1], 3, 0), jnp.repeat(z_l[r : r + 1], 3, 0), cfg.u, cfg.v)
    direct = sample(eps, schedule, cfg, jax.random.fold_in(_setup.KEY, r), x_cond, 8, 4)
    _setup.assert_plans_agree(base_plans[r], direct)
    gap = [np.abs(base_plans[a] - base_plans[b]).max() for a in range(6) for b in range(6) if a != b]
    assert min(gap) > 20 * _setup.PLAN_AMPLIFIED, min(gap)  # rows differ (own keys and PLEs) by far more than rounding


# --- sweeps: one call vs separate calls -------------------------------------------------------

def test_sweep_adapt_equals_separate_calls(scale_setup, adapter):
    _, params, _, diffused, pairs, _ = scale_setup
    two = jax.tree_util.tree_map(lambda a: a[:2], pairs)
    ids = jnp.arange(2)
    grid = {"seed": np.array([0, 5, 7]), "lr": np.array([5e-2, 2e-2, 5e-2]), "prior": np.array(["uniform", "gaussian", "fixed"])}
    swept, hist = sweep_adapt(adapter, params, diffused, two, ids, _setup.KEY, grid, progress=False)
    assert swept.z_w.shape == (3, 2, 4) and hist.shape == (1, 3, 2)
    for g in range(3):
        ad = make_adapt(_setup.ADAPT.replace(lr=float(grid["lr"][g]), prior=str(grid["prior"][g])), adapter_planner(scale_setup), scale_setup[2])
        alone, h = adapt_users(ad, params, diffused, two, ids, seed_key(int(grid["seed"][g])), progress=False)
        np.testing.assert_allclose(swept.z_w[g], alone.z_w, atol=ROUNDING, rtol=0)
        np.testing.assert_allclose(swept.z_l[g], alone.z_l, atol=ROUNDING, rtol=0)
        np.testing.assert_allclose(hist[:, g], h, rtol=1e-5)
    assert PRIORS[2] == "fixed" and float(jnp.abs(swept.z_w[0] - swept.z_w[2]).max()) > 1e-2


def adapter_planner(setup):
    return setup[0]


def seed_key(s):
    """The key a separate run uses for sweep seed s (seed 0: the sweep's own key)."""
    return _setup.KEY if s == 0 else jax.random.fold_in(_setup.KEY, s)


def test_sweep_sample_equals_separate_calls(scale_setup, base_ples):
    planner, params, schedule, _, _, x_cond = scale_setup
    z_w, z_l = (z[:2] for z in base_ples)
    grid = {"seed": np.array([0, 1, 2]), "u": np.array([0.0, 0.5, 0.02]), "v": np.array([0.2, 1.0, 0.0])}
    swept = sweep_sample(planner, params, schedule, _setup.SAMPLE, z_w, z_l, x_cond, _setup.KEY, grid)
    assert swept.shape == (3, 2, _setup.N_PLANS, 8, 4)
    for g in range(3):
        alone = sample_users(planner, params, schedule, _setup.SAMPLE, z_w, z_l, x_cond, seed_key(int(grid["seed"][g])),
                             u=float(grid["u"][g]), v=float(grid["v"][g]))
        _setup.assert_plans_agree(swept[g], alone)


def test_product_grid_and_bad_grids():
    g = product_grid(lr=[1e-2, 3e-2], seed=[0, 1, 2])
    assert g["lr"].tolist() == [1e-2] * 3 + [3e-2] * 3 and g["seed"].tolist() == [0, 1, 2] * 2
    with pytest.raises(PleInputError, match="unknown grid axes"):
        sweep_adapt(None, None, None, None, np.arange(2), None, {"temperature": np.ones(2)})
    with pytest.raises(PleInputError, match="one length"):
        sweep_sample(None, None, None, None, np.zeros((2, 4)), np.zeros((2, 4)), None, None, {"u": np.ones(2), "v": np.ones(3)})
