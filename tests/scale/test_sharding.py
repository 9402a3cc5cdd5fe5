"""Sharding over a device mesh gives the one-device answer: a subprocess with 4 virtual CPU devices
(XLA_FLAGS=--xla_force_host_platform_device_count=4 has to be set before jax initialises) adapts and
samples the 6 users of conftest's setup over a 4-device mesh (padded to 8 rows, 2 per device)."""

import os
import subprocess
import sys
from pathlib import Path

import _setup
import numpy as np
import pytest

from ple_jax.errors import PleInputError
from ple_jax.parallel import initialize_distributed

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    """Start the 4-device child first, so it compiles while this process builds the references."""
    out = tmp_path_factory.mktemp("sharded") / "out.npz"
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen([sys.executable, str(HERE / "_sharded_child.py"), str(out)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def result():
        log, _ = proc.communicate(timeout=600)
        assert proc.returncode == 0, log[-4000:]
        return dict(np.load(out))

    yield result
    if proc.poll() is None:
        proc.kill()


def test_sharded_adapt_and_sample_equal_one_device(sharded, base_adapt, base_plans):
    _, one, hist = base_adapt  # built in this process (1 device) while the child runs
    r = sharded()
    assert int(r["rows_per_call"]) == 8 and int(r["n_devices_z"]) == 4 and "users" in str(r["z_spec"])
    np.testing.assert_allclose(r["z_w"], one.z_w, atol=2e-6, rtol=0)
    np.testing.assert_allclose(r["z_l"], one.z_l, atol=2e-6, rtol=0)
    np.testing.assert_allclose(r["hist"], hist, rtol=1e-5)
    _setup.assert_plans_agree(r["plans"], base_plans)  # plans of z that differ by rounding


def test_initialize_distributed_reads_the_environment(monkeypatch):
    for k in ("JAX_COORDINATOR_ADDRESS", "SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE", "PLE_JAX_DISTRIBUTED"):
        monkeypatch.delenv(k, raising=False)
    assert initialize_distributed() is False
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "localhost:1234")
    with pytest.raises(PleInputError, match="JAX_NUM_PROCESSES and JAX_PROCESS_ID"):
        initialize_distributed()
    monkeypatch.setenv("PLE_JAX_DISTRIBUTED", "0")
    assert initialize_distributed() is False
