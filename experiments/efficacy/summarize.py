"""Rebuild experiments/results/efficacy/summary.json (and summary.md) from the committed result files of the efficacy
issue; nothing in it is typed by hand. Sections with no result file yet say so (status "not run").

    python experiments/efficacy/summarize.py
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "experiments" / "results" / "efficacy"
REAL_TASKS = ("hopper-medium-expert-gpu-582k-e50", "hopper-medium-expert-gpu-582k", "hopper-medium-expert", "hopper-medium-expert-gpu", "walker2d-medium-expert")  # result folders, CPU- and GPU-scale (newest first)


def plan_tracking_section() -> list[dict]:
    """One row per closed loop of every plan_tracking*.json (experiments/efficacy/plan_tracking.py) under a real
    task's folder: which planner, z and executor, how far the executed next state lands from the plan's, how the plans
    and the body move, and how long the episodes last."""
    rows = []
    for f in sorted(RESULTS.glob("*/plan_tracking*.json")):
        doc = json.loads(f.read_text())
        cmd = doc["command"]
        executor = "shooting (simulator)" if "--executor shooting" in cmd else ("joint's own actions" if doc["inverse_dynamics_r2"] is None else "inverse dynamics")
        z = f"{doc['ple']['user']} (u {doc['ple']['u']:g}, v {doc['ple']['v']:g})" if doc.get("ple") else "ε(∅)"
        if doc.get("ple") and doc.get("v_warmup_steps"):
            z += f", v ramped from −1 over {doc['v_warmup_steps']} steps"
        r2 = doc["inverse_dynamics_r2"]
        start = f"data, step {doc['starts']['step']} ({doc['starts']['their_forward_velocity_from_there']:.2f})" if doc.get("starts") else "reset"
        for key, c in doc["closed_loop"].items():
            first = c["by_time"][0]
            rows.append({"file": str(f.relative_to(ROOT)), "task": f.parent.name, "checkpoint_step": doc["checkpoint_step"], "z": z, "start": start,
                         "executor": executor, "noise": key.removeprefix("noise"), "id_r2_min": None if r2 is None else min(r2),
                         "dataset_velocity": doc["dataset_forward_velocity"], "plan_velocity": c["plan_forward_velocity"],
                         "executed_velocity": c["executed_forward_velocity"], "tracking_over_step": c["tracking_over_step"],
                         "tracking_over_step_first_50": first["tracking_over_step"], "mean_length": c["alive_steps"] / c["episodes"],
                         "steps": c["steps"], "return_mean": c["return_mean"],
                         "plan_velocity_by_index": c.get("plan_forward_velocity_by_index"), "machine": doc.get("machine")})
    return rows


def plan_tracking_lines(rows: list[dict]) -> list[str]:
    lines = ["| task folder | updates | start (data's velocity from there) | z | executor | noise | ID R² (min) | plan velocity (data) | executed | "
             "next-state error / step (first 50 steps) | mean length / steps | return |",
             "|---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        r2 = "—" if r["id_r2_min"] is None else f"{r['id_r2_min']:.2f}"
        lines.append(f"| {r['task']} | {r['checkpoint_step']:,} | {r['start']} | {r['z']} | {r['executor']} | {r['noise']} | {r2} | {r['plan_velocity']:.2f} ({r['dataset_velocity']:.2f}) | "
                     f"{r['executed_velocity']:.2f} | {r['tracking_over_step']:.2f} ({r['tracking_over_step_first_50']:.2f}) | "
                     f"{r['mean_length']:.0f} / {r['steps']} | {r['return_mean']:.0f} |")
    return lines


def plan_tracking_figure(rows: list[dict], path: Path) -> None:
    """The plan's forward velocity at each plan index (averaged over every replan), beside the executed velocity: a
    planner whose plans put their motion late never moves when replanned."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in rows if r["plan_velocity_by_index"]]
    if not rows:
        return
    tasks = sorted({r["task"] for r in rows})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 6.0), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        mine = [x for x in rows if x["task"] == task]
        for r in mine:
            label = f"{r['z']}, {r['executor']}, noise {r['noise']}, start {r['start'].split(' (')[0]}, {r['checkpoint_step']:,} upd."
            line, = ax.plot(r["plan_velocity_by_index"], label=label)
            ax.axhline(r["executed_velocity"], color=line.get_color(), ls="--", lw=0.8)
        ax.axhline(mine[0]["dataset_velocity"], color="k", lw=0.6, ls=":", label="dataset mean")
        ax.set(title=task, xlabel="plan index (0: the current state)", ylabel="forward velocity")
        ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.16))
    fig.suptitle("plans' velocity by index (solid) vs executed (dashed); written by experiments/efficacy/summarize.py", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def meets_criterion(row: dict, arm: str) -> bool:
    """The issue's criterion for one arm of one demo user (results.json row keys): its gain over the unadapted
    planner is ≥ 3 s.e. of the paired difference and ≥ half of the unadapted → oracle gap."""
    gain = row[arm] - row["unadapted"]
    return gain >= max(3 * row[f"{arm}_se_diff"], 0.5 * (row["oracle"] - row["unadapted"]))


def demo_section() -> dict:
    runs = sorted(RESULTS.glob("demo-seed*/results.json"))
    if not runs:
        return {"status": "not run"}
    seeds = []
    for path in runs:
        doc = json.loads(path.read_text())
        run_txt = path.with_name("run.txt")
        info = run_txt.read_text().splitlines() if run_txt.is_file() else []
        users = [{"user": r["user"], "criterion": r["criterion"], "unadapted": r["unadapted"], "adapted": r["adapted"], "oracle": r["oracle"],
                  "paper": r["paper"], "label_mean": r["label_mean"], "se_diff": r["se_diff"], "paper_se_diff": r["paper_se_diff"],
                  "oracle_se_diff": r["oracle_se_diff"], "gain_in_se": r["adapted_gain_in_se"], "gap_closed": r["gap_closed"],
                  "replicate_diff": {a: r.get(f"{a}_replicate_diff") for a in ("unadapted", "paper", "label_mean", "adapted", "oracle")}}
                 for r in doc["table"]]
        seeds.append({
            "seed": doc["config"]["seed"], "file": str(path.relative_to(ROOT)), "users": users,
            "selected": {"beta": doc["selection"]["beta"], "u": doc["selection"]["u"]},
            "episodes_per_arm": doc["episodes_per_arm"], "work_s": round(doc["timings"]["total_s"], 1),
            "criterion_met": all(u["gain_in_se"] >= 3 and u["gap_closed"] >= 0.5 and u["oracle"] - u["unadapted"] >= 3 * u["oracle_se_diff"]
                                 for u in users),
            "paper_users_3se": sum((u["paper"] - u["unadapted"]) >= 3 * u["paper_se_diff"] for u in users),
            # the same criterion for the paper's objective: ≥ 3 s.e. and ≥ half of the unadapted → oracle gap
            "paper_users_criterion": sum(meets_criterion(u, "paper") for u in users),
            "command": next((l.split(": ", 1)[1] for l in info if l.startswith("command: ")), None),
            "machine": next((l.split(": ", 1)[1] for l in info if l.startswith("machine: ")), doc["device"]),
        })
    first = seeds[0]
    return {
        "status": "run",
        # the issue's schema: the first seed's users at the top level, every seed below
        "users": first["users"],
        "seeds": seeds,
        "criterion_met_seeds": sum(s["criterion_met"] for s in seeds),
        "mean_gap_closed": statistics.mean(u["gap_closed"] for s in seeds for u in s["users"]),
        "command": "experiments/efficacy/demo_seeds.sh",
    }


def paper_u_section() -> dict:
    """The demo rerun with the paper arm at the selected u (demo-paper-u0.5-seed<S>, `TAG=-paper-u0.5 EXTRA="--config.sample.u
    0.5" demo_seeds.sh`): separates the objective and space from u, since the default demo gives the paper arm u = 0.02."""
    runs = sorted(RESULTS.glob("demo-paper-u0.5-seed*/results.json"))
    if not runs:
        return {"status": "not run"}
    rows = []
    for path in runs:
        doc = json.loads(path.read_text())
        for r in doc["table"]:
            met = meets_criterion(r, "paper")
            rows.append({"seed": doc["config"]["seed"], "user": r["user"], "unadapted": r["unadapted"], "paper_u": doc["config"]["sample"]["u"],
                         "paper": r["paper"], "paper_se_diff": r["paper_se_diff"], "adapted": r["adapted"], "oracle": r["oracle"],
                         "paper_criterion": bool(met)})
    return {"status": "run", "rows": rows, "paper_criterion_met": sum(r["paper_criterion"] for r in rows), "user_seeds": len(rows),
            "command": 'TAG=-paper-u0.5 EXTRA="--config.sample.u 0.5" experiments/efficacy/demo_seeds.sh'}


def paper_u_lines(sec: dict) -> list[str]:
    lines = [f"The paper's objective at the extension's u (paper arm u = {sec['rows'][0]['paper_u']:g}; `{sec['command']}`): the criterion "
             f"for {sec['paper_criterion_met']} of {sec['user_seeds']} user-seeds.", "",
             "| seed | user | unadapted | paper (u 0.5) | adapted | oracle |", "|---:|---|---:|---:|---:|---:|"]
    lines += [f"| {r['seed']} | {r['user']} | {r['unadapted']:.2f} | {r['paper']:.2f} | {r['adapted']:.2f} | {r['oracle']:.2f} |" for r in sec["rows"]]
    return lines


def task_of(folder: str) -> str:
    """A result folder's task: 'hopper-medium-expert-gpu-582k' -> 'hopper-medium-expert'."""
    return folder.split("-medium-expert")[0] + "-medium-expert"


def positive_controls(folders: dict[str, dict]) -> dict:
    """Per task, the result of record: the newest of `folders` (REAL_TASKS' sections, newest first) whose control stage
    ran, with its per-seed normalised scores at its reported guidance v; a task without one says so."""
    out = {}
    for k, sec in folders.items():
        task = task_of(k)
        if sec["status"] == "run" and sec.get("seeds") and task not in out:
            v = sec.get("reported_v", "1.0")
            first = json.loads((RESULTS / k / f"control-contrastive-seed{sec['seeds'][0]}{'' if v == '1.0' else f'-v{v}'}" / "compare.json").read_text())
            out[task] = {"folder": k, "reported_v": v, "seeds": sec["seeds"], "ple": sec["ple"],
                         "ple_paper": sec["ple_paper"], "diffuser": sec["diffuser"], "ple_minus_diffuser": sec.get("ple_minus_diffuser"),
                         "paired_return_difference": sec.get("paired_return_difference"), "episodes_per_seed": first["eval"]["episodes"],
                         "device": f"{first['backend']} ({first['device']})", "command": sec.get("command")}
    for task in sorted({task_of(k) for k in folders} - set(out)):
        out[task] = {"status": "control not run", "folders": [k for k in folders if task_of(k) == task]}
    return out


def file_section(name: str) -> dict:
    """A real-task section written by its own experiment as <name>.json (see experiments/efficacy/README)."""
    path = RESULTS / f"{name}.json"
    if not path.is_file():
        return {"status": "not run"}
    return {"status": "run", **json.loads(path.read_text())}


def demo_table(demo: dict) -> list[str]:
    lines = ["| seed | user | unadapted | paper | label-mean | adapted | oracle | gain / s.e. | gap closed |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for s in demo["seeds"]:
        for u in s["users"]:
            lines.append(f"| {s['seed']} | {u['user']} | {u['unadapted']:.2f} | {u['paper']:.2f} | {u['label_mean']:.2f} | {u['adapted']:.2f} | "
                         f"{u['oracle']:.2f} | {u['gain_in_se']:.1f} | {u['gap_closed']:.0%} |")
    n_users = sum(len(s["users"]) for s in demo["seeds"])
    lines += ["", f"The criterion (gain ≥ 3 s.e. of the paired difference and ≥ half the unadapted → oracle gap) per user-seed: adapted "
              f"{sum(u['gain_in_se'] >= 3 and u['gap_closed'] >= 0.5 for s in demo['seeds'] for u in s['users'])} of {n_users}, "
              f"paper {sum(s['paper_users_criterion'] for s in demo['seeds'])} of {n_users}."]
    reps = [abs(x) for s in demo["seeds"] for u in s["users"] for x in u["replicate_diff"].values() if x is not None]
    if reps:
        gains = [u["adapted"] - u["unadapted"] for s in demo["seeds"] for u in s["users"]]
        lines += ["", f"Replicates: an arm's mean over one noise draw minus the other on the same 16 starts moves by at most {max(reps):.2f} "
                  f"(median {statistics.median(reps):.2f}) over every arm, user and seed; the smallest adapted gain is {min(gains):.2f}."]
    return lines + ["", "Selected on held-out labels per seed: " + ", ".join(f"seed {s['seed']}: β {s['selected']['beta']:g}, u {s['selected']['u']:g}"
                                                                         for s in demo["seeds"]) + "."]


def real_task_lines(name: str, sec: dict) -> list[str]:
    """A real task's imitation table (the unadapted planner under each sampler setting against the data's mean
    return) and, once its control stage ran, the paired return differences of PLE against the unadapted planner."""
    if not sec["imitation"]:  # a folder of control reruns only (its imitation rows are in the checkpoint's own folder)
        lines = [f"### {name}", "", f"Dataset mean return {sec['dataset_return']:.0f}; control reruns only (no imitation stage in this folder)."]
    else:
        lines = [f"### {name}", "", f"Dataset mean return {sec['dataset_return']:.0f}; the unadapted planner (mean ± s.e. over its episodes):", "",
                 "| sampler setting | pretraining updates | episodes | return | mean length | % of the data's return | paired Δ return to noise1.0-replan4 |",
                 "|---|---:|---:|---:|---:|---:|---:|"]
    for k, v in sec["imitation"].items():
        d = v.get("minus_noise1.0-replan4_return")
        delta = "—" if d is None or d["mean"] is None else f"{d['mean']:+.0f} ± {d['se']:.0f}"
        step = "—" if v.get("checkpoint_step") is None else f"{v['checkpoint_step']:,}"
        lines.append(f"| {k} | {step} | {v['episodes']} | {v['return_mean']:.0f} ± {v['return_se']:.0f} | {v['length_mean']:.0f} | "
                     f"{v['return_mean'] / sec['dataset_return']:.0%} | {delta} |")
    if sec.get("controls"):
        lines += ["", "PLE against the unadapted planner (PT's scripted teacher, N_query 50; D4RL-normalised score, mean episode length "
                  "over the seed's episodes):", "",
                  "| guidance v | teacher seed | PLE contrastive-simplex | PLE paper | unadapted | selected β, u | mean length over the v row's seeds (c-s / paper / unadapted) |",
                  "|---|---:|---:|---:|---:|---|---|"]
        for v, c in sec["controls"].items():
            for i, s in enumerate(c["seeds"]):
                sel = sec["selected"].get(str(s)) or sec["selected"].get(s) or {}
                paper = c["ple_paper"][i]
                ln = c["mean_episode_length"]
                lines.append(f"| {v[1:]} | {s} | {c['ple'][i]:.1f} | {'n/a' if paper is None else f'{paper:.1f}'} | {c['diffuser'][i]:.1f} | "
                             f"{sel.get('beta', 'n/a')}, {sel.get('u', 'n/a')} | "
                             + " / ".join("n/a" if ln[a] is None else f"{ln[a]:.0f}" for a in ("ple", "ple_paper", "diffuser")) + " |")
        lines += [""] + [f"Paired return differences at v {v[1:]} over every (seed, episode), mean ± s.e.: " + "; ".join(
            f"{k.replace('_minus_diffuser_return', '')} − unadapted {d['mean']:+.0f} ± {d['se']:.0f}" for k, d in c["paired_return_difference"].items()) + "."
            + ("" if not c.get("paired_reward_per_step_difference") else " Reward per step (return / length of each episode): " + "; ".join(
                f"{k.replace('_minus_diffuser_reward_per_step', '')} − unadapted {d['mean']:+.2f} ± {d['se']:.2f}"
                for k, d in c["paired_reward_per_step_difference"].items()) + ".")
            for v, c in sec["controls"].items()]
    else:
        lines += ["", "Control stage (PLE against the unadapted planner): not run."]
    for run, rows in (sec.get("oracle") or {}).items():
        lines += ["", f"Fixed z closed loop ({run}: `oracle` z from the top / bottom episodes by return, an upper reference that sees returns; "
                  "`label-mean` from the teacher's labels only), the control's sampler:", "",
                  "| z | normalized | return | mean length | reward per step | paired Δ return to the unadapted noise1.0-replan4 |", "|---|---:|---:|---:|---:|---:|"]
        lines += [f"| {k} | {v['normalized_mean']:.1f} | {v['return_mean']:.0f} ± {v['return_se']:.0f} | {v['length_mean']:.0f} | "
                  + ("—" if v.get("reward_per_step_mean") is None else f"{v['reward_per_step_mean']:.2f}") + " | "
                  + ("—" if v.get("minus_unadapted_return") is None else f"{v['minus_unadapted_return']['mean']:+.0f} ± {v['minus_unadapted_return']['se']:.0f}")
                  + " |" for k, v in rows.items() if k != "prior"]
        pr = rows.get("prior")
        if pr is not None:  # oracle_ple.py --prior-draws: the data's own z, one dataset episode's per draw (no labels, no returns)
            d = pr.get("minus_unadapted_return")
            lines += ["", f"Prior planner (z = a dataset episode's f(τ_full), {pr['draws']} draws × {pr['episodes_per_draw']} starts, u 0, v 0; "
                      f"`{pr['file']}`): return {pr['return_mean']:.0f} ± {pr['return_se_over_draws']:.0f} (s.e. over draws), "
                      f"{pr['return_mean'] / sec['dataset_return']:.0%} of the data's mean return, mean length {pr['length_mean']:.0f}"
                      + ("" if d is None else f"; minus ε(∅) from the same starts ({pr['unadapted_return_mean']:.0f}) {d['mean']:+.0f} ± {d['se']:.0f}") + "."]
            if "by_drawn_episode" in pr:
                lines += [f"Its return follows the drawn episode's (correlation {pr['correlation_with_drawn_episode_return']:.2f}): " + "; ".join(
                    f"{k.replace('_', ' ')}: {g['draws']} draws, episodes {g['drawn_episode_return_mean']:.0f}, planner {g['planner_return_mean']:.0f}"
                    for k, g in pr["by_drawn_episode"].items()) + "."]
    for run, rows in (sec.get("guidance") or {}).items():
        lines += ["", f"The same z without classifier-free extrapolation ({run}: `experiments/efficacy/real_task.sh guidance`; every row from the "
                  "same start states as the unadapted one; paired differences mean ± s.e.):", "",
                  "| z | return | mean length | reward per step | paired Δ return | paired Δ reward per step |", "|---|---:|---:|---:|---:|---:|"]
        for k, v in rows.items():
            d, r = v.get("minus_diffuser_return"), v.get("minus_diffuser_reward_per_step")
            lines.append(f"| {k} | {v['return_mean']:.0f} ± {v['return_se']:.0f} | {v['length_mean']:.0f} | {v['reward_per_step_mean']:.2f} | "
                         + ("—" if d is None else f"{d['mean']:+.0f} ± {d['se']:.0f}") + " | " + ("—" if r is None else f"{r['mean']:+.2f} ± {r['se']:.2f}") + " |")
    zd = sec.get("z_distance") or {}
    if "top_to_bottom_decile" in zd and any(f"{k}_z_w_to_top_decile" in zd for k in ("contrastive", "paper")):
        lines += ["", f"Where the inverted z_w lands (teacher seed 0, {zd.get('contrastive_file', 'v 1.0')}; Euclidean in z): " + "; ".join(
            f"{k} {zd[f'{k}_z_w_to_top_decile']:.2f} from the oracle's top-decile z, {zd[f'{k}_z_w_to_bottom_decile']:.2f} from the bottom's"
            for k in ("contrastive", "paper") if f"{k}_z_w_to_top_decile" in zd) + f" (top to bottom decile: {zd['top_to_bottom_decile']:.2f})."]
        if zd.get("z_w_to_top_decile"):  # every control folder's inverted z_w
            lines += ["", "Every control's z_w to the oracle's top-decile z: " + ", ".join(f"{k} {d:.2f}" for k, d in zd["z_w_to_top_decile"].items()) + "."]
    return lines


def write_between(path: Path, name: str, lines: list[str]) -> None:
    """Replace what stands between `<!-- BEGIN {name}...-->` and `<!-- END {name} -->` in a doc (markers kept)."""
    text = path.read_text()
    begin = text.index(f"<!-- BEGIN {name}")
    begin = text.index("-->", begin) + 3
    end = text.index(f"<!-- END {name} -->")
    path.write_text(text[:begin] + "\n" + "\n".join(lines) + "\n" + text[end:])


def markdown(summary: dict) -> str:
    lines = ["# Efficacy summary (generated by experiments/efficacy/summarize.py; do not edit)", ""]
    demo = summary["demo"]
    if demo["status"] == "run":
        lines += [f"## Demo: {demo['criterion_met_seeds']} of {len(demo['seeds'])} seeds meet the criterion", ""] + demo_table(demo) + [""]
    if summary["demo_paper_u"]["status"] == "run":
        lines += paper_u_lines(summary["demo_paper_u"]) + [""]
    for k, sec in summary["real_task_folders"].items():
        if sec["status"] == "run":
            lines += real_task_lines(k, sec) + [""]
    if summary["plan_tracking"]:
        lines += ["## Plan tracking (experiments/efficacy/plan_tracking.py, replanning every step)", ""] + plan_tracking_lines(summary["plan_tracking"]) + [""]
    for k, v in summary.items():
        if isinstance(v, dict) and k != "demo" and v.get("status") == "not run":
            lines.append(f"- {k}: not run")
    return "\n".join(lines) + "\n"


def main() -> None:
    summary = {
        "format": "ple_jax.efficacy.summary/1",
        "demo": demo_section(),
        "demo_paper_u": paper_u_section(),
        "real_task_folders": {k: file_section(k) for k in REAL_TASKS},  # every result folder, newest first
        "plan_tracking": plan_tracking_section(),
        "imitation": file_section("imitation"),
        "qd-walker-people": file_section("qd-walker-people"),
    }
    summary.update(positive_controls(summary["real_task_folders"]))  # the issue's schema: per task, the result of record
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (RESULTS / "summary.md").write_text(markdown(summary))
    if summary["demo"]["status"] == "run":
        write_between(ROOT / "docs" / "RESULTS.md", "efficacy demo table",
                      demo_table(summary["demo"]) + ([""] + paper_u_lines(summary["demo_paper_u"]) if summary["demo_paper_u"]["status"] == "run" else []))
    real = [ln for k, sec in summary["real_task_folders"].items() if sec["status"] == "run" for ln in real_task_lines(k, sec) + [""]]
    if real and "<!-- BEGIN efficacy real tasks" in (ROOT / "docs" / "RESULTS.md").read_text():
        write_between(ROOT / "docs" / "RESULTS.md", "efficacy real tasks", real)
    if summary["plan_tracking"]:
        plan_tracking_figure(summary["plan_tracking"], RESULTS / "plan_tracking.png")
        if "<!-- BEGIN efficacy plan tracking" in (ROOT / "docs" / "RESULTS.md").read_text():
            write_between(ROOT / "docs" / "RESULTS.md", "efficacy plan tracking", plan_tracking_lines(summary["plan_tracking"]))
    print(markdown(summary))


if __name__ == "__main__":
    main()
