"""Orbax checkpoints of a planner run: a pytree payload (train state, normaliser arrays) and a JSON
`meta` (configs, dataset facts) per step, under <run>/checkpoints/<step>/.

Atomicity is Orbax's own: a step is written to a temporary directory and renamed into place when
complete, and `all_steps()` lists only finalised steps, so a crash mid-save leaves the previous
checkpoint as the latest (tests/faults cover it). Saves are synchronous so a returned save is on disk.

Integrity is ours: Orbax's OCDBT store restores flipped bytes in a data file as silently wrong arrays
(found by tests/faults/test_bad_input_sweep.py), so `save` records a SHA-256 of every payload array in the
meta and `restore` refuses a step whose restored arrays don't hash to it.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from ple_jax.errors import PleInputError, require

FORMAT = "ple_jax.checkpoint/1"


def manager(directory: str | os.PathLike, max_to_keep: int | None = 3, create: bool = True) -> ocp.CheckpointManager:
    directory = Path(directory).absolute()
    if not create:
        require(directory.is_dir(), f"{directory}: no checkpoint directory")
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create, enable_async_checkpointing=False)
    return ocp.CheckpointManager(directory, options=options, item_names=("state", "meta"))


def payload_digest(payload: Any) -> str:
    """SHA-256 over every leaf's dtype, shape and bytes, in tree order."""
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(payload):
        a = np.asarray(leaf)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def save(mngr: ocp.CheckpointManager, step: int, payload: Any, meta: dict) -> None:
    meta = {"format": FORMAT, **meta, "payload_sha256": payload_digest(payload)}
    mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(payload), meta=ocp.args.JsonSave(meta)), force=True)
    mngr.wait_until_finished()


def read_meta(mngr: ocp.CheckpointManager, step: int | None = None) -> tuple[int, dict]:
    """(step, meta) of `step` or of the latest finalised checkpoint."""
    step = mngr.latest_step() if step is None else step
    require(step is not None, f"{mngr.directory}: holds no finished checkpoint")
    meta_path = Path(mngr.directory) / str(step) / "meta" / "metadata"
    try:
        meta = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    except Exception as e:  # orbax raises several types for a damaged step
        raise PleInputError(f"{mngr.directory}: checkpoint step {step} cannot be read ({type(e).__name__}: {e})") from None
    require(isinstance(meta, dict) and meta.get("format") == FORMAT, f"{meta_path}: not a ple_jax checkpoint (format {FORMAT!r} expected)")
    return step, meta


def restore(mngr: ocp.CheckpointManager, step: int, template: Any) -> Any:
    """The payload of `step`, shaped like `template` (arrays or jax.ShapeDtypeStruct leaves), on this process's first
    device whatever devices wrote it: a run pretrained on a GPU (or sharded over several) loads on a laptop's CPU, and
    the other way round. Without a target sharding Orbax restores onto the saving topology's devices and refuses
    any other ("Topology mismatch")."""
    here = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    abstract = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=here), template)
    try:
        payload = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))["state"]
    except Exception as e:
        raise PleInputError(f"{mngr.directory}: checkpoint step {step} does not match this config ({type(e).__name__}: {str(e)[:300]})") from None
    _, meta = read_meta(mngr, step)
    want = meta.get("payload_sha256")
    require(want is None or payload_digest(payload) == want,
            f"{mngr.directory}: checkpoint step {step} is damaged (its arrays do not match the SHA-256 recorded when it was saved)")
    return jax.tree_util.tree_map(uncommitted, payload)


def uncommitted(x: Any) -> Any:
    """An array as a fresh computation would have it: on the default device but not committed to it.
    Orbax restores committed arrays, and jit keys its compiled programs on commitment, so a resumed run
    would otherwise compile train_chunk (and every program it feeds) a second time (measured: 21 s on the
    2-core CPU for the tiny test model; tests/test_pretrain.py checks that a resume compiles nothing)."""
    return jnp.asarray(np.asarray(x)) if isinstance(x, jax.Array) else x


def check_same(saved: dict, wanted: dict, where: str, ignore: tuple[str, ...] = ()) -> None:
    """Stop with the differing fields when a checkpoint's config is not the one asked for."""
    saved, wanted = json.loads(json.dumps(saved)), json.loads(json.dumps(wanted))  # tuples -> lists
    diff = {k: (saved.get(k), wanted.get(k)) for k in set(saved) | set(wanted) if k not in ignore and saved.get(k) != wanted.get(k)}
    if diff:
        lines = ", ".join(f"{k}: checkpoint {a!r} vs requested {b!r}" for k, (a, b) in sorted(diff.items()))
        raise PleInputError(f"{where}: checkpoint was made with another config ({lines})")


def write_json_atomic(path: str | os.PathLike, doc: Any) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True))
    os.replace(tmp, path)
