"""Datasets by name (data/sources.py): d4rl:, minari: and ple: resolve to their local caches, a missing one names
every place looked, plain paths keep working, and the CLI's --dataset takes the names."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from ple_jax.data.d4rl import load_d4rl, save_d4rl
from ple_jax.data.sources import dataset_dims, dataset_stem, load_dataset, resolve_dataset
from ple_jax.data.toy import style_episodes
from ple_jax.errors import PleInputError
from tests.data.test_minari import A, S, episode_arrays, write_minari


@pytest.fixture()
def d4rl_file(tmp_path):
    ep, _ = style_episodes(6, 12, 2, seed=0)
    path = tmp_path / "plain.hdf5"
    save_d4rl(path, ep)
    return path


def test_d4rl_names_resolve_to_the_cache_folder_under_both_file_names(d4rl_file, tmp_path, monkeypatch):
    cache = tmp_path / "d4rl-cache"
    cache.mkdir()
    monkeypatch.setenv("D4RL_DATASET_DIR", str(cache))
    shutil.copy(d4rl_file, cache / "hopper_medium_replay-v2.hdf5")  # the name d4rl downloads the v2 file to
    assert resolve_dataset("d4rl:hopper-medium-replay-v2") == cache / "hopper_medium_replay-v2.hdf5"
    shutil.copy(d4rl_file, cache / "toy-random.hdf5")  # NAME.hdf5 as well
    assert resolve_dataset("d4rl:toy-random") == cache / "toy-random.hdf5"
    data, _ = load_dataset("d4rl:hopper-medium-replay-v2", horizon=4)
    np.testing.assert_array_equal(data.episodes.observations, load_d4rl(d4rl_file)[0].episodes.observations)
    assert dataset_dims("d4rl:hopper-medium-replay-v2") == (4, 2)
    assert dataset_stem("d4rl:hopper-medium-replay-v2") == "hopper-medium-replay-v2"

    monkeypatch.delenv("D4RL_DATASET_DIR")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    home = tmp_path / "home" / ".d4rl" / "datasets"
    home.mkdir(parents=True)
    shutil.copy(d4rl_file, home / "walker2d_medium-v2.hdf5")
    assert resolve_dataset("d4rl:walker2d-medium-v2") == home / "walker2d_medium-v2.hdf5"


def test_a_missing_name_is_one_error_naming_every_place_looked(tmp_path, monkeypatch):
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(PleInputError) as err:
        resolve_dataset("d4rl:hopper-medium-v2")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("d4rl:hopper-medium-v2: dataset not found; looked for ")
    assert f"{tmp_path}/cache/hopper-medium-v2.hdf5" in msg and f"{tmp_path}/cache/hopper_medium-v2.hdf5" in msg
    with pytest.raises(PleInputError, match=rf"minari:mujoco/hopper/medium-v0: dataset not found; looked for {tmp_path}/minari/mujoco/hopper/medium-v0/data/main_data\.hdf5"):
        resolve_dataset("minari:mujoco/hopper/medium-v0")
    with pytest.raises(PleInputError, match=r"ple:hopper-medium: dataset not found; looked for data/hopper-medium\.hdf5"):
        resolve_dataset("ple:hopper-medium")
    with pytest.raises(PleInputError, match=r"^nope\.hdf5: dataset file not found$"):
        resolve_dataset("nope.hdf5")
    with pytest.raises(PleInputError, match=r"no dataset name after 'd4rl:'"):
        resolve_dataset("d4rl:")
    assert not (tmp_path / "minari").exists() and not (tmp_path / "cache").exists()  # a lookup creates nothing


def test_minari_ids_read_through_our_reader(tmp_path, monkeypatch):
    root = tmp_path / "minari-root"
    folder = write_minari(root, [episode_arrays(i) for i in range(4)])  # root/test-dataset-v0
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    assert resolve_dataset("minari:test-dataset-v0") == folder / "data" / "main_data.hdf5"
    data, report = load_dataset("minari:test-dataset-v0", horizon=2)
    assert data.episodes.num_episodes == 4 and data.episodes.obs_dim == S and data.episodes.act_dim == A
    np.testing.assert_array_equal(np.asarray(data.timed_out), [False, True, False, False])  # truncations
    np.testing.assert_array_equal(np.asarray(data.terminated), [True, False, False, True])
    assert dataset_dims("minari:test-dataset-v0") == (S, A)
    same, _ = load_dataset(folder, horizon=2)  # the plain folder path too
    np.testing.assert_array_equal(same.episodes.observations, data.episodes.observations)


def test_ple_names_are_the_builders_default_output(d4rl_file, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").mkdir()
    shutil.copy(d4rl_file, tmp_path / "data" / "hopper-medium-replay.hdf5")
    assert resolve_dataset("ple:hopper-medium-replay").resolve() == (tmp_path / "data" / "hopper-medium-replay.hdf5").resolve()
    assert load_dataset("ple:hopper-medium-replay", 4)[0].episodes.num_episodes == 6
    assert resolve_dataset(d4rl_file) == d4rl_file  # plain paths as before


def test_cli_dataset_flags_take_names(scored_toy, tmp_path, monkeypatch, capsys):
    """adapt and diagnose with --dataset d4rl:NAME / ple:NAME; a missing name is one error line, nothing written."""
    import json

    from ple_jax.cli import main
    from ple_jax.data.labels import save_labels
    from tests.test_cli import ADAPT_TINY, _pairs, bad

    data, run, _ = scored_toy
    cache = tmp_path / "cache"
    cache.mkdir()
    shutil.copy(data, cache / "toy_points-v2.hdf5")
    monkeypatch.setenv("D4RL_DATASET_DIR", str(cache))
    lengths = np.asarray(load_d4rl(data, horizon=8)[0].episodes.lengths)
    save_labels(tmp_path / "l.json", {"alice": _pairs(0, lengths)}, horizon=8)
    argv = ["adapt", "--checkpoint", str(run), "--labels", str(tmp_path / "l.json"), *ADAPT_TINY]
    assert main(argv + ["--dataset", "d4rl:toy-points-v2", "--out", str(tmp_path / "a.json")]) == 0
    assert json.loads((tmp_path / "a.json").read_text())["dataset"]["episodes"] == 40
    bad(capsys, argv + ["--dataset", "d4rl:other-v2", "--out", str(tmp_path / "b.json")],
        rf"d4rl:other-v2: dataset not found; looked for {cache}/other-v2\.hdf5 \(\$D4RL_DATASET_DIR sets the folder\)$")
    assert not (tmp_path / "b.json").exists()
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").mkdir()
    shutil.copy(data, tmp_path / "data" / "toy.hdf5")
    assert main(["diagnose", "--checkpoint", str(run), "--dataset", "ple:toy", "--out", str(tmp_path / "diag"),
                 "--config.segments", "8", "--config.buckets", "1"]) == 0
    assert json.loads((tmp_path / "diag" / "diagnose.json").read_text())["dataset"] == "ple:toy"
