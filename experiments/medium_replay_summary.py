"""The medium run behind a task's medium-replay: its learning curve, the replay buffer it wrote (D4RL's form) and
the snapshot-rollout build of `ple-jax data build <task>-medium-replay` side by side with D4RL's counts, as
summary.json and curve.png in --out.

    python experiments/medium_replay_summary.py --run experiments/behavior_policies/hopper-medium \
        --replay runs/medium/hopper-medium-replay-buffer.hdf5 --rollouts runs/data31/hopper-medium-replay.hdf5 \
        --out experiments/results/medium-replay-hopper
"""

import argparse
import json
from pathlib import Path

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ple_jax.behavior import read_index  # noqa: E402
from ple_jax.data.build import D4RL_EPISODES, D4RL_TRANSITIONS  # noqa: E402


def episode_stats(path: Path) -> dict:
    """Episodes of a D4RL-layout file split at terminals | timeouts: count, lengths, return quantiles [E]."""
    with h5py.File(path, "r") as f:
        r, end = f["rewards"][()], f["terminals"][()] | f["timeouts"][()]
        terminated = int(f["terminals"][()].sum())
    stops = np.flatnonzero(end)
    if stops.size == 0 or stops[-1] != r.size - 1:  # a last, cut episode
        stops = np.append(stops, r.size - 1)
    starts = np.r_[0, stops[:-1] + 1]
    returns = np.add.reduceat(r.astype(np.float64), starts)
    lengths = stops - starts + 1
    q = [0, 10, 25, 50, 75, 90, 100]
    return {"file": str(path), "transitions": int(r.size), "episodes": int(starts.size), "terminated": terminated,
            "length_mean": float(lengths.mean()), "return_mean": float(returns.mean()), "return_std": float(returns.std()),
            "return_quantiles": dict(zip([f"p{x}" for x in q], np.percentile(returns, q).round(1).tolist())), "_returns": returns}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True, help="the committed medium run (index.json + snapshots)")
    p.add_argument("--replay", type=Path, help="its replay buffer (train_behavior.py --replay-out)")
    p.add_argument("--rollouts", type=Path, help="ple-jax data build <task>-medium-replay from the committed run")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    index = read_index(a.run)
    name = f"{index['task']}-medium-replay"
    sources = {k: episode_stats(f) for k, f in (("replay_buffer", a.replay), ("snapshot_rollouts", a.rollouts)) if f is not None and f.is_file()}
    curve = [(e["env_steps"], e["eval_return"]) for e in index["curve"]]
    medium = next(r for r in index["snapshots"] if r["name"] == index["labels"]["medium"])
    doc = {"task": index["task"], "run": str(a.run), "device": index.get("device"), "wall_s": index.get("wall_s"),
           "medium": {"snapshot": medium["name"], "env_steps": medium["env_steps"], "eval_return": medium["eval_return"],
                      "eval_length": medium.get("eval_length"), "medium_return_target": index.get("medium_return")},
           "snapshots_up_to_medium": len(index["snapshots"]), "curve": [{"env_steps": s, "eval_return": r} for s, r in curve],
           "d4rl": {"transitions": D4RL_TRANSITIONS[name], "episodes": D4RL_EPISODES[name],
                    "length_mean": D4RL_TRANSITIONS[name] / D4RL_EPISODES[name]},
           **{k: {kk: vv for kk, vv in v.items() if kk != "_returns"} for k, v in sources.items()}}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "summary.json").write_text(json.dumps(doc, indent=1) + "\n")
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax.plot(*zip(*curve), "o-", ms=3)
    ax.axvline(medium["env_steps"], color="k", ls=":", label=f"medium ({medium['name']})")
    if index.get("medium_return"):
        ax.axhline(index["medium_return"], color="grey", ls="--", lw=0.8, label="target: 1/3 of the expert run's best")
    ax.set(xlabel="env steps", ylabel="eval return (deterministic)", title=f"{index['task']} medium run")
    ax.legend(fontsize=7)
    for k, v in sources.items():
        bx.hist(v["_returns"], bins=40, alpha=0.5, label=f"{k.replace('_', ' ')}: {v['episodes']} episodes")
    bx.set(xlabel="episode return", ylabel="episodes", title=f"{name} episode returns\n(D4RL: {D4RL_EPISODES[name]} episodes)")
    bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(a.out / "curve.png", dpi=120)
    print(json.dumps({k: v for k, v in doc.items() if k != "curve"}, indent=1))


if __name__ == "__main__":
    main()
