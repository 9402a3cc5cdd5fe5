"""One panel per simulated person: the executed utility of PLE inverted from each adaptation seed (`qd_walker.sh
seeds`, one `ple-jax ablate --people` run per person), against its inversion loss, at every u; the unadapted
planner and reward-model guidance of a `compare --people` run on the same evaluation seed as horizontal bands
(same start states, other sampling noise: not paired with the rows). Prints, per person and u, the spread over seeds
(between-seed s.d. of the rows' means next to their own mean s.e.), the lowest-loss row's utility and the rank
correlation of inversion loss with utility (negative: lower loss, higher utility), and how far apart the seeds'
inverted z_w (z_l) land (mean pairwise distance; ablate.json files that carry z).

    python experiments/people_seeds_plot.py runs/qd-walker/people/seeds --baselines runs/qd-walker/people/closed-loop-v1-seed2 \
        --out seeds.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ple_jax.experiments.ablate import seed_summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seeds_dir", type=Path, help="folder of <person>/ablate.json")
    ap.add_argument("--baselines", type=Path, help="a compare --people run (compare.json) with diffuser and/or guided rows")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    docs = [json.loads(p.read_text()) for p in sorted(a.seeds_dir.glob("*/ablate.json"))]
    if not docs:
        raise SystemExit(f"{a.seeds_dir}: no <person>/ablate.json")
    print("| person | N_adapt | u | mean over seeds | between-seed s.d. | mean row s.e. | min / max | lowest-loss row | loss spread "
          "| Spearman(loss, utility) | z_w / z_l spread over seeds | z_w − z_l |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for doc in docs:
        for r in seed_summary(doc):
            z = f"{r['z_w_spread']:.2f} / {r['z_l_spread']:.2f} | {r['z_gap']:.2f}" if "z_gap" in r else "— | —"
            print(f"| {r['person']} | {r['n_adapt']} | {r['u']:g} | {r['mean']:+.2f} | {r['between_sd']:.2f} | {r['within_se']:.2f} "
                  f"| {r['min']:+.2f} / {r['max']:+.2f} | {r['lowest_loss']:+.2f} | {100 * r['loss_spread']:.3f} % | {r['spearman']:+.2f} | {z} |")
    base = {}
    if a.baselines is not None:
        for r in json.loads((a.baselines / "compare.json").read_text())["rows"]:
            if r["method"] in ("diffuser", "guided"):
                base[r["method"]] = r["people_utility"]
    fig, axes = plt.subplots(1, len(docs), figsize=(3.4 * len(docs), 3.4), squeeze=False)
    for ax, doc in zip(axes[0], docs):
        person = doc["person"]
        for (method, colour) in (("diffuser", "0.5"), ("guided", "tab:red")):
            if method in base and base[method].get(person, {}).get("mean") is not None:
                m, se = base[method][person]["mean"], base[method][person]["se"] or 0.0
                ax.axhspan(m - se, m + se, color=colour, alpha=0.25, lw=0)
                ax.axhline(m, color=colour, lw=1, label=method)
        groups = sorted({(r["n_adapt"], r["u"]) for r in doc["rows"]})
        for (n, u), marker in zip(groups, "os^v<>Dp"):
            rows = [r for r in doc["rows"] if (r["n_adapt"], r["u"]) == (n, u) and r["utility"]["mean"] is not None]
            name = f"PLE u = {u:g}" + (f", N_adapt {n}" if len({g[0] for g in groups}) > 1 else "")
            ax.errorbar([r["paired_loss"] for r in rows], [r["utility"]["mean"] for r in rows], [r["utility"]["se"] or 0.0 for r in rows],
                        fmt=marker, capsize=2, label=name)
        ax.set(title=person, xlabel="inversion loss (paired)")
        ax.ticklabel_format(axis="x", style="plain", useOffset=False)
        ax.tick_params(axis="x", labelrotation=30, labelsize=7)
    axes[0, 0].set_ylabel("own utility of executed episodes")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    c = docs[0]["config"]
    fig.suptitle(f"PLE from {c['seeds']} inversion seeds each (N_adapt {c['n_adapt']}, {c['episodes']} episodes, evaluation seed {c['eval_seed']})",
                 fontsize=9)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=120)
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
