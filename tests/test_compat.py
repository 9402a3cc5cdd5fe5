"""ple_jax.compat: the restored jax.device_put_replicated, and brax's SAC trainer running with it.

brax's SAC runs on brax's own `fast` toy env (a point pushed along a line; reward = position) with tiny
networks: it exercises the whole trainer (replicated state, pmap'd prefill and epochs, replay buffer,
evaluator) at a few seconds of compile, where an MJX task would cost ~25 s per compiled step program.
"""

import functools
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.compat import device_put_replicated, ensure_brax_compat


def test_ensure_is_idempotent_and_restores_only_what_is_missing():
    ensure_brax_compat()
    assert jax.device_put_replicated is device_put_replicated  # jax 0.10+ lacks it: ours is installed
    assert ensure_brax_compat() == ()  # nothing left to patch
    assert jax.device_put_replicated is device_put_replicated


def test_device_put_replicated_equals_an_explicit_stack():
    devices = jax.local_devices()
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "n": np.int32(7), "s": 1.5, "k": jax.random.key(3)}
    out = device_put_replicated(tree, devices)
    d = len(devices)
    for name in ("w", "n", "s"):
        want = np.stack([np.asarray(tree[name], dtype=np.asarray(out[name]).dtype)] * d)
        np.testing.assert_array_equal(np.asarray(out[name]), want)
    assert out["w"].shape == (d, 2, 3) and out["w"].dtype == jnp.float32
    assert out["n"].dtype == jnp.int32 and out["n"].shape == (d,)
    # typed PRNG keys keep their key dtype; slice 0 is the same key
    assert jax.dtypes.issubdtype(out["k"].dtype, jax.dtypes.prng_key) and out["k"].shape == (d,)
    np.testing.assert_array_equal(jax.random.key_data(out["k"][0]), jax.random.key_data(tree["k"]))
    # a pmap consumes it as one slice per device
    np.testing.assert_array_equal(np.asarray(jax.pmap(lambda t: t["w"] * 2)(out)), np.stack([np.asarray(tree["w"]) * 2] * d))


@pytest.mark.parametrize("bad", [[], (), "cpu", None])
def test_device_put_replicated_rejects_bad_devices(bad):
    with pytest.raises(ValueError, match="non-empty sequence"):
        device_put_replicated(jnp.zeros(2), bad)


def test_device_put_replicated_shards_one_slice_per_device():
    """On 2 host devices (a subprocess: the device count is fixed when jax starts)."""
    code = textwrap.dedent(
        """
        import jax, jax.numpy as jnp, numpy as np
        from ple_jax.compat import device_put_replicated
        devs = jax.devices()
        assert len(devs) == 2, devs
        x = jnp.arange(5.0)
        y = device_put_replicated({"x": x}, devs)["x"]
        assert y.shape == (2, 5)
        assert isinstance(y.sharding, jax.sharding.NamedSharding) and y.sharding.spec == jax.sharding.PartitionSpec("_device_put_replicated")
        shards = sorted(y.addressable_shards, key=lambda s: s.index[0].start)
        assert [s.device for s in shards] == devs, [s.device for s in shards]
        for s in shards:
            assert s.data.shape == (1, 5)
            np.testing.assert_array_equal(np.asarray(s.data[0]), np.asarray(x))
        total = jax.pmap(lambda v: jax.lax.psum(v.sum(), "i"), axis_name="i")(y)
        np.testing.assert_allclose(np.asarray(total), [20.0, 20.0])
        print("ok")
        """
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]


def test_brax_sac_trains_with_compat():
    ensure_brax_compat()
    from brax import envs
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    seen = []
    make_policy, params, metrics = sac.train(
        envs.get_environment("fast"),
        num_timesteps=64, episode_length=16, num_envs=4, num_eval_envs=4, batch_size=8, num_evals=2,
        min_replay_size=8, max_replay_size=256, grad_updates_per_step=2, seed=0,
        network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=(8,)),
        progress_fn=lambda step, m: seen.append((step, float(m["eval/episode_reward"]))),
    )
    normalizer, policy_params = params
    assert [s for s, _ in seen] == [0, 64]  # the eval before training and one after all 64 steps
    assert np.isfinite(float(metrics["eval/episode_reward"]))
    assert {"eval/episode_reward", "training/critic_loss", "training/sps"} <= set(metrics)
    assert np.isfinite(float(metrics["training/critic_loss"]))
    # the returned params are unreplicated (no device axis) and give actions of the env's size
    kernel = policy_params["params"]["hidden_0"]["kernel"]
    assert kernel.shape == (2, 8) and normalizer.mean.shape == (2,)
    action, _ = make_policy(params, deterministic=True)(jnp.zeros((3, 2)), jax.random.PRNGKey(0))
    assert action.shape == (3, 1) and bool(jnp.all(jnp.abs(action) <= 1.0))
