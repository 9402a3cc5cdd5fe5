"""Why does the unadapted planner not imitate its data? Split the closed loop into its two parts, on the CPU:

1. inverse dynamics on the dataset's own transitions: R² of ID(s_t, s_{t+1}) against the logged a_t (normalised
   units, per action dimension) — how well the action model works where it was trained (the joint variant has none:
   it acts with the plan's own first action);
2. closed loop (replan every step): how far the executed next state lands from the plan's next state, against the
   size of a step (normalised units, alive steps only) — does inverse dynamics carry out the plan? — and how the
   plans move: the plan's mean forward velocity against the dataset's segments' and the executed velocity.

If the next state lands close to the plan (tracking error ≪ step size) but plans are slow, the diffusion model (not
the action model) is what averages the gait away; if it lands far, the action model is the gap — or the plan asks for
a next state no action reaches. `--executor shooting` tells the two apart: it replaces inverse dynamics by the action
that brings the true simulator's next state closest to the plan's (a few rounds of the cross-entropy method around the
ID action, each candidate stepped in MJX from the current state). A diagnostic with simulator access, not an offline
agent: if it tracks the plans and the episode goes on, the plans are feasible and the action model is the gap.

    python experiments/efficacy/plan_tracking.py --checkpoint runs/efficacy/hopper-medium-expert/pretrain \
        --dataset runs/efficacy/hopper-medium-expert/hopper-medium-expert.hdf5 --task hopper \
        --out experiments/results/efficacy/hopper-medium-expert/plan_tracking.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.checkpoint import write_json_atomic
from ple_jax.config import SampleConfig
from ple_jax.data.sources import load_dataset
from ple_jax.errors import require
from ple_jax.adapt.io import load_ple
from ple_jax.evaluate.agents import diffusion_agent, null_eps_builder, ple_eps_builder, ple_states
from ple_jax.pretrain import load_pretrained
from ple_jax.tasks import get_task


def inverse_dynamics_r2(pre, episodes) -> list[float] | None:
    """R² per action dimension of ID(s_t, s_{t+1}) against a_t over every logged transition (normalised units); None
    for the joint variant (no inverse dynamics: its actions are diffused with the states)."""
    if pre.trainer.planner.cfg.variant == "joint":
        return None
    s = pre.trainer.planner.cfg.obs_dim
    obs, act, mask = (np.asarray(x) for x in (episodes.observations, episodes.actions, episodes.mask))
    keep = (mask[:, :-1] * mask[:, 1:]).astype(bool)
    o, o2, a = obs[:, :-1][keep], obs[:, 1:][keep], act[:, :-1][keep]
    norm = pre.normalizer
    on, an = norm.slice(0, s), norm.slice(s, s + act.shape[-1])
    pred = jax.jit(pre.trainer.planner.inverse)(pre.params, on.normalize(jnp.asarray(o)), on.normalize(jnp.asarray(o2)))
    target = np.asarray(an.normalize(jnp.asarray(a)))
    pred = np.asarray(pred)
    return (1.0 - ((pred - target) ** 2).mean(0) / target.var(0)).round(4).tolist()


def shooting_executor(env, obs_norm, candidates: int, rounds: int, spread: float):
    """`execute(state, a0, target, key) -> (action [E, A], next-state error [E])`: per episode row, the action whose
    simulated next state (normalised) is nearest `target` [E, S], by `rounds` of the cross-entropy method with
    `candidates` draws around the current best (starting at a0, the ID action; spread halves each round; the best so
    far is always kept as candidate 0). Simulator access: a diagnostic of the plans' feasibility, not an agent."""
    lo, hi = (jnp.asarray(env.mj_model.actuator_ctrlrange[:, i], jnp.float32) for i in (0, 1))

    def next_error(state, acts, target):  # one row: [N, A] -> [N]
        nxt = jax.vmap(lambda a: env.step(state, a).obs)(acts)
        return ((obs_norm.normalize(nxt) - target) ** 2).mean(-1)

    def row(state, a0, target, key):
        best = jnp.clip(a0, lo, hi)
        for r, k in enumerate(jax.random.split(key, rounds)):
            draw = best + spread * 0.5 ** r * jax.random.normal(k, (candidates, best.shape[-1]))
            acts = jnp.clip(draw, lo, hi).at[0].set(best)
            err = next_error(state, acts, target)
            best = acts[jnp.argmin(err)]
        return best, err.min()

    return jax.jit(jax.vmap(row))


def data_warmup_steps(obs: np.ndarray, mask: np.ndarray, vx: int, window: int = 10) -> int:
    """How long the dataset's episodes take to get going: the first step at which the mean forward velocity over
    every episode (a `window`-step moving average) reaches 90 % of its mean over steps 200 onwards."""
    mean_t = np.asarray([obs[:, t, vx][mask[:, t]].mean() if mask[:, t].any() else np.nan for t in range(obs.shape[1])])
    plateau = np.nanmean(mean_t[200:])
    smooth = np.convolve(np.nan_to_num(mean_t), np.ones(window) / window, mode="valid")
    return int(np.argmax(smooth >= 0.9 * plateau)) + window - 1


def closed_loop(pre, task_name: str, episodes: int, steps: int, sample: SampleConfig, seed: int, bin_steps: int = 50, z=None,
                shooting: dict | None = None, starts: np.ndarray | None = None, v_warmup: int = 0) -> dict:
    """Replan every step from `episodes` start states; per step, the plan's next state vs the executed one (also per
    `bin_steps` window of the episode: `by_time`). z: (z_w, z_l) [d_e] each to condition on (PLE guidance with
    sample.u, sample.v), default the unadapted planner ε(∅). shooting: `shooting_executor`'s keywords to act by
    simulated search for the plan's next state instead of by inverse dynamics (the states variant only). starts:
    [episodes, S] observations to start from (e.g. the dataset's, mid-episode; x position 0) instead of env.reset.
    v_warmup: with z, ramp the guidance strength from −1 (ε̂ = ε(∅)) at step 0 to sample.v at this step (0: none)."""
    planner = pre.trainer.planner
    s, vx = planner.cfg.obs_dim, get_task(task_name).forward_velocity
    env = get_task(task_name).make_env()
    obs_norm = pre.normalizer.slice(0, s)
    if z is None:
        builder, user = null_eps_builder(planner), None
    else:  # one user's PLE pair, the same for every episode row
        builder = ple_eps_builder(planner)

        def user_with(v: float):  # one user's PLE state at guidance strength v
            return jax.tree_util.tree_map(lambda x: x[0], ple_states(jnp.asarray(z[0])[None], jnp.asarray(z[1])[None], sample.u, v))

        user = user_with(sample.v)
        user_at = lambda t: user if t >= v_warmup else user_with(-1.0 + (sample.v + 1.0) * t / v_warmup)  # v ramped over the warm-up
    agent = diffusion_agent(planner, pre.params, pre.trainer.schedule, sample, pre.normalizer, builder, 1, name="diffuser")
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    if starts is None:
        state = jax.jit(jax.vmap(env.reset))(keys)
    else:  # observation = qpos without x, then qvel: put x = 0 back (the dynamics do not depend on it)
        nq = env.mj_model.nq
        qpos = np.concatenate([np.zeros((len(starts), 1), np.float32), starts[:, : nq - 1]], axis=1)
        state = jax.jit(jax.vmap(env.reset_to))(jnp.asarray(qpos), jnp.asarray(starts[:, nq - 1:]))
    carry = agent.init(agent.params, user, state.obs)
    act = jax.jit(lambda carry, obs, t, user: agent.act(agent.params, user, carry, obs, t, keys))
    step = jax.jit(jax.vmap(env.step))
    execute = None if shooting is None else shooting_executor(env, obs_norm, **shooting)
    shoot_keys = jax.random.split(jax.random.PRNGKey(seed + 1), steps)
    alive = np.ones(episodes, bool)
    track, size, plan_v, exec_v, when, ret = [], [], [], [], [], np.zeros(episodes)
    by_index = []  # [alive steps, H] the plan's forward velocity at each of its indices (0: the current state)
    for t in range(steps):
        x = obs_norm.normalize(state.obs)
        a, carry = act(carry, state.obs, jnp.int32(t), user if z is None else user_at(t))
        planned = np.asarray(carry.plan[:, 1, :s])
        plan_raw = np.asarray(obs_norm.unnormalize(carry.plan[:, :, :s]))
        if execute is not None:
            a, _ = execute(state, a, carry.plan[:, 1, :s], jax.random.split(shoot_keys[t], episodes))
        state = step(state, a)
        x_next = np.asarray(obs_norm.normalize(state.obs))
        for i in np.flatnonzero(alive):
            track.append(float(((x_next[i] - planned[i]) ** 2).mean()))
            size.append(float(((x_next[i] - np.asarray(x[i])) ** 2).mean()))
            plan_v.append(float(plan_raw[i, 1:, vx].mean()))
            by_index.append(plan_raw[i, :, vx])
            exec_v.append(float(np.asarray(state.obs)[i, vx]))
            when.append(t)
            ret[i] += float(state.reward[i])
        alive &= ~np.asarray(state.done, bool)
        if not alive.any():
            break
    track, size, when, plan_v, exec_v = (np.asarray(x) for x in (track, size, when, plan_v, exec_v))
    bins = [(lo, lo + bin_steps) for lo in range(0, int(when.max()) + 1, bin_steps)]
    by_time = [{"steps": [lo, hi], "alive": int(((when >= lo) & (when < hi)).sum()),
                "tracking_over_step": float(track[(when >= lo) & (when < hi)].mean() / size[(when >= lo) & (when < hi)].mean()),
                "plan_forward_velocity": float(plan_v[(when >= lo) & (when < hi)].mean()),
                "executed_forward_velocity": float(exec_v[(when >= lo) & (when < hi)].mean())} for lo, hi in bins]
    return {
        "episodes": episodes, "steps": steps, "alive_steps": int(track.size), "return_mean": float(ret.mean()),
        "tracking_mse": float(track.mean()), "step_mse": float(size.mean()), "tracking_over_step": float(track.mean() / size.mean()),
        "plan_forward_velocity": float(np.mean(plan_v)), "executed_forward_velocity": float(np.mean(exec_v)),
        # does the plan defer its motion? its velocity at plan index k, averaged over every (re)plan
        "plan_forward_velocity_by_index": np.mean(by_index, axis=0).round(3).tolist(),
        "by_time": by_time,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--steps", type=int, default=300, help="env steps per episode at most (every alive step is scored)")
    p.add_argument("--noise-scale", type=float, nargs="+", default=[0.5, 1.0])
    p.add_argument("--sample-steps", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ple", type=Path, default=None, help="a PLE file: condition on one of its users' z (e.g. oracle_ple.py's top-decile)")
    p.add_argument("--user", default=None, help="the PLE file's user (default: its first)")
    p.add_argument("--u", type=float, default=0.5, help="loser weight u of the PLE guidance (with --ple)")
    p.add_argument("--v", type=float, default=1.0, help="guidance strength v (with --ple)")
    p.add_argument("--executor", choices=("model", "shooting"), default="model",
                   help="model: the planner's own actions (inverse dynamics, or the joint variant's); shooting: the action whose "
                        "simulated next state is nearest the plan's (a feasibility diagnostic with simulator access)")
    p.add_argument("--candidates", type=int, default=256, help="shooting: actions simulated per round")
    p.add_argument("--rounds", type=int, default=3, help="shooting: cross-entropy rounds (spread halves each round)")
    p.add_argument("--spread", type=float, default=0.5, help="shooting: first round's action s.d. around the ID action")
    p.add_argument("--v-warmup", default="0",
                   help="with --ple: ramp v from -1 (ε(∅)) to --v over this many steps; 'data': as long as the dataset's "
                        "episodes take to reach 90%% of their pace (data_warmup_steps)")
    p.add_argument("--start-step", type=int, default=None,
                   help="start from the dataset's states at this step of its highest-return episodes (long enough) instead of the "
                        "env's reset: does the planner keep up a gait it is already in?")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    pre = load_pretrained(a.checkpoint)
    data, _ = load_dataset(a.dataset, pre.trainer.planner.cfg.horizon)
    ep = data.episodes
    vx = get_task(a.task).forward_velocity
    obs, mask = np.asarray(ep.observations), np.asarray(ep.mask).astype(bool)
    t0 = time.perf_counter()
    doc = {"command": "python experiments/efficacy/plan_tracking.py " + " ".join(
               f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(a).items()),
           "checkpoint_step": pre.step, "inverse_dynamics_r2": inverse_dynamics_r2(pre, ep),
           "dataset_forward_velocity": float(obs[..., vx][mask].mean()),
           "dataset_forward_velocity_by_time": [{"steps": [lo, lo + 50], "mean": float(obs[:, lo:lo + 50, vx][mask[:, lo:lo + 50]].mean())}
                                                for lo in range(0, a.steps, 50) if mask[:, lo:lo + 50].any()],
           "closed_loop": {}}
    starts = None
    if a.start_step is not None:
        ret = (np.asarray(ep.rewards) * mask).sum(1)
        long_enough = np.flatnonzero(mask.sum(1) > a.start_step)
        require(long_enough.size >= a.episodes, f"--start-step {a.start_step}: only {long_enough.size} episodes are that long")
        chosen = long_enough[np.argsort(-ret[long_enough])[: a.episodes]]
        starts = obs[chosen, a.start_step]
        doc["starts"] = {"step": a.start_step, "episodes": chosen.tolist(), "their_returns": ret[chosen].round(1).tolist(),
                         "their_forward_velocity_from_there": float(obs[chosen, a.start_step:a.start_step + a.steps, vx][
                             mask[chosen, a.start_step:a.start_step + a.steps]].mean())}
    warmup = data_warmup_steps(obs, mask, vx) if a.v_warmup == "data" else int(a.v_warmup)
    doc["v_warmup_steps"] = warmup
    z = None
    if a.ple is not None:
        ples = load_ple(a.ple, pre.trainer.model_cfg.d_e)
        doc["ple"] = {"file": str(a.ple), "user": a.user or next(iter(ples)), "u": a.u, "v": a.v}
        z = ples[doc["ple"]["user"]]
    for n in a.noise_scale:
        cfg = SampleConfig(n_steps=a.sample_steps, noise_scale=n, u=a.u, v=a.v)
        shooting = None if a.executor == "model" else {"candidates": a.candidates, "rounds": a.rounds, "spread": a.spread}
        doc["closed_loop"][f"noise{n}"] = closed_loop(pre, a.task, a.episodes, a.steps, cfg, a.seed, z=z, shooting=shooting, starts=starts,
                                                      v_warmup=warmup)
        print(json.dumps(doc["closed_loop"][f"noise{n}"]), flush=True)
    doc["wall_s"] = time.perf_counter() - t0
    doc["machine"] = f"{jax.default_backend()} ({jax.devices()[0]})"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(a.out, doc)
    print(json.dumps({k: v for k, v in doc.items() if k != "closed_loop"}, indent=1))


if __name__ == "__main__":
    main()
