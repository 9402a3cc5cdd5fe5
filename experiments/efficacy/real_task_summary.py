"""Summarise one real task's efficacy runs (experiments/efficacy/real_task.sh) into
experiments/results/efficacy/<results folder's name>.json (e.g. hopper-medium-expert.json, hopper-medium-expert-gpu.json)
and merge its imitation rows into imitation.json.

    python experiments/efficacy/real_task_summary.py --task hopper --results experiments/results/efficacy/hopper-medium-expert
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np

from ple_jax.evaluate.results import paired_difference

ROOT = Path(__file__).resolve().parents[2]
EFF = ROOT / "experiments" / "results" / "efficacy"
IMITATION_REFERENCE = "noise1.0-replan4"  # the control stage's sampler (real_task.sh NOISE, REPLAN defaults)


def method_rows(compare_json: Path) -> dict:
    doc = json.loads(compare_json.read_text())
    return {r["method"]: r for r in doc["rows"]}, doc


def per_episode(results_json: Path, field: str) -> list | None:
    """Every episode's `field` ("returns" or "lengths") [S·E] of a compare method's results file (its one user: the
    teacher), seed-major; None when the file was not kept (runs before the control stage copied it)."""
    if not results_json.is_file():
        return None
    user = next(iter(json.loads(results_json.read_text())["users"].values()))
    return np.asarray(user[field], np.float64).ravel().tolist()


def control_section(res: Path, seeds: list[int], tag: str) -> dict:
    """PLE (contrastive-simplex and the paper's objective) against the unadapted planner for one guidance strength:
    per-seed normalized means, mean episode lengths and the paired return differences over every (seed, episode)."""
    ple, paper, diffuser, lengths = [], [], [], {"ple": [], "ple_paper": [], "diffuser": []}
    returns = {"ple": [], "ple_paper": [], "diffuser": []}
    for s in seeds:
        d, pdir = res / f"control-contrastive-seed{s}{tag}", res / f"control-paper-seed{s}{tag}"
        rows, _ = method_rows(d / "compare.json")
        prow, _ = method_rows(pdir / "compare.json") if pdir.is_dir() else ({}, None)
        ple.append(rows["ple"]["normalized_mean"])
        diffuser.append(rows["diffuser"]["normalized_mean"])
        paper.append(prow.get("ple", {}).get("normalized_mean"))
        # the same --seed in both compare calls: episode i of every arm starts from the same state
        for arm, f in (("ple", d / "ple.json"), ("diffuser", d / "diffuser.json"), ("ple_paper", pdir / "ple.json")):
            returns[arm].append(per_episode(f, "returns"))
            lengths[arm].append(per_episode(f, "lengths"))
    paired, per_step = {}, {}
    for arm in ("ple", "ple_paper"):
        pairs = [(a, b) for a, b in zip(returns[arm], returns["diffuser"]) if a is not None and b is not None]
        if pairs:
            paired[f"{arm}_minus_diffuser_return"] = paired_difference(sum((a for a, _ in pairs), []), sum((b for _, b in pairs), []))
        # reward per step of each episode (return / length): what the planner does while it stands, apart from how long
        rate = lambda r, l: [x / max(n, 1.0) for x, n in zip(r, l)]
        quads = [(rate(a, la), rate(b, lb)) for a, b, la, lb in zip(returns[arm], returns["diffuser"], lengths[arm], lengths["diffuser"])
                 if None not in (a, b, la, lb)]
        if quads:
            per_step[f"{arm}_minus_diffuser_reward_per_step"] = paired_difference(sum((a for a, _ in quads), []), sum((b for _, b in quads), []))
    mean_length = {arm: (statistics.mean(x for l in v if l is not None for x in l) if any(l is not None for l in v) else None) for arm, v in lengths.items()}
    return {"seeds": seeds, "ple": ple, "ple_paper": paper, "diffuser": diffuser,
            "ple_minus_diffuser": (statistics.mean(ple) - statistics.mean(diffuser)) if ple else None,
            "paired_return_difference": paired,  # mean ± s.e. over every (seed, episode), pooled over the seeds
            "paired_reward_per_step_difference": per_step,  # the same pairs, each episode's return / its length
            "mean_episode_length": mean_length}


def prior_row(d: Path) -> dict | None:
    """The prior planner of an oracle folder (oracle_ple.py --prior-draws: users prior-00 … each a dataset
    episode's z, evaluated from the same starts as prior-unadapted.json, ε(∅)): the mean over draws × starts and, per
    draw, its mean over the starts minus ε(∅)'s over the same starts (s.e. over the draws); None without prior-results.json."""
    f, base = d / "prior-results.json", d / "prior-unadapted.json"
    if not f.is_file():
        return None
    users = json.loads(f.read_text())["users"]
    ret = np.stack([np.asarray(u["returns"], np.float64).ravel() for u in users.values()])  # [draws, E]
    length = np.stack([np.asarray(u["lengths"], np.float64).ravel() for u in users.values()])
    row = {"file": str(f.relative_to(ROOT)), "draws": int(ret.shape[0]), "episodes_per_draw": int(ret.shape[1]),
           "return_mean": float(ret.mean()), "return_se_over_draws": float(ret.mean(1).std(ddof=1) / np.sqrt(ret.shape[0])),
           "length_mean": float(length.mean()), "reward_per_step_mean": float((ret / np.maximum(length, 1.0)).mean()),
           "normalized_mean": float(np.mean([u["normalized_mean"] for u in users.values()]))}
    meta = json.loads((d / "prior.json").read_text())["adapt"] if (d / "prior.json").is_file() else {}
    if "episode_returns" in meta:  # does the planner follow the drawn episode? its return under that z against the episode's own
        own, mine = np.asarray(meta["episode_returns"], np.float64), ret.mean(1)
        hi = own > meta["dataset_return_median"]
        row["correlation_with_drawn_episode_return"] = float(np.corrcoef(own, mine)[0, 1])
        row["by_drawn_episode"] = {k: {"draws": int(m.sum()), "drawn_episode_return_mean": float(own[m].mean()), "planner_return_mean": float(mine[m].mean())}
                                   for k, m in (("above_data_median", hi), ("below_data_median", ~hi)) if m.any()}
    if base.is_file():
        b = np.asarray(next(iter(json.loads(base.read_text())["users"].values()))["returns"], np.float64).ravel()
        row["unadapted_file"] = str(base.relative_to(ROOT))
        row["unadapted_return_mean"] = float(b.mean())
        if b.size == ret.shape[1]:  # per draw: its mean over the starts minus ε(∅)'s over the same starts (s.e. over draws)
            row["minus_unadapted_return"] = paired_difference(ret.mean(1).tolist(), [float(b.mean())] * ret.shape[0])
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--results", required=True, type=Path)
    ap.add_argument("--command", default=None, help="the command that wrote the folder's control files (real_task.sh passes its own)")
    ap.add_argument("--report-v", default="1.0", help="the guidance strength whose control is the task's reported PLE row "
                    "(real_task.sh's V; default 1.0, the script's default; another v only when its control was the one run)")
    ap.add_argument("--oracle", type=Path, default=None, help="the oracle.json the inverted z are measured against (default: "
                    "the folder's own oracle-seed0*/oracle.json; another folder's when the control reran on the same checkpoint)")
    a = ap.parse_args()
    res = a.results.resolve()
    name = res.name  # <task>-medium-expert, or a variant's folder beside it (…-gpu)
    info = json.loads((res / "data_info.json").read_text()) if (res / "data_info.json").is_file() else {}
    dataset_return = info.get("return_mean", info.get("mean_return"))
    # imitation: every sampler setting of the unadapted planner, each paired with the reference setting (the same
    # evaluation seeds, so episode i of both starts from the same state)
    imitation = {}
    ref_file = res / "imitation" / f"{IMITATION_REFERENCE}.json"
    ref = json.loads(ref_file.read_text()) if ref_file.is_file() else None
    ref_returns = [] if ref is None else np.asarray(next(iter(ref["users"].values()))["returns"], np.float64).ravel().tolist()
    for f in sorted((res / "imitation").glob("*.json")):
        doc = json.loads(f.read_text())
        user = next(iter(doc["users"].values()))
        imitation[f.stem] = {"file": str(f.relative_to(ROOT)), "normalized_score": doc["summary"]["normalized_mean"],
                             "return_mean": doc["summary"]["return_mean"], "return_se": doc["summary"]["return_se"],
                             "length_mean": user["length_mean"], "episodes": doc["summary"]["episodes"],
                             "checkpoint_step": doc["config"].get("checkpoint_step")}
        if ref is not None and f != ref_file and doc["seeds"] == ref["seeds"] and doc["summary"]["episodes"] == ref["summary"]["episodes"]:
            mine = np.asarray(user["returns"], np.float64).ravel().tolist()
            imitation[f.stem][f"minus_{IMITATION_REFERENCE}_return"] = paired_difference(mine, ref_returns)
    controls = {}
    for d in sorted(res.glob("control-contrastive-seed*")):  # control-contrastive-seed<S>[-v<V>]
        seed, _, v = d.name.rsplit("seed", 1)[1].partition("-v")
        controls.setdefault(v or "1.0", []).append(int(seed))
    sections = {f"v{v}": control_section(res, seeds, "" if v == "1.0" else f"-v{v}") for v, seeds in sorted(controls.items())}
    report_v = a.report_v  # as the folders spell it (control-…-v<V>, V as given to real_task.sh), "1.0" for no suffix
    default = sections.get(f"v{report_v}", control_section(res, [], ""))
    # the oracle stage: z from the top / bottom episodes by return, and the teacher's label-mean, closed loop
    oracle = {}
    for d in sorted(res.glob("oracle-seed*")):
        prior = prior_row(d)
        if prior is not None:
            oracle.setdefault(d.name, {})["prior"] = prior
        for f in sorted(d.glob("*-results.json")):
            if f.stem == "prior-results":
                continue
            doc = json.loads(f.read_text())
            for user, u in doc["users"].items():
                rate = np.asarray(u["returns"], np.float64).ravel() / np.maximum(np.asarray(u["lengths"], np.float64).ravel(), 1.0)
                oracle.setdefault(d.name, {})[f"{f.stem.removesuffix('-results')}:{user}"] = {
                    "normalized_mean": u["normalized_mean"], "return_mean": u["return_mean"], "return_se": u["return_se"],
                    "reward_per_step_mean": float(rate.mean()),
                    "length_mean": u["length_mean"], "file": str(f.relative_to(ROOT))}
                # paired with the unadapted planner's reference file when it ran from the same starts (same seeds, episodes)
                if ref is not None and doc["seeds"] == ref["seeds"] and len(ref_returns) == rate.size:
                    oracle[d.name][f"{f.stem.removesuffix('-results')}:{user}"]["minus_unadapted_return"] = paired_difference(
                        np.asarray(u["returns"], np.float64).ravel().tolist(), ref_returns)
    # real_task.sh's guidance stage: the same PLE files at other guidance weights (u, v), each paired with the unadapted planner
    # evaluated in the same folder from the same starts
    guidance = {}
    for d in sorted(res.glob("guidance-*-seed*")):
        base_file = d / "diffuser.json"
        if not base_file.is_file():
            continue
        base = next(iter(json.loads(base_file.read_text())["users"].values()))
        b_ret, b_len = (np.asarray(base[k], np.float64).ravel() for k in ("returns", "lengths"))
        rows = {}
        for f in sorted(d.glob("*.json")):
            doc = json.loads(f.read_text())
            for user, u in doc["users"].items():
                ret, ln = (np.asarray(u[k], np.float64).ravel() for k in ("returns", "lengths"))
                row = {"file": str(f.relative_to(ROOT)), "return_mean": float(ret.mean()), "return_se": u["return_se"],
                       "length_mean": float(ln.mean()), "reward_per_step_mean": float((ret / np.maximum(ln, 1)).mean())}
                if f != base_file and ret.shape == b_ret.shape:
                    row["minus_diffuser_return"] = paired_difference(ret.tolist(), b_ret.tolist())
                    row["minus_diffuser_reward_per_step"] = paired_difference((ret / np.maximum(ln, 1)).tolist(), (b_ret / np.maximum(b_len, 1)).tolist())
                rows[f.stem if f.stem == "diffuser" else f"{f.stem}:{user}"] = row
        guidance[d.name] = rows
    # how far each inverted z_w lands from the oracle's (the top-decile episodes' mean embedding) and from the bottom's
    z_distance = {}
    orc = a.oracle.resolve() if a.oracle else next(
        (d / "oracle.json" for d in sorted(res.glob("oracle-seed0*")) if (d / "oracle.json").is_file()), res / "oracle-seed0" / "oracle.json")
    if orc.is_file():
        z_distance["oracle_file"] = str(orc.relative_to(ROOT))
        o = json.loads(orc.read_text())["users"]["top-decile"]
        top, bottom = np.asarray(o["z_w"]), np.asarray(o["z_l"])
        z_distance["top_to_bottom_decile"] = float(np.linalg.norm(top - bottom))
        for k in ("contrastive", "paper"):
            f = next((d / "adapted-ple.json" for d in sorted(res.glob(f"control-{k}-seed0*")) if (d / "adapted-ple.json").is_file()),
                     res / f"control-{k}-seed0" / "adapted-ple.json")  # the default v's folder first (no -v suffix sorts first)
            if f.is_file():
                z_distance[f"{k}_file"] = str(f.relative_to(ROOT))
                z = np.asarray(next(iter(json.loads(f.read_text())["users"].values()))["z_w"])
                z_distance[f"{k}_z_w_to_top_decile"] = float(np.linalg.norm(z - top))
                z_distance[f"{k}_z_w_to_bottom_decile"] = float(np.linalg.norm(z - bottom))
        # every control folder's inverted z_w: {"contrastive-seed1-v0": distance to the top decile, ...}
        z_distance["z_w_to_top_decile"] = {
            d.name.removeprefix("control-"): float(np.linalg.norm(np.asarray(next(iter(json.loads((d / "adapted-ple.json").read_text())["users"].values()))["z_w"]) - top))
            for d in sorted(res.glob("control-*-seed*")) if (d / "adapted-ple.json").is_file()}
    out = {
        "task": name,
        "oracle": oracle,
        "guidance": guidance,
        "z_distance": z_distance,
        "reported_v": report_v,
        **default,  # the control at the reported guidance v (--report-v; the script's default 1.0)
        "selected": {s: json.loads((res / f"select-seed{s}.json").read_text())["best"] for s in default["seeds"] if (res / f"select-seed{s}.json").is_file()},
        "controls": sections,  # every guidance strength v run: {"v1.0": ..., "v0.2": ...}
        "dataset_return": dataset_return,
        "imitation": imitation,
        "command": a.command or f"TASK={a.task} experiments/efficacy/real_task.sh data pretrain imitation select control summary",
    }
    (EFF / f"{name}.json").write_text(json.dumps(out, indent=1) + "\n")
    imit_path = EFF / "imitation.json"
    if imitation:  # a folder of control reruns only (no imitation stage) adds nothing there
        imit = json.loads(imit_path.read_text()) if imit_path.is_file() else {}
        imit[name] = {"dataset_return": dataset_return, "unadapted_return": {k: v["return_mean"] for k, v in imitation.items()}, "settings": imitation}
        imit_path.write_text(json.dumps(imit, indent=1) + "\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
