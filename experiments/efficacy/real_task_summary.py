"""Summarise one real task's efficacy runs (experiments/efficacy/real_task.sh) into
experiments/results/efficacy/<task>-medium-expert.json and merge its imitation rows into imitation.json.

    python experiments/efficacy/real_task_summary.py --task hopper --results experiments/results/efficacy/hopper-medium-expert
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EFF = ROOT / "experiments" / "results" / "efficacy"


def method_rows(compare_json: Path) -> dict:
    doc = json.loads(compare_json.read_text())
    return {r["method"]: r for r in doc["rows"]}, doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--results", required=True, type=Path)
    a = ap.parse_args()
    res = a.results
    name = f"{a.task}-medium-expert"
    info = json.loads((res / "data_info.json").read_text()) if (res / "data_info.json").is_file() else {}
    dataset_return = info.get("return_mean", info.get("mean_return"))
    # imitation: every sampler setting of the unadapted planner
    imitation = {}
    for f in sorted((res / "imitation").glob("*.json")):
        doc = json.loads(f.read_text())
        user = next(iter(doc["users"].values()))
        imitation[f.stem] = {"file": str(f.relative_to(ROOT)), "normalized_score": doc["summary"]["normalized_mean"],
                             "return_mean": doc["summary"]["return_mean"], "return_se": doc["summary"]["return_se"],
                             "length_mean": user["length_mean"], "episodes": doc["summary"]["episodes"]}
    ple, paper, diffuser, seeds = [], [], [], []
    for d in sorted(res.glob("control-contrastive-seed*")):
        s = int(d.name.rsplit("seed", 1)[1])
        rows, doc = method_rows(d / "compare.json")
        prow, _ = method_rows(res / f"control-paper-seed{s}" / "compare.json") if (res / f"control-paper-seed{s}").is_dir() else ({}, None)
        seeds.append(s)
        ple.append(rows["ple"]["normalized_mean"])
        diffuser.append(rows["diffuser"]["normalized_mean"])
        paper.append(prow.get("ple", {}).get("normalized_mean"))
    out = {
        "task": name,
        "seeds": seeds,
        "ple": ple,  # the contrastive-simplex extension
        "ple_paper": paper,  # the paper's objective (reference)
        "diffuser": diffuser,
        "selected": {s: json.loads((res / f"select-seed{s}.json").read_text())["best"] for s in seeds if (res / f"select-seed{s}.json").is_file()},
        "ple_minus_diffuser": (statistics.mean(ple) - statistics.mean(diffuser)) if ple else None,
        "dataset_return": dataset_return,
        "imitation": imitation,
        "command": f"TASK={a.task} experiments/efficacy/real_task.sh data pretrain imitation select control summary",
    }
    (EFF / f"{name}.json").write_text(json.dumps(out, indent=1) + "\n")
    imit_path = EFF / "imitation.json"
    imit = json.loads(imit_path.read_text()) if imit_path.is_file() else {}
    imit[name] = {"dataset_return": dataset_return, "unadapted_return": {k: v["return_mean"] for k, v in imitation.items()}, "settings": imitation}
    imit_path.write_text(json.dumps(imit, indent=1) + "\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
