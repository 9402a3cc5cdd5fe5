import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.adapt import adapt_users, make_adapt
from ple_jax.config import AdaptConfig, ModelConfig, PretrainConfig, SampleConfig
from ple_jax.data.labels import PreferenceLabels, to_winner_loser
from ple_jax.data.toy import style_episodes
from ple_jax.diffusion import cosine_schedule, null_eps, ple_guided_eps, sample
from ple_jax.errors import PleInputError
from ple_jax.evaluate.synthetic import random_params
from ple_jax.models import Planner
from ple_jax.pretrain import fit, make_pretrain, prepare_data

# The batching tests below hold for any network: they run the one-level dim-8 U-Net and the adaptation config of
# tests/scale (_setup.MODEL, ADAPT; chunks of 8 steps, 2 of them here), whose programs compile in about half the
# time of tiny_model_cfg's; 6 users × 8 pairs in one call is tests/scale's base program (a compilation-cache hit).
# The toy pretraining test keeps tiny_model_cfg.
SMALL_MODEL = ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=8, dim_mults=(1,), d_e=4)
CFG = AdaptConfig(n_steps=16, chunk_size=8, batch_size=4, lr=5e-2)


def random_pairs(n_users, n_pairs, lengths, horizon, seed):
    rng = np.random.default_rng(seed)
    labs = []
    for _ in range(n_users):
        e1, e2 = rng.integers(0, len(lengths), (2, n_pairs))
        s1 = rng.integers(0, lengths[e1] - horizon + 1)
        s2 = rng.integers(0, lengths[e2] - horizon + 1)
        lab = rng.choice([0.0, 1.0, 0.5], n_pairs, p=[0.45, 0.45, 0.1])
        lab[0] = 1.0
        labs.append(PreferenceLabels(*(jnp.asarray(a) for a in (e1, s1, e2, s2)), label=jnp.asarray(lab)))
    return labs


@pytest.fixture(scope="module")
def setup():
    planner = Planner(SMALL_MODEL)
    params = random_params(planner, seed=0)  # host-drawn, shaped like planner.init's (whose compile costs ~15 s here)
    ep, _ = style_episodes(16, 24, 2, seed=1)
    diffused = jax.random.normal(jax.random.PRNGKey(1), (16, 24, 4)) * 0.5
    return planner, params, np.asarray(ep.lengths), diffused


def test_user_alone_equals_user_in_batch_of_64(setup, tiny_diffusion_cfg):
    planner, params, lengths, diffused = setup
    ad = make_adapt(CFG, planner, cosine_schedule(tiny_diffusion_cfg.n_steps))
    pairs = to_winner_loser(random_pairs(64, 12, lengths, 8, seed=0))
    ids = jnp.arange(100, 164)
    key = jax.random.PRNGKey(3)
    batch, hist = adapt_users(ad, params, diffused, pairs, ids, key, progress=False)
    assert hist.shape == (2, 64)
    for i in (0, 37):
        one = jax.tree_util.tree_map(lambda a: a[i : i + 1], pairs)
        alone, _ = adapt_users(ad, params, diffused, one, ids[i : i + 1], key, progress=False)
        np.testing.assert_allclose(alone.z_w[0], batch.z_w[i], atol=1e-5)
        np.testing.assert_allclose(alone.z_l[0], batch.z_l[i], atol=1e-5)
    # z moved from its prior and stayed in [0, 1]
    prior = ad.init(key, ids)
    assert float(jnp.abs(batch.z_w - prior.z_w).mean()) > 1e-3
    assert bool(((batch.z_w >= 0) & (batch.z_w <= 1)).all())


def test_fold_equals_vmap_and_chunking_is_invisible(setup, tiny_diffusion_cfg):
    planner, params, lengths, diffused = setup
    sched = cosine_schedule(tiny_diffusion_cfg.n_steps)
    pairs = to_winner_loser(random_pairs(6, 8, lengths, 8, seed=2))
    ids = jnp.arange(6)
    key = jax.random.PRNGKey(4)
    fold, _ = adapt_users(make_adapt(CFG, planner, sched), params, diffused, pairs, ids, key, progress=False)
    vmap, _ = adapt_users(make_adapt(CFG.replace(batching="vmap"), planner, sched), params, diffused, pairs, ids, key, progress=False)
    chunked, _ = adapt_users(make_adapt(CFG, planner, sched), params, diffused, pairs, ids, key, max_users_per_call=4, progress=False)
    np.testing.assert_allclose(fold.z_w, vmap.z_w, atol=1e-5)
    np.testing.assert_allclose(fold.z_l, vmap.z_l, atol=1e-5)
    np.testing.assert_allclose(fold.z_w, chunked.z_w, atol=1e-5)


@pytest.mark.parametrize("prior,check", [("fixed", lambda z: np.allclose(z, 0.5)), ("uniform", lambda z: z.std() > 0.2),
                                         ("gaussian", lambda z: abs(z.mean() - 0.5) < 0.05 and 0.1 < z.std() < 0.2)])
def test_priors(setup, tiny_diffusion_cfg, prior, check):
    planner = setup[0]
    ad = make_adapt(CFG.replace(prior=prior), planner, cosine_schedule(tiny_diffusion_cfg.n_steps))
    z = np.asarray(ad.init(jax.random.PRNGKey(0), jnp.arange(256)).z_w)
    assert check(z)


def test_users_without_decided_pairs_are_refused(setup, tiny_diffusion_cfg):
    planner, params, lengths, diffused = setup
    labs = random_pairs(2, 3, lengths, 8, seed=0)
    labs[1] = labs[1].replace(label=jnp.full((3,), 0.5))
    ad = make_adapt(CFG, planner, cosine_schedule(tiny_diffusion_cfg.n_steps))
    with pytest.raises(PleInputError, match=r"users \[1\] have no decided pair"):
        adapt_users(ad, params, diffused, to_winner_loser(labs), jnp.arange(2), jax.random.PRNGKey(0), progress=False)


@pytest.mark.parametrize("bad", [dict(prior="laplace"), dict(lr=0.0), dict(batching="pmap")])
def test_bad_adapt_config(bad):
    with pytest.raises(PleInputError, match="adapt"):
        CFG.replace(**bad).validate()


def test_toy_pretraining_recovers_planted_preference(tiny_model_cfg, tiny_diffusion_cfg):
    """Two styles of episodes (heading +x or −x); a user who prefers style j gets plans heading j."""
    ep, style = style_episodes(64, 48, 2, seed=0)
    tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, PretrainConfig(n_steps=1200, chunk_size=100, checkpoint_every=1200, batch_size=64, lr=1e-3, ema_start=10**9))
    state, norm = fit(tr, ep, jax.random.PRNGKey(0), progress=False)
    data = prepare_data(ep, tiny_model_cfg, norm)
    rng = np.random.default_rng(1)
    lens = np.asarray(ep.lengths)
    labs = []
    for pref in (0, 1):
        e1 = rng.choice(np.flatnonzero(style == pref), 20)
        e2 = rng.choice(np.flatnonzero(style != pref), 20)
        s1, s2 = rng.integers(0, lens[e1] - 7), rng.integers(0, lens[e2] - 7)
        lab = rng.integers(0, 2, 20).astype(np.float32)  # winner shown first or second at random
        first = lambda a, b: np.where(lab == 1, a, b)
        labs.append(PreferenceLabels(*(jnp.asarray(x) for x in (first(e1, e2), first(s1, s2), first(e2, e1), first(s2, s1))), label=jnp.asarray(lab)))
    ad = make_adapt(AdaptConfig(n_steps=300, chunk_size=100, batch_size=16, lr=2e-2), tr.planner, tr.schedule)
    z, _ = adapt_users(ad, state.params, data.diffused, to_winner_loser(labs), jnp.arange(2), jax.random.PRNGKey(3), progress=False)
    obs_norm = norm.slice(0, 4)
    b = 32
    x_cond = obs_norm.normalize(jnp.zeros((b, 4)))
    cfg = SampleConfig(n_steps=10, u=0.02, v=1.0)
    run = jax.jit(lambda zw, zl: sample(ple_guided_eps(tr.planner, state.params, zw, zl, cfg.u, cfg.v), tr.schedule, cfg, jax.random.PRNGKey(5), x_cond, 8, 4))
    dx = []
    for i in (0, 1):
        plan = obs_norm.unnormalize(run(jnp.repeat(z.z_w[i : i + 1], b, 0), jnp.repeat(z.z_l[i : i + 1], b, 0)))
        dx.append(np.asarray(plan[:, -1, 0] - plan[:, 0, 0]))
    assert (dx[0] > 0).mean() > 0.8, dx[0]  # style 0 heads +x
    assert (dx[1] < 0).mean() > 0.8, dx[1]  # style 1 heads −x
    null = obs_norm.unnormalize(jax.jit(lambda: sample(null_eps(tr.planner, state.params, 4), tr.schedule, cfg, jax.random.PRNGKey(5), x_cond, 8, 4))())
    frac = float((np.asarray(null[:, -1, 0] - null[:, 0, 0]) > 0).mean())
    assert 0.1 < frac < 0.9  # the unadapted planner mixes both styles
