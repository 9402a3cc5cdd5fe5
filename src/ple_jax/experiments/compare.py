"""compare: every method of the paper (PLE and its baselines) on one task and N_query, with the same pretrained
planner, the same labels and the same evaluation; one table (`ple-jax compare` parses its flags).

    doc = compare(CompareConfig(checkpoint=run, dataset=data, task="hopper", out=out, teacher_queries=100, n_query=50))

Per method: adapt all users (baselines.METHODS, one compiled program per method), roll every user out
(evaluate.run_evaluation, all users × seeds × episodes in one program), and report normalized score,
adaptation wall time (total, first chunk incl. compilation, steady seconds per update), trainable
parameters per user, bytes kept per user and an estimate of the training-state bytes per user.
Writes <out>/compare.json (FORMAT; rewritten after every method, so a killed run keeps its finished rows),
<out>/compare.md and <out>/results/<method>.json (evaluate's results format); with ple among the methods also
<out>/adapted-ple.json, the inverted z_w, z_l per user (a PLE file).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from ple_jax.adapt.io import write_ple
from ple_jax.baselines.base import make_data
from ple_jax.baselines.registry import METHOD_NAMES, METHODS
from ple_jax.checkpoint import write_json_atomic
from ple_jax.config import fit_chunk, jsonable, to_dict
from ple_jax.data.episodes import dataset_identity
from ple_jax.data.labels import to_winner_loser, user_ids
from ple_jax.data.teacher import labels_for_run
from ple_jax.errors import require
from ple_jax.evaluate.plots import plot_people_utility
from ple_jax.evaluate.results import paired_difference, utility_entry, write_results
from ple_jax.evaluate.sweep import EvalConfig, results_from_run, run_evaluation
from ple_jax.evaluate.tasks import check_task_run, task_reference
from ple_jax.experiments.compare_config import CompareConfig, check_compare
from ple_jax.label.people import people_criteria
from ple_jax.pretrain import load_pretrained

FORMAT = "ple_jax.compare/1"


def method_configs(c: CompareConfig) -> dict[str, dict]:
    """Config keywords of each METHODS factory; N_adapt applies to every alignment method."""
    n = c.n_adapt
    return {
        "ple": dict(adapt_cfg=fit_chunk(c.adapt, n), sample=c.sample, progress=c.progress),
        "diffuser": dict(sample=c.sample),
        "guided": dict(reward=fit_chunk(c.reward, n), guidance=c.guidance, sample=c.sample, progress=c.progress),
        "dpo": dict(dpo=fit_chunk(c.dpo, n), sample=c.sample, progress=c.progress),
        "lora": dict(dpo=fit_chunk(c.lora, n), rank=c.lora_rank, alpha=float(c.lora_rank), sample=c.sample, progress=c.progress),
        "pt_iql": dict(pt=fit_chunk(c.pt, c.pt.n_steps), iql=c.iql.replace(chunk_size=min(c.iql.chunk_size, c.iql_steps)),
                       iql_steps=c.iql_steps, progress=c.progress),
    }


def compare(c: CompareConfig) -> dict:
    """Run every method of c.methods and write the run folder (module docstring) -> compare.json's document."""
    check_compare(c)
    task, env, horizon, d4rl = check_task_run(c.task, c.checkpoint, c.dataset, c.replan_every, c.step)
    episodes = d4rl.episodes
    labels, label_source = labels_for_run(episodes, horizon, labels=c.labels, dataset=c.dataset, users=c.users,
                                          allow_dataset_mismatch=c.allow_dataset_mismatch, teacher_queries=c.teacher_queries,
                                          teacher_seed=c.teacher_seed, n_query=c.n_query)
    names = list(labels)
    ids = user_ids(names, label_source)  # [U]: a user's adaptation and evaluation noise are keyed by its name, not its row
    pairs = to_winner_loser([labels[n] for n in names])
    counts = np.asarray(pairs.valid).sum(-1)
    require(bool((counts > 0).all()), f"{label_source}: users {[names[i] for i in np.flatnonzero(counts == 0)]} have no decided pair")
    reference = task_reference(task, c.reference_random, c.reference_expert)

    pre = load_pretrained(c.checkpoint, c.step)
    data = make_data(pre, episodes, d4rl.terminated)
    eval_cfg = EvalConfig(episodes=c.episodes, seeds=tuple(range(c.seed, c.seed + c.seeds)), n_steps=c.n_steps,
                          chunk_episodes=c.chunk_episodes, progress=c.progress)
    criteria = None
    if c.people:
        require(c.labels is not None, "--people needs --labels from simulated people (e.g. `ple-jax label-export` of a label-simulate run)")
        criteria = people_criteria(task, names, np.asarray(episodes.observations), np.asarray(episodes.lengths), horizon)
    configs = method_configs(c)
    out = Path(c.out)
    (out / "results").mkdir(parents=True, exist_ok=True)
    adapt_seed = c.seed if c.adapt_seed is None else c.adapt_seed
    key = jax.random.PRNGKey(adapt_seed)
    rows = []
    for name in c.methods:
        print(f"== {name}: adapting {len(names)} users", flush=True)
        method = METHODS[name](**configs[name])
        t0 = time.perf_counter()
        state = method.adapt(pre, data, pairs, jax.random.fold_in(key, METHOD_NAMES.index(name)), user_ids=ids)
        jax.block_until_ready(jax.tree_util.tree_leaves(method.eval_state(state)))
        adapt_s = time.perf_counter() - t0
        agent = method.agent(pre, state, c.replan_every)
        run = run_evaluation(env, agent, method.eval_state(state), eval_cfg, criteria=criteria, user_ids=ids)
        doc = results_from_run(run, names, task, name, reference, eval_cfg, config={"checkpoint": str(c.checkpoint), "labels": label_source,
                               "method": jsonable(configs[name])}, n_query=c.n_query or None)
        write_results(out / "results" / f"{name}.json", doc)
        if name == "ple":
            write_adapted_ple(out / "adapted-ple.json", state, names, c, pre.step, adapt_seed, {"path": str(c.dataset), **dataset_identity(episodes)})
        chunk_s = np.asarray(state.metrics["time/chunk_s"])[0]
        row = {
            "method": name,
            "normalized_mean": doc["summary"]["normalized_mean"],
            "normalized_se": doc["summary"]["normalized_se"],
            "return_mean": doc["summary"]["return_mean"],
            "return_se": doc["summary"]["return_se"],
            "nan_actions": doc["summary"]["nan_actions_total"],
            "users": len(names),
            "adapt_updates": method.n_updates,
            "adapt_wall_s": adapt_s,
            "adapt_wall_s_per_user": adapt_s / len(names),
            "adapt_chunk_s": chunk_s.tolist(),
            **{"adapt_" + k: v for k, v in method.timing(state).items()},
            **method.cost(state),
            "eval_wall_s": run.wall_s,
            "eval_compile_s": run.compile_s,
            # mean over users of the last 10 % of each metric's history (e.g. dpo/implicit_accuracy per step)
            "final_metrics": {k: _tail_mean(v) for k, v in state.metrics.items() if k != "time/chunk_s"},
        }
        if criteria is not None:  # each person's own utility of their executed episodes (NaN: no full segment)
            row["people_utility"] = {n: utility_entry(run.criteria["utility"][i]) for i, n in enumerate(names)}
        rows.append(row)
        print(format_table(rows[-1:]), flush=True)
        doc = {
            "format": FORMAT,
            "task": task,
            "n_query": c.n_query or int(pairs.valid.shape[1]),
            "users": names,
            "labels": label_source,
            "checkpoint": str(c.checkpoint),
            "checkpoint_step": pre.step,
            "dataset": str(c.dataset),
            "reference": None if reference is None else {"random": reference.random, "expert": reference.expert, "source": reference.source},
            "eval": {"episodes": c.episodes, "seeds": list(eval_cfg.seeds), "n_steps": c.n_steps, "replan_every": c.replan_every},
            "config": jsonable(dataclasses.asdict(c)),
            "rows": rows,
            "complete": len(rows) == len(c.methods),  # rewritten after every method: a killed run keeps its finished rows
            "device": str(jax.devices()[0]),
            "backend": jax.default_backend(),
            "jax_version": jax.__version__,
        }
        write_json_atomic(out / "compare.json", doc)
        md = format_markdown(doc)
        (out / "compare.md").write_text(md)
        if criteria is not None:
            plot_people_utility([doc], out / "people.png")
    print()
    print(md)
    print(f"-> {out}/compare.json, {out}/compare.md, {out}/results/" + (f", {out}/people.png" if criteria is not None else ""))
    return doc


def write_adapted_ple(path: Path, state, names: list, c: CompareConfig, step: int, seed: int, dataset: dict | None = None) -> None:
    """The PLE method's inverted z_w, z_l [U, d_e] as a PLE file (the format `ple-jax adapt` writes, with the
    dataset's identity when given)."""

    last = np.asarray(state.metrics["adapt/loss"])[:, -1]  # [U]: the last chunk's mean inversion loss
    write_ple(path, c.checkpoint, step, c.labels, to_dict(fit_chunk(c.adapt, c.n_adapt)), seed, names, np.asarray(state.z_w),
              np.asarray(state.z_l), last, dataset=dataset)


def _tail_mean(v) -> float:
    v = np.asarray(v, np.float64)
    return float(v[:, -max(1, v.shape[1] // 10):].mean())


def _fmt(m, s) -> str:
    return "n/a" if m is None else (f"{m:.1f} ± {s:.1f}" if s is not None else f"{m:.1f}")


def _bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


COLUMNS = ("method", "normalized score", "return", "adapt wall s (all users)", "s / user", "s / update", "trainable params / user",
           "memory / user (kept)", "train state / user (est.)")


def _cells(r: dict) -> list[str]:
    step = r.get("adapt_steady_s_per_step")
    return [
        r["method"],
        _fmt(r["normalized_mean"], r["normalized_se"]),
        _fmt(r["return_mean"], r["return_se"]),
        f"{r['adapt_wall_s']:.1f}",
        f"{r['adapt_wall_s_per_user']:.2f}",
        "n/a" if step is None else f"{step * 1e3:.2f} ms",
        f"{r['trainable_params_per_user']:,}",
        _bytes(r["bytes_per_user"]),
        _bytes(r["train_state_bytes_per_user"]),
    ]


def format_table(rows: list[dict]) -> str:
    cells = [list(COLUMNS)] + [_cells(r) for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(v.ljust(w) for v, w in zip(row, widths)) for row in cells)


def format_markdown(doc: dict) -> str:
    ref = doc["reference"]
    head = (f"**{doc['task']}**, N_query = {doc['n_query']}, {len(doc['users'])} user(s) ({doc['labels']}), "
            f"{doc['eval']['episodes']} episodes × {len(doc['eval']['seeds'])} seed(s) per user, device {doc['device']}; "
            f"reference {'none' if ref is None else ref['source']}.")
    lines = [head, "", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in doc["rows"]]
    lines += ["", "adapt wall s: adaptation of all users incl. compilation; s / update: steady-state wall seconds per update of all "
              "users (from the chunk times); memory / user (kept): what a user's policy needs beyond the shared planner; "
              "train state / user: an estimate, 4 × the trainable bytes (parameters, gradient, Adam's two moments)."]
    if all("people_utility" in r for r in doc["rows"]):
        lines += ["", "Each simulated person's own utility of their executed episodes (closed loop; mean ± s.e. over episodes):", "",
                  "| person | " + " | ".join(r["method"] for r in doc["rows"]) + " |", "|---|" + "---|" * len(doc["rows"])]
        for n in doc["users"]:
            lines.append(f"| {n} | " + " | ".join(_fmt2(r["people_utility"][n]) for r in doc["rows"]) + " |")
        first, others = doc["rows"][0], doc["rows"][1:]
        if others and all("per_episode" in r["people_utility"][n] for r in doc["rows"] for n in doc["users"]):
            lines += ["", f"{first['method']} minus each other method, paired (the same evaluation seeds, so episode i of every method "
                      "starts from the same state; mean ± s.e. over the episodes both score):", "",
                      "| person | " + " | ".join(f"{first['method']} − {r['method']}" for r in others) + " |", "|---|" + "---|" * len(others)]
            for n in doc["users"]:
                cells = [_fmt2(paired_difference(first["people_utility"][n]["per_episode"], r["people_utility"][n]["per_episode"])) for r in others]
                lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _fmt2(cell: dict) -> str:
    if cell["mean"] is None:
        return "n/a (no full segment)"
    return f"{cell['mean']:.2f}" + ("" if cell["se"] is None else f" ± {cell['se']:.2f}")
