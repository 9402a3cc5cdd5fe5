"""Each simulated person's own utility per method against the planner's pretraining budget (or, with --x, any
number of the runs' config), from several `ple-jax compare --people` runs of one experiment (same people and
labels; checkpoints of different steps, or a sweep of one setting).

    python experiments/people_utility_plot.py experiments/results/label-sim-walker-qd-cpu-s1{1,2,3}/closed-loop{,-5000}/compare.json \
        --out experiments/results/label-sim-walker-qd-budget.png
    python experiments/people_utility_plot.py runs/qd-walker-cpu-s11/people/vsweep/v*/compare.json --x sample.v --out v.png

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
    p.add_argument("--x", default="checkpoint_step",
                   help="the horizontal axis: a key of compare.json or a dotted key of its config, e.g. sample.v (default: pretraining updates)")
    a = p.parse_args()
    print(plot_people_utility(a.compare, a.out, a.title, a.x))
    for person, lines in people_table(a.compare, a.x).items():
        cells = "; ".join(f"{m}: " + ", ".join(f"{s:g}: {v:+.2f}±{e:.2f}" for s, v, e in pts) for m, pts in lines.items())
        print(f"{person}: {cells}")


if __name__ == "__main__":
    main()
