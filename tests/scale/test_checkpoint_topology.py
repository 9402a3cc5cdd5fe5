"""A checkpoint loads on whatever devices are here, not only on those that wrote it: a run pretrained on a GPU (or
sharded over several devices) must load on a laptop's CPU. A subprocess with 2 virtual CPU devices saves a payload
sharded over both (and a leaf on its second device); this 1-device process restores it (Orbax alone refuses with
"Topology mismatch")."""

import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np

from ple_jax import checkpoint as ckpt

SAVE = textwrap.dedent("""
    import sys
    import jax, jax.numpy as jnp
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    from ple_jax import checkpoint as ckpt
    assert len(jax.devices()) == 2, jax.devices()
    mesh = Mesh(jax.devices(), ("x",))
    payload = {"w": jax.device_put(jnp.arange(8.0), NamedSharding(mesh, P("x"))), "b": jax.device_put(jnp.full(3, 2.5), jax.devices()[1])}
    ckpt.save(ckpt.manager(sys.argv[1]), 7, payload, {"note": "two devices"})
""")


def test_a_checkpoint_saved_over_two_devices_restores_on_one(tmp_path):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", SAVE, str(tmp_path / "ck")], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    mngr = ckpt.manager(tmp_path / "ck", create=False)
    payload = ckpt.restore(mngr, 7, {"w": jnp.zeros(8), "b": jnp.zeros(3)})
    np.testing.assert_array_equal(np.asarray(payload["w"]), np.arange(8.0))
    np.testing.assert_array_equal(np.asarray(payload["b"]), np.full(3, 2.5))
    assert ckpt.read_meta(mngr)[1]["note"] == "two devices"
