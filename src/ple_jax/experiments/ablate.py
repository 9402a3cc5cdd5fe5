"""ablate: the paper's PLE ablations on one task — prior × adaptation seed × N_adapt in compiled adaptation sweeps
(adapt.sweep_adapt: grid points are rows of one program), then every adapted PLE pair under every guidance weight
u, all rows in ONE compiled rollout (`ple-jax ablate` parses its flags; its --help says what the rows are).

    doc = ablate(AblateConfig(checkpoint=run, dataset=data, task="hopper", out=out, teacher_queries=100, n_query=50))

Writes <out>/ablate.json (FORMAT: every row's episodes, summary and inverted z_w, z_l), <out>/ablate.md (tables:
mean ± s.e. over seeds) and <out>/ablate.png (score vs u per prior; score vs N_adapt).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np
from scipy.spatial.distance import pdist
from scipy.stats import spearmanr

from ple_jax.adapt.inversion import anchors_for, make_adapt, paired_loss
from ple_jax.adapt.sweep import sweep_adapt
from ple_jax.baselines.base import make_data
from ple_jax.checkpoint import write_json_atomic
from ple_jax.config import fit_chunk, jsonable
from ple_jax.data.labels import to_winner_loser, user_ids
from ple_jax.data.teacher import labels_for_run
from ple_jax.errors import require
from ple_jax.evaluate.agents import diffusion_agent, ple_eps_builder, ple_states
from ple_jax.evaluate.plots import min_span, widen_to
from ple_jax.evaluate.results import finite_or_none, user_summary, utility_entry
from ple_jax.evaluate.sweep import EvalConfig, run_evaluation
from ple_jax.evaluate.tasks import check_task_run, task_reference
from ple_jax.experiments.configs import AblateConfig, check_ablate
from ple_jax.label.people import panel, people_criteria
from ple_jax.parallel.grid import product_grid
from ple_jax.pretrain import load_pretrained

FORMAT = "ple_jax.ablate/1"


def _adapt_rows(c: AblateConfig, pre, data, pairs, key, ids) -> tuple:
    """ids [1]: the user's stable id (data.labels.user_ids) -> (rows [{prior, seed, n_adapt, last_chunk_loss,
    paired_loss}], z_w [R, d_e], z_l [R, d_e], wall seconds)."""

    planner, schedule = pre.trainer.planner, pre.trainer.schedule
    rows, zw, zl = [], [], []
    t0 = time.perf_counter()
    sweeps = [(c.n_adapt, list(c.priors))] + [(n, [c.adapt.prior]) for n in c.n_adapt_sweep if n != c.n_adapt]
    for n, priors in sweeps:
        cfg = fit_chunk(c.adapt, n)
        grid = product_grid(prior=priors, seed=list(range(c.seeds)))
        print(f"== adapting {len(grid['seed'])} grid points ({len(priors)} priors × {c.seeds} seeds), N_adapt {n}", flush=True)
        state, hist = sweep_adapt(make_adapt(cfg, planner, schedule), pre.params, data.prepared.diffused, pairs, ids, key, grid, progress=c.progress,
                                  anchors=anchors_for(cfg, planner, pre.params, data.prepared.context))
        for g, (p, s) in enumerate(zip(grid["prior"].tolist(), grid["seed"].tolist())):
            rows.append({"prior": p, "seed": int(s), "n_adapt": n, "last_chunk_loss": float(hist[-1, g, 0])})
        zw.append(np.asarray(state.z_w)[:, 0])
        zl.append(np.asarray(state.z_l)[:, 0])
    zw, zl = np.concatenate(zw), np.concatenate(zl)
    loss = paired_loss(make_adapt(c.adapt, planner, schedule), pre.params, data.prepared.diffused, pairs, zw, zl, jax.random.PRNGKey(c.seed + 1),
                       c.loss_batches)
    for r, l in zip(rows, np.asarray(loss).tolist()):
        r["paired_loss"] = l
    return rows, zw, zl, time.perf_counter() - t0


def ablate(c: AblateConfig) -> dict:
    """Adapt every grid row, evaluate all rows in one rollout and write the run folder -> ablate.json's document."""
    check_ablate(c)
    task, env, horizon, d4rl = check_task_run(c.task, c.checkpoint, c.dataset, c.replan_every, c.step)
    labels, source = labels_for_run(d4rl.episodes, horizon, labels=c.labels, dataset=c.dataset, users=c.users,
                                    allow_dataset_mismatch=c.allow_dataset_mismatch, teacher_queries=c.teacher_queries,
                                    teacher_seed=c.teacher_seed, n_query=c.n_query)
    require(len(labels) == 1, f"{source}: ablate adapts one user; pick one with --users (has {sorted(labels)})")
    pairs = to_winner_loser(list(labels.values()))
    reference = task_reference(task, c.reference_random, c.reference_expert)
    if c.people:  # an unknown person stops here, before any adaptation

        panel(task).person(next(iter(labels)))

    pre = load_pretrained(c.checkpoint, c.step)
    data = make_data(pre, d4rl.episodes, d4rl.terminated)
    adapt_rows, zw, zl, adapt_s = _adapt_rows(c, pre, data, pairs, jax.random.PRNGKey(c.seed), user_ids(list(labels), source))
    main_rows = [i for i, r in enumerate(adapt_rows) if r["n_adapt"] == c.n_adapt]
    rows = [dict(adapt_rows[i], u=float(u)) for i in main_rows for u in c.u]
    # the N_adapt sweep at the default u; its point at --n-adapt is in the main grid unless u is not swept there
    extra = [i for i, r in enumerate(adapt_rows) if r["n_adapt"] != c.n_adapt or (
        c.n_adapt_sweep and c.sample.u not in c.u and r["prior"] == c.adapt.prior)]
    rows += [dict(adapt_rows[i], u=float(c.sample.u)) for i in extra]
    src = [i for i in main_rows for _ in c.u] + extra
    u = np.asarray([r["u"] for r in rows], np.float32)
    states = ple_states(zw[src], zl[src], u, np.full_like(u, c.sample.v))
    planner = pre.trainer.planner
    agent = diffusion_agent(planner, pre.params, pre.trainer.schedule, c.sample, pre.normalizer, ple_eps_builder(planner), c.replan_every, name="ple")
    cfg = EvalConfig(episodes=c.episodes, seeds=(c.eval_seed,), n_steps=c.n_steps, chunk_episodes=c.chunk_episodes, progress=c.progress)
    print(f"== evaluating {len(rows)} rows × {c.episodes} episodes in one rollout", flush=True)
    criteria = None
    if c.people:  # every row is the same person

        criteria = people_criteria(task, list(labels) * len(rows), np.asarray(d4rl.episodes.observations), np.asarray(d4rl.episodes.lengths), horizon)
    run = run_evaluation(env, agent, states, cfg, criteria=criteria, user_ids=np.zeros(len(rows), np.int32))  # same noise for every row
    for i, r in enumerate(rows):
        r.update(user_summary(run.returns[i], run.lengths[i], run.nan_actions[i], reference, {}))
        r["z_w"], r["z_l"] = zw[src[i]].tolist(), zl[src[i]].tolist()  # the row's inverted PLE pair [d_e] each
        if criteria is not None:
            r["utility"] = utility_entry(run.criteria["utility"][i])
            r["features"] = {k.removeprefix("feature/"): finite_or_none(v[i]) for k, v in run.criteria.items() if k.startswith("feature/")}
    doc = {
        "format": FORMAT,
        "task": task,
        "checkpoint": str(c.checkpoint),
        "checkpoint_step": pre.step,
        "dataset": str(c.dataset),
        "labels": source,
        "person": next(iter(labels)) if c.people else None,
        "n_query": int(np.asarray(pairs.valid).sum()),
        "reference": None if reference is None else {"random": reference.random, "expert": reference.expert, "source": reference.source},
        "adapt_wall_s": adapt_s,
        "eval_wall_s": run.wall_s,
        "eval_compile_s": run.compile_s,
        "rows": rows,
        "config": jsonable(dataclasses.asdict(c)),
        "device": str(jax.devices()[0]),
        "jax_version": jax.__version__,
    }
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "ablate.json", doc)
    md = format_markdown(doc)
    (out / "ablate.md").write_text(md)
    plot_ablate(doc, out / "ablate.png")
    print(md)
    print(f"-> {out}/ablate.json, {out}/ablate.md, {out}/ablate.png")
    return doc


def _score(r: dict) -> float:
    """A row's mean: the person's own utility (--people), else the normalized score, else the return."""
    if "utility" in r:  # NaN: no fully alive segment in any episode
        return float("nan") if r["utility"]["mean"] is None else r["utility"]["mean"]
    return r["normalized_mean"] if r.get("normalized_mean") is not None else r["return_mean"]


def _what(doc: dict) -> str:
    if doc.get("person"):
        return f"{doc['person']}'s own utility"
    return "normalized score" if doc["reference"] is not None else "return"


def group_over_seeds(rows: list[dict], keys: tuple[str, ...]) -> list[dict]:
    """Mean ± s.e. over adaptation seeds of each row's mean score, per distinct value of `keys` (NaN scores left out)."""
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(_score(r))
    out = []
    for k, v in groups.items():
        v = np.asarray(v)
        v = v[np.isfinite(v)] if np.isfinite(v).any() else v
        out.append({**dict(zip(keys, k)), "mean": float(v.mean()), "se": float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else 0.0, "seeds": int(v.size)})
    return out


def seed_summary(doc: dict) -> list[dict]:
    """Per (N_adapt, u) of one person's ablate.json (--people): utility mean / between-seed s.d. / mean within-row s.e.
    over the seeds, the lowest-inversion-loss row's utility, Spearman's rank correlation of loss with utility and,
    where the rows carry their z pair, how far apart the seeds' inversions land: mean pairwise Euclidean distance of
    z_w (and z_l) between seeds, and mean ||z_w − z_l||."""
    out = []
    for n, u in sorted({(r["n_adapt"], r["u"]) for r in doc["rows"]}):
        rows = [r for r in doc["rows"] if (r["n_adapt"], r["u"]) == (n, u) and r["utility"]["mean"] is not None]
        require(len(rows) >= 2, f"seed_summary: N_adapt {n}, u = {u:g} has {len(rows)} scored row(s); a spread needs two seeds or more")
        m = np.asarray([r["utility"]["mean"] for r in rows])
        loss = np.asarray([r["paired_loss"] for r in rows])
        s = {"person": doc["person"], "n_adapt": n, "u": u, "seeds": len(rows), "mean": float(m.mean()), "between_sd": float(m.std(ddof=1)),
             "within_se": float(np.mean([r["utility"]["se"] or 0.0 for r in rows])), "min": float(m.min()), "max": float(m.max()),
             "lowest_loss": float(m[np.argmin(loss)]), "loss_spread": float((loss.max() - loss.min()) / loss.min()),
             "spearman": float(spearmanr(loss, m).statistic)}
        if all("z_w" in r for r in rows):  # ablate.json since 2026-12-18
            zw, zl = np.asarray([r["z_w"] for r in rows]), np.asarray([r["z_l"] for r in rows])
            s.update(z_w_spread=float(pdist(zw).mean()), z_l_spread=float(pdist(zl).mean()), z_gap=float(np.linalg.norm(zw - zl, axis=1).mean()))
        out.append(s)
    return out


def format_markdown(doc: dict) -> str:
    what = _what(doc)
    c = doc["config"]
    main = [r for r in doc["rows"] if r["n_adapt"] == c["n_adapt"]]
    g = group_over_seeds(main, ("prior", "u"))
    us = sorted({r["u"] for r in g})
    priors = list(dict.fromkeys(r["prior"] for r in g))
    f = ".2f" if doc.get("person") else ".1f"  # utilities are standardised (order 1), scores and returns are not
    cell = {(r["prior"], r["u"]): f"{r['mean']:{f}} ± {r['se']:{f}}" for r in g}
    lines = [f"**{doc['task']}**, N_query {doc['n_query']}, N_adapt {c['n_adapt']}, {c['seeds']} adaptation seed(s), "
             f"{c['episodes']} episodes per row; {what} (mean ± s.e. over seeds) by prior (rows) and u (columns).", "",
             "| prior | " + " | ".join(f"u = {u:g}" for u in us) + " | inversion loss (paired) |", "|---|" + "---|" * (len(us) + 1)]
    loss = {p: [r["paired_loss"] for r in main if r["prior"] == p and r["u"] == us[0]] for p in priors}
    lines += [f"| {p} | " + " | ".join(cell.get((p, u), "—") for u in us) + f" | {sum(loss[p]) / len(loss[p]):.5f} |" for p in priors]
    sweep = [r for r in doc["rows"] if r["u"] == c["sample"]["u"] and r["prior"] == c["adapt"]["prior"]]
    if len({r["n_adapt"] for r in sweep}) > 1:
        lines += ["", f"N_adapt sweep (prior {c['adapt']['prior']}, u = {c['sample']['u']:g}):", "", "| N_adapt | " + what + " | inversion loss (paired) |", "|---|---|---|"]
        loss = {}
        for r in sweep:
            loss.setdefault(r["n_adapt"], []).append(r["paired_loss"])
        for r in sorted(group_over_seeds(sweep, ("n_adapt",)), key=lambda r: r["n_adapt"]):
            lines.append(f"| {r['n_adapt']} | {r['mean']:{f}} ± {r['se']:{f}} | {sum(loss[r['n_adapt']]) / len(loss[r['n_adapt']]):.5f} |")
    if doc.get("person"):  # one line per adapted pair, lowest inversion loss first: does the loss find the better rows?
        lines += ["", f"Every row, by inversion loss ({what}, mean ± s.e. over its episodes):", "",
                  "| prior | seed | N_adapt | u | inversion loss (paired) | utility |", "|---|---|---|---|---|---|"]
        for r in sorted(doc["rows"], key=lambda r: (r["paired_loss"], r["u"])):
            m, se = r["utility"]["mean"], r["utility"]["se"]
            shown = "—" if m is None else f"{m:.2f} ± {0.0 if se is None else se:.2f}"
            lines.append(f"| {r['prior']} | {r['seed']} | {r['n_adapt']} | {r['u']:g} | {r['paired_loss']:.5f} | {shown} |")
    return "\n".join(lines) + "\n"


def plot_ablate(doc: dict, path: Path) -> None:
    import matplotlib  # local: the Agg backend is chosen before pyplot loads

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = doc["config"]
    what = _what(doc)
    main = group_over_seeds([r for r in doc["rows"] if r["n_adapt"] == c["n_adapt"]], ("prior", "u"))
    sweep = group_over_seeds([r for r in doc["rows"] if r["u"] == c["sample"]["u"] and r["prior"] == c["adapt"]["prior"]], ("n_adapt",))
    fig, axes = plt.subplots(1, 2 if len(sweep) > 1 else 1, figsize=(9 if len(sweep) > 1 else 5, 3.6), squeeze=False)
    ax = axes[0, 0]
    for p in dict.fromkeys(r["prior"] for r in main):
        pts = sorted((r["u"], r["mean"], r["se"]) for r in main if r["prior"] == p)
        ax.errorbar([q[0] for q in pts], [q[1] for q in pts], [q[2] for q in pts], marker="o", capsize=3, label=p)
    ax.set(xlabel="u", ylabel=f"{what} (mean ± 1 s.e. over seeds)", title=f"{doc['task']}: N_adapt {c['n_adapt']}")
    widen_to(ax, min_span([r["se"] for r in main], floor=10.0 if what == "normalized score" else 0.0))
    ax.legend(fontsize=8)
    if len(sweep) > 1:
        pts = sorted((r["n_adapt"], r["mean"], r["se"]) for r in sweep)
        ax = axes[0, 1]
        ax.errorbar([q[0] for q in pts], [q[1] for q in pts], [q[2] for q in pts], marker="o", capsize=3)
        ax.set(xscale="log", xlabel="N_adapt", ylabel=f"{what} (mean ± 1 s.e. over seeds)", title=f"prior {c['adapt']['prior']}, u = {c['sample']['u']:g}")
        widen_to(ax, min_span([r["se"] for r in sweep], floor=10.0 if what == "normalized score" else 0.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
