"""Behaviour-policy snapshots on disk, and the jittable policies they load into.

A snapshot directory (small enough to commit: one ~0.3 MB file per snapshot of a 256x256 policy):

    <dir>/index.json               format, task, network (PolicyNetwork.to_json), sac config, eval
                                   protocol, curve (every evaluation), snapshots, labels, status
    <dir>/step_000524288.msgpack   flax.serialization bytes of {'normalizer': RunningStatisticsState,
                                   'policy': policy MLP params}: brax's SAC (normalizer_params,
                                   policy_params) at that env step

labels name snapshots: 'expert' (best eval return), 'medium' (before the expert, eval return closest to
medium_fraction * expert's; D4RL's medium), 'final' (last). A run trained for its medium policy only (D4RL
early-stopped a separate SAC run at about 1/3 of the expert's return, and medium-replay is that run's replay
buffer) carries index['medium_return'], a return target taken from another run's expert, which replaces
medium_fraction * its own best. Files and the index are written atomically
(temporary file + rename), so a run killed mid-save leaves the previous state readable.

    policy = load_policy(dir, "medium", deterministic=False)    # (obs [..., O], key) -> action [..., A]
    action = jax.jit(policy)(obs, key)
    snap = load_snapshot(dir, "expert"); act = make_policy_fn(snap.network, deterministic=True)
    act(snap.params, obs, key)                                  # params explicit: vmap over snapshots

Not jittable: everything here that touches files (save, read_index, load_*); the returned policies are.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import flax.serialization
import jax
import jax.numpy as jnp
from brax.training import types as brax_types
from brax.training.acme import running_statistics, specs
from brax.training.agents.sac import networks as sac_networks

from ple_jax.behavior.config import PolicyNetwork
from ple_jax.checkpoint import write_json_atomic
from ple_jax.errors import PleInputError, require

FORMAT = "ple_jax.behavior/1"
INDEX = "index.json"

Array = jax.Array
PolicyParams = tuple[running_statistics.RunningStatisticsState, Any]  # brax's (normalizer, policy MLP)
PolicyFn = Callable[[PolicyParams, Array, Array], Array]  # (params, obs [..., O], key) -> action [..., A]
Policy = Callable[[Array, Array], Array]  # (obs [..., O], key) -> action [..., A]


class Snapshot(NamedTuple):
    params: PolicyParams
    network: PolicyNetwork
    record: dict  # its entry of index['snapshots']: name, file, env_steps, eval_return, ...


def sac_networks_for(network: PolicyNetwork) -> sac_networks.SACNetworks:
    """brax's SAC networks of this shape (the Q network is built too; snapshots hold only the policy)."""
    normalize = running_statistics.normalize if network.normalize_observations else brax_types.identity_observation_preprocessor
    return sac_networks.make_sac_networks(
        network.obs_size, network.action_size, preprocess_observations_fn=normalize,
        hidden_layer_sizes=network.hidden_layer_sizes,
    )


def params_template(network: PolicyNetwork) -> PolicyParams:
    """Freshly initialised params of this shape (what a snapshot is restored into)."""
    normalizer = running_statistics.init_state(specs.Array((network.obs_size,), jnp.dtype("float32")))
    policy = sac_networks_for(network).policy_network.init(jax.random.PRNGKey(0))
    return normalizer, policy


def make_policy_fn(network: PolicyNetwork, deterministic: bool) -> PolicyFn:
    """Pure `act(params, obs [..., O], key) -> action [..., A]` in [-1, 1].

    deterministic: tanh of the Gaussian mean (key unused); else a tanh-Gaussian sample with `key`.
    """
    make_policy = sac_networks.make_inference_fn(sac_networks_for(network))

    def act(params: PolicyParams, obs: Array, key: Array) -> Array:
        action, _ = make_policy(tuple(params), deterministic=deterministic)(obs, key)
        return action

    return act


def _to_bytes(params: PolicyParams) -> bytes:
    normalizer, policy = params
    return flax.serialization.to_bytes({"normalizer": normalizer, "policy": policy})


def _from_bytes(network: PolicyNetwork, data: bytes, where: str) -> PolicyParams:
    normalizer, policy = params_template(network)
    template = {"normalizer": normalizer, "policy": policy}
    try:
        restored = flax.serialization.from_bytes(template, data)
    except Exception as e:  # msgpack and flax raise several types for damaged or foreign files
        raise PleInputError(f"{where}: not a policy snapshot of this network ({type(e).__name__}: {e})") from None
    shapes = lambda t: jax.tree.map(lambda x: (jnp.shape(x), jnp.result_type(x)), t)
    require(shapes(restored) == shapes(template), f"{where}: array shapes differ from the network in index.json")
    restored = jax.tree.map(jnp.asarray, restored)
    return restored["normalizer"], restored["policy"]


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def label_snapshots(records: Sequence[dict], medium_fraction: float, medium_return: float | None = None) -> dict[str, str]:
    """{'expert', 'medium', 'final'} -> snapshot name (empty dict without snapshots); see module doc."""
    if not records:
        return {}
    best = max(range(len(records)), key=lambda i: records[i]["eval_return"])
    target = medium_fraction * records[best]["eval_return"] if medium_return is None else medium_return
    medium = min(range(best + 1), key=lambda i: abs(records[i]["eval_return"] - target))
    return {"expert": records[best]["name"], "medium": records[medium]["name"], "final": records[-1]["name"]}


class SnapshotWriter:
    """Writes snapshots and keeps index.json current after each one (host-side, not jittable)."""

    def __init__(self, directory: str | os.PathLike, network: PolicyNetwork, meta: dict, medium_fraction: float,
                 medium_return: float | None = None):
        self.directory = Path(directory)
        require(not (self.directory / INDEX).exists(), f"{self.directory}: already holds {INDEX}; choose an empty directory")
        self.directory.mkdir(parents=True, exist_ok=True)
        self.medium_fraction = medium_fraction
        self.medium_return = medium_return
        self.index = {
            "format": FORMAT, **meta, "network": network.to_json(), "medium_fraction": medium_fraction,
            **({} if medium_return is None else {"medium_return": float(medium_return)}),
            "curve": [], "snapshots": [], "labels": {}, "status": "running",
        }
        self._flush()

    @classmethod
    def reopen(cls, directory: str | os.PathLike) -> "SnapshotWriter":
        """The writer of an existing run (to resume it): its index, snapshots and medium_fraction."""
        self = cls.__new__(cls)
        self.directory = Path(directory)
        self.index = read_index(self.directory)
        self.medium_fraction = float(self.index["medium_fraction"])
        self.medium_return = self.index.get("medium_return")
        return self

    def _labels(self) -> dict[str, str]:
        return label_snapshots(self.index["snapshots"], self.medium_fraction, self.medium_return)

    def _flush(self) -> None:
        write_json_atomic(self.directory / INDEX, self.index)

    def record_eval(self, entry: dict) -> None:
        """Add one evaluation (env_steps, eval_return, ...) to the curve."""
        self.index["curve"].append(entry)
        self._flush()

    def add(self, params: PolicyParams, entry: dict) -> dict:
        """Save params as the snapshot of `entry` (an evaluation already in the curve); returns its record."""
        name = f"step_{int(entry['env_steps']):09d}"
        record = {"name": name, "file": f"{name}.msgpack", **entry}
        _write_atomic(self.directory / record["file"], _to_bytes(params))
        self.index["snapshots"] = [r for r in self.index["snapshots"] if r["name"] != name] + [record]
        self.index["labels"] = self._labels()
        self._flush()
        return record

    def truncate(self, env_steps: int) -> None:
        """Forget the evaluations and snapshots after `env_steps` (their files are overwritten when redone)."""
        self.index["curve"] = [e for e in self.index["curve"] if e["env_steps"] <= env_steps]
        self.index["snapshots"] = [r for r in self.index["snapshots"] if r["env_steps"] <= env_steps]
        self.index["labels"] = self._labels()
        self._flush()

    def finish(self, status: str, **extra) -> dict:
        self.index.update(status=status, **extra)
        self._flush()
        return self.index


def read_index(directory: str | os.PathLike) -> dict:
    """index.json of a snapshot directory (checked for the format)."""
    path = Path(directory) / INDEX
    require(path.is_file(), f"{directory}: no {INDEX} (not a behaviour-policy directory)")
    try:
        index = json.loads(path.read_text())
    except ValueError as e:
        raise PleInputError(f"{path}: unreadable JSON ({e})") from None
    require(isinstance(index, dict) and index.get("format") == FORMAT, f"{path}: not a {FORMAT} index")
    return index


def find_record(index: dict, which: str | int) -> dict:
    """A snapshot's record by label ('expert', 'medium', 'final'), name ('step_000524288') or env steps."""
    records = index["snapshots"]
    require(bool(records), "the directory holds no snapshots yet")
    if isinstance(which, str) and which in index.get("labels", {}):
        which = index["labels"][which]
    for r in records:
        if r["name"] == which or (isinstance(which, int) and r["env_steps"] == which):
            return r
    names = ", ".join(sorted(index.get("labels", {})) + [r["name"] for r in records])
    raise PleInputError(f"no snapshot {which!r}; known: {names}")


def load_snapshot(directory: str | os.PathLike, which: str | int = "expert") -> Snapshot:
    """Params, network and record of one snapshot (see find_record for `which`)."""
    index = read_index(directory)
    record = find_record(index, which)
    network = PolicyNetwork.from_json(index["network"])
    path = Path(directory) / record["file"]
    require(path.is_file(), f"{path}: listed in {INDEX} but missing")
    return Snapshot(_from_bytes(network, path.read_bytes(), str(path)), network, record)


def prune_run(src: str | os.PathLike, dst: str | os.PathLike, upto: str = "medium") -> dict:
    """Copy a finished run to `dst` with only its snapshots up to and including label `upto` (a medium run to
    commit: medium-replay and medium read nothing later). The curve stays whole; the labels keep `upto`'s snapshot
    as it was chosen on the whole run ('final' becomes it, 'expert' the best kept), and index['pruned'] records
    what was dropped. Returns the new index."""
    index, dst = read_index(src), Path(dst)
    require(index.get("status") != "running", f"{src}: the run is still running; prune a finished or stopped run")
    require(not (dst / INDEX).exists(), f"{dst}: already holds {INDEX}; choose an empty directory")
    last = find_record(index, upto)
    kept = [r for r in index["snapshots"] if r["env_steps"] <= last["env_steps"]]
    best = max(kept, key=lambda r: r["eval_return"])
    labels = {**index["labels"], "expert": best["name"], "final": last["name"], upto: last["name"]}
    pruned = {**index, "snapshots": kept, "labels": labels,
              "pruned": {"upto": upto, "from_labels": index["labels"], "dropped": [r["name"] for r in index["snapshots"] if r not in kept]}}
    dst.mkdir(parents=True, exist_ok=True)
    for r in kept:
        shutil.copyfile(Path(src) / r["file"], dst / r["file"])
    write_json_atomic(dst / INDEX, pruned)
    return pruned


def load_policy(directory: str | os.PathLike, which: str | int = "expert", deterministic: bool = False) -> Policy:
    """Jittable `policy(obs [..., O], key) -> action [..., A]` of one snapshot (params closed over)."""
    snap = load_snapshot(directory, which)
    act = make_policy_fn(snap.network, deterministic)
    return lambda obs, key: act(snap.params, obs, key)
