"""Rebuild benchmarks/results/speed.json from the committed GPU benchmark files: one entry per target of the
paper-table speed work (pretraining, inversion, evaluation and the table's cost estimate), each with its device,
date, command and source file. Nothing is typed by hand; a target with no measurement says so.

    python benchmarks/speed_summary.py            # writes benchmarks/results/speed.json and prints it

Sources (newest kept when several files measure the same thing):
  pretraining   benchmarks/results/*/pretrain_scale.json (benchmarks/pretrain_scale.py: throughput and held-out quality)
                and benchmarks/results/*/log.txt lines "[lowering] pretrain <model> batch <B>: einsum <x>, xla <y> steps/s"
                of benchmarks/gpu_side_by_side.sh (the same folder's gpu.txt names the card, its adapt_gpu.json the date)
  inversion     adapt_gpu.json rows at U = 1024 (benchmarks/adapt_gpu.py): seconds at the paper's N_adapt 5000
  evaluation    rollout_gpu.json / rollout_*.json (benchmarks/rollout_gpu.py): the vectorised Hopper rollout
"""

from __future__ import annotations

import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PAPER_SEGMENTS = 1_000_000 * 32  # the paper's pretraining: 10^6 updates at batch 32
TABLE = {"datasets": 6, "methods": 6, "n_query": 4, "seeds": 5, "episodes": 100, "steps": 1000}
TARGETS = {"pretrain_segments_per_s": 200_000, "pretrain_paper_budget_s": 180, "inversion_1024_users_s": 120,
           "eval_env_steps_per_s": 50_000, "eval_100x1000_s": 30, "table_estimate_gpu_min": 60}
LOWERING = re.compile(r"\[lowering\] pretrain (\w+) batch (\d+): einsum ([\d.]+), xla ([\d.]+) steps/s")
SIDE_BY_SIDE = "experiments/on_device.sh benchmarks/gpu_side_by_side.sh $OUT"  # the script that writes those logs


def rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


def gpu_docs(name: str) -> list[tuple[Path, dict]]:
    """Every committed benchmark JSON named `name` that ran on a GPU."""
    out = []
    for f in sorted(RESULTS.rglob(name)):
        doc = json.loads(f.read_text())
        if (doc.get("machine") or {}).get("backend") == "gpu":
            out.append((f, doc))
    return out


def pretraining() -> dict | None:
    """The best segments/s (batch × steps/s, either conv lowering) of any side-by-side log, compare-cell model."""
    best = None
    for log in sorted(RESULTS.rglob("log.txt")):
        for model, batch, einsum, xla in LOWERING.findall(log.read_text()):
            if model != "cell":
                continue
            steps, lowering = max((float(einsum), "einsum"), (float(xla), "xla"))
            row = {"value": int(batch) * steps, "batch": int(batch), "steps_per_s": steps, "lowering": lowering, "source": rel(log)}
            if best is None or row["value"] > best["value"]:
                best = row
    scaled = scale_rows()
    if scaled and (best is None or scaled["value"] > best["value"]):
        return scaled
    if best is None:
        return None
    folder = ROOT / Path(best["source"]).parent
    card = (folder / "gpu.txt").read_text().split(":")[1].split("(")[0].strip() if (folder / "gpu.txt").is_file() else None
    dated = next((json.loads(f.read_text())["machine"]["date_utc"] for f in sorted(folder.rglob("*.json"))), None)
    return {**best, "device": card, "date": dated, "command": SIDE_BY_SIDE, "unit": "segments/s"}


def scale_rows() -> dict | None:
    """The best segments/s of any GPU pretrain_scale.json (benchmarks/pretrain_scale.py, compare-cell model), with
    whether its (batch, dtype) kept the held-out loss within 2 % of batch 32 float32 at equal segments (None: not
    measured in that file)."""
    best = None
    for f, d in gpu_docs("pretrain_scale.json"):
        if d["model"]["name"] != "cell":
            continue
        quality = {(r["batch"], r["dtype"]): r.get("within_2_percent") for r in (d.get("quality") or {}).values()}
        for r in (d.get("throughput") or {}).values():
            row = {"value": r["segments_per_s"], "batch": r["batch"], "steps_per_s": r["steps_per_s"], "dtype": r["dtype"],
                   "quality_within_2_percent": quality.get((r["batch"], r["dtype"])), "device": d.get("device_kind"),
                   "date": d["machine"]["date_utc"], "command": d["command"], "source": rel(f), "unit": "segments/s"}
            if best is None or row["value"] > best["value"]:
                best = row
    return best


def inversion() -> dict | None:
    """Seconds for 1024 users at N_adapt 5000, the fastest U = 1024 row of any adapt_gpu.json."""
    rows = [(r["seconds_for_paper_n_adapt"], r, f, d) for f, d in gpu_docs("adapt_gpu.json") + gpu_docs("adapt_b32.json")
            for r in d["table"] if r["users"] == 1024 and r.get("seconds_for_paper_n_adapt")]
    if not rows:
        return None
    s, r, f, d = min(rows, key=lambda x: x[0])
    return {"value": s, "unit": "s", "variant": r["variant"], "segments_per_user_per_step": d["setting"]["segments_per_user_per_step"],
            "extrapolated_from_timed_steps": True, "device": d.get("device_kind"), "date": d["machine"]["date_utc"],
            "command": d["command"], "source": rel(f)}


def evaluation() -> tuple[dict | None, dict | None]:
    """(env steps/s, seconds for 100 episodes × 1000 steps) of the fastest vectorised rollout file."""
    rows = [(d["vectorised"]["env_steps_per_s"], f, d) for name in ("rollout_gpu.json", "rollout_*.json") for f, d in gpu_docs(name)]
    if not rows:
        return None, None
    rate, f, d = max(rows, key=lambda x: x[0])
    c = d["config"]
    base = {"episodes": c["episodes"], "steps": c["steps"], "replan_every": c["replan_every"], "ddim_steps": c["sampling_steps"],
            "device": d["machine"].get("device_kind"), "date": d["machine"]["date_utc"], "command": d["command"], "source": rel(f)}
    # the latency floor of the 100-episode case: every episode step that replans runs its DDIM steps one after another
    # (one stacked guided U-Net call each), so run_s / sequential calls bounds the time of one call from above
    calls = c["steps"] // c["replan_every"] * c["sampling_steps"]
    floor = {"sequential_unet_calls": calls, "ms_per_sequential_call": 1e3 * d["vectorised"]["run_s"] / calls,
             "ms_per_call_for_target": 1e3 * TARGETS["eval_100x1000_s"] / calls}
    return ({"value": rate, "unit": "env steps/s", **base},
            {"value": d["vectorised"]["run_s"], "unit": "s", "compile_s": d["vectorised"]["compile"]["total_s"], "latency_floor": floor, **base})


def table_estimate(pre: dict | None, inv: dict | None, ev: dict | None) -> dict | None:
    """GPU minutes for the whole table from the rates above: per dataset one pretraining at the paper's budget, one
    inversion per (N_query, seed) at the 1024-user throughput (PLE only: the other methods' costs are not measured
    here), and every episode at the measured rollout rate."""
    if pre is None or inv is None or ev is None:
        return None
    t = TABLE
    pre_s = PAPER_SEGMENTS / pre["value"]
    inv_s = t["n_query"] * t["seeds"] * inv["value"] / 1024
    episodes = t["methods"] * t["n_query"] * t["seeds"] * t["episodes"]
    eval_s = episodes * t["steps"] / ev["value"]
    per = {"pretrain_min": pre_s / 60, "inversion_min": inv_s / 60, "evaluation_min": eval_s / 60}
    return {"value": t["datasets"] * sum(per.values()), "unit": "GPU min", "per_dataset": per, "table": t,
            "covers": "PLE's pretraining, inversion and evaluation; not the baselines' training (PT+IQL, DPO, LoRA)",
            "from": ["pretrain_segments_per_s", "inversion_1024_users_s", "eval_env_steps_per_s"]}


def main() -> dict:
    pre = pretraining()
    inv = inversion()
    ev_rate, ev_time = evaluation()
    budget = None if pre is None else {"value": PAPER_SEGMENTS / pre["value"], "unit": "s", "segments": PAPER_SEGMENTS,
                                      **{k: pre[k] for k in ("device", "date", "command", "source")}, "from": "pretrain_segments_per_s"}
    entries = {"pretrain_segments_per_s": pre, "pretrain_paper_budget_s": budget, "inversion_1024_users_s": inv,
               "eval_env_steps_per_s": ev_rate, "eval_100x1000_s": ev_time, "table_estimate_gpu_min": table_estimate(pre, inv, ev_rate)}
    out = {"format": "ple_jax.speed/1", "written_by": "python benchmarks/speed_summary.py", "targets": {}}
    for k, e in entries.items():
        goal = TARGETS[k]
        higher = k.endswith("_per_s")
        met = None if e is None else (e["value"] >= goal if higher else e["value"] <= goal)
        if met and e.get("quality_within_2_percent") is False:
            met = False  # fast, but the held-out loss did not hold
        out["targets"][k] = {"target": goal, "direction": ">=" if higher else "<=", "met": met, **(e or {"status": "not measured"})}
    (RESULTS / "speed.json").write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=1))
