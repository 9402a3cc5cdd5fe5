"""Shared tiny configs. Every test compiles few programs: XLA:CPU compiles cost seconds each here."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")

import pytest

from ple_jax.config import DiffusionConfig, ModelConfig


@pytest.fixture(scope="session")
def tiny_model_cfg() -> ModelConfig:
    return ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=16, dim_mults=(1, 2), d_e=4)


@pytest.fixture(scope="session")
def tiny_diffusion_cfg() -> DiffusionConfig:
    return DiffusionConfig(n_steps=20)


@pytest.fixture(scope="session", autouse=True)
def _compilation_cache(tmp_path_factory):
    """Identical programs compiled by several tests are compiled once per session (shared by the
    pytest-xdist workers of one run: their base temp dirs have a common parent)."""
    import jax

    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    (root / "jax_cache").mkdir(exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(root / "jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    yield


@pytest.fixture(scope="session")
def scored_toy(tmp_path_factory):
    """(dataset.hdf5, run dir, returns [E]): 40 toy point-mass episodes in 4 headings whose rewards are the
    eastward velocity (so returns differ by heading), and an untrained checkpoint for them (no compile)."""
    import numpy as np

    from ple_jax.data.d4rl import save_d4rl
    from ple_jax.data.toy import style_episodes
    from tests.label.conftest import TINY_MODEL, write_untrained_checkpoint

    d = tmp_path_factory.mktemp("scored_toy")
    ep, _ = style_episodes(n_episodes=40, length=40, n_styles=4, seed=2)
    ep = ep.replace(rewards=ep.observations[..., 2] * ep.mask)
    save_d4rl(d / "toy.hdf5", ep)
    write_untrained_checkpoint(d / "run", ep, TINY_MODEL)
    return d / "toy.hdf5", d / "run", np.asarray((ep.rewards * ep.mask).sum(-1))
