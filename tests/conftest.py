"""Shared tiny configs. Every test compiles few programs: XLA:CPU compiles cost seconds each here."""

import os


def _one_core_per_worker() -> str:
    """Under pytest-xdist, pin worker i to its own share of this machine's cores (cores i, i+n, ...) and, when
    that share is one core, run XLA:CPU single-threaded: two workers whose thread pools each span both cores
    of a 2-core machine contend (two copies of the small demo test at once: 143 s each that way, 112 s pinned;
    the whole suite here 883 s -> 787 s). Subprocesses inherit both. Returns the extra XLA flags."""
    worker, count = os.environ.get("PYTEST_XDIST_WORKER", ""), os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if not (worker.startswith("gw") and count and hasattr(os, "sched_setaffinity")):
        return ""
    cores = sorted(os.sched_getaffinity(0))
    share = cores[int(worker[2:]) % len(cores) :: int(count)] or cores
    os.sched_setaffinity(0, share)
    return " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" if len(share) == 1 else ""


os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1" + _one_core_per_worker())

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


# The slowest test files, slowest first (seconds per file, summed over its tests, from the junit XML of
# `pytest -n 2 --dist loadfile --junitxml=F` on this project's 2-core machine, 2026-12-22; whole suite 620 s there).
# `make test` passes --no-loadscope-reorder so that pytest-xdist hands files out in this order: the longest jobs start
# first and the two workers finish together, instead of one worker running the one-test demo file alone at the end.
SLOWEST_FIRST = (
    "tests/faults/test_crash_resume.py",  # 129 s
    "tests/test_pretrain.py",  # 113 s
    "tests/test_adapt.py",  # 97 s
    "tests/test_demo.py",  # 95 s
    "tests/test_cli.py",  # 62 s
    "tests/envs/test_gym_parity.py",  # 52 s
    "tests/baselines/test_registry.py",  # 43 s
    "tests/baselines/test_iql.py",  # 37 s
    "tests/behavior/test_behavior.py",  # 32 s
    "tests/test_models.py",  # 30 s
    "tests/test_diagnose.py",  # 28 s
    "tests/faults/test_determinism.py",  # 28 s
    "tests/baselines/test_compare_cli.py",  # 27 s
    "tests/baselines/test_preference_transformer.py",  # 25 s
    "tests/test_ablate.py",  # 25 s
)


def pytest_collection_modifyitems(items):
    rank = {path: i for i, path in enumerate(SLOWEST_FIRST)}
    order = {id(item): i for i, item in enumerate(items)}
    items.sort(key=lambda item: (rank.get(item.nodeid.split("::")[0], len(rank)), order[id(item)]))
