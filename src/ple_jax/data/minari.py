"""Minari datasets from a local folder, read with h5py (the `minari` package is not needed).

Minari's HDF5 storage, as written by `minari.dataset._storages.hdf5_storage`::

    <dataset>/metadata.json                 (optional here; "total_episodes" is checked when present)
    <dataset>/data/main_data.hdf5
        episode_<i>/observations   [T + 1, S]   (the reset observation, then one after every step)
        episode_<i>/actions        [T, A]
        episode_<i>/rewards        [T]
        episode_<i>/terminations   [T] bool
        episode_<i>/truncations    [T] bool
        episode_<i>/infos/...      (ignored)

Episodes are read in numeric id order (episode_2 before episode_10). Step t of an `Episodes` row holds
observations[t], actions[t], rewards[t] for t < T; the extra final observation observations[T] is returned
separately. A Dict observation space is stored as a group of datasets: pass `observation_keys` to pick and
concatenate them (in that order); Tuple/Text spaces are refused; 1-D actions (e.g. Discrete) become A = 1.
Only the last step of an episode may carry a termination/truncation flag.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Sequence

import h5py
import numpy as np
import jax.numpy as jnp
from flax import struct

from ple_jax.data.d4rl import LoadReport
from ple_jax.data.episodes import Episodes, validate_episodes
from ple_jax.errors import PleInputError, require
from ple_jax.types import Array

MAIN_FILE = "main_data.hdf5"
EPISODE_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")
_EPISODE_RE = re.compile(r"^episode_(\d+)$")


@struct.dataclass
class MinariData:
    """episodes [E, L, ·] · final_observations [E, S] (observation after the last step) ·
    terminated, truncated [E] bool (flags on each episode's last step)."""

    episodes: Episodes
    final_observations: Array
    terminated: Array
    truncated: Array


def find_main_file(path: str | os.PathLike) -> Path:
    """Accept the dataset folder, its `data` folder, or main_data.hdf5 itself."""
    path = Path(path)
    for candidate in (path, path / MAIN_FILE, path / "data" / MAIN_FILE):
        if candidate.is_file():
            return candidate
    raise PleInputError(f"{path}: no Minari data found (looked for {path / 'data' / MAIN_FILE})")


def _leaf(group: h5py.Group, key: str, where: str, observation_keys: Sequence[str] | None) -> np.ndarray:
    obj = group[key]
    if isinstance(obj, h5py.Group):
        subkeys = sorted(obj.keys())
        require(
            key == "observations" and observation_keys is not None,
            f"{where}/{key} is a group {subkeys} (Dict/Tuple space): pass observation_keys to choose leaves"
            if key == "observations"
            else f"{where}/{key} is a group {subkeys}: only Box spaces are supported for {key}",
        )
        parts = []
        for k in observation_keys:
            require(k in obj and isinstance(obj[k], h5py.Dataset), f"{where}/{key}: no dataset '{k}' (has {subkeys})")
            part = obj[k][()]
            parts.append(part.reshape(part.shape[0], -1))
        return np.concatenate(parts, axis=-1)
    arr = obj[()]
    require(
        isinstance(arr, np.ndarray) and arr.dtype.kind in "fiub",
        f"{where}/{key} must hold numbers, got dtype {getattr(arr, 'dtype', type(arr))}",
    )
    return arr


def load_minari(
    path: str | os.PathLike, horizon: int = 1, observation_keys: Sequence[str] | None = None
) -> tuple[MinariData, LoadReport]:
    """Read a local Minari dataset -> (MinariData, LoadReport); host-side, not jittable.

    Errors (PleInputError) name the file and the `episode_<i>/key` at fault: missing keys, wrong ranks,
    observations not one longer than actions, NaN/inf, flags before the last step. Episodes shorter than
    `horizon` are counted, not refused, unless no episode is that long.
    """
    file = find_main_file(path)
    source = str(file)
    require(horizon >= 1, f"{source}: horizon must be >= 1, got {horizon}")
    try:
        f = h5py.File(file, "r")
    except OSError as e:
        raise PleInputError(f"{source}: not a readable HDF5 file ({e})") from None
    obs_l, act_l, rew_l, final_l, term_l, trunc_l = [], [], [], [], [], []
    with f:
        ids = sorted(int(m.group(1)) for name in f.keys() if (m := _EPISODE_RE.match(name)))
        require(ids, f"{source}: no 'episode_<i>' groups")
        for i in ids:
            where = f"{source}: episode_{i}"
            group = f[f"episode_{i}"]
            require(isinstance(group, h5py.Group), f"{where} must be a group")
            missing = [k for k in EPISODE_KEYS if k not in group]
            require(not missing, f"{where} is missing {missing}")
            obs, act, rew, term, trunc = (_leaf(group, k, where, observation_keys) for k in EPISODE_KEYS)
            t = rew.shape[0] if rew.ndim == 1 else -1
            require(rew.ndim == 1 and t > 0, f"{where}/rewards must be [T] with T > 0, got shape {rew.shape}")
            require(act.ndim in (1, 2) and act.shape[0] == t, f"{where}/actions must be [T={t}, A], got shape {act.shape}")
            require(obs.ndim == 2 and obs.shape[0] == t + 1, f"{where}/observations must be [T + 1={t + 1}, S], got shape {obs.shape}")
            for key, flag in (("terminations", term), ("truncations", trunc)):
                require(flag.shape == (t,), f"{where}/{key} must be [T]=({t},), got shape {flag.shape}")
                require(bool(((flag == 0) | (flag == 1)).all()), f"{where}/{key} must be 0/1 or bool")
                early = np.flatnonzero(flag[:-1])
                require(early.size == 0, f"{where}/{key} is set at step {early[:1].tolist()} before the last step {t - 1}")
            require(not (term[-1] and trunc[-1]), f"{where}: terminations and truncations are both set on the last step")
            for key, arr in (("observations", obs), ("actions", act), ("rewards", rew)):
                if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                    row = int(np.argwhere(~np.isfinite(arr))[0][0])
                    raise PleInputError(f"{where}/{key} has NaN/inf values (first at step {row})")
            if obs_l:
                require(obs.shape[1] == obs_l[0].shape[1], f"{where}/observations has {obs.shape[1]} features, episode_{ids[0]} has {obs_l[0].shape[1]}")
                require(act.reshape(t, -1).shape[1] == act_l[0].shape[1], f"{where}/actions has a different size from episode_{ids[0]}")
            obs_l.append(obs[:-1].astype(np.float32))
            final_l.append(obs[-1].astype(np.float32))
            act_l.append(act.reshape(t, -1).astype(np.float32))
            rew_l.append(rew.astype(np.float32))
            term_l.append(bool(term[-1]))
            trunc_l.append(bool(trunc[-1]))
    meta = file.parent.parent / "metadata.json" if file.parent.name == "data" else None
    if meta is not None and meta.is_file():
        try:
            total = json.loads(meta.read_text()).get("total_episodes")
        except json.JSONDecodeError as e:
            raise PleInputError(f"{meta}: not valid JSON ({e})") from None
        require(total is None or int(total) == len(ids), f"{meta}: total_episodes={total} but {source} holds {len(ids)} episodes")

    lengths = np.asarray([r.shape[0] for r in rew_l])
    e, l = len(ids), int(lengths.max())

    def pad(rows):
        out = np.zeros((e, l) + rows[0].shape[1:], np.float32)
        for k, r in enumerate(rows):
            out[k, : r.shape[0]] = r
        return jnp.asarray(out)

    mask = np.arange(l)[None, :] < lengths[:, None]
    episodes = Episodes(observations=pad(obs_l), actions=pad(act_l), rewards=pad(rew_l), mask=jnp.asarray(mask))
    usable = validate_episodes(episodes, horizon, source=source)
    term_a, trunc_a = np.asarray(term_l), np.asarray(trunc_l)
    data = MinariData(
        episodes=episodes,
        final_observations=jnp.asarray(np.stack(final_l)),
        terminated=jnp.asarray(term_a),
        truncated=jnp.asarray(trunc_a),
    )
    report = LoadReport(
        source=source,
        num_steps=int(lengths.sum()),
        num_episodes=e,
        num_terminated=int(term_a.sum()),
        num_timed_out=int(trunc_a.sum()),
        num_open=int((~(term_a | trunc_a)).sum()),
        num_short=int((~usable).sum()),
        horizon=int(horizon),
        max_length=l,
    )
    return data, report


__all__ = ["MinariData", "load_minari", "find_main_file", "MAIN_FILE"]
