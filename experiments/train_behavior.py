"""Train SAC behaviour policies on one MJX task and keep a snapshot at every evaluation; resumable.

    python experiments/train_behavior.py --task hopper --steps 2000000 --out runs/behavior/hopper
    python experiments/train_behavior.py --task hopper --steps 3000000 --num-evals 31 --max-wall-s 400 --out DIR --resume
        # stops after the last epoch that fits 400 s; the same command again continues from DIR/.resume
    python experiments/train_behavior.py --task hopper --steps 300000 --num-evals 31 --out DIR-medium \
        --medium-of experiments/behavior_policies/hopper   # D4RL's medium run: labels 'medium' at 1/3 of that expert
    python experiments/train_behavior.py ... --medium-of experiments/behavior_policies/hopper --replay-out data/hopper-medium-replay-buffer.hdf5
        # and its replay buffer up to 'medium' as a dataset (D4RL's medium-replay; ple_jax.data.replay)
    python experiments/train_behavior.py --task hopper --steps 600000 --num-evals 25 --num-envs 32 --batch-size 256 \
        --grad-updates-per-step 16 --num-eval-envs 8 --max-wall-s 1500 --out ...      # a CPU-sized run

Defaults are SACConfig(**get_task(task).behavior) (the brax recipe with the task's overrides, ple_jax.tasks); the logic lives in ple_jax.behavior.train_behavior.
"""

from __future__ import annotations

import argparse
import json

from ple_jax.behavior import SACConfig, medium_target_of, train_behavior
from ple_jax.data.replay import save_replay
from ple_jax.tasks import dataset_tasks, get_task


def _line(task: str, e: dict) -> str:
    std = f" ± {e['eval_return_std']:.0f}" if e["eval_return_std"] is not None else ""
    sps = f"  sps {e['sps']:.0f}" if e["sps"] is not None else ""
    snap = f"  [{e['snapshot']}]" if e["snapshot"] else ""
    return f"{task}  steps {e['env_steps']:>9d}  return {e['eval_return']:8.1f}{std}  len {e['eval_length']:6.1f}  wall {e['wall_s']:7.1f}s{sps}{snap}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, choices=sorted(dataset_tasks()))
    p.add_argument("--out", required=True, help="new or empty directory for index.json and snapshots")
    p.add_argument("--steps", type=int, help="env steps (num_timesteps); default: the recipe's")
    p.add_argument("--num-evals", type=int, help="evaluations incl. the one before training; one snapshot each after it")
    p.add_argument("--max-wall-s", type=float, help="stop at the last evaluation that fits this wall-clock budget")
    p.add_argument("--seed", type=int)
    p.add_argument("--num-envs", type=int)
    p.add_argument("--num-eval-envs", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--grad-updates-per-step", type=int)
    p.add_argument("--resume", action="store_true", help="continue the run in --out if there is one (same settings but --max-wall-s)")
    p.add_argument("--resume-dir", help="training-state checkpoints (default OUT/.resume)")
    p.add_argument("--no-replay-checkpoint", action="store_true", help="checkpoint the learner only (a resume refills the buffer)")
    p.add_argument("--replay-out", help="also write the replay buffer up to the 'medium' snapshot as a D4RL-layout file "
                   "(D4RL's medium-replay; the buffer is sized to hold every step of the run, written when the run is done)")
    p.add_argument("--medium-of", help="an expert run: label 'medium' the snapshot closest to 1/3 of its best eval return "
                   "(a separate early run for the medium and medium-replay datasets, as D4RL's)")
    args = p.parse_args()
    overrides = {"num_timesteps": args.steps, "num_evals": args.num_evals, "max_wall_s": args.max_wall_s, "seed": args.seed,
                 "num_envs": args.num_envs, "num_eval_envs": args.num_eval_envs, "batch_size": args.batch_size,
                 "grad_updates_per_step": args.grad_updates_per_step}
    cfg = SACConfig(**get_task(args.task).behavior).replace(**{k: v for k, v in overrides.items() if v is not None})
    run = train_behavior(args.task, cfg, args.out, progress=lambda e: print(_line(args.task, e), flush=True), resume=args.resume,
                         resume_dir=args.resume_dir, save_replay=not args.no_replay_checkpoint,
                         medium_return=None if args.medium_of is None else medium_target_of(args.medium_of, cfg.medium_fraction),
                         keep_replay=args.replay_out is not None)
    if args.replay_out is not None and run.transitions is not None:
        print(json.dumps({"replay": args.replay_out, **save_replay(args.replay_out, run)}))
    print(json.dumps({"status": run.index["status"], "labels": run.index["labels"], "wall_s": run.index.get("wall_s"),
                      "resumes": run.index.get("resumes", [])}))


if __name__ == "__main__":
    main()
