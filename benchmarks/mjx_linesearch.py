"""MJX's line-search cap on the gymnasium tasks: same trajectories at cap 8 as at MuJoCo's 50, and how much faster.

MJX runs the Newton solver's line search as a fixed-length `lax.scan` whose finished iterations are no-ops; under
vmap every one of `ls_iterations` executes (envs/locomotion.py, "Line search"). For each task and cap this
measures, under the committed SAC behaviour policy (stochastic actions, fresh resets, `--envs` envs):

- teacher-forced: at every step of a reference rollout (cap 50), one physics step from the *same* full state
  (warm start included) and action with each cap; fraction of env steps bitwise equal, max |dqpos|, |dqvel|;
- free-running: a rollout per cap from the same initial states and action keys; first step where it leaves
  the reference (bitwise), max |dqpos| before the first termination;
- speed: a jitted `--time-steps`-step rollout of `--time-envs` envs per cap, compiled once, median of
  `--repeats` runs, all caps in this process (ratios are the result; absolute times are this machine's).

    .venv/bin/python benchmarks/mjx_linesearch.py                  # all three tasks, caps 50, 8, 4
    .venv/bin/python benchmarks/mjx_linesearch.py --quick          # walker2d, few envs and steps
    python3 benchmarks/mjx_linesearch.py --time-envs 1024 --out-dir benchmarks/results/h100-s9   # GPU
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import REPO, write_result
from ple_jax.behavior import load_snapshot, make_policy_fn
from ple_jax.envs import FreshAutoResetWrapper, make_env


def _policy(task: str):
    snap = load_snapshot(REPO / "experiments" / "behavior_policies" / task, "expert")
    act = make_policy_fn(snap.network, deterministic=False)
    return lambda obs, key: act(snap.params, obs, key)


def accuracy(task: str, caps: list[int], envs: int, steps: int, seed: int) -> dict:
    """Teacher-forced and free-running agreement of every cap with caps[0] (the reference)."""
    policy = _policy(task)
    ref_env = make_env(task, ls_iterations=caps[0])
    variants = [make_env(task, ls_iterations=c) for c in caps[1:]]
    wrapped = FreshAutoResetWrapper(ref_env)
    init = jax.vmap(wrapped.reset)(jax.random.split(jax.random.PRNGKey(seed), envs))
    act_key = jax.random.PRNGKey(seed + 1)

    @jax.jit
    def teacher_forced(state):
        def body(state, t):
            action = policy(state.obs, jax.random.fold_in(act_key, t))  # [B, A]
            ref = jax.vmap(ref_env.physics_step)(state.pipeline_state, action)
            diffs = []
            for env in variants:
                d = jax.vmap(env.physics_step)(state.pipeline_state, action)
                dq = jnp.abs(d.qpos - ref.qpos).max(-1)
                dv = jnp.abs(d.qvel - ref.qvel).max(-1)
                diffs.append(jnp.stack([dq, dv]))
            return jax.vmap(wrapped.step)(state, action), jnp.stack(diffs)  # [V, 2, B]
        return jax.lax.scan(body, state, jnp.arange(steps))[1]  # [T, V, 2, B]

    def free_run(env):
        w = FreshAutoResetWrapper(env)

        @jax.jit
        def run(state):
            def body(state, t):
                nxt = jax.vmap(w.step)(state, policy(state.obs, jax.random.fold_in(act_key, t)))
                return nxt, (nxt.pipeline_state.qpos, nxt.done)
            return jax.lax.scan(body, state, jnp.arange(steps))[1]
        return [np.asarray(x) for x in run(init)]

    tf = np.asarray(teacher_forced(init))
    ref_q, ref_done = free_run(ref_env)
    first_episode = np.cumsum(ref_done, 0) == 0  # [T, B] before the reference's first termination, incl. it
    out = {}
    for i, (cap, env) in enumerate(zip(caps[1:], variants)):
        q, done = free_run(env)
        dq = np.abs(q - ref_q).max(-1)  # [T, B]
        left = np.where((dq > 0).any(0), (dq > 0).argmax(0), steps)  # first step each env differs, or T
        out[str(cap)] = {
            "teacher_forced": {
                "env_steps": int(tf.shape[0] * tf.shape[-1]),
                "bitwise_equal_fraction": float(((tf[:, i, 0] == 0) & (tf[:, i, 1] == 0)).mean()),
                "max_abs_dqpos": float(tf[:, i, 0].max()),
                "max_abs_dqvel": float(tf[:, i, 1].max()),
            },
            "free_running": {
                "envs_bitwise_equal_all_steps": int((left == steps).sum()),
                "first_differing_step_min": int(left.min()),
                "max_abs_dqpos_first_episode": float(dq[first_episode].max()),
                "same_terminations": bool((done == ref_done).all()),
            },
        }
    return out


def speed(task: str, caps: list[int], envs: int, steps: int, repeats: int) -> dict:
    """Compile and run seconds of a jitted rollout (fixed sinusoidal actions) per cap."""
    out = {}
    for cap in caps:
        env = make_env(task, ls_iterations=cap)
        init = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), envs))

        def roll(state):
            def body(state, t):
                a = jnp.clip(0.8 * jnp.sin(0.2 * t + jnp.arange(env.action_size) + jnp.arange(envs)[:, None]), -1, 1)
                return jax.vmap(env.step)(state, a), None
            return jax.lax.scan(body, state, jnp.arange(steps, dtype=jnp.float32))[0].pipeline_state.qpos

        t0 = time.perf_counter()
        compiled = jax.jit(roll).lower(init).compile()
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(compiled(init))
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(init))
            runs.append(time.perf_counter() - t0)
        run_s = statistics.median(runs)
        out[str(cap)] = {"compile_s": round(compile_s, 2), "run_s": round(run_s, 4), "runs_s": [round(r, 4) for r in runs],
                         "env_steps_per_s": round(envs * steps / run_s, 1)}
    ref = out[str(caps[0])]
    for cap in caps[1:]:
        out[str(cap)]["speedup_vs_" + str(caps[0])] = round(ref["run_s"] / out[str(cap)]["run_s"], 2)
        out[str(cap)]["compile_ratio_vs_" + str(caps[0])] = round(out[str(cap)]["compile_s"] / ref["compile_s"], 2)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="hopper,walker2d,halfcheetah")
    p.add_argument("--caps", default="50,8,4", help="line-search caps; the first is the reference")
    p.add_argument("--envs", type=int, default=64, help="envs of the accuracy rollouts")
    p.add_argument("--steps", type=int, default=300, help="steps of the accuracy rollouts")
    p.add_argument("--time-envs", type=int, default=256)
    p.add_argument("--time-steps", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-accuracy", action="store_true")
    p.add_argument("--quick", action="store_true", help="walker2d, 16 envs x 60 steps, timing 64 envs x 10 steps")
    p.add_argument("--out-dir", type=Path, help="default benchmarks/results (quick: results/quick)")
    a = p.parse_args()
    if a.quick:
        a.tasks, a.envs, a.steps, a.time_envs, a.time_steps, a.repeats = "walker2d", 16, 60, 64, 10, 2
    caps = [int(c) for c in a.caps.split(",")]
    doc = {"caps": caps, "reference_cap": caps[0],
           "accuracy_rollouts": {"envs": a.envs, "steps": a.steps, "policy": "committed SAC 'expert' snapshot, stochastic"},
           "timing": {"envs": a.time_envs, "steps": a.time_steps, "repeats": a.repeats}, "tasks": {}}
    for task in a.tasks.split(","):
        t0 = time.perf_counter()
        row = {}
        if not a.skip_accuracy:
            row["accuracy"] = accuracy(task, caps, a.envs, a.steps, a.seed)
        row["speed"] = speed(task, caps, a.time_envs, a.time_steps, a.repeats)
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        doc["tasks"][task] = row
        print(task, {c: (r.get("speedup_vs_" + str(caps[0])), r["env_steps_per_s"]) for c, r in row["speed"].items()},
              {c: (r["teacher_forced"]["bitwise_equal_fraction"], r["free_running"]["envs_bitwise_equal_all_steps"])
               for c, r in row.get("accuracy", {}).items()}, flush=True)
    name = "mjx_linesearch_" + ("cpu" if jax.default_backend() == "cpu" else "gpu")
    write_result(name, "mjx_linesearch.py", sys.argv[1:], a.quick, doc, a.out_dir)


if __name__ == "__main__":
    main()
