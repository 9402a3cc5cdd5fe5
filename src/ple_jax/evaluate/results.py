"""Results JSON of one evaluation run (`ple_jax.eval/1`), written atomically.

    {"format": "ple_jax.eval/1", "task", "method", "n_query" (or null), "config" {...}, "seeds" [S],
     "episodes_per_seed" E, "n_steps" T, "reference" {"random", "expert", "source"} or null,
     "users": {name: {"returns" [S][E], "lengths" [S][E], "normalized" [S][E] or null,
                      "nan_actions" [S][E], "return_mean", "return_se", "normalized_mean",
                      "normalized_se", "normalized_seed_means" [S], "normalized_seed_se", "length_mean",
                      "nan_actions_total", "nonfinite_returns", "criteria" {name: {"per_episode" [S][E],
                      "mean", "se", "n"}}}},
     "summary": {"episodes", "return_mean", "return_se", "normalized_mean", "normalized_se",
                 "nan_actions_total", "nonfinite_returns"},
     "wall_s", "compile_s", "device", "backend", "jax_version", "created_utc"}

Means and standard errors (std with ddof 1 / sqrt(n)) are over every finite episode value of a user
(S × E episodes; the paper's 100 episodes × 5 seeds); 'seed_means' / 'seed_se' treat each seed's mean as
one sample. A non-finite return (diverged physics) is counted in nonfinite_returns and left out of the
statistics, so a sweep never crashes on one bad cell. JSON has no NaN: missing values are null.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ple_jax.checkpoint import write_json_atomic
from ple_jax.data.scores import ScoreReference
from ple_jax.errors import PleInputError, require

FORMAT = "ple_jax.eval/1"


def mean_se(x) -> tuple[float | None, float | None, int]:
    """(mean, standard error, n) over the finite entries of x; (None, None, 0) when there are none."""
    v = np.asarray(x, np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None, None, 0
    se = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else 0.0
    return float(v.mean()), se, int(v.size)


def nan_mean_se(x) -> dict:
    """{mean, se, episodes} over the finite entries of x (mean None without any, se None with fewer than two)."""
    v = np.asarray(x, np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    return {"mean": float(v.mean()) if v.size else None, "se": float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else None,
            "episodes": int(v.size)}


def finite_or_none(x) -> list:
    """x flattened to a list of floats, None where not finite (strict JSON)."""
    return [float(a) if np.isfinite(a) else None for a in np.asarray(x, np.float64).reshape(-1)]


def utility_entry(x) -> dict:
    """One user's utility over episodes [E] (NaN: no full segment): mean, s.e., episodes and the per-episode list."""
    return {**nan_mean_se(x), "per_episode": finite_or_none(x)}


def paired_difference(a: list, b: list) -> dict:
    """Mean ± s.e. of a − b over the episodes where both are finite (None: no full segment). Episodes of the same
    index start from the same state when both runs used the same evaluation seeds (compare evaluates every method so)."""
    require(len(a) == len(b), f"paired_difference: {len(a)} and {len(b)} episodes")
    return nan_mean_se([x - y for x, y in zip(a, b) if x is not None and y is not None] or [np.nan])


def _listify(x) -> Any:
    """Array -> nested lists with NaN/inf as None (strict JSON)."""
    a = np.asarray(x)
    if a.dtype.kind in "iub":
        return a.tolist()
    a = a.astype(np.float64)
    return np.where(np.isfinite(a), a, None).tolist()


def _floats(values) -> np.ndarray:
    """Nested lists with None (from JSON) -> float array with NaN."""
    return np.array(values, dtype=np.float64)


def normalize(returns, reference: ScoreReference | None):
    """returns [...] -> 100 (R − R_random) / (R_expert − R_random), or None without a reference."""
    if reference is None:
        return None
    return 100.0 * (np.asarray(returns, np.float64) - reference.random) / (reference.expert - reference.random)


def user_summary(returns, lengths, nan_actions, reference: ScoreReference | None, criteria: dict | None = None) -> dict:
    """One user's cell from arrays [S, E] (returns, lengths, nan_actions, each criterion)."""
    returns = np.asarray(returns, np.float64)
    require(returns.ndim == 2, f"user_summary: returns must be [S, E], got shape {returns.shape}")
    norm = normalize(returns, reference)
    r_mean, r_se, n = mean_se(returns)
    cell = {
        "returns": _listify(returns),
        "lengths": np.asarray(lengths).astype(int).tolist(),
        "nan_actions": np.asarray(nan_actions).astype(int).tolist(),
        "return_mean": r_mean,
        "return_se": r_se,
        "length_mean": float(np.mean(lengths)),
        "nan_actions_total": int(np.sum(nan_actions)),
        "nonfinite_returns": int((~np.isfinite(returns)).sum()),
        "normalized": None,
        "normalized_mean": None,
        "normalized_se": None,
        "normalized_seed_means": None,
        "normalized_seed_se": None,
    }
    if norm is not None:
        seed_means = [mean_se(row)[0] for row in norm]
        finite_seeds = [m for m in seed_means if m is not None]
        cell["normalized"] = _listify(norm)
        cell["normalized_mean"], cell["normalized_se"], _ = mean_se(norm)
        cell["normalized_seed_means"] = seed_means
        cell["normalized_seed_se"] = mean_se(finite_seeds)[1] if finite_seeds else None
    crit = {}
    for name, values in (criteria or {}).items():
        m, se, k = mean_se(values)
        crit[name] = {"per_episode": _listify(np.asarray(values, np.float64)), "mean": m, "se": se, "n": k}
    cell["criteria"] = crit
    return cell


def results_doc(
    task: str,
    method: str,
    users: dict[str, dict],
    seeds,
    episodes_per_seed: int,
    n_steps: int,
    reference: ScoreReference | None,
    config: dict | None = None,
    n_query: int | None = None,
    wall_s: float | None = None,
    compile_s: float | None = None,
) -> dict:
    """The whole results document from per-user cells (user_summary)."""
    import jax

    all_r = np.concatenate([_floats(c["returns"]).reshape(-1) for c in users.values()]) if users else np.zeros(0)
    r_mean, r_se, _ = mean_se(all_r)
    summary = {
        "episodes": int(all_r.size),
        "return_mean": r_mean,
        "return_se": r_se,
        "normalized_mean": None,
        "normalized_se": None,
        "nan_actions_total": int(sum(c["nan_actions_total"] for c in users.values())),
        "nonfinite_returns": int(sum(c["nonfinite_returns"] for c in users.values())),
    }
    if reference is not None:
        summary["normalized_mean"], summary["normalized_se"], _ = mean_se(normalize(all_r, reference))
    return {
        "format": FORMAT,
        "task": task,
        "method": method,
        "n_query": n_query,
        "config": json.loads(json.dumps(config or {}, default=str)),
        "seeds": [int(s) for s in seeds],
        "episodes_per_seed": int(episodes_per_seed),
        "n_steps": int(n_steps),
        "reference": None if reference is None else {"random": reference.random, "expert": reference.expert, "source": reference.source},
        "users": users,
        "summary": summary,
        "wall_s": wall_s,
        "compile_s": compile_s,
        "device": str(jax.devices()[0]),
        "backend": jax.default_backend(),
        "jax_version": jax.__version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def write_results(path, doc: dict) -> Path:
    """Atomic write (temporary file + rename) of a results document; strict JSON (no NaN)."""
    require(doc.get("format") == FORMAT, f"write_results: not a {FORMAT} document")
    json.dumps(doc, allow_nan=False)  # fail here, not in a half-written file
    write_json_atomic(path, doc)
    return Path(path)


def load_results(path) -> dict:
    """Read and check a results JSON; PleInputError naming the file otherwise."""
    path = Path(path)
    require(path.is_file(), f"{path}: results file not found")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise PleInputError(f"{path}: not valid JSON ({e})") from None
    require(isinstance(doc, dict) and doc.get("format") == FORMAT, f"{path}: 'format' must be {FORMAT!r}")
    for key in ("task", "method", "users", "summary"):
        require(key in doc, f"{path}: missing field {key!r}")
    return doc
