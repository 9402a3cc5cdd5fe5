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


@pytest.fixture(scope="module")
def four_styles(tiny_model_cfg, tiny_diffusion_cfg):
    """A toy planner pretrained on four headings (+x, +y, −x, −y; style = episode % 4), shared by the two
    known-answer tests below (one pretraining, compiled once)."""
    ep, style = style_episodes(96, 40, 4, seed=2)
    tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, PretrainConfig(n_steps=1200, chunk_size=100, checkpoint_every=1200, batch_size=64, lr=1e-3, ema_start=10**9))
    state, norm = fit(tr, ep, jax.random.PRNGKey(0), progress=False)
    return tr, state, norm, prepare_data(ep, tiny_model_cfg, norm), ep, style


def _plan_dx_dy(tr, params, norm, z_w, z_l, cfg=SampleConfig(n_steps=10, u=0.02, v=1.0), b=32):
    """Planned displacement (dx, dy) [b] from the origin under the PLE guidance with (z_w, z_l) [1, d_e]."""
    obs_norm = norm.slice(0, 4)
    x_cond = obs_norm.normalize(jnp.zeros((b, 4)))
    plan = jax.jit(lambda zw, zl: sample(ple_guided_eps(tr.planner, params, zw, zl, cfg.u, cfg.v), tr.schedule, cfg, jax.random.PRNGKey(5), x_cond, 8, 4))(
        jnp.repeat(z_w, b, 0), jnp.repeat(z_l, b, 0))
    plan = obs_norm.unnormalize(plan)
    return np.asarray(plan[:, -1, 0] - plan[:, 0, 0]), np.asarray(plan[:, -1, 1] - plan[:, 0, 1])


def test_toy_pretraining_recovers_planted_preference(four_styles):
    """The paper's inversion: a user who prefers +x (style 0) over −x (style 2) gets plans heading +x, and the
    reverse user −x, while the unadapted planner mixes the headings."""
    tr, state, norm, data, ep, style = four_styles
    rng = np.random.default_rng(1)
    lens = np.asarray(ep.lengths)
    labs = []
    for pref, other in ((0, 2), (2, 0)):
        e1 = rng.choice(np.flatnonzero(style == pref), 20)
        e2 = rng.choice(np.flatnonzero(style == other), 20)
        s1, s2 = rng.integers(0, lens[e1] - 7), rng.integers(0, lens[e2] - 7)
        lab = rng.integers(0, 2, 20).astype(np.float32)  # winner shown first or second at random
        first = lambda a, b: np.where(lab == 1, a, b)
        labs.append(PreferenceLabels(*(jnp.asarray(x) for x in (first(e1, e2), first(s1, s2), first(e2, e1), first(s2, s1))), label=jnp.asarray(lab)))
    ad = make_adapt(AdaptConfig(n_steps=300, chunk_size=100, batch_size=16, lr=2e-2), tr.planner, tr.schedule)
    z, _ = adapt_users(ad, state.params, data.diffused, to_winner_loser(labs), jnp.arange(2), jax.random.PRNGKey(3), progress=False)
    dx0, _ = _plan_dx_dy(tr, state.params, norm, z.z_w[0:1], z.z_l[0:1])
    dx1, _ = _plan_dx_dy(tr, state.params, norm, z.z_w[1:2], z.z_l[1:2])
    assert (dx0 > 0).mean() > 0.8, dx0  # style 0 heads +x
    assert (dx1 < 0).mean() > 0.8, dx1  # style 2 heads −x
    cfg = SampleConfig(n_steps=10, u=0.02, v=1.0)
    obs_norm = norm.slice(0, 4)
    x_cond = obs_norm.normalize(jnp.zeros((32, 4)))
    null = obs_norm.unnormalize(jax.jit(lambda: sample(null_eps(tr.planner, state.params, 4), tr.schedule, cfg, jax.random.PRNGKey(5), x_cond, 8, 4))())
    frac = float((np.asarray(null[:, -1, 0] - null[:, 0, 0]) > 0).mean())
    assert 0.1 < frac < 0.9  # the unadapted planner mixes the headings


# ----- the extension: contrastive objective, simplex space, label-mean baseline --------------------------------

SIMPLEX = CFG.replace(objective="contrastive", space="simplex", lr=0.1, beta=50.0)


def test_contrastive_simplex_user_alone_equals_batch_and_fold_equals_vmap(setup, tiny_diffusion_cfg):
    planner, params, lengths, diffused = setup
    sched = cosine_schedule(tiny_diffusion_cfg.n_steps)
    anchors = jax.random.uniform(jax.random.PRNGKey(2), (16, SMALL_MODEL.d_e))
    pairs = to_winner_loser(random_pairs(6, 8, lengths, 8, seed=5))
    ids = jnp.arange(40, 46)
    key = jax.random.PRNGKey(6)
    fold, hist = adapt_users(make_adapt(SIMPLEX, planner, sched), params, diffused, pairs, ids, key, progress=False, anchors=anchors)
    vmap, _ = adapt_users(make_adapt(SIMPLEX.replace(batching="vmap"), planner, sched), params, diffused, pairs, ids, key, progress=False,
                          anchors=anchors)
    np.testing.assert_allclose(fold.z_w, vmap.z_w, atol=1e-5)
    np.testing.assert_allclose(fold.z_l, vmap.z_l, atol=1e-5)
    one = jax.tree_util.tree_map(lambda a: a[3:4], pairs)
    alone, _ = adapt_users(make_adapt(SIMPLEX, planner, sched), params, diffused, one, ids[3:4], key, progress=False, anchors=anchors)
    np.testing.assert_allclose(alone.z_w[0], fold.z_w[3], atol=1e-5)
    # z is the softmax mixture of the anchors: inside their hull, moved away from their mean (where a = 0 starts)
    np.testing.assert_allclose(fold.z_w, jax.nn.softmax(fold.a_w, -1) @ anchors, atol=1e-6)
    lo, hi = anchors.min(0), anchors.max(0)
    assert bool(((fold.z_w >= lo - 1e-6) & (fold.z_w <= hi + 1e-6)).all())
    assert float(jnp.abs(fold.z_w - anchors.mean(0)).max()) > 1e-3
    assert fold.a_w.shape == (6, 16) and np.isfinite(hist).all()


def test_contrastive_box_loss_is_the_pairwise_logistic_of_denoising_errors(setup, tiny_diffusion_cfg):
    """user_loss of the contrastive objective equals −log σ(β(d_l − d_w)) − log σ(β(d_w − d_l)) written out by hand."""
    from ple_jax.diffusion.losses import denoising_error

    planner, params, lengths, diffused = setup
    sched = cosine_schedule(tiny_diffusion_cfg.n_steps)
    ad = make_adapt(CFG.replace(objective="contrastive", beta=70.0), planner, sched)
    pairs = to_winner_loser(random_pairs(1, 8, lengths, 8, seed=7))
    batch = ad.draw_batch(jax.random.PRNGKey(0), diffused, pairs, 0)
    z_w, z_l = jax.random.uniform(jax.random.PRNGKey(1), (2, SMALL_MODEL.d_e))
    x_w, x_l, k, n = batch[0], batch[1], batch[2], batch[3]

    def m(x, z, use):
        b = x.shape[0]
        ctx = jnp.broadcast_to(z, (b, z.shape[-1]))
        return denoising_error(lambda xx, kk: planner.eps(params, xx, kk, ctx, jnp.full((b,), use)), sched, x, k, n, 4)

    zero = jnp.zeros_like(z_w)
    m = jax.jit(m, static_argnums=2)  # compiled: op-by-op U-Net calls cost seconds each on CI's CPU
    d = lambda x, z: m(x, z, True) - m(x, zero, False)
    by_hand = (-jax.nn.log_sigmoid(70.0 * (d(x_l, z_w) - d(x_w, z_w))) - jax.nn.log_sigmoid(70.0 * (d(x_w, z_l) - d(x_l, z_l)))).mean()
    np.testing.assert_allclose(jax.jit(ad.user_loss)(params, z_w, z_l, batch, 70.0), by_hand, rtol=1e-5)
    # the paper's objective on the same batch is the mean of the two segments' own errors
    paper = make_adapt(CFG, planner, sched)
    np.testing.assert_allclose(jax.jit(paper.user_loss)(params, z_w, z_l, batch), (m(x_w, z_w, True) + denoising_error(
        lambda xx, kk: planner.eps(params, xx, kk, jnp.broadcast_to(z_l, (4, 4)), jnp.ones((4,), bool)), sched, x_l, batch[4], batch[5], 4)).mean(),
        rtol=1e-5)


def test_anchors_are_checked(setup, tiny_diffusion_cfg):
    planner, params, lengths, diffused = setup
    sched = cosine_schedule(tiny_diffusion_cfg.n_steps)
    pairs = to_winner_loser(random_pairs(1, 4, lengths, 8, seed=0))
    run = lambda cfg, anchors: adapt_users(make_adapt(cfg, planner, sched), params, diffused, pairs, jnp.arange(1), jax.random.PRNGKey(0),
                                           progress=False, anchors=anchors)
    with pytest.raises(PleInputError, match="needs anchors"):
        run(SIMPLEX, None)
    with pytest.raises(PleInputError, match="only used with"):
        run(CFG, jnp.zeros((3, 4)))
    with pytest.raises(PleInputError, match=r"anchors must be \[M, d_e=4\]"):
        run(SIMPLEX, jnp.zeros((3, 5)))


@pytest.mark.parametrize("bad", [dict(objective="dpo"), dict(space="sphere"), dict(beta=0.0)])
def test_bad_extension_config(bad):
    with pytest.raises(PleInputError, match="adapt"):
        CFG.replace(**bad).validate()


def test_label_mean_ple_is_the_mean_embedding_of_winner_and_loser_episodes():
    from ple_jax.adapt import label_mean_ple

    anchors = np.arange(12, dtype=np.float32).reshape(6, 2) / 12
    labs = [PreferenceLabels(*(jnp.asarray(a) for a in ([0, 1, 2], [0, 0, 0], [3, 4, 5], [0, 0, 0])), label=jnp.asarray([1.0, 0.0, 0.5]))]
    z_w, z_l = label_mean_ple(anchors, to_winner_loser(labs))
    np.testing.assert_allclose(z_w[0], (anchors[0] + anchors[4]) / 2)  # pair 2 is a tie: left out
    np.testing.assert_allclose(z_l[0], (anchors[3] + anchors[1]) / 2)


def test_contrastive_simplex_finds_the_preferred_style_among_mixed_winners(four_styles):
    """Four headings (+x, +y, −x, −y); the user's utility is v_x, labels on random pairs of segments: its winners mix
    +x with ±y (whatever beat a −x segment). The contrastive inversion on the simplex must still plan +x."""
    from ple_jax.adapt import dataset_anchors

    tr, state, norm, data, ep, style = four_styles
    rng = np.random.default_rng(4)
    lens = np.asarray(ep.lengths)
    e1, e2 = rng.integers(0, 96, (2, 60))
    s1, s2 = rng.integers(0, lens[e1] - 7), rng.integers(0, lens[e2] - 7)
    vx = np.round(np.cos(2 * np.pi * style / 4), 6)  # +y and −y tie exactly (0.5: left out)
    lab = np.where(vx[e1] > vx[e2], 1.0, np.where(vx[e1] < vx[e2], 0.0, 0.5)).astype(np.float32)
    labs = [PreferenceLabels(*(jnp.asarray(a) for a in (e1, s1, e2, s2)), label=jnp.asarray(lab))]
    pairs = to_winner_loser(labs)
    winners = np.asarray(pairs.episode_w)[0][np.asarray(pairs.valid)[0]]
    assert (style[winners] != 0).mean() > 0.3  # the winners do mix styles
    anchors = dataset_anchors(tr.planner, state.params, data.context)
    ad = make_adapt(AdaptConfig(n_steps=300, chunk_size=100, batch_size=16, lr=0.1, objective="contrastive", space="simplex", beta=30.0),
                    tr.planner, tr.schedule)
    z, _ = adapt_users(ad, state.params, data.diffused, pairs, jnp.arange(1), jax.random.PRNGKey(3), progress=False, anchors=anchors)
    mass = np.asarray(jax.nn.softmax(z.a_w[0]))
    assert mass[style == 0].sum() > 0.9, [mass[style == g].sum() for g in range(4)]  # z_w on the +x episodes' embeddings
    dx, dy = _plan_dx_dy(tr, state.params, norm, z.z_w, z.z_l)
    assert ((dx > 0) & (np.abs(dx) > np.abs(dy))).mean() > 0.8, (dx, dy)  # heads +x, not ±y
