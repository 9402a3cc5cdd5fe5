"""Preference labels: query pairs of segments, per user, and the documented JSON label file.

Label file (`ple_jax.labels/1`)::

    {"format": "ple_jax.labels/1", "horizon": 16,
     "users": {"alice": [{"episode_1": 3, "start_1": 10, "episode_2": 7, "start_2": 0, "label": 1.0}, ...],
               "bob": [...]}}

`label` is 1.0 when segment 1 is preferred, 0.0 when segment 2 is, 0.5 for "can't tell" (kept in the
file, ignored by preference inversion). User names are non-empty and unique (a name given twice is
refused, not silently merged). Segments index the episodes of the dataset the labels were
made on; `validate_labels` checks every index before any work starts. An optional "dataset" object,
{"episodes": E, "fingerprint": "<sha256>", "path": "..."} (data.episodes.dataset_identity), records that
dataset: `ple-jax adapt` and `compare` refuse the file on another one (`check_labels_dataset`); files
without it load as before.

A user's random stream (z initialisation, minibatches) is keyed by `user_id(name)`, a stable id of the
name, never by the user's position in a file: adding, removing or reordering other users leaves a user's
result unchanged. `user_ids(names)` refuses two names whose ids collide.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from pathlib import Path

import numpy as np
import jax.numpy as jnp
from flax import struct

from ple_jax.errors import PleInputError, require
from ple_jax.types import Array

FORMAT = "ple_jax.labels/1"
PAIR_KEYS = ("episode_1", "start_1", "episode_2", "start_2", "label")


def user_id(name: str) -> int:
    """The stable id of a user name, in [0, 2^31): CRC-32 of its UTF-8 bytes with the top bit cleared.

    The same in every process and on every machine (unlike Python's salted hash()), and the key the
    labelling app has drawn each person's query pairs with since it was written (label/backend.py), so
    its pairs are unchanged. 31 bits fit the int32 user ids that jax.random.fold_in takes."""
    return zlib.crc32(name.encode("utf-8")) & 0x7FFFFFFF


def user_ids(names, source: str = "labels") -> np.ndarray:
    """[U] int32: user_id of each name; PleInputError naming both names if two different names collide."""
    seen: dict[int, str] = {}
    out = []
    for name in names:
        i = user_id(name)
        other = seen.setdefault(i, name)
        require(other == name, f"{source}: users {other!r} and {name!r} have the same user id {i} (a hash of the name); rename one of them")
        out.append(i)
    return np.asarray(out, np.int32)


@struct.dataclass
class PreferenceLabels:
    """N query pairs: episode_1, start_1, episode_2, start_2 [N] int; label [N] float in {0, 0.5, 1}."""

    episode_1: Array
    start_1: Array
    episode_2: Array
    start_2: Array
    label: Array

    @property
    def num_pairs(self) -> int:
        return int(np.asarray(self.label).shape[0])

    def take(self, n: int) -> "PreferenceLabels":
        """The first n pairs (nested N_query subsets: take(10) ⊂ take(25) ⊂ ...)."""
        return PreferenceLabels(*(a[:n] for a in (self.episode_1, self.start_1, self.episode_2, self.start_2, self.label)))


@struct.dataclass
class WinnerLoser:
    """Per-user decided pairs, padded to N: episode_w, start_w, episode_l, start_l [U, N] int; valid [U, N] bool."""

    episode_w: Array
    start_w: Array
    episode_l: Array
    start_l: Array
    valid: Array


def to_winner_loser(labels: list[PreferenceLabels]) -> WinnerLoser:
    """Stack U users' labels into [U, N_max] winner/loser indices; ties (0.5) become invalid rows."""
    require(len(labels) > 0, "labels: no users")
    n_max = max(max(l.num_pairs for l in labels), 1)

    def pad(a, fill=0):
        a = np.asarray(a)
        return np.concatenate([a, np.full((n_max - a.shape[0],), fill, a.dtype)])

    rows = []
    for l in labels:
        lab = np.asarray(l.label, np.float32)
        first = lab > 0.5
        ew = np.where(first, l.episode_1, l.episode_2)
        sw = np.where(first, l.start_1, l.start_2)
        el = np.where(first, l.episode_2, l.episode_1)
        sl = np.where(first, l.start_2, l.start_1)
        valid = lab != 0.5
        rows.append([pad(ew), pad(sw), pad(el), pad(sl), pad(valid, False)])
    cols = [jnp.asarray(np.stack([r[i] for r in rows])) for i in range(5)]
    return WinnerLoser(*[c.astype(jnp.int32) for c in cols[:4]], valid=cols[4].astype(bool))


def validate_labels(labels: PreferenceLabels, lengths, horizon: int, source: str = "labels") -> None:
    """Check every pair names existing segments of the dataset: lengths [E] of its episodes."""
    lengths = np.asarray(lengths)
    n_ep = lengths.shape[0]
    lab = np.asarray(labels.label)
    bad = ~np.isin(lab, (0.0, 0.5, 1.0))
    if bad.any():
        i = int(np.argmax(bad))
        raise PleInputError(f"{source}: pair {i}: label must be 0, 0.5 or 1, got {lab[i]}")
    for side in ("1", "2"):
        ep = np.asarray(getattr(labels, f"episode_{side}"))
        st = np.asarray(getattr(labels, f"start_{side}"))
        out = (ep < 0) | (ep >= n_ep)
        if out.any():
            i = int(np.argmax(out))
            raise PleInputError(f"{source}: pair {i}: episode_{side}={ep[i]} does not exist (dataset has {n_ep} episodes)")
        end = st + horizon
        short = (st < 0) | (end > lengths[ep])
        if short.any():
            i = int(np.argmax(short))
            raise PleInputError(
                f"{source}: pair {i}: segment {side} [{st[i]}, {end[i]}) is outside episode {ep[i]} of length {lengths[ep[i]]}"
            )


def save_labels(path: str | os.PathLike, users: dict[str, PreferenceLabels], horizon: int, dataset: dict | None = None) -> None:
    """Write the JSON label file atomically (temp file + rename). dataset: the identity of the dataset the
    pairs index ({"episodes", "fingerprint"} of data.episodes.dataset_identity, optionally "path"), recorded
    as the file's "dataset" so `ple-jax adapt` / `compare` can refuse the file on another dataset."""
    doc = {"format": FORMAT, "horizon": int(horizon), "users": {}}
    if dataset is not None:
        doc["dataset"] = dict(dataset)
    for name, l in users.items():
        cols = [np.asarray(getattr(l, k)) for k in PAIR_KEYS]
        doc["users"][name] = [
            {k: (float(c[i]) if k == "label" else int(c[i])) for k, c in zip(PAIR_KEYS, cols)} for i in range(l.num_pairs)
        ]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


class _Object(dict):
    """A JSON object as read by load_labels: a dict plus the keys that appeared more than once in it
    (plain json.loads keeps the last value of a repeated key without a word)."""

    repeated: tuple[str, ...] = ()


def _object_keeping_repeats(pairs: list[tuple[str, object]]) -> _Object:
    """json object_pairs_hook: the object, with its repeated keys recorded (checked by `_no_repeats`)."""
    obj = _Object()
    repeated = []
    for k, v in pairs:
        if k in obj and k not in repeated:
            repeated.append(k)
        obj[k] = v
    obj.repeated = tuple(repeated)
    return obj


def _no_repeats(obj, where: str, what: str = "key") -> None:
    repeated = getattr(obj, "repeated", ())
    if repeated:
        raise PleInputError(f"{where}: {what} {repeated[0]!r} appears more than once")


def load_labels(path: str | os.PathLike) -> tuple[dict[str, PreferenceLabels], int]:
    """Read a label file -> ({user: PreferenceLabels}, horizon). Errors name the file and the field.

    Refused besides malformed pairs: a key given twice in any object (two users of one name would
    otherwise silently become the last one) and an empty user name."""
    users, horizon, _ = load_label_file(path)
    return users, horizon


def load_label_file(path: str | os.PathLike) -> tuple[dict[str, PreferenceLabels], int, dict | None]:
    """load_labels plus the file's recorded dataset identity ({"episodes", "fingerprint"[, "path"]}; None
    for a file written without one)."""
    path = Path(path)
    require(path.is_file(), f"{path}: label file not found")
    try:
        doc = json.loads(path.read_text(), object_pairs_hook=_object_keeping_repeats)
    except json.JSONDecodeError as e:
        raise PleInputError(f"{path}: not valid JSON ({e})") from None
    require(isinstance(doc, dict) and doc.get("format") == FORMAT, f"{path}: 'format' must be {FORMAT!r}")
    _no_repeats(doc, str(path))
    require(isinstance(doc.get("horizon"), int) and doc["horizon"] > 0, f"{path}: 'horizon' must be a positive integer")
    dataset = doc.get("dataset")
    if dataset is not None:
        require(isinstance(dataset, dict) and isinstance(dataset.get("fingerprint"), str)
                and (dataset.get("episodes") is None or (isinstance(dataset["episodes"], int) and not isinstance(dataset["episodes"], bool)))
                and isinstance(dataset.get("path", ""), (str, type(None))),
                f"{path}: 'dataset' must be an object with a string 'fingerprint', an integer 'episodes' and a string 'path'")
        _no_repeats(dataset, f"{path}: dataset")
    users = doc.get("users")
    require(isinstance(users, dict) and users, f"{path}: 'users' must be a non-empty object")
    _no_repeats(users, f"{path}: users", "user name")
    out = {}
    for name, pairs in users.items():
        require(name.strip() != "", f"{path}: users: a user name is empty ({name!r}); every user needs a name")
        require(isinstance(pairs, list) and pairs, f"{path}: users.{name} must be a non-empty list of pairs")
        cols = {k: [] for k in PAIR_KEYS}
        for i, p in enumerate(pairs):
            missing = [k for k in PAIR_KEYS if not isinstance(p, dict) or k not in p]
            require(not missing, f"{path}: users.{name}[{i}] is missing {missing}")
            _no_repeats(p, f"{path}: users.{name}[{i}]")
            for k in PAIR_KEYS:
                v = p[k]
                where = f"{path}: users.{name}[{i}].{k}"
                require(isinstance(v, (int, float)) and not isinstance(v, bool), f"{where} must be a number, got {v!r}")
                require(math.isfinite(v), f"{where} must be finite, got {v!r}")
                if k != "label":
                    require(float(v).is_integer() and abs(v) < 2**31, f"{where} must be an integer index, got {v!r}")
                cols[k].append(v)
        out[name] = PreferenceLabels(
            *(jnp.asarray(np.asarray(cols[k], np.int32)) for k in PAIR_KEYS[:4]),
            label=jnp.asarray(np.asarray(cols["label"], np.float32)),
        )
    return out, doc["horizon"], None if dataset is None else dict(dataset)


def check_labels_dataset(recorded: dict | None, identity: dict, labels: str | os.PathLike, dataset: str | os.PathLike,
                         allow_mismatch: bool = False) -> None:
    """Refuse a label file made on another dataset: recorded (load_label_file's, None: not recorded, accepted)
    vs identity (data.episodes.dataset_identity of the dataset given now). allow_mismatch: warn instead."""
    if recorded is None or recorded["fingerprint"] == identity["fingerprint"]:
        return
    n = recorded.get("episodes")
    msg = (f"{labels}: its pairs index another dataset ({'?' if n is None else n} episodes, fingerprint {recorded['fingerprint'][:12]}…"
           + (f", {recorded['path']}" if recorded.get("path") else "")
           + f") than {dataset} ({identity['episodes']} episodes, fingerprint {identity['fingerprint'][:12]}…)")
    if allow_mismatch:
        import warnings

        warnings.warn(msg + "; used anyway (--allow-dataset-mismatch)", stacklevel=2)
        return
    raise PleInputError(msg + "; pass --allow-dataset-mismatch to use it anyway")
