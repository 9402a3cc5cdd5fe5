"""Preference Transformer's scripted teacher, with nested query subsets.

PT (csmile-1006/PreferenceTransformer, JaxPref/reward_transform.py `get_queries_from_multi`) draws each
query as: an episode longer than the query length H (strictly: length > H), a uniform start in
[0, length − H], then the same again for the second segment (the two draws are independent, so both
segments may come from one episode); the label is `1·(Σr_1 < Σr_2)` as a one-hot, i.e. the segment with
the larger sum of true rewards wins and an exact tie goes to the FIRST segment. We do the same:

- ties="first" (default, PT's label_type 0): a tie is labelled 1.0 (segment 1 preferred);
- ties="equal" (PT's label_type 1): a tie is labelled 0.5 ("can't tell"; ignored by preference inversion).

Differences from PT, on purpose: PT never picks the last episode of the dataset (an off-by-one in its
trajectory list); we draw from every eligible episode. Sums are float32 (PT sums in float64), so two
segments whose returns differ only in the last float32 bit may break the other way.

Nesting: pair i is drawn from `fold_in(key, i)` alone, so the N = 10 query set is exactly the first 10 pairs
of the N = 100 set drawn with the same key (10 ⊂ 25 ⊂ 50 ⊂ 100), and `PreferenceLabels.take(n)` slices it.

`labels_for_run`: the labels a run uses, a label file's users or this teacher's pairs (one user "teacher").
"""

from __future__ import annotations

import functools
import os

import numpy as np
import jax
import jax.numpy as jnp
from flax import struct

from ple_jax.data.episodes import Episodes, dataset_identity
from ple_jax.data.labels import PreferenceLabels, check_labels_dataset, load_label_file, validate_labels
from ple_jax.errors import require
from ple_jax.types import Array, PRNGKey

TIES = ("first", "equal")


@struct.dataclass
class QueryPairs:
    """N unlabelled query pairs: episode_1, start_1, episode_2, start_2 [N] int32."""

    episode_1: Array
    start_1: Array
    episode_2: Array
    start_2: Array

    def with_labels(self, label: Array) -> PreferenceLabels:
        """Attach labels [N] (1.0: segment 1 preferred, 0.0: segment 2, 0.5: tie)."""
        return PreferenceLabels(self.episode_1, self.start_1, self.episode_2, self.start_2, jnp.asarray(label, jnp.float32))


def as_key(seed) -> PRNGKey:
    """A jax key from an int seed (or a key, returned unchanged)."""
    if isinstance(seed, (int, np.integer)):
        return jax.random.PRNGKey(int(seed))
    return seed


def sample_query_pairs(key: PRNGKey, lengths: Array, num_queries: int, query_length: int, first: Array | int = 0) -> QueryPairs:
    """Draw pairs first, ..., first + N − 1 of segments of length H from episodes longer than H.

    lengths [E] int -> QueryPairs [N]; jittable (N, H static, `first` traced). Pair i depends only on
    (key, i): nested subsets. Requires an eligible episode (checked by `scripted_teacher`; under jit an
    empty pool silently yields episode E).
    """
    lengths = jnp.asarray(lengths, jnp.int32)
    cum = jnp.cumsum(lengths > query_length)

    def one(i):
        ke, ks = jax.random.split(jax.random.fold_in(key, i))
        e = jnp.searchsorted(cum, jax.random.randint(ke, (2,), 0, cum[-1]), side="right").astype(jnp.int32)
        s = jax.random.randint(ks, (2,), 0, lengths[e] - query_length + 1).astype(jnp.int32)
        return e[0], s[0], e[1], s[1]

    e1, s1, e2, s2 = jax.vmap(one)(first + jnp.arange(num_queries))
    return QueryPairs(e1, s1, e2, s2)


def segment_returns(rewards: Array, episode: Array, start: Array, horizon: int) -> Array:
    """rewards [E, L], episode/start [N] -> Σ of the H rewards of each segment [N]."""
    t = start[:, None] + jnp.arange(horizon)
    return rewards[episode[:, None], t].sum(-1)


def reward_labels(rewards: Array, pairs: QueryPairs, horizon: int, ties: str = "first") -> Array:
    """PT's rule: 1.0 where Σr_1 > Σr_2, 0.0 where Σr_1 < Σr_2; ties -> 1.0 ("first") or 0.5 ("equal")."""
    require(ties in TIES, f"ties must be one of {TIES}, got {ties!r}")
    return _compare(rewards, pairs, horizon, _TIE_LABEL[ties])


_TIE_LABEL = {"first": 1.0, "equal": 0.5}


def _compare(rewards, pairs, horizon, tie):
    r1 = segment_returns(rewards, pairs.episode_1, pairs.start_1, horizon)
    r2 = segment_returns(rewards, pairs.episode_2, pairs.start_2, horizon)
    return jnp.where(r1 > r2, 1.0, jnp.where(r1 < r2, 0.0, tie)).astype(jnp.float32)


CHUNK = 256
"""Pairs per compiled call: any N (and either tie rule) reuses one compilation per (dataset shape, H)."""


@functools.partial(jax.jit, static_argnames=("query_length",))
def _teach_chunk(key, rewards, lengths, first, tie, query_length):
    pairs = sample_query_pairs(key, lengths, CHUNK, query_length, first)
    return pairs.with_labels(_compare(rewards, pairs, query_length, tie))


def scripted_teacher(seed, episodes: Episodes, num_queries: int, query_length: int = 100, ties: str = "first") -> PreferenceLabels:
    """N PT-style labelled query pairs from the episodes' true rewards; deterministic in `seed`.

    seed: int or jax key. Checks on the host that some episode is longer than `query_length`, then runs
    ceil(N / CHUNK) calls of one compiled function. `labels.take(n)` gives the nested N_query = n subset.
    """
    lengths = np.asarray(episodes.lengths)
    require(num_queries >= 1, f"scripted teacher: num_queries must be >= 1, got {num_queries}")
    require(ties in TIES, f"scripted teacher: ties must be one of {TIES}, got {ties!r}")
    require(
        bool((lengths > query_length).any()),
        f"scripted teacher: no episode is longer than query_length={query_length} (longest {lengths.max(initial=0)})",
    )
    key = as_key(seed)
    chunks = [
        _teach_chunk(key, episodes.rewards, episodes.lengths, jnp.int32(c), jnp.float32(_TIE_LABEL[ties]), query_length)
        for c in range(0, num_queries, CHUNK)
    ]
    return jax.tree.map(lambda *x: jnp.concatenate(x)[:num_queries], *chunks)


__all__ = ["QueryPairs", "TIES", "CHUNK", "as_key", "sample_query_pairs", "segment_returns", "reward_labels", "scripted_teacher"]


def labels_for_run(episodes, horizon: int, *, labels: str | os.PathLike | None = None, dataset: str | os.PathLike = "",
                   users: tuple[str, ...] = (), allow_dataset_mismatch: bool = False, teacher_queries: int = 0, teacher_seed: int = 0,
                   n_query: int = 0) -> tuple[dict[str, PreferenceLabels], str]:
    """The users' labels a run on `episodes` uses -> ({user: PreferenceLabels}, source): the label file `labels`
    (its `users`, default all; refused if it records another dataset than `dataset` unless allow_dataset_mismatch),
    else `teacher_queries` pairs of PT's scripted teacher (one user 'teacher'); every user's pairs validated
    against the episodes and cut to the first `n_query` (0: all). Messages name the commands' flags."""
    if labels is not None:
        found, h, recorded = load_label_file(labels)
        require(h == horizon, f"{labels}: horizon {h} but the checkpoint's model.horizon is {horizon}")
        check_labels_dataset(recorded, dataset_identity(episodes), labels, dataset, allow_dataset_mismatch)
        names = list(users) or list(found)
        unknown = [n for n in names if n not in found]
        require(not unknown, f"{labels}: unknown users {unknown}; known: {sorted(found)}")
        chosen = {n: found[n] for n in names}
        source = str(labels)
    else:
        require(not users, "--users needs --labels")
        chosen = {"teacher": scripted_teacher(teacher_seed, episodes, teacher_queries, horizon)}
        source = f"scripted teacher (seed {teacher_seed})"
    lengths = np.asarray(episodes.lengths)
    out = {}
    for name, lab in chosen.items():
        validate_labels(lab, lengths, horizon, f"{source} users.{name}")
        if n_query:
            require(lab.num_pairs >= n_query, f"{source} users.{name}: {lab.num_pairs} pairs, fewer than --n-query {n_query}")
            lab = lab.take(n_query)
        out[name] = lab
    return out, source
