"""Datasets by name or by path: what every `--dataset` accepts, and the one loader behind them.

    resolve_dataset("data/hopper-medium-replay.hdf5")        # a plain path: itself (a file, or a Minari folder)
    resolve_dataset("d4rl:hopper-medium-replay-v2")          # D4RL's download cache
    resolve_dataset("minari:mujoco/hopper/medium-v0")        # the minari package's local datasets
    resolve_dataset("ple:hopper-medium-replay")              # `ple-jax data build`'s default output
    data, report = load_dataset("d4rl:hopper-medium-replay-v2", horizon=32)   # D4RLData for either layout

Where each name is looked for (nothing is downloaded; a missing file is one PleInputError naming every place
looked):

- `d4rl:NAME`: D4RL's cache folder, `$D4RL_DATASET_DIR` or `~/.d4rl/datasets` (d4rl's `offline_env.DATASET_PATH`),
  as `NAME.hdf5` and as the file name d4rl downloads the gym-MuJoCo datasets to, the URL's basename, e.g.
  `hopper_medium_replay-v2.hdf5` for `hopper-medium-replay-v2`.
- `minari:ID`: `$MINARI_DATASETS_PATH/ID` or `~/.minari/datasets/ID` (minari's `storage.get_dataset_path`), read
  by ple_jax.data.minari from `ID/data/main_data.hdf5`. The minari package itself is not used: its path helper
  creates the datasets folder as a side effect, and a lookup here writes nothing.
- `ple:NAME`: `data/NAME.hdf5` under the working directory, where `ple-jax data build NAME` writes by default.

Anything without one of these prefixes is a path, as before (a file literally named `d4rl:x` is `./d4rl:x`). A
path to a folder, or to a file named main_data.hdf5, is read as a Minari dataset; any other file as D4RL's HDF5
layout.
"""

from __future__ import annotations

import os
from pathlib import Path

from ple_jax.data.d4rl import D4RLData, LoadReport, load_d4rl
from ple_jax.data.minari import MAIN_FILE, find_main_file, load_minari
from ple_jax.errors import PleInputError, require

SCHEMES = ("d4rl", "minari", "ple")


def split_spec(spec: str | os.PathLike) -> tuple[str | None, str]:
    """'d4rl:hopper-medium-v2' -> ('d4rl', 'hopper-medium-v2'); a plain path -> (None, the path)."""
    text = os.fspath(spec)
    scheme, sep, rest = text.partition(":")
    return (scheme, rest) if sep and scheme in SCHEMES else (None, text)


def d4rl_dir() -> Path:
    """D4RL's download folder: $D4RL_DATASET_DIR, else ~/.d4rl/datasets."""
    return Path(os.environ.get("D4RL_DATASET_DIR") or Path("~/.d4rl/datasets").expanduser())


def minari_dir() -> Path:
    """The minari package's datasets folder: $MINARI_DATASETS_PATH, else ~/.minari/datasets."""
    return Path(os.environ.get("MINARI_DATASETS_PATH") or Path("~/.minari/datasets").expanduser())


def d4rl_file_names(name: str) -> list[str]:
    """The file names D4RL's cache may hold `name` under: NAME.hdf5 and, for names ending in -vN, the basename
    of the gym-MuJoCo datasets' URLs ('hopper-medium-replay-v2' -> 'hopper_medium_replay-v2.hdf5')."""
    names = [f"{name}.hdf5"]
    stem, dash, version = name.rpartition("-")
    if dash and version[:1] == "v" and version[1:].isdigit():
        names.append(f"{stem.replace('-', '_')}-{version}.hdf5")
    return list(dict.fromkeys(names))


def candidates(spec: str | os.PathLike) -> list[Path]:
    """Every place `spec` may be found, in the order they are tried."""
    scheme, name = split_spec(spec)
    if scheme is not None:
        require(bool(name.strip()), f"{os.fspath(spec)}: no dataset name after '{scheme}:'")
    if scheme == "d4rl":
        return [d4rl_dir() / n for n in d4rl_file_names(name)]
    if scheme == "minari":
        return [minari_dir() / name / "data" / MAIN_FILE]
    if scheme == "ple":
        return [Path("data") / f"{name}.hdf5"]
    return [Path(name)]


def resolve_dataset(spec: str | os.PathLike) -> Path:
    """The file (or Minari folder) a `--dataset` value names; PleInputError naming every place looked when none
    exists. Reads nothing but the file system's listing."""
    scheme, _ = split_spec(spec)
    places = candidates(spec)
    for p in places:
        if p.is_file() or (scheme is None and p.is_dir()):
            return p
    if scheme is None:
        raise PleInputError(f"{os.fspath(spec)}: dataset file not found")
    hint = {"d4rl": " ($D4RL_DATASET_DIR sets the folder)", "minari": " ($MINARI_DATASETS_PATH sets the folder)",
            "ple": " (relative to the working directory; `ple-jax data build NAME` writes it)"}[scheme]
    raise PleInputError(f"{os.fspath(spec)}: dataset not found; looked for " + ", ".join(str(p) for p in places) + hint)


def dataset_stem(spec: str | os.PathLike) -> str:
    """A name for the dataset that starts with its task, for `task auto` ('d4rl:hopper-medium-v2' ->
    'hopper-medium-v2', 'minari:mujoco/hopper/medium-v0' -> 'hopper-medium-v0', a path -> its file's stem)."""
    scheme, name = split_spec(spec)
    if scheme == "minari":
        return "-".join(name.split("/")[1:] or [name])
    if scheme is not None:
        return name
    return Path(name).stem


def is_minari(path: str | os.PathLike) -> bool:
    """A folder, or a file named main_data.hdf5: Minari's storage."""
    path = Path(path)
    return path.is_dir() or path.name == MAIN_FILE


def load_dataset(spec: str | os.PathLike, horizon: int) -> tuple[D4RLData, LoadReport]:
    """The dataset a command names (a path or a `d4rl:` / `minari:` / `ple:` name) as D4RLData: D4RL's layout
    through load_d4rl, a Minari dataset through load_minari (its truncations as timed_out)."""
    path = resolve_dataset(spec)
    if not is_minari(path):
        return load_d4rl(path, horizon=horizon)
    data, report = load_minari(path, horizon=horizon)
    return D4RLData(episodes=data.episodes, terminated=data.terminated, timed_out=data.truncated), report


def dataset_dims(spec: str | os.PathLike) -> tuple[int, int] | None:
    """(observation size S, action size A) of a dataset, read from its arrays' shapes without loading them;
    None when the file is missing or not readable that way (loading it then says why)."""
    import h5py

    try:
        path = resolve_dataset(spec)
        main = find_main_file(path) if is_minari(path) else path
        with h5py.File(main, "r") as f:
            group = f if "observations" in f else f[min((k for k in f if k.startswith("episode_")), key=lambda k: int(k[8:]))]
            obs, act = group["observations"], group["actions"]
            return int(obs.shape[-1]), int(act.shape[-1]) if len(act.shape) == 2 else 1
    except (PleInputError, OSError, KeyError, ValueError, TypeError, AttributeError):
        return None


__all__ = ["SCHEMES", "resolve_dataset", "load_dataset", "dataset_dims", "dataset_stem", "candidates", "split_spec", "is_minari"]
