"""Each simulated person's own utility per method against the planner's pretraining budget, from several
`ple-jax compare --people` runs of one experiment (same people and labels, checkpoints of different steps).

    python experiments/people_vs_pretraining.py experiments/results/label-sim-walker-qd-cpu-s1{1,2,3}/closed-loop{,-5000}/compare.json \
        --out experiments/results/label-sim-walker-qd-budget.png

The plotting lives in ple_jax.evaluate.plots.plot_people_utility.
"""

from __future__ import annotations

import argparse

from ple_jax.evaluate.plots import people_table, plot_people_utility


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("compare", nargs="+", help="compare.json files written by `ple-jax compare --people`")
    p.add_argument("--out", required=True, help="the plot (PNG or PDF)")
    p.add_argument("--title", default=None)
    a = p.parse_args()
    print(plot_people_utility(a.compare, a.out, a.title))
    for person, lines in people_table(a.compare).items():
        cells = "; ".join(f"{m}: " + ", ".join(f"{s}: {v:+.2f}±{e:.2f}" for s, v, e in pts) for m, pts in lines.items())
        print(f"{person}: {cells}")


if __name__ == "__main__":
    main()
