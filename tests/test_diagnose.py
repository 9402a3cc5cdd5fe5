"""ple-jax diagnose (analysis/diagnose.py): the use-of-z check is exactly zero for a planner whose context pathway is
cut, non-zero otherwise; the inversion report's spreads and accuracies are what they say; the command writes its files."""

import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.analysis.diagnose import DiagnoseConfig, _mean_pairwise, diagnose, use_of_z
from ple_jax.config import AdaptConfig, ModelConfig
from ple_jax.data.normalization import fit_normalizer
from ple_jax.data.toy import style_episodes
from ple_jax.diffusion import cosine_schedule
from ple_jax.errors import PleInputError
from ple_jax.evaluate.synthetic import random_params
from ple_jax.models import Planner
from ple_jax.pretrain import prepare_data
from tests.test_adapt import random_pairs

MODEL = ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=8, dim_mults=(1,), d_e=4)


@pytest.fixture(scope="module")
def toy():
    ep, _ = style_episodes(16, 24, 2, seed=1)
    feats = np.concatenate([np.asarray(ep.observations), np.asarray(ep.actions)], -1)
    norm = fit_normalizer(feats, np.asarray(ep.mask), "cdf")
    planner = Planner(MODEL)
    params = random_params(planner, seed=0)
    pre = types.SimpleNamespace(trainer=types.SimpleNamespace(planner=planner, schedule=cosine_schedule(20)), params=params)
    return pre, prepare_data(ep, MODEL, norm), np.asarray(ep.lengths)


def test_use_of_z_is_zero_when_the_context_pathway_is_cut(toy):
    pre, prepared, _ = toy
    rows = use_of_z(pre, prepared, jax.random.PRNGKey(0), 64, 2)
    assert [(r["k_low"], r["k_high"]) for r in rows] == [(0, 9), (10, 19)]
    assert all(abs(r["shuffled_minus_matched"]) > 1e-6 for r in rows)  # random weights do read z
    cut = dict(pre.params["unet"])
    cut["Dense_3"] = jax.tree_util.tree_map(jnp.zeros_like, cut["Dense_3"])  # the context MLP's output layer
    blind = types.SimpleNamespace(trainer=pre.trainer, params={**pre.params, "unet": cut})
    for r in use_of_z(blind, prepared, jax.random.PRNGKey(0), 64, 2):
        assert r["matched"] == r["shuffled"] == r["null"] and r["use_of_z"] == 0.0


def test_inversion_report_spreads_and_accuracy(toy):
    pre, prepared, lengths = toy
    labels = dict(zip(["a", "b"], random_pairs(2, 10, lengths, 8, seed=4)))
    cfg = DiagnoseConfig(segments=16, buckets=1, restarts=3, folds=2, adapt=AdaptConfig(n_steps=16, chunk_size=8, batch_size=4, lr=5e-2))
    doc = diagnose(pre, prepared, labels, cfg, oracle={"a": np.full(4, 0.5)})
    assert doc["format"] == "ple_jax.diagnose/1" and len(doc["use_of_z"]) == 1
    a, b = doc["inversion"]
    assert a["user"] == "a" and a["z_w_restart_spread"] > 0 and 0.0 <= a["heldout_accuracy"] <= 1.0
    assert "distance_to_oracle" in a and "distance_to_oracle" not in b and len(a["final_loss"]) == 3
    assert _mean_pairwise(np.zeros((1, 4))) == 0.0  # one restart: no spread (checked on the helper, not a second run)
    z = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 0.0]])
    assert np.isclose(_mean_pairwise(z), 10.0 / 3)  # mean distance over the 3 pairs: (5 + 0 + 5) / 3
    json.dumps(doc)  # JSON-able as written


@pytest.mark.parametrize("bad", [dict(restarts=0), dict(folds=1), dict(u=-1.0), dict(segments=1)])
def test_bad_diagnose_config(bad):
    with pytest.raises(PleInputError):
        DiagnoseConfig(**bad).validate()


def test_diagnose_command_writes_report_and_plot_and_refuses_bad_labels(scored_toy, tmp_path, capsys):
    from ple_jax.cli import main
    from ple_jax.data.labels import save_labels
    from tests.label.conftest import TINY_MODEL

    data, run, _ = scored_toy
    labels = dict(zip(["east", "west"], random_pairs(2, 10, np.full(40, 20), TINY_MODEL.horizon, seed=1)))  # every toy episode has >= 20 steps
    save_labels(tmp_path / "labels.json", labels, TINY_MODEL.horizon)
    args = ["diagnose", "--checkpoint", str(run), "--dataset", str(data), "--labels", str(tmp_path / "labels.json"), "--out", str(tmp_path / "d"),
            "--config.segments", "16", "--config.buckets", "2", "--config.restarts", "2", "--config.folds", "2",
            "--config.adapt.n-steps", "8", "--config.adapt.chunk-size", "8", "--config.adapt.batch-size", "4"]
    assert main(args) == 0
    doc = json.loads((tmp_path / "d" / "diagnose.json").read_text())
    assert [r["user"] for r in doc["inversion"]] == ["east", "west"] and len(doc["use_of_z"]) == 2
    assert (tmp_path / "d" / "diagnose.png").stat().st_size > 10_000
    save_labels(tmp_path / "bad.json", {"x": labels["east"]}, TINY_MODEL.horizon + 1)
    assert main(args[:5] + ["--labels", str(tmp_path / "bad.json"), "--out", str(tmp_path / "e")]) == 2
    assert "horizon" in capsys.readouterr().err and not (tmp_path / "e").exists()
