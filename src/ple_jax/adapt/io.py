"""The PLE file (`ple_jax.ple/1`): every user's inverted (z_w, z_l), what `ple-jax adapt` and `compare` write and
`evaluate --ple`, `sample`, `diagnose --oracle-ple` read (the label file it inverts is data/labels.py's)::

    {"format": "ple_jax.ple/1", "checkpoint": "...", "checkpoint_step": 0, "labels": "...", "adapt": {...},
     "seed": 0, "users": {"alice": {"z_w": [d_e numbers], "z_l": [...], "final_loss": 0.69}, ...},
     "dataset": {"path": "...", "episodes": E, "fingerprint": "<sha256>"}}

"dataset" (data.episodes.dataset_identity of the dataset the labels were inverted on) is recorded when known.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ple_jax.checkpoint import write_json_atomic
from ple_jax.errors import PleInputError, require

PLE_FORMAT = "ple_jax.ple/1"


def ple_document(checkpoint, step: int, labels, adapt: dict, seed: int, names: list, z_w, z_l, final_loss, dataset: dict | None = None) -> dict:
    """A PLE file (ple_jax.ple/1, what load_ple reads): per user z_w, z_l [d_e] of the rows of [U, d_e] and the
    last inversion loss [U], with the run that made them; dataset: {"path", "episodes", "fingerprint"} of the
    dataset the labels were inverted on (data.episodes.dataset_identity), recorded when given."""
    doc = {
        "format": PLE_FORMAT, "checkpoint": str(checkpoint), "checkpoint_step": step, "labels": str(labels), "adapt": adapt, "seed": seed,
        "users": {n: {"z_w": np.asarray(z_w[i]).tolist(), "z_l": np.asarray(z_l[i]).tolist(), "final_loss": float(final_loss[i])}
                  for i, n in enumerate(names)},
    }
    if dataset is not None:
        doc["dataset"] = dict(dataset)
    return doc


def write_ple(path: Path, checkpoint, step: int, labels, adapt: dict, seed: int, names: list, z_w, z_l, final_loss,
              dataset: dict | None = None) -> None:
    """The ple_document of these arguments written to `path` atomically (temp file + rename)."""
    write_json_atomic(path, ple_document(checkpoint, step, labels, adapt, seed, names, z_w, z_l, final_loss, dataset=dataset))


def load_ple(path: Path, d_e: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{user: (z_w [d_e], z_l [d_e])} float32 of a PLE file; PleInputError naming the file and field otherwise."""
    require(Path(path).is_file(), f"{path}: PLE file not found")
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise PleInputError(f"{path}: not valid JSON ({e})") from None
    require(doc.get("format") == PLE_FORMAT, f"{path}: 'format' must be {PLE_FORMAT!r}")
    out = {}
    for name, u in doc.get("users", {}).items():
        zw, zl = np.asarray(u.get("z_w"), np.float32), np.asarray(u.get("z_l"), np.float32)
        require(zw.shape == (d_e,) and zl.shape == (d_e,), f"{path}: users.{name}: z_w, z_l must have d_e={d_e} numbers")
        require(bool(np.isfinite(zw).all() and np.isfinite(zl).all()), f"{path}: users.{name}: z has NaN/inf")
        out[name] = (zw, zl)
    require(bool(out), f"{path}: no users")
    return out


__all__ = ["PLE_FORMAT", "load_ple", "ple_document", "write_ple"]
