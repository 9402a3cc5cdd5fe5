"""Plots from results JSON files (results.py): normalized score vs N_query, one line per method; and each
simulated person's own utility per method from `ple-jax compare --people` documents.

    plot_score_vs_queries(["runs/eval/ple_n10.json", "runs/eval/ple_n25.json", "runs/eval/diffuser.json"], "score.png")
    plot_people_utility(["runs/a/closed-loop/compare.json", "runs/b/closed-loop/compare.json"], "people.png")
    plot_people_utility(["runs/v0.5/compare.json", "runs/v2/compare.json"], "v.png", x="sample.v")

Each results file is one (method, N_query) cell: its 'method', 'n_query' and summary mean ± s.e. Methods
without N_query (the unadapted Diffuser) are drawn as a horizontal band across the plot.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Iterable

from ple_jax.errors import require
from ple_jax.evaluate.results import load_results


def widen_to(ax, min_span: float) -> None:
    """Widen an axes' y-range to at least `min_span` around its middle (never narrower), so that a spread within
    the error bars does not fill the plot like a trend."""
    lo, hi = ax.get_ylim()
    if hi - lo < min_span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * min_span, mid + 0.5 * min_span)


def min_span(ses, floor: float = 0.0) -> float:
    """The y-span a plot of means with these standard errors should have at least: 8 s.e. of its widest bar (a
    difference of 2 s.e. then takes at most a quarter of the axis), or `floor` (e.g. 10 normalized points)."""
    ses = [float(x) for x in ses if x is not None and x == x]
    return max([floor] + [8.0 * x for x in ses])


def score_table(docs: Iterable[dict], metric: str = "normalized") -> dict[str, list[tuple[int | None, float, float]]]:
    """{method: [(n_query, mean, se)] sorted by n_query} from results documents (summary.<metric>_mean/_se)."""
    table: dict[str, list] = defaultdict(list)
    for doc in docs:
        s = doc["summary"]
        mean, se = s.get(f"{metric}_mean"), s.get(f"{metric}_se")
        require(mean is not None, f"results of {doc.get('method')!r} on {doc.get('task')!r} have no {metric} score (no reference?)")
        table[doc["method"]].append((doc.get("n_query"), float(mean), float(se or 0.0)))
    return {m: sorted(v, key=lambda r: -1 if r[0] is None else r[0]) for m, v in table.items()}


def plot_score_vs_queries(results, path, metric: str = "normalized", title: str | None = None) -> Path:
    """Score vs N_query per method from results files or documents; writes a PNG/PDF at path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    docs = [load_results(r) if isinstance(r, (str, Path)) else r for r in results]
    require(bool(docs), "plot_score_vs_queries: no results")
    tasks = sorted({d["task"] for d in docs})
    table = score_table(docs, metric)
    xs = sorted({n for rows in table.values() for n, _, _ in rows if n is not None})
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for i, (method, rows) in enumerate(sorted(table.items())):
        color = f"C{i}"
        with_n = [r for r in rows if r[0] is not None]
        if with_n:
            n, m, se = zip(*with_n)
            ax.errorbar(n, m, yerr=se, marker="o", capsize=3, color=color, label=method)
        for _, m, se in (r for r in rows if r[0] is None):
            ax.axhline(m, color=color, ls="--", lw=1, label=f"{method} (no queries)")
            ax.axhspan(m - se, m + se, color=color, alpha=0.15)
    if xs:
        ax.set_xscale("log")
        ax.set_xticks(xs, [str(x) for x in xs])
    ax.set_xlabel("N_query (labelled pairs per user)")
    ax.set_ylabel(("normalized score" if metric == "normalized" else metric) + " (mean ± 1 s.e. over episodes)")
    widen_to(ax, min_span([se for rows in table.values() for _, _, se in rows], floor=10.0 if metric == "normalized" else 0.0))
    ax.set_title(title or ", ".join(tasks), fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, path)


def _save(fig, path) -> Path:
    """Lay out, write (PNG/PDF by suffix, folders made) and close a figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _load_doc(d) -> dict:
    import json

    return json.loads(Path(d).read_text()) if isinstance(d, (str, Path)) else d


def people_table(docs: Iterable, x: str = "checkpoint_step") -> dict[str, dict[str, list[tuple[float, float, float]]]]:
    """{person: {line: [(x, mean, se)] sorted by x}} from compare documents (or their files) with
    'people_utility' rows. x is the document's value on the horizontal axis: a key of the document
    ('checkpoint_step', the pretraining updates) or a dotted key of its config ('sample.v', PLE's guidance
    strength). A line is the method, with its N_adapt when the documents differ in it (the unadapted Diffuser
    has one line); a (line, x) seen twice keeps its first value. Persons whose utility is undefined (no full
    segment) are left out of that point."""
    docs = [_load_doc(d) for d in docs]
    n_adapts = {d["config"].get("n_adapt") for d in docs}
    table: dict[str, dict[str, dict[float, tuple[float, float]]]] = defaultdict(lambda: defaultdict(dict))
    for doc in docs:
        at = _x_value(doc, x)
        for row in doc["rows"]:
            require("people_utility" in row, f"compare row {row['method']!r} has no people_utility (run `ple-jax compare --people`)")
            line = row["method"]
            if len(n_adapts) > 1 and row.get("adapt_updates"):
                line = f"{line} (N_adapt {row['adapt_updates']})"
            for person, cell in row["people_utility"].items():
                if cell["mean"] is not None:
                    table[person][line].setdefault(at, (float(cell["mean"]), float(cell["se"] or 0.0)))
    return {p: {m: sorted((s, *v) for s, v in pts.items()) for m, pts in lines.items()} for p, lines in table.items()}


def _x_value(doc: dict, x: str) -> float:
    """The compare document's value of x: doc[x], else doc['config'] followed along the dots of x."""
    value = doc[x] if x in doc else doc.get("config", {})
    for part in [] if x in doc else x.split("."):
        require(isinstance(value, dict) and part in value, f"compare document has no {x!r} (a key of it or of its config)")
        value = value[part]
    require(isinstance(value, (int, float)) and not isinstance(value, bool), f"compare document's {x!r} is not a number: {value!r}")
    return value


def plot_people_utility(docs, path, title: str | None = None, x: str = "checkpoint_step") -> Path:
    """One panel per simulated person: their own utility (mean ± s.e. over executed episodes) per method
    against x (people_table's: the planner's pretraining updates by default), from compare documents or their
    files; writes path. Against a config value, a line measured at one x only (the unadapted planner of a
    guidance sweep, which v does not touch) is drawn as a horizontal band across the panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    docs = [_load_doc(d) for d in docs]
    require(bool(docs), "plot_people_utility: no compare documents")
    table = people_table(docs, x)
    require(bool(table), "plot_people_utility: no person has a defined utility")
    people = [p for p in docs[0]["users"] if p in table] + sorted(set(table) - set(docs[0]["users"]))
    lines = sorted({m for p in table.values() for m in p})
    xs = sorted({s for p in table.values() for pts in p.values() for s, _, _ in pts})
    by_updates = x == "checkpoint_step"  # pretraining updates: a log axis, ticks in thousands
    fig, axes = plt.subplots(1, len(people), figsize=(3.2 * len(people) + 0.6, 3.4), squeeze=False)
    method = {line: line.split(" (")[0] for line in lines}  # people_table's "ple (N_adapt 300)" -> ple, 300
    n_adapt = {line: int(line.rsplit(" ", 1)[1][:-1]) for line in lines if line != method[line]}
    colour = {m: f"C{i}" for i, m in enumerate(sorted(set(method.values())))}
    for ax, person in zip(axes[0], people):
        for line in lines:
            pts = table[person].get(line)
            if pts and len(pts) == 1 and len(xs) > 1 and not by_updates:  # a sweep's baseline, run once: a band
                _, m, se = pts[0]
                ax.axhline(m, color=colour[method[line]], ls=":", lw=1, label=line)
                ax.axhspan(m - se, m + se, color=colour[method[line]], alpha=0.15)
            elif pts:  # a colour per method; a larger N_adapt of the same method dashed, with squares
                s, m, se = zip(*pts)
                later = line in n_adapt and n_adapt[line] > min(n for l, n in n_adapt.items() if method[l] == method[line])
                ax.errorbar(s, m, yerr=se, marker="s" if later else "o", ls="--" if later else "-", capsize=3,
                            color=colour[method[line]], label=line)
        ax.set_title(person, fontsize=9)
        ax.set_xlabel("pretraining updates" if by_updates else x)
        if by_updates and len(xs) > 1:
            ax.set_xscale("log")
        ax.set_xticks(xs, [f"{s / 1000:g}k" if by_updates and s >= 1000 else f"{s:g}" for s in xs], fontsize=7)
        ax.minorticks_off()
        widen_to(ax, min_span([se for pts in table[person].values() for _, _, se in pts]))
    axes[0][0].set_ylabel("person's own utility (closed loop; ± 1 s.e.)")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(title or f"{docs[0]['task']}: simulated people, mean ± s.e. over executed episodes", fontsize=9)
    return _save(fig, path)
