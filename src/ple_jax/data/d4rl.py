"""D4RL-layout HDF5 files <-> padded `Episodes`.

Layout (d4rl's `get_dataset`): flat step arrays of one length N::

    observations [N, S] · actions [N, A] · rewards [N] · terminals [N] · timeouts [N]
    optional: next_observations [N, S] · infos/qpos [N, nq] · infos/qvel [N, nv]

Episode boundaries follow D4RL's `sequence_dataset`: a step whose `terminals` or `timeouts` flag is set is
the *last* step of its episode. Rows after the last flagged step form one more, open episode (no flag at its
end; `LoadReport.num_open` counts it). A step with both flags set is refused: D4RL's own readers treat the
two differently (`qlearning_dataset` drops timeout steps, keeps terminal ones), so such a file is ambiguous.

`load_d4rl` validates everything on the host before building arrays and raises `PleInputError` naming the
file and the key. Observations and actions are float: integer ones are converted to float32 with a
warning naming the key (exact up to 2^24), boolean ones are refused (most likely the wrong array). Episodes shorter than the horizon are kept (the segment sampler skips them) and counted
in the report; only a file with no episode at least `horizon` long is an error.

`save_d4rl` writes the same layout atomically (temp file in the target folder, then `os.replace`) with
`track_times=False` on every HDF5 object, so equal inputs give byte-identical files.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import h5py
import numpy as np
import jax.numpy as jnp
from flax import struct

from ple_jax.data.episodes import Episodes, validate_episodes
from ple_jax.errors import PleInputError, require
from ple_jax.types import Array

REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")
OPTIONAL_KEYS = ("next_observations", "infos/qpos", "infos/qvel")


@struct.dataclass
class LoadReport:
    """What a loader found, for logs and the README: counts only, no arrays.

    num_open: episodes that end without a terminal/timeout flag (at most the file's last one for D4RL).
    num_short: episodes shorter than `horizon` (kept, never sampled at that horizon).
    """

    source: str = struct.field(pytree_node=False)
    num_steps: int = struct.field(pytree_node=False)
    num_episodes: int = struct.field(pytree_node=False)
    num_terminated: int = struct.field(pytree_node=False)
    num_timed_out: int = struct.field(pytree_node=False)
    num_open: int = struct.field(pytree_node=False)
    num_short: int = struct.field(pytree_node=False)
    horizon: int = struct.field(pytree_node=False)
    max_length: int = struct.field(pytree_node=False)

    @property
    def num_usable(self) -> int:
        return self.num_episodes - self.num_short


@struct.dataclass
class D4RLData:
    """A D4RL file as padded episodes.

    episodes: Episodes [E, L, ·] · terminated, timed_out [E] bool: flag on each episode's last step
    (both False only for an open final episode) · qpos [E, L, nq], qvel [E, L, nv], next_observations
    [E, L, S]: None where the file lacks them; padding is zero.
    """

    episodes: Episodes
    terminated: Array
    timed_out: Array
    qpos: Array | None = None
    qvel: Array | None = None
    next_observations: Array | None = None


def split_points(terminals: np.ndarray, timeouts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat flags [N] -> episode starts [E] and lengths [E] (the flagged step ends its episode)."""
    ends = np.flatnonzero(terminals | timeouts)
    n = terminals.shape[0]
    stops = ends + 1
    if stops.size == 0 or stops[-1] != n:
        stops = np.append(stops, n)
    starts = np.concatenate([[0], stops[:-1]])
    return starts.astype(np.int64), (stops - starts).astype(np.int64)


def pad_flat(x: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Flat rows x [N, ...] -> zero-padded [E, L, ...] with L = max(lengths)."""
    e, l = lengths.shape[0], int(lengths.max(initial=0))
    episode = np.repeat(np.arange(e), lengths)
    t = np.arange(x.shape[0]) - np.repeat(starts, lengths)
    out = np.zeros((e, l) + x.shape[1:], x.dtype)
    out[episode, t] = x
    return out


def _read(f: h5py.File, key: str, source: str) -> np.ndarray:
    obj = f[key]
    require(isinstance(obj, h5py.Dataset), f"{source}: '{key}' must be a dataset, found a group")
    arr = obj[()]
    require(
        isinstance(arr, np.ndarray) and (arr.dtype.kind in "fiub"),
        f"{source}: '{key}' must hold numbers, got dtype {getattr(arr, 'dtype', type(arr))}",
    )
    return arr


def _check_finite(arr: np.ndarray, key: str, source: str) -> None:
    if arr.dtype.kind != "f":
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise PleInputError(f"{source}: '{key}' has {int(bad.sum())} NaN/inf values (first at step {row})")


def _read_flag(f: h5py.File, key: str, n: int, source: str) -> np.ndarray:
    arr = _read(f, key, source)
    require(arr.shape == (n,), f"{source}: '{key}' must be [N]=({n},) like rewards, got shape {arr.shape}")
    ok = (arr == 0) | (arr == 1)
    if not ok.all():
        row = int(np.argmin(ok))
        raise PleInputError(f"{source}: '{key}' must be 0/1 or bool, got {arr[row]} at step {row}")
    return arr.astype(bool)


def load_d4rl(path: str | os.PathLike, horizon: int = 1) -> tuple[D4RLData, LoadReport]:
    """Read a D4RL-layout HDF5 file -> (D4RLData, LoadReport); host-side, not jittable.

    horizon: segment length the data will be sampled at; episodes shorter than it are counted in the
    report, and PleInputError is raised only if none is at least that long.
    """
    path = Path(path)
    source = str(path)
    require(horizon >= 1, f"{source}: horizon must be >= 1, got {horizon}")
    require(path.is_file(), f"{source}: D4RL file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise PleInputError(f"{source}: not a readable HDF5 file ({e})") from None
    with f:
        missing = [k for k in REQUIRED_KEYS if k not in f]
        require(not missing, f"{source}: missing required key(s) {missing} (D4RL layout needs {list(REQUIRED_KEYS)})")
        rew = _read(f, "rewards", source)
        require(rew.ndim == 1, f"{source}: 'rewards' must be [N], got shape {rew.shape}")
        n = rew.shape[0]
        require(n > 0, f"{source}: 'rewards' is empty (no steps)")
        obs = _read(f, "observations", source)
        act = _read(f, "actions", source)
        for key, arr in (("observations", obs), ("actions", act)):
            require(arr.ndim == 2, f"{source}: '{key}' must be [N, dim], got shape {arr.shape}")
            require(arr.shape[0] == n, f"{source}: '{key}' has {arr.shape[0]} steps but 'rewards' has {n}")
            require(arr.dtype.kind != "b", f"{source}: '{key}' holds booleans; it must hold real numbers (float)")
            if arr.dtype.kind in "iu":
                warnings.warn(f"{source}: '{key}' holds integers (dtype {arr.dtype}); converted to float32", stacklevel=2)
        terminals = _read_flag(f, "terminals", n, source)
        timeouts = _read_flag(f, "timeouts", n, source)
        both = terminals & timeouts
        if both.any():
            row = int(np.argmax(both))
            raise PleInputError(
                f"{source}: 'terminals' and 'timeouts' are both set on {int(both.sum())} step(s) (first at step {row})"
            )
        optional = {}
        for key in OPTIONAL_KEYS:
            if key not in f:
                continue
            arr = _read(f, key, source)
            require(arr.ndim == 2, f"{source}: '{key}' must be [N, dim], got shape {arr.shape}")
            require(arr.shape[0] == n, f"{source}: '{key}' has {arr.shape[0]} steps but 'rewards' has {n}")
            optional[key] = arr
        if "next_observations" in optional:
            nobs = optional["next_observations"]
            require(
                nobs.shape[1] == obs.shape[1],
                f"{source}: 'next_observations' has {nobs.shape[1]} features but 'observations' has {obs.shape[1]}",
            )
    for key, arr in (("observations", obs), ("actions", act), ("rewards", rew), *optional.items()):
        _check_finite(arr, key, source)

    starts, lengths = split_points(terminals, timeouts)
    last = starts + lengths - 1
    pad = lambda x: jnp.asarray(pad_flat(np.asarray(x, np.float32), starts, lengths))
    l = int(lengths.max())
    mask = np.arange(l)[None, :] < lengths[:, None]
    episodes = Episodes(observations=pad(obs), actions=pad(act), rewards=pad(rew), mask=jnp.asarray(mask))
    usable = validate_episodes(episodes, horizon, source=source)
    data = D4RLData(
        episodes=episodes,
        terminated=jnp.asarray(terminals[last]),
        timed_out=jnp.asarray(timeouts[last]),
        qpos=pad(optional["infos/qpos"]) if "infos/qpos" in optional else None,
        qvel=pad(optional["infos/qvel"]) if "infos/qvel" in optional else None,
        next_observations=pad(optional["next_observations"]) if "next_observations" in optional else None,
    )
    report = LoadReport(
        source=source,
        num_steps=int(n),
        num_episodes=int(lengths.shape[0]),
        num_terminated=int(terminals[last].sum()),
        num_timed_out=int(timeouts[last].sum()),
        num_open=int((~(terminals[last] | timeouts[last])).sum()),
        num_short=int((~usable).sum()),
        horizon=int(horizon),
        max_length=l,
    )
    return data, report


def describe_d4rl(path: str | os.PathLike) -> dict:
    """Counts and returns of any D4RL-layout file, with its JSON attrs (e.g. a `qd export`'s qd_run)."""
    import json

    data, report = load_d4rl(path)
    ep = data.episodes
    returns = np.asarray((ep.rewards * ep.mask).sum(-1), np.float64)
    with h5py.File(path, "r") as f:
        attrs = {k: (json.loads(v) if isinstance(v, str) and v[:1] in "{[" else str(v)) for k, v in f.attrs.items()}
    return {"path": str(path), "num_transitions": report.num_steps, "num_episodes": report.num_episodes,
            "terminated": report.num_terminated, "timed_out": report.num_timed_out,
            "return_mean": float(returns.mean()), "return_std": float(returns.std()), "return_min": float(returns.min()),
            "return_max": float(returns.max()), "length_mean": float(np.asarray(ep.lengths).mean()), "attrs": attrs}


def _create_group(f: h5py.File, name: str) -> h5py.Group:
    """A group without modification times (h5py before 3.x's `track_times` on groups stamped them)."""
    gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
    gcpl.set_obj_track_times(False)
    return h5py.Group(h5py.h5g.create(f.id, name.encode(), gcpl=gcpl))


def save_d4rl(
    path: str | os.PathLike,
    episodes: Episodes,
    terminated=None,
    timed_out=None,
    qpos=None,
    qvel=None,
    next_observations=None,
) -> None:
    """Write Episodes (+ optional [E, L, ·] qpos/qvel/next_observations) as a D4RL-layout file.

    terminated, timed_out [E] bool set the flag on each episode's last step; defaults: terminated all False,
    timed_out = ~terminated. An episode with neither flag is only allowed last (otherwise it would merge with the next one on
    reading); both flags on one episode is refused. Observations, actions, rewards, qpos, qvel are written
    as float32, flags as bool. Atomic and byte-deterministic.
    """
    path = Path(path)
    source = str(path)
    mask = np.asarray(episodes.mask, bool)
    e = mask.shape[0]
    require(e > 0, f"{source}: no episodes to write")
    lengths = mask.sum(-1)
    require(bool((lengths > 0).all()), f"{source}: episode {int(np.argmin(lengths > 0))} has no real steps")
    prefix = np.arange(mask.shape[1])[None, :] < lengths[:, None]
    require(bool((prefix == mask).all()), f"{source}: mask must mark a prefix of each episode as real steps")
    terminated = np.zeros(e, bool) if terminated is None else np.asarray(terminated, bool)
    timed_out = ~terminated if timed_out is None else np.asarray(timed_out, bool)
    require(terminated.shape == (e,), f"{source}: terminated must be [E]=({e},), got {terminated.shape}")
    require(timed_out.shape == (e,), f"{source}: timed_out must be [E]=({e},), got {timed_out.shape}")
    both = terminated & timed_out
    require(not both.any(), f"{source}: episode {int(np.argmax(both))} is both terminated and timed out")
    open_ = ~(terminated | timed_out)
    require(
        not open_[:-1].any(),
        f"{source}: episode {int(np.argmax(open_))} has neither flag; only the last episode may be open",
    )
    flat = lambda x: np.ascontiguousarray(np.asarray(x, np.float32)[mask])
    arrays = {
        "observations": flat(episodes.observations),
        "actions": flat(episodes.actions),
        "rewards": flat(episodes.rewards),
    }
    ends = np.cumsum(lengths) - 1
    n = int(lengths.sum())
    for key, per_episode in (("terminals", terminated), ("timeouts", timed_out)):
        flags = np.zeros(n, bool)
        flags[ends] = per_episode
        arrays[key] = flags
    for key, x in (("next_observations", next_observations), ("infos/qpos", qpos), ("infos/qvel", qvel)):
        if x is not None:
            x = np.asarray(x)
            require(x.ndim == 3 and x.shape[:2] == mask.shape, f"{source}: {key} must be [E, L, dim] with [E, L]={mask.shape}, got {x.shape}")
            arrays[key] = flat(x)
    for key, arr in arrays.items():
        _check_finite(arr, key, source)

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            groups: dict[str, h5py.Group] = {}
            for key in (*REQUIRED_KEYS, *OPTIONAL_KEYS):
                if key not in arrays:
                    continue
                parent = f
                if "/" in key:
                    gname, key_leaf = key.split("/", 1)
                    if gname not in groups:
                        groups[gname] = _create_group(f, gname)
                    parent = groups[gname]
                else:
                    key_leaf = key
                parent.create_dataset(key_leaf, data=arrays[key], track_times=False)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


__all__ = ["D4RLData", "LoadReport", "load_d4rl", "save_d4rl", "split_points", "pad_flat", "REQUIRED_KEYS", "OPTIONAL_KEYS"]
