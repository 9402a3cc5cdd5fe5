import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.config import SampleConfig
from ple_jax.diffusion import combine_guidance, cosine_schedule, ple_guided_eps, sample
from ple_jax.diffusion.losses import denoising_error
from ple_jax.errors import PleInputError
from ple_jax.evaluate.synthetic import random_params
from ple_jax.models import Planner


def test_cosine_schedule_is_a_valid_noise_schedule():
    s = cosine_schedule(50)
    ab = np.asarray(s.alphas_cumprod)
    assert ab.shape == (50,) and np.all(np.diff(ab) < 0) and 0 < ab[-1] < 1e-3 and ab[0] > 0.99


def test_guidance_reduces_to_cfg_and_to_conditional():
    e_w, e_l, e_0 = (jax.random.normal(k, (2, 8, 3)) for k in jax.random.split(jax.random.PRNGKey(0), 3))
    v = 0.7
    np.testing.assert_allclose(combine_guidance(e_w, e_l, e_0, 0.0, v), (1 + v) * e_w - v * e_0, rtol=1e-6)
    np.testing.assert_allclose(combine_guidance(e_w, e_l, e_0, 0.0, 0.0), e_w, rtol=1e-6)
    u = 0.02
    want = (1 + v) * ((1 + u) * e_w - u * e_l) - v * e_0
    np.testing.assert_allclose(combine_guidance(e_w, e_l, e_0, u, v), want, rtol=1e-6)


def test_guided_eps_is_one_network_call_equal_to_three(tiny_model_cfg):
    p = Planner(tiny_model_cfg)
    params = random_params(p, seed=0)  # host-drawn, shaped like p.init's (no init program to compile)
    calls = []

    class Counting(Planner):
        def eps(self, params, x, k, c, use):
            calls.append(x.shape[0])
            return super().eps(params, x, k, c, use)

    cp = Counting(tiny_model_cfg)
    b = 5
    z_w, z_l = jax.random.uniform(jax.random.PRNGKey(1), (2, b, 4))
    x = jax.random.normal(jax.random.PRNGKey(2), (b, 8, 4))
    k = jnp.full((b,), 7)
    u, v = 0.02, 0.5
    got = jax.jit(lambda x, k: ple_guided_eps(cp, params, z_w, z_l, u, v)(x, k))(x, k)
    assert calls == [3 * b]  # one U-Net call on the stacked [3B] batch
    one = jax.jit(lambda c, use: p.eps(params, x, k, c, use))
    t, f = jnp.ones((b,), bool), jnp.zeros((b,), bool)
    want = combine_guidance(one(z_w, t), one(z_l, t), one(z_w, f), u, v)
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-5)


@pytest.mark.parametrize("method", ["ddim", "ddpm"])
def test_sampler_recovers_point_mass_with_exact_score_and_keeps_s0(method):
    """With the exact ε of a point mass at c, both samplers return c (and the inpainted s_0)."""
    sched = cosine_schedule(30)
    c = jnp.linspace(-0.8, 0.8, 8 * 3).reshape(1, 8, 3)
    ab = sched.alphas_cumprod

    def eps_fn(x, k):
        a = ab[k][:, None, None]
        return (x - jnp.sqrt(a) * c) / jnp.sqrt(1 - a)

    s0 = jnp.array([[0.3, -0.2, 0.1], [0.0, 0.5, -0.5]])
    cfg = SampleConfig(n_steps=10, method=method, u=0.0, v=0.0)
    out = jax.jit(lambda key: sample(eps_fn, sched, cfg, key, s0, 8, 2))(jax.random.PRNGKey(0))
    np.testing.assert_allclose(out[:, 0, :2], s0[:, :2], atol=0)
    np.testing.assert_allclose(out[:, 1:], jnp.broadcast_to(c[:, 1:], (2, 7, 3)), atol=2e-3)


def test_denoising_error_ignores_inpainted_state():
    sched = cosine_schedule(10)
    x0 = jax.random.normal(jax.random.PRNGKey(0), (4, 6, 3))
    noise = jax.random.normal(jax.random.PRNGKey(1), (4, 6, 3))
    k = jnp.array([0, 3, 6, 9])
    perfect = lambda x, kk: noise
    wrong_s0 = lambda x, kk: noise.at[:, 0, :2].add(5.0)
    np.testing.assert_allclose(denoising_error(perfect, sched, x0, k, noise, 2), 0.0, atol=1e-7)
    np.testing.assert_allclose(denoising_error(wrong_s0, sched, x0, k, noise, 2), 0.0, atol=1e-7)
    assert float(denoising_error(lambda x, kk: noise + 1.0, sched, x0, k, noise, 2).min()) > 0.9


@pytest.mark.parametrize("bad", [dict(u=-0.1), dict(v=-1.0), dict(method="euler"), dict(n_steps=0)])
def test_bad_sample_config(bad):
    with pytest.raises(PleInputError, match="sample"):
        SampleConfig(**bad).validate()
