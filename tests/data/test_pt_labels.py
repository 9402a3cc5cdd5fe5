"""PT human-label folders: flat indices in `d4rl.qlearning_dataset`'s index space map to the right
(episode, start); label codes; safe unpickling; write -> read round trip in PT's file names."""

from __future__ import annotations

import os
import pickle

import h5py
import numpy as np
import pytest

from ple_jax.data.d4rl import load_d4rl
from ple_jax.data.labels import validate_labels
from ple_jax.data.pt_labels import (
    decode_labels,
    flat_to_segments,
    load_pt_labels,
    qlearning_dropped_last,
    read_array,
    save_pt_labels,
)
from ple_jax.data.teacher import scripted_teacher
from ple_jax.errors import PleInputError

# episodes: 5 steps ending in timeout, 4 in terminal, 6 in timeout, 7 in terminal (the file's last)
LENGTHS = [5, 4, 6, 7]
ENDS = ["timeout", "terminal", "timeout", "terminal"]


def raw_d4rl() -> dict[str, np.ndarray]:
    n = sum(LENGTHS)
    terminals, timeouts = np.zeros(n, bool), np.zeros(n, bool)
    for end, kind in zip(np.cumsum(LENGTHS) - 1, ENDS):
        (terminals if kind == "terminal" else timeouts)[end] = True
    rows = np.arange(n, dtype=np.float32)
    return {
        "observations": np.stack([rows, -rows], 1),
        "actions": rows[:, None],
        "rewards": np.sin(rows),
        "terminals": terminals,
        "timeouts": timeouts,
    }


def qlearning_rows(d: dict[str, np.ndarray]) -> np.ndarray:
    """The raw rows `d4rl.qlearning_dataset(env, terminate_on_end=False)` keeps, in its order (its loop, restated)."""
    n = d["rewards"].shape[0]
    return np.array([i for i in range(n - 1) if not d["timeouts"][i]])


@pytest.fixture
def dataset(tmp_path):
    raw = raw_d4rl()
    with h5py.File(tmp_path / "d.hdf5", "w") as f:
        for k, v in raw.items():
            f.create_dataset(k, data=v)
    data, _ = load_d4rl(tmp_path / "d.hdf5")
    return raw, data


def test_flat_qlearning_indices_map_to_the_same_steps(dataset):
    raw, data = dataset
    kept = qlearning_rows(raw)
    lengths, dropped = np.asarray(data.episodes.lengths), qlearning_dropped_last(data.timed_out)
    np.testing.assert_array_equal(dropped, [True, False, True, True])
    e, t = flat_to_segments(np.arange(kept.size), lengths, 1, dropped)
    # every PT index names the very observation qlearning_dataset has at that index
    np.testing.assert_array_equal(np.asarray(data.episodes.observations)[e, t, 0], raw["observations"][kept, 0])
    # a segment of H = 3 starting at each index: valid exactly when it stays in one episode
    h = 3
    for i in range(kept.size):
        rows = kept[i : i + h]
        same_episode = rows.size == h and np.all(np.diff(rows) == 1) and len(set(np.searchsorted(np.cumsum(LENGTHS), rows, side="right"))) == 1
        if same_episode:
            e, t = flat_to_segments(np.array([i]), lengths, h, dropped)
            np.testing.assert_array_equal(np.asarray(data.episodes.observations)[e[0], t[0] : t[0] + h, 0], raw["observations"][rows, 0])
        else:
            with pytest.raises(PleInputError, match="crosses the end of episode"):
                flat_to_segments(np.array([i]), lengths, h, dropped)
    with pytest.raises(PleInputError, match=f"outside the dataset's {kept.size} indexed steps"):
        flat_to_segments(np.array([kept.size]), lengths, 1, dropped)
    # raw-row index space (dropped_last=None): index = position in the concatenated episodes
    e, t = flat_to_segments(np.array([0, 5, 9, 21]), lengths, 1)
    np.testing.assert_array_equal(e, [0, 1, 2, 3])
    np.testing.assert_array_equal(t, [0, 0, 0, 6])


def _pickle_numpy_1x(arr: np.ndarray) -> bytes:
    """A pickle as PT's numpy-1.x environment wrote it (module numpy.core, not numpy._core)."""
    return pickle.dumps(arr, protocol=2).replace(b"numpy._core", b"numpy.core")


def test_reads_a_pt_folder_as_written_by_pt(dataset, tmp_path):
    raw, data = dataset
    kept = qlearning_rows(raw)
    folder = tmp_path / "hopper-medium-replay-v2"
    folder.mkdir()
    # qlearning index space: kept lengths [4, 4, 5, 6] start at 0, 4, 8, 13
    idx1 = np.array([0, 5, 9, 14], np.int32)  # (episode, step) = (0, 0), (1, 1), (2, 1), (3, 1)
    idx2 = np.array([1, 6, 11, 15], np.int32)  # (0, 1), (1, 2), (2, 3), (3, 2)
    (folder / "indices_num4").write_bytes(_pickle_numpy_1x(idx1))
    (folder / "indices_2_num4").write_bytes(pickle.dumps(idx2))
    (folder / "label_human").write_bytes(pickle.dumps([0, 1, -1, 0]))  # PT's merge_labels writes a list
    (folder / "label_dummy").write_bytes(pickle.dumps(np.ones((4, 2))))  # PT's placeholder, to be ignored
    lengths, dropped = np.asarray(data.episodes.lengths), qlearning_dropped_last(data.timed_out)
    labels = load_pt_labels(folder, lengths, horizon=2, dropped_last=dropped)
    np.testing.assert_array_equal(np.asarray(labels.label), [1.0, 0.0, 0.5, 1.0])
    validate_labels(labels, lengths, horizon=2)
    obs = np.asarray(data.episodes.observations)[..., 0]
    for side, idx in (("1", idx1), ("2", idx2)):
        e, s = np.asarray(getattr(labels, f"episode_{side}")), np.asarray(getattr(labels, f"start_{side}"))
        for i in range(4):
            np.testing.assert_array_equal(obs[e[i], s[i] : s[i] + 2], raw["observations"][kept[idx[i] : idx[i] + 2], 0])
    # at H = 4, segment 1 of query 1 ([5, 9)) runs past episode 1's steps [4, 8)
    with pytest.raises(PleInputError, match=r"indices_num4: query 1: segment \[5, 9\) crosses the end of episode 1"):
        load_pt_labels(folder, lengths, horizon=4, dropped_last=dropped)


def test_round_trip_through_pt_files_from_the_scripted_teacher(dataset, tmp_path):
    _, data = dataset
    lengths, dropped = np.asarray(data.episodes.lengths), qlearning_dropped_last(data.timed_out)
    labels = scripted_teacher(0, data.episodes, num_queries=40, query_length=3, ties="equal")
    # the teacher may pick the step qlearning_dataset drops; PT's space can't express it, so keep the others
    ok = np.ones(40, bool)
    for side in ("1", "2"):
        e, s = np.asarray(getattr(labels, f"episode_{side}")), np.asarray(getattr(labels, f"start_{side}"))
        ok &= s + 3 <= lengths[e] - dropped[e]
    keep = np.flatnonzero(ok)
    assert keep.size >= 10
    labels = type(labels)(*(np.asarray(a)[keep] for a in (labels.episode_1, labels.start_1, labels.episode_2, labels.start_2, labels.label)))
    folder = tmp_path / "pt"
    save_pt_labels(folder, labels, lengths, 3, dropped)
    # PT unpacks the folder as: indices_2, indices (segment 1), labels = sorted(os.listdir(folder))
    names = sorted(os.listdir(folder))
    assert names[0].startswith("indices_2_") and names[1].startswith("indices_num") and names[2] == "label_human"
    back = load_pt_labels(folder, lengths, 3, dropped)
    for f in ("episode_1", "start_1", "episode_2", "start_2", "label"):
        np.testing.assert_array_equal(np.asarray(getattr(back, f)), np.asarray(getattr(labels, f)))
    with pytest.raises(PleInputError, match="outside its"):  # the dropped step of episode 0 is not writable
        bad = type(labels)(np.array([0]), np.array([0]), np.array([0]), np.array([2]), np.array([1.0]))
        save_pt_labels(folder, bad, lengths, 3, dropped)


def test_label_codes_and_bad_files(tmp_path):
    np.testing.assert_array_equal(decode_labels(np.array([[1, 0], [0, 1], [0.5, 0.5]])), [1.0, 0.0, 0.5])
    with pytest.raises(PleInputError, match=r"query 1: label \[1.0, 1.0\]"):
        decode_labels(np.array([[1.0, 0.0], [1.0, 1.0]]))
    with pytest.raises(PleInputError, match="query 2: label 2"):
        decode_labels(np.array([0, 1, 2]))

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    evil = tmp_path / "indices_num1"
    evil.write_bytes(pickle.dumps(Evil()))
    with pytest.raises(PleInputError, match="refusing to load"):
        read_array(evil)
    npy = tmp_path / "x.npy"
    np.save(npy, np.arange(3))
    np.testing.assert_array_equal(read_array(npy), [0, 1, 2])

    folder = tmp_path / "mismatch"
    folder.mkdir()
    for name, obj in (("indices_num3", [0, 1, 2]), ("indices_2_num3", [0, 1, 2]), ("label_human", [0, 1])):
        (folder / name).write_bytes(pickle.dumps(obj))
    with pytest.raises(PleInputError, match="label_human has \\(2,\\) labels but the index files hold 3"):
        load_pt_labels(folder, [10], 1)
    (folder / "label_human").unlink()
    with pytest.raises(PleInputError, match="expected one label_human file"):
        load_pt_labels(folder, [10], 1)
