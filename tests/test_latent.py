"""The latent-space analysis (analysis/latent.py, `ple-jax latent`): the fast whole-episode embedding is
f's literal definition, the probe numbers separate informative from uninformative features, and the
command writes a report and a plot from a checkpoint and a dataset."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.analysis.latent import episode_embeddings, knn_spearman, latent_report, probe_r2, tsne_2d
from ple_jax.cli import main
from ple_jax.errors import PleInputError


@pytest.fixture(scope="module", autouse=True)
def _one_openmp_thread():
    """scikit-learn's Barnes-Hut t-SNE opens an OpenMP parallel region per iteration (1000 of them); on CI's
    2 cores, shared with the other pytest-xdist worker, every region waits for a descheduled spinning thread
    (20-45 s per t-SNE of 12-30 points, vs 0.1 s on one thread). The map is the same on one thread."""
    import sklearn.manifold  # noqa: F401  (loads the OpenMP runtime, so the limit applies to it)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="openmp"):
        yield


def test_probe_and_neighbours_separate_signal_from_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 6))
    signal = x @ rng.normal(size=6) + 0.1 * rng.normal(size=300)
    noise = rng.normal(size=300)
    assert probe_r2(x, signal) > 0.95
    assert probe_r2(x, noise) < 0.05
    smooth = np.sin(x[:, 0]) + x[:, 1] ** 2  # not linear: the neighbours still see it
    assert knn_spearman(x[:, :2], smooth) > 0.8
    assert abs(knn_spearman(x, noise)) < 0.2
    rep = latent_report(x[:, :3], signal, {"all": x})
    assert set(rep) == {"z", "all"} and rep["all"]["probe_r2"] > rep["z"]["probe_r2"] and rep["z"]["dims"] == 3


def test_bad_shapes_and_non_finite_are_clear_errors():
    with pytest.raises(PleInputError, match=r"z \[E, d\] and scores \[E\]"):
        latent_report(np.zeros((30, 2)), np.zeros(29))
    with pytest.raises(PleInputError, match="finite"):
        latent_report(np.full((30, 2), np.nan), np.zeros(30))


def test_whole_episode_embedding_is_the_encoder_over_every_step():
    """episode_embeddings pools the prefix sums; f's literal definition pools τ_full under the mask."""
    from ple_jax.config import ModelConfig
    from ple_jax.data.normalization import fit_normalizer
    from ple_jax.data.toy import style_episodes
    from ple_jax.evaluate.synthetic import random_params
    from ple_jax.models.planner import Planner
    from ple_jax.pretrain import prepare_data

    cfg = ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=8, dim_mults=(1,), d_e=4)
    ep, _ = style_episodes(12, 30, 2, seed=3)
    feats = np.concatenate([np.asarray(ep.observations), np.asarray(ep.actions)], -1)
    norm = fit_normalizer(feats, np.asarray(ep.mask), "cdf")
    planner = Planner(cfg)
    params = random_params(planner, seed=1)
    params = {**params, "encoder": {**params["encoder"], "pool_mean": jnp.full((6,), 0.1), "pool_scale": jnp.full((6,), 0.7)}}
    prepared = prepare_data(ep, cfg, norm)
    tau_full = jnp.concatenate([prepared.observations, prepared.actions], -1)
    literal = planner.encode(params, tau_full, ep.mask)
    fast = episode_embeddings(planner, params, prepared)
    np.testing.assert_allclose(np.asarray(fast), np.asarray(literal), atol=1e-5)
    assert float(jnp.std(fast, axis=0).min()) > 1e-3  # episodes differ: not a constant map
    xy = tsne_2d(np.asarray(fast), seed=0)
    assert xy.shape == (12, 2) and np.isfinite(xy).all()


def test_latent_command_writes_report_and_plot(scored_toy, tmp_path, capsys):
    data, run, returns = scored_toy
    out = tmp_path / "lat"
    argv = ["latent", "--checkpoint", str(run), "--dataset", str(data), "--out", str(out), "--task", "pointmass", "--use-of-z-segments", "32",
            "--reference-random", "0", "--reference-expert", "10", "--max-episodes", "30", "--perplexity", "5"]
    assert main(argv) == 0
    doc = json.loads((out / "latent.json").read_text())
    assert (out / "latent.png").stat().st_size > 5000
    chosen = np.asarray(doc["episodes"])
    assert len(chosen) == 30 == len(set(chosen.tolist())) and np.asarray(doc["tsne"]).shape == (30, 2)
    np.testing.assert_allclose(doc["returns"], returns[chosen], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(doc["scores"], 10.0 * np.asarray(doc["returns"]), rtol=1e-5, atol=1e-4)  # 100 · R / 10
    assert set(doc["report"]) == {"z", "z_at_init", "pooled_features"}
    # returns are the summed eastward velocity: the pooled features carry them almost linearly
    assert doc["report"]["pooled_features"]["probe_r2"] > 0.5
    cond = doc["conditioning"]  # the untrained planner's loss moves with z (its conditioning is random, not ignored)
    assert cond["pairs"] > 0 and cond["relative_spread"] > 0 and cond["z_random_max"] >= cond["z_random_mean"]
    use = doc["use_of_z"]  # matched z against a shuffled z and ε(∅), per k bucket (diagnose's check)
    assert [r["k_low"] for r in use] == sorted(r["k_low"] for r in use) and len(use) == 4
    assert all(r["matched"] != r["null"] and np.isfinite([r["matched"], r["shuffled"], r["null"]]).all() for r in use)
    printed = capsys.readouterr().out
    assert "probe R²" in printed and "ε(∅)" in printed
    assert main(argv[:-4] + ["--max-episodes", "5"]) == 2
    assert "--max-episodes must be >= 20" in capsys.readouterr().err
    assert main(["latent", "--checkpoint", str(run), "--dataset", str(data), "--out", str(out), "--task", "pointmass"]) == 2
    assert "no score reference" in capsys.readouterr().err
