"""`ple-jax evaluate` end to end on the MJX point mass (results JSON, GIFs with the right frame count),
and its bad-input contract: unknown task / method and a checkpoint of the wrong size exit 2 before work."""

import json
import re

import jax
import numpy as np
import pytest
from PIL import Image

from ple_jax import checkpoint as ckpt
from ple_jax.cli import main
from ple_jax.config import DiffusionConfig, ModelConfig, PretrainConfig
from ple_jax.data.normalization import fit_normalizer
from ple_jax.evaluate.results import load_results
from ple_jax.evaluate.synthetic import random_params
from ple_jax.pretrain import make_pretrain
from ple_jax.pretrain.train import normalizer_payload


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A pointmass-sized checkpoint with random weights (written directly: no training), a PLE file whose users are
    simulated people of the point mass (label/people.py) and a toy dataset to standardise their features over."""
    d = tmp_path_factory.mktemp("evalcli")
    mcfg = ModelConfig(obs_dim=4, act_dim=2, horizon=8, dim=8, dim_mults=(1,), d_e=4, inv_hidden=32)
    trainer = make_pretrain(mcfg, DiffusionConfig(n_steps=20), PretrainConfig(n_steps=10, chunk_size=10, checkpoint_every=10))
    shapes = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    params = random_params(trainer.planner, 0)
    state = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), shapes).replace(params=params, ema_params=params)
    rng = np.random.default_rng(0)
    norm = fit_normalizer(np.concatenate([rng.uniform(-1, 1, (400, 2)), rng.normal(0, 0.5, (400, 2)), rng.uniform(-1, 1, (400, 2))], -1), None, "cdf")
    mngr = ckpt.manager(d / "run" / "checkpoints")
    ckpt.save(mngr, 10, {"state": state, "normalizer": normalizer_payload(norm)}, trainer.meta({"name": "synthetic"}, norm))
    users = {n: {"z_w": rng.uniform(0, 1, 4).tolist(), "z_l": rng.uniform(0, 1, 4).tolist(), "final_loss": 0.0} for n in ("eastbound", "westbound")}
    (d / "ple.json").write_text(json.dumps({"format": "ple_jax.ple/1", "users": users}))
    from ple_jax.data.d4rl import save_d4rl
    from ple_jax.data.toy import style_episodes

    save_d4rl(d / "toy.hdf5", style_episodes(12, 30, 2, seed=0)[0])
    return d


def bad(capsys, argv, pattern):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert re.search(pattern, err), err


def test_evaluate_pointmass_results_gifs_and_people(files, tmp_path, capsys):
    """Results JSON and GIFs; --people-dataset scores each person with their own utility of their executed episodes
    (eastbound = +eastward, westbound = −eastward, standardised over the dataset's segments)."""
    d = files
    out, gif = tmp_path / "results.json", tmp_path / "gifs"
    argv = ["evaluate", "--checkpoint", str(d / "run"), "--task", "pointmass", "--ple", str(d / "ple.json"), "--episodes", "2",
            "--seeds", "2", "--n-steps", "20", "--replan-every", "2", "--sample.n-steps", "3", "--out", str(out),
            "--gif", str(gif), "--gif-every", "2", "--n-query", "25", "--people-dataset", str(d / "toy.hdf5"), "--no-progress"]
    assert main(argv) == 0
    assert "own utility" in capsys.readouterr().out
    doc = load_results(out)
    assert doc["task"] == "pointmass" and doc["method"] == "ple" and doc["n_query"] == 25 and doc["seeds"] == [0, 1]
    assert set(doc["users"]) == {"eastbound", "westbound"} and doc["reference"] is None  # the point mass has no reward to normalise
    assert doc["config"]["people_dataset"] == str(d / "toy.hdf5")
    for person, sign in (("eastbound", 1.0), ("westbound", -1.0)):
        crit = doc["users"][person]["criteria"]
        assert crit["utility"]["n"] == 4  # 2 seeds × 2 episodes, each with full 8-step segments
        np.testing.assert_allclose(crit["utility"]["per_episode"], sign * np.asarray(crit["feature/eastward"]["per_episode"]), rtol=1e-5, atol=1e-6)
    for cell in doc["users"].values():
        assert np.array(cell["returns"]).shape == (2, 2) and cell["lengths"] == [[20, 20], [20, 20]]
        assert cell["normalized_mean"] is None and cell["nan_actions_total"] == 0
    assert doc["config"]["checkpoint_step"] == 10 and doc["config"]["sample"]["n_steps"] == 3
    gifs = sorted(gif.glob("*.gif"))
    assert [g.name for g in gifs] == ["pointmass_ple_eastbound_seed0_ep0.gif", "pointmass_ple_westbound_seed0_ep0.gif"]
    assert all(Image.open(g).n_frames == 10 for g in gifs)  # 20 steps, every 2nd drawn


def test_bad_task_method_and_checkpoint_size(files, capsys, tmp_path):
    d = files
    out = tmp_path / "r.json"
    base = ["evaluate", "--checkpoint", str(d / "run"), "--out", str(out)]
    bad(capsys, base + ["--task", "ant"], r"unknown task 'ant'; known tasks: hopper, walker2d, halfcheetah, pointmass")
    bad(capsys, base + ["--task", "pointmass", "--method", "dpo"], r"unknown method 'dpo'; known methods: diffuser, ple")
    bad(capsys, base + ["--task", "hopper"], r"obs_dim=4, act_dim=2 but task 'hopper' has observations of size 11 and actions of size 3")
    bad(capsys, base + ["--task", "pointmass", "--replan-every", "8"], r"--replan-every must be in \[1, 7\]")
    bad(capsys, base + ["--task", "pointmass", "--method", "ple"], r"--method ple needs --ple")
    people = ["--people-dataset", str(d / "toy.hdf5")]
    bad(capsys, base + ["--task", "pointmass"] + people, r"--people-dataset scores a PLE file's users: give --ple")
    (tmp_path / "named.json").write_text(json.dumps({"format": "ple_jax.ple/1", "users": {"alice": {"z_w": [0.5] * 4, "z_l": [0.5] * 4}}}))
    bad(capsys, base + ["--task", "pointmass", "--ple", str(tmp_path / "named.json")] + people, r"users \['alice'\] are not simulated people of pointmass")
    bad(capsys, ["evaluate", "--checkpoint", str(tmp_path / "nowhere"), "--task", "hopper", "--out", str(out)], r"nowhere.*no checkpoint directory")
    assert not out.exists()

