"""Minari's on-disk HDF5 layout read with h5py: order, the T + 1 observations, flags, validation."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from ple_jax.data.minari import load_minari
from ple_jax.errors import PleInputError

S, A = 3, 2


def episode_arrays(i: int) -> dict[str, np.ndarray]:
    """Episode i has T = i % 5 + 2 steps; every value encodes (i, t) so order mistakes show."""
    t = i % 5 + 2
    obs = 100.0 * i + np.arange(t + 1)[:, None] + np.arange(S) / 10.0
    term = np.zeros(t, bool)
    trunc = np.zeros(t, bool)
    term[-1] = i % 3 == 0  # terminated, truncated, open in turn
    trunc[-1] = i % 3 == 1
    return {
        "observations": obs,
        "actions": -(100.0 * i + np.arange(t)[:, None] + np.zeros((1, A))),
        "rewards": 100.0 * i + np.arange(t, dtype=np.float64),
        "terminations": term,
        "truncations": trunc,
    }


def write_minari(root: Path, episodes: list[dict], total=None) -> Path:
    """Write the layout Minari's HDF5Storage produces (resizable chunked datasets, id attrs, infos group)."""
    data = root / "test-dataset-v0" / "data"
    data.mkdir(parents=True)
    with h5py.File(data / "main_data.hdf5", "w", track_order=True) as f:
        for i, ep in enumerate(episodes):
            g = f.create_group(f"episode_{i}")
            g.attrs["id"] = i
            g.attrs["total_steps"] = len(ep["rewards"])
            for k, v in ep.items():
                if isinstance(v, dict):
                    sub = g.create_group(k)
                    for kk, vv in v.items():
                        sub.create_dataset(kk, data=vv, chunks=True, maxshape=(None, *np.shape(vv)[1:]))
                else:
                    g.create_dataset(k, data=v, chunks=True, maxshape=(None, *np.shape(v)[1:]))
            g.create_group("infos").create_dataset("x_velocity", data=np.zeros(len(ep["rewards"])))
    meta = {"dataset_id": "test-dataset-v0", "total_episodes": len(episodes) if total is None else total}
    (data.parent / "metadata.json").write_text(json.dumps(meta))
    return data.parent


def test_reads_minari_layout_in_numeric_episode_order(tmp_path):
    eps = [episode_arrays(i) for i in range(12)]  # episode_10 sorts before episode_2 as text
    root = write_minari(tmp_path, eps)
    data, report = load_minari(root, horizon=4)
    lengths = np.asarray(data.episodes.lengths)
    np.testing.assert_array_equal(lengths, [i % 5 + 2 for i in range(12)])
    for i, ep in enumerate(eps):
        t = lengths[i]
        np.testing.assert_allclose(np.asarray(data.episodes.observations[i, :t]), ep["observations"][:-1], rtol=1e-6)
        np.testing.assert_allclose(np.asarray(data.final_observations[i]), ep["observations"][-1], rtol=1e-6)
        np.testing.assert_allclose(np.asarray(data.episodes.actions[i, :t]), ep["actions"], rtol=1e-6)
        np.testing.assert_allclose(np.asarray(data.episodes.rewards[i, :t]), ep["rewards"], rtol=1e-6)
        assert bool(data.terminated[i]) == bool(ep["terminations"][-1])
        assert bool(data.truncated[i]) == bool(ep["truncations"][-1])
    term, trunc = np.asarray(data.terminated), np.asarray(data.truncated)
    assert report.num_episodes == 12 and report.num_steps == int(lengths.sum())
    assert (report.num_terminated, report.num_timed_out) == (int(term.sum()), int(trunc.sum()))
    assert report.num_open == int((~(term | trunc)).sum()) > 0
    assert report.num_short == int((lengths < 4).sum()) > 0
    # the data folder and the file itself name the same dataset
    same, _ = load_minari(root / "data" / "main_data.hdf5")
    np.testing.assert_array_equal(np.asarray(same.episodes.observations), np.asarray(data.episodes.observations))


def test_dict_observations_need_keys_and_concatenate_in_order(tmp_path):
    eps = []
    for i in range(2):
        ep = episode_arrays(i)
        obs = ep.pop("observations")
        ep["observations"] = {"observation": obs, "desired_goal": -obs[:, :1]}
        eps.append(ep)
    root = write_minari(tmp_path, eps)
    with pytest.raises(PleInputError, match=r"episode_0/observations is a group \['desired_goal', 'observation'\]"):
        load_minari(root)
    data, _ = load_minari(root, observation_keys=["observation", "desired_goal"])
    assert data.episodes.obs_dim == S + 1
    np.testing.assert_allclose(np.asarray(data.episodes.observations[1, :3, S]), -eps[1]["observations"]["observation"][:3, 0])


@pytest.mark.parametrize(
    "mutate,needle",
    [
        (lambda ep: ep.update(observations=ep["observations"][:-1]), "episode_3/observations must be [T + 1="),
        (lambda ep: ep.pop("truncations"), "episode_3 is missing ['truncations']"),
        (lambda ep: ep.update(actions=ep["actions"][:-1]), "episode_3/actions must be [T="),
        (lambda ep: ep["rewards"].__setitem__(1, np.nan), "episode_3/rewards has NaN/inf values (first at step 1)"),
        (lambda ep: ep["terminations"].__setitem__(0, True), "episode_3/terminations is set at step [0] before the last step"),
        (lambda ep: (ep["terminations"].__setitem__(-1, True), ep["truncations"].__setitem__(-1, True)), "both set"),
    ],
)
def test_bad_episodes_name_file_episode_and_key(tmp_path, mutate, needle):
    eps = [episode_arrays(i) for i in range(5)]
    mutate(eps[3])
    root = write_minari(tmp_path, eps)
    with pytest.raises(PleInputError) as err:
        load_minari(root)
    assert needle in str(err.value) and "main_data.hdf5" in str(err.value), str(err.value)


def test_metadata_count_mismatch_and_missing_data(tmp_path):
    root = write_minari(tmp_path, [episode_arrays(i) for i in range(3)], total=4)
    with pytest.raises(PleInputError, match="total_episodes=4 but .* holds 3 episodes"):
        load_minari(root)
    with pytest.raises(PleInputError, match="no Minari data found"):
        load_minari(tmp_path / "elsewhere")
