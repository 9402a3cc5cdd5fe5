"""Preference Transformer's human-label folders <-> `PreferenceLabels`.

What PT (csmile-1006/PreferenceTransformer) stores, per task folder `human_label/<env-name>/`, as read by
`JaxPref/new_preference_reward_main.py` (three files unpacked from `sorted(os.listdir(folder))`, each read
with `pickle.load`) and `JaxPref/reward_transform.py` `load_queries_with_indices`:

- `indices_num<N>[_q<H>]`    start index of segment 1 of every query, a pickled int array (N,);
- `indices_2_num<N>[_q<H>]`  start index of segment 2, same form;
- `label_human`              the human answers, a pickled list/array of ints: 0 = segment 1 preferred,
                             1 = segment 2 preferred, −1 = equally preferred. We also accept PT's one-hot
                             script labels [N, 2] ([1, 0], [0, 1], [0.5, 0.5]) and files written by
                             np.save (`.npy` bytes) instead of pickle.

The indices are FLAT step indices into `d4rl.qlearning_dataset(env)`, not into the raw HDF5 rows: that
function walks raw steps i < N − 1 and skips every step whose `timeouts` flag is set. So in each of our
episodes (split D4RL's way, see d4rl.py) the last step is missing from PT's index space when the episode
ended by timeout, and the file's final raw step is missing always. `qlearning_dropped_last(timed_out)` gives
that [E] mask; pass it to `load_pt_labels`, or pass `dropped_last=None` when the indices count raw rows
(concatenated episodes). A segment [i, i + H) must lie inside one episode's kept steps, else
PleInputError. PT's own loader uses the LAST `num_query` entries of a file (`query_range`); we return all
pairs in file order, so apply `take`/slicing yourself if you need PT's exact subset.

Pickle can run code: files are unpickled with an allow-list that admits plain containers and numpy arrays
only.
"""

from __future__ import annotations

import io
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np
import jax.numpy as jnp

from ple_jax.data.labels import PreferenceLabels
from ple_jax.errors import PleInputError, require

_ALLOWED = {
    ("_codecs", "encode"),  # protocol-2 pickles spell bytes this way
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
}


class _SafeUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) not in _ALLOWED:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}")
        module = module.replace("numpy.core.", "numpy._core.") if hasattr(np, "_core") else module
        return super().find_class(module, name)


def read_array(path: str | os.PathLike) -> np.ndarray:
    """One PT file (pickle of a list/array, or .npy bytes) -> numpy array; errors name the file."""
    path = Path(path)
    require(path.is_file(), f"{path}: file not found")
    raw = path.read_bytes()
    try:
        if raw[:6] == b"\x93NUMPY":
            obj = np.load(io.BytesIO(raw), allow_pickle=False)
        else:
            obj = _SafeUnpickler(io.BytesIO(raw)).load()
    except (pickle.UnpicklingError, ValueError, EOFError, TypeError, AttributeError, ImportError) as e:
        raise PleInputError(f"{path}: not a PT label file: {e}") from None
    try:
        arr = np.asarray(obj)
    except (ValueError, TypeError) as e:
        raise PleInputError(f"{path}: holds {type(obj).__name__}, not an array: {e}") from None
    require(arr.dtype.kind in "biuf", f"{path}: must hold numbers, got dtype {arr.dtype}")
    return arr


def find_pt_files(folder: str | os.PathLike) -> tuple[Path, Path, Path]:
    """(indices of segment 1, indices of segment 2, labels) in a PT task folder.

    Labels: `label_human*`, else a single other `label*` file except `label_dummy` (PT's placeholder).
    """
    folder = Path(folder)
    require(folder.is_dir(), f"{folder}: PT label folder not found")
    names = sorted(p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))

    def one(cands, what):
        require(len(cands) == 1, f"{folder}: expected one {what} file, found {cands or 'none'} among {names}")
        return folder / cands[0]

    idx2 = [n for n in names if n.startswith("indices_2")]
    idx1 = [n for n in names if n.startswith("indices") and not n.startswith("indices_2")]
    lab = [n for n in names if n.startswith("label_human")] or [
        n for n in names if n.startswith("label") and not n.startswith("label_dummy")
    ]
    return one(idx1, "indices_num*"), one(idx2, "indices_2*"), one(lab, "label_human")


def decode_labels(raw: np.ndarray, source: str = "labels") -> np.ndarray:
    """PT labels -> ours [N] float: 0 -> 1.0, 1 -> 0.0, −1 -> 0.5; one-hot [N, 2] rows likewise."""
    if raw.ndim == 1:
        out = np.full(raw.shape, np.nan, np.float32)
        out[raw == 0], out[raw == 1], out[raw == -1] = 1.0, 0.0, 0.5
    else:
        require(raw.ndim == 2 and raw.shape[1] == 2, f"{source}: labels must be [N] or one-hot [N, 2], got {raw.shape}")
        out = np.full(raw.shape[:1], np.nan, np.float32)
        for row, value in (((1, 0), 1.0), ((0, 1), 0.0), ((0.5, 0.5), 0.5)):
            out[(raw == np.asarray(row)).all(-1)] = value
    bad = np.isnan(out)
    if bad.any():
        i = int(np.argmax(bad))
        raise PleInputError(f"{source}: query {i}: label {raw[i].tolist()} is not one of 0, 1, -1 (or [1,0], [0,1], [.5,.5])")
    return out


def encode_labels(label) -> np.ndarray:
    """Ours [N] (1.0, 0.0, 0.5) -> PT's human-label ints [N] (0, 1, −1)."""
    label = np.asarray(label, np.float32)
    out = np.select([label == 1.0, label == 0.0, label == 0.5], [0, 1, -1], default=2)
    require(not (out == 2).any(), "PT labels: every label must be 0, 0.5 or 1")
    return out.astype(np.int64)


def qlearning_dropped_last(timed_out) -> np.ndarray:
    """[E] bool: episodes whose last step `d4rl.qlearning_dataset` drops (timeouts, and the final episode)."""
    dropped = np.asarray(timed_out, bool).copy()
    require(dropped.ndim == 1 and dropped.size > 0, f"timed_out must be a non-empty [E] array, got shape {dropped.shape}")
    dropped[-1] = True
    return dropped


def _layout(lengths, dropped_last):
    lengths = np.asarray(lengths, np.int64)
    kept = lengths if dropped_last is None else lengths - np.asarray(dropped_last, bool)
    require(kept.shape == lengths.shape, f"dropped_last must be [E]={lengths.shape}, got {np.shape(dropped_last)}")
    offsets = np.concatenate([[0], np.cumsum(kept)[:-1]])
    return kept, offsets


def flat_to_segments(flat, lengths, horizon: int, dropped_last=None, source: str = "indices") -> tuple[np.ndarray, np.ndarray]:
    """Flat start indices [N] -> (episode [N], start [N]); PleInputError if a segment leaves its episode.

    lengths [E]: our episode lengths; dropped_last [E] bool or None (see module docstring).
    """
    flat = np.asarray(flat)
    require(flat.ndim == 1, f"{source}: indices must be [N], got shape {flat.shape}")
    require(flat.dtype.kind in "iu" or bool((flat == np.round(flat)).all()), f"{source}: indices must be integers")
    flat = flat.astype(np.int64)
    kept, offsets = _layout(lengths, dropped_last)
    total = int(kept.sum())
    out = (flat < 0) | (flat >= total)
    if out.any():
        i = int(np.argmax(out))
        raise PleInputError(f"{source}: query {i}: index {flat[i]} outside the dataset's {total} indexed steps")
    episode = np.searchsorted(np.cumsum(kept), flat, side="right")
    start = flat - offsets[episode]
    cross = start + horizon > kept[episode]
    if cross.any():
        i = int(np.argmax(cross))
        raise PleInputError(
            f"{source}: query {i}: segment [{flat[i]}, {flat[i] + horizon}) crosses the end of episode {episode[i]} "
            f"(its steps are [{offsets[episode[i]]}, {offsets[episode[i]] + kept[episode[i]]}) in this index space)"
        )
    return episode.astype(np.int32), start.astype(np.int32)


def segments_to_flat(episode, start, lengths, horizon: int, dropped_last=None) -> np.ndarray:
    """Inverse of flat_to_segments: (episode [N], start [N]) -> flat start indices [N]."""
    episode, start = np.asarray(episode, np.int64), np.asarray(start, np.int64)
    kept, offsets = _layout(lengths, dropped_last)
    bad = (episode < 0) | (episode >= kept.shape[0])
    if bad.any():
        i = int(np.argmax(bad))
        raise PleInputError(f"PT indices: query {i}: episode {episode[i]} does not exist ({kept.shape[0]} episodes)")
    cross = (start < 0) | (start + horizon > kept[episode])
    if cross.any():
        i = int(np.argmax(cross))
        raise PleInputError(
            f"PT indices: query {i}: segment [{start[i]}, {start[i] + horizon}) of episode {episode[i]} is outside its "
            f"{kept[episode[i]]} steps in PT's index space"
        )
    return offsets[episode] + start


def load_pt_labels(folder: str | os.PathLike, lengths, horizon: int, dropped_last=None) -> PreferenceLabels:
    """Read a PT task folder -> PreferenceLabels over our episodes (all pairs, file order); host-side.

    lengths [E]: episode lengths of the dataset the labels were made on (e.g. `load_d4rl(...).episodes.lengths`);
    horizon: PT's query length; dropped_last: `qlearning_dropped_last(data.timed_out)` for PT's D4RL files.
    """
    f1, f2, fl = find_pt_files(folder)
    i1, i2, raw = read_array(f1), read_array(f2), read_array(fl)
    n = i1.shape[0] if i1.ndim else -1
    require(i1.ndim == 1 and i2.shape == i1.shape, f"{folder}: {f1.name} {i1.shape} and {f2.name} {i2.shape} must both be [N]")
    require(raw.shape[:1] == (n,), f"{folder}: {fl.name} has {raw.shape[:1]} labels but the index files hold {n} queries")
    e1, s1 = flat_to_segments(i1, lengths, horizon, dropped_last, source=str(f1))
    e2, s2 = flat_to_segments(i2, lengths, horizon, dropped_last, source=str(f2))
    label = decode_labels(raw, source=str(fl))
    return PreferenceLabels(*(jnp.asarray(a) for a in (e1, s1, e2, s2)), label=jnp.asarray(label))


def _dump_atomic(path: Path, obj) -> None:
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fp:
            pickle.dump(obj, fp, protocol=2)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_pt_labels(folder: str | os.PathLike, labels: PreferenceLabels, lengths, horizon: int, dropped_last=None) -> tuple[Path, Path, Path]:
    """Write `indices_num<N>_q<H>`, `indices_2_num<N>_q<H>`, `label_human` into folder (each atomically).

    Values are pickled as plain Python int lists (protocol 2), which PT's old-numpy environment can read;
    PT's loader expects these three files to be the only ones in the folder.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = labels.num_pairs
    i1 = segments_to_flat(labels.episode_1, labels.start_1, lengths, horizon, dropped_last)
    i2 = segments_to_flat(labels.episode_2, labels.start_2, lengths, horizon, dropped_last)
    lab = encode_labels(labels.label)
    paths = (folder / f"indices_num{n}_q{horizon}", folder / f"indices_2_num{n}_q{horizon}", folder / "label_human")
    for p, arr in zip(paths, (i1, i2, lab)):
        _dump_atomic(p, [int(v) for v in arr])
    return paths


__all__ = [
    "read_array",
    "find_pt_files",
    "decode_labels",
    "encode_labels",
    "qlearning_dropped_last",
    "flat_to_segments",
    "segments_to_flat",
    "load_pt_labels",
    "save_pt_labels",
]
