"""Shared fixtures of the labelling-app tests: a toy point-mass dataset (data/toy.py) as D4RL HDF5, an
untrained tiny checkpoint (written without training: the app's plumbing does not need a good model, and
a training compile costs tens of seconds on CI's CPU), one backend (its compiled programs are shared by
every test of the session) and a server factory."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from ple_jax.config import AdaptConfig, DiffusionConfig, ModelConfig, PretrainConfig, SampleConfig


def write_untrained_checkpoint(run_dir, episodes, model_cfg: ModelConfig, seed: int = 0) -> None:
    """A loadable checkpoint (step 0) of an untrained planner with the dataset's normaliser. Parameters are
    filled on the host from the traced shapes (no XLA compile): kernels N(0, 1/fan_in), norm scales 1,
    biases and optimiser moments 0."""
    from ple_jax import checkpoint as ckpt
    from ple_jax.data.normalization import fit_normalizer
    from ple_jax.pretrain import make_pretrain
    from ple_jax.pretrain.train import check_dataset, normalizer_payload

    trainer = make_pretrain(model_cfg, DiffusionConfig(n_steps=10), PretrainConfig(n_steps=100, chunk_size=100, checkpoint_every=100))
    rng = np.random.default_rng(seed)

    def fill(path, leaf):
        name = jax.tree_util.keystr(path)
        if leaf.dtype != np.float32 or leaf.ndim < 2 or "opt_state" in name:
            value = 1.0 if name.endswith("scale']") else 0.0  # GroupNorm scale, encoder pool_scale
            return np.full(leaf.shape, value, leaf.dtype)
        return (rng.normal(0, 1, leaf.shape) / np.sqrt(np.prod(leaf.shape[:-1]))).astype(np.float32)

    state = jax.tree_util.tree_map_with_path(fill, jax.eval_shape(trainer.init, jax.random.PRNGKey(seed)))
    facts = check_dataset(episodes, model_cfg, "toy") | {"name": "toy"}
    feats = np.concatenate([np.asarray(episodes.observations), np.asarray(episodes.actions)], -1)
    norm = fit_normalizer(feats, np.asarray(episodes.mask), "cdf")
    ckpt.save(ckpt.manager(run_dir / "checkpoints"), 0, {"state": state, "normalizer": normalizer_payload(norm)}, trainer.meta(facts, norm))


TINY_MODEL = ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=8, dim_mults=(1,), d_e=4)


@pytest.fixture(scope="session")
def toy_files(tmp_path_factory):
    """(dataset.hdf5, run dir): 24 toy point-mass episodes of 20–40 steps, two headings."""
    from ple_jax.data.d4rl import save_d4rl
    from ple_jax.data.toy import style_episodes

    d = tmp_path_factory.mktemp("label_toy")
    episodes, _ = style_episodes(n_episodes=24, length=40, n_styles=2, seed=0)
    save_d4rl(d / "toy.hdf5", episodes)
    write_untrained_checkpoint(d / "run", episodes, TINY_MODEL)
    return d / "toy.hdf5", d / "run"


APP_PAIRS = 12


@pytest.fixture(scope="session")
def backend(toy_files):
    from ple_jax.label.backend import LabelBackend
    from ple_jax.label.config import AppConfig

    cfg = AppConfig(pairs=APP_PAIRS, adapt=AdaptConfig(n_steps=20, batch_size=8, chunk_size=10, lr=2e-2),
                    sample=SampleConfig(n_steps=4, u=0.02, v=1.0), show=2, chain=2)
    return LabelBackend(toy_files[0], toy_files[1], cfg)


@pytest.fixture
def make_server(backend, tmp_path):
    """make_server(db_name, auth="tokens", instructions=None) -> (LabelServer started on a free loopback port,
    LabelStore); stopped after the test. With tokens, `server.token` is the experimenter token and
    `server.experimenter` an HttpClient carrying it; with auth "none" both are token-less."""
    from ple_jax.label.access import Access, new_token
    from ple_jax.label.server import LabelServer, create_app
    from ple_jax.label.simulate import HttpClient
    from ple_jax.label.store import LabelStore

    started = []

    def make(name: str = "labels.sqlite", auth: str = "tokens", instructions: str | None = None, store_backend=None):
        store = LabelStore(tmp_path / name)
        token = new_token() if auth == "tokens" else None
        server = LabelServer(create_app(store, store_backend or backend, Access(auth, token), instructions)).start()
        server.token = token
        server.experimenter = HttpClient(server.url, token=token)
        started.append((server, store))
        return server, store

    yield make
    for server, store in started:
        server.stop()
        store.close()
