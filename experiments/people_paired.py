"""Paired per-person differences of closed-loop `ple-jax compare --people` runs, from their results/<method>.json
(episode i of every method starts from the same state when the runs share the evaluation seed). Works on runs
made before compare.md had its own paired table, and across runs (PLE from one run, the baselines from another).

    python experiments/people_paired.py RUN_DIR [--ple-from OTHER_RUN_DIR]   # markdown table on stdout
    python experiments/people_paired.py RUN_A --methods RUN_B:ple diffuser    # PLE of run A minus PLE of run B, and Diffuser
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ple_jax.evaluate.results import mean_se as results_mean_se
from ple_jax.evaluate.results import paired_difference


def per_episode(run: Path, method: str) -> tuple[dict, dict, list]:
    """-> ({person: [utility or None] per episode}, {person: mean episode length}, evaluation seeds) of one method."""
    doc = json.loads((run / "results" / f"{method}.json").read_text())
    utility = {n: [None if v is None or not np.isfinite(v) else float(v) for v in np.ravel(np.asarray(u["criteria"]["utility"]["per_episode"], dtype=float))]
               for n, u in doc["users"].items()}
    return utility, {n: float(np.mean(u["lengths"])) for n, u in doc["users"].items()}, doc["config"]["eval"]["seeds"]


def mean_se(xs: list) -> dict:
    """Mean ± s.e. of one method's episodes (None: no full segment), as evaluate.results.mean_se computes it."""
    return dict(zip(("mean", "se"), results_mean_se([np.nan if x is None else x for x in xs])[:2]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--ple-from", type=Path, default=None, help="take the ple rows from this run (same seeds) instead")
    ap.add_argument("--methods", nargs="+", default=["diffuser", "guided"], help="methods of RUN, or OTHER_RUN:method")
    a = ap.parse_args()
    ple, ple_len, ple_seeds = per_episode(a.ple_from or a.run, "ple")
    source = lambda m: (Path(m.rpartition(":")[0]), m.rpartition(":")[2]) if ":" in m else (a.run, m)  # (run, method)
    others = {m: per_episode(*source(m)) for m in a.methods}
    for m, (_, _, seeds) in others.items():
        if seeds != ple_seeds:
            raise SystemExit(f"{m} was evaluated on seeds {seeds}, ple on {ple_seeds}: not paired")
    fmt = lambda c: "n/a" if c["mean"] is None else f"{c['mean']:+.2f} ± {c['se']:.2f}"
    names = [f"{source(m)[0].name}:{source(m)[1]}" if ":" in m else m for m in a.methods]  # OTHER_RUN by its folder's name
    head = ["person", "ple"] + names + [f"ple − {m}" for m in names] + ["episode lengths " + " / ".join(["ple"] + names)]
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for n in ple:
        means = [mean_se(ple[n])] + [mean_se(others[m][0][n]) for m in a.methods]
        diffs = [paired_difference(ple[n], others[m][0][n]) for m in a.methods]
        lengths = " / ".join(f"{x:.0f}" for x in [ple_len[n]] + [others[m][1][n] for m in a.methods])
        print(f"| {n} | " + " | ".join(fmt(c) for c in means + diffs) + f" | {lengths} |")


if __name__ == "__main__":
    main()
