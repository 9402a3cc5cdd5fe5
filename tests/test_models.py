import jax
import jax.numpy as jnp
import numpy as np
import pytest
import flax.linen as nn

from ple_jax.config import ModelConfig
from ple_jax.errors import PleInputError
from ple_jax.evaluate.synthetic import random_params
from ple_jax.models import PLEEncoder, Planner, count_params
from ple_jax.models.layers import AUTO_XLA_MIN_ROWS, Conv1d, ConvTranspose1d, conv_impl


def test_param_counts_pinned(tiny_model_cfg):
    # the shapes Planner.init returns, traced without compiling its program (a 15 s XLA:CPU compile per variant)
    params = jax.eval_shape(Planner(tiny_model_cfg).init, jax.random.PRNGKey(0))
    assert {k: count_params(v) for k, v in params.items()} == {"unet": 66372, "encoder": 40, "inverse": 68610}
    joint = jax.eval_shape(Planner(tiny_model_cfg.replace(variant="joint")).init, jax.random.PRNGKey(0))
    assert set(joint) == {"unet", "encoder"} and count_params(joint["unet"]) == 66598


def test_unet_shapes_and_null_context_ignores_context(tiny_model_cfg):
    p = Planner(tiny_model_cfg)
    params = random_params(p, seed=0)  # host-drawn, shaped like p.init's (whose compile costs ~15 s here)
    x = jax.random.normal(jax.random.PRNGKey(1), (3, 8, 4))
    k = jnp.array([0, 5, 19])
    c1, c2 = jnp.zeros((3, 4)), jnp.ones((3, 4))
    null = jnp.zeros((3,), bool)
    eps = jax.jit(p.eps)
    e1 = eps(params, x, k, c1, null)
    assert e1.shape == (3, 8, 4)
    np.testing.assert_array_equal(e1, eps(params, x, k, c2, null))
    assert not np.allclose(eps(params, x, k, c1, ~null), eps(params, x, k, c2, ~null))


@pytest.mark.parametrize("bad", [dict(d_e=0), dict(d_e=-3), dict(horizon=6, dim_mults=(1, 2, 4)), dict(variant="both"), dict(dim=12)])
def test_bad_model_config(bad):
    with pytest.raises(PleInputError, match="model"):
        ModelConfig(**bad).validate()


def test_conv1d_equals_flax_conv():
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 4, 6))
    for k, stride in [(5, 1), (3, 2), (1, 1)]:
        ours = Conv1d(7, k, stride)
        params = ours.init(jax.random.PRNGKey(1), x)
        pad = ((k - 1) // 2, k // 2) if stride == 1 else ((1, 1),)[0]
        ref = nn.Conv(7, (k,), strides=(stride,), padding=(pad,))
        np.testing.assert_allclose(ours.apply(params, x), ref.apply(params, x), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("module, k, stride", [(Conv1d, 5, 1), (Conv1d, 3, 2), (Conv1d, 1, 1), (Conv1d, 5, 2), (ConvTranspose1d, 4, None)])
def test_xla_conv_lowering_equals_the_einsum_in_value_and_gradient(module, k, stride):
    """The GPU default ('xla', cuDNN) and the CPU default ('einsum') are one function with one parameter tree."""
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 8, 6))
    kw = dict(kernel_size=k) | ({} if stride is None else dict(stride=stride))
    params = module(7, **kw, impl="einsum").init(jax.random.PRNGKey(1), x)
    params = jax.tree_util.tree_map(lambda a: a + 0.1, params)  # non-zero bias
    outs = {}
    for impl in ("einsum", "xla"):
        m = module(7, **kw, impl=impl)
        loss = lambda p, x: jnp.sum(jnp.sin(m.apply(p, x)))
        outs[impl] = (m.apply(params, x), *jax.grad(loss, argnums=(0, 1))(params, x))
    assert outs["xla"][0].shape == outs["einsum"][0].shape
    for a, b in zip(jax.tree_util.tree_leaves(outs["xla"]), jax.tree_util.tree_leaves(outs["einsum"])):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_conv_impl_auto_follows_backend_and_environment(monkeypatch, tiny_model_cfg):
    """The planner's U-Net lowers its convs as PLE_JAX_CONV says (traced only; the values are the test above);
    'auto' is einsum on CPU and, on a GPU, xla from AUTO_XLA_MIN_ROWS rows up."""
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert conv_impl("auto") == conv_impl("auto", 10**6) == conv_impl("auto", 1) == "einsum"
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert conv_impl("auto", AUTO_XLA_MIN_ROWS - 1) == conv_impl("auto", 1) == "einsum"
    assert conv_impl("auto", AUTO_XLA_MIN_ROWS) == conv_impl("auto") == "xla"
    monkeypatch.undo()
    p = Planner(tiny_model_cfg)
    params = random_params(p, seed=0)
    args = (params, jnp.zeros((3, 8, 4)), jnp.array([0, 5, 19]), jnp.full((3, 4), 0.3), jnp.ones((3,), bool))
    for impl, n_conv in (("einsum", 0), ("xla", 1)):
        monkeypatch.setenv("PLE_JAX_CONV", impl)
        assert conv_impl() == impl
        jaxpr = str(jax.make_jaxpr(lambda *a: p.eps(*a))(*args))
        assert (jaxpr.count("conv_general_dilated") >= n_conv) and (n_conv or "conv_general_dilated" not in jaxpr)
    monkeypatch.setenv("PLE_JAX_CONV", "cudnn")
    with pytest.raises(PleInputError, match="PLE_JAX_CONV"):
        conv_impl()


def test_conv_transpose_doubles_length_and_is_linear():
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 4, 6))
    m = ConvTranspose1d(5)
    params = m.init(jax.random.PRNGKey(1), x)
    params = jax.tree_util.tree_map(lambda a: a, params)
    y = m.apply(params, x)
    assert y.shape == (2, 8, 5)
    b = params["params"]["bias"]
    np.testing.assert_allclose(m.apply(params, 2 * x) - b, 2 * (y - b), rtol=1e-5, atol=1e-5)


def test_encoder_masks_segment_and_pooled_path_is_exact():
    enc = PLEEncoder(3, 5)
    tau = jax.random.normal(jax.random.PRNGKey(0), (2, 10, 5))
    keep = jnp.ones((2, 10), bool).at[:, 2:6].set(False).at[1, 8:].set(False)  # segment [2, 6); episode 1 padded
    params = enc.init(jax.random.PRNGKey(1), tau, keep)
    z = enc.apply(params, tau, keep)
    assert z.shape == (2, 3) and bool(((z > 0) & (z < 1)).all())
    # changing the hidden segment or the padding does not change z
    tau2 = tau.at[:, 2:6].set(100.0).at[1, 8:].set(-100.0)
    np.testing.assert_allclose(enc.apply(params, tau2, keep), z, rtol=1e-6)
    # the pooled fast path used in pretraining is the same function
    w = keep[..., None].astype(jnp.float32)
    pooled = (tau * w).sum(1) / w.sum(1)
    np.testing.assert_allclose(enc.apply(params, pooled, method=PLEEncoder.from_pooled), z, rtol=1e-5, atol=1e-6)


def test_quadratic_encoder_features_lift_products_and_keep_the_pooled_path_exact():
    from ple_jax.config import ModelConfig
    from ple_jax.evaluate.synthetic import random_params
    from ple_jax.models.encoder import lift_features
    from ple_jax.models.planner import Planner

    x = jnp.arange(6.0).reshape(2, 3)
    lifted = lift_features(x, "quadratic")
    assert lifted.shape == (2, 3 + 6)
    np.testing.assert_allclose(lifted[1], [3, 4, 5, 9, 12, 15, 16, 20, 25])  # x, then x_i x_j for i <= j
    np.testing.assert_array_equal(lift_features(x, "linear"), x)
    cfg = ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=8, dim_mults=(1,), d_e=3, encoder_features="quadratic")
    assert cfg.context_dim == 6 + 21
    planner = Planner(cfg)
    params = random_params(planner, seed=0)
    assert params["encoder"]["proj"]["kernel"].shape == (27, 3)
    tau = jax.random.normal(jax.random.PRNGKey(0), (2, 10, 6))
    keep = jnp.ones((2, 10), bool).at[:, 2:6].set(False)
    w = keep[..., None].astype(jnp.float32)
    pooled = (lift_features(tau, "quadratic") * w).sum(1) / w.sum(1)
    np.testing.assert_allclose(planner.encode(params, tau, keep), planner.encode_pooled(params, pooled), rtol=1e-5, atol=1e-6)
    # two sequences with the same mean but opposite correlation get different z only with the quadratic lift
    t = jnp.linspace(0, 2 * jnp.pi, 40, endpoint=False)
    a = jnp.stack([jnp.cos(t), jnp.sin(t), jnp.sin(t), jnp.cos(t), 0 * t, 0 * t], -1)[None]
    b = a.at[..., 2].multiply(-1.0)
    all_steps = jnp.ones((1, 40), bool)
    assert float(jnp.abs(planner.encode(params, a, all_steps) - planner.encode(params, b, all_steps)).max()) > 1e-3
    lin = Planner(cfg.replace(encoder_features="linear"))
    lp = random_params(lin, seed=0)
    np.testing.assert_allclose(lin.encode(lp, a, all_steps), lin.encode(lp, b, all_steps), atol=1e-6)


def test_film_conditioning_scales_and_shifts_and_zero_film_is_the_unconditioned_block():
    import flax.linen as nn

    from ple_jax.models.unet import ResidualTemporalBlock

    x = jax.random.normal(jax.random.PRNGKey(0), (3, 8, 4))
    emb = jax.random.normal(jax.random.PRNGKey(1), (3, 6))
    film = ResidualTemporalBlock(8, 5, 4, film=True)
    p = film.init(jax.random.PRNGKey(2), x, emb)
    dense = [k for k in p["params"] if k.startswith("Dense")]
    assert len(dense) == 1 and p["params"][dense[0]]["kernel"].shape == (6, 16)  # γ and β for 8 features
    zero = jax.tree_util.tree_map(jnp.zeros_like, p["params"][dense[0]])
    p0 = {"params": {**p["params"], dense[0]: zero}}
    # γ = β = 0: the embedding has no effect, whatever it is
    np.testing.assert_allclose(film.apply(p0, x, emb), film.apply(p0, x, 3 * emb + 1), atol=1e-6)
    assert float(jnp.abs(film.apply(p, x, emb) - film.apply(p, x, 3 * emb + 1)).max()) > 1e-3
    from ple_jax.config import ModelConfig
    from ple_jax.evaluate.synthetic import random_params
    from ple_jax.models.planner import Planner

    add, flm = (Planner(ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=8, dim_mults=(1,), d_e=4, conditioning=c)) for c in ("add", "film"))
    assert count_params(random_params(flm)["unet"]) > count_params(random_params(add)["unet"])
