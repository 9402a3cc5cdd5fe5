"""evaluate_checkpoint: normalized scores of a pretrained planner (unadapted, or with users' PLE pairs) in MJX, all
episodes × seeds × users in one compiled rollout; results JSON, optional GIFs of episodes (`ple-jax evaluate`
parses its flags).

    doc = evaluate_checkpoint(EvaluateConfig(checkpoint=run, task="hopper", out=Path("results.json"), episodes=100))
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ple_jax import checkpoint as ckpt
from ple_jax.adapt.io import load_ple
from ple_jax.behavior import snapshots
from ple_jax.config import to_dict
from ple_jax.data.labels import user_ids
from ple_jax.data.sources import load_dataset
from ple_jax.errors import require
from ple_jax.evaluate.agents import diffusion_agent, null_eps_builder, ple_eps_builder, ple_states, policy_agent
from ple_jax.evaluate.render import render_episode, save_brax_html
from ple_jax.evaluate.results import write_results
from ple_jax.evaluate.sweep import EvalConfig, measure_reference, results_from_run, run_evaluation
from ple_jax.evaluate.tasks import canonical_task, check_checkpoint_fits_task, make_task_env, task_reference, view_plane
from ple_jax.experiments.configs import EvaluateConfig, check_evaluate
from ple_jax.label.people import panel, people_criteria
from ple_jax.pretrain import load_pretrained


def evaluate_checkpoint(c: EvaluateConfig) -> dict:
    """Roll the checkpoint out (unadapted, or each user of the PLE file) and write the results file (and GIFs) -> its document."""
    method = check_evaluate(c)
    task = canonical_task(c.task)
    env = make_task_env(task)
    run_dir = Path(c.checkpoint)
    ck = run_dir / "checkpoints" if (run_dir / "checkpoints").is_dir() else run_dir
    step, meta = ckpt.read_meta(ckpt.manager(ck, create=False), c.step)
    require(isinstance(meta.get("model"), dict) and {"obs_dim", "act_dim"} <= set(meta["model"]), f"{ck}/{step}: checkpoint meta has no model sizes")
    check_checkpoint_fits_task(c.checkpoint, meta["model"], task, env)
    d_e = int(meta["model"]["d_e"])
    horizon, variant = int(meta["model"]["horizon"]), meta["model"].get("variant", "states")
    limit = horizon if variant == "joint" else horizon - 1
    require(1 <= c.replan_every <= limit, f"--replan-every must be in [1, {limit}] for the checkpoint's horizon {horizon} ({variant} variant), got {c.replan_every}")
    if method == "ple":
        ples = load_ple(c.ple, d_e)
        names = list(c.users) or list(ples)
        unknown = [n for n in names if n not in ples]
        require(not unknown, f"{c.ple}: unknown users {unknown}; known: {sorted(ples)}")
    else:
        names = ["unadapted"]
    reference = task_reference(task, c.reference_random, c.reference_expert)
    expert_fn = None
    if c.expert_policy is not None:
        expert_fn = snapshots.load_policy(c.expert_policy, "expert", deterministic=True)

    criteria = None
    if c.people_dataset is not None:
        known = [q.name for q in panel(task).people]
        require(all(n in known for n in names), f"--people-dataset: users {[n for n in names if n not in known]} are not simulated "
                f"people of {task}; known: {known}")
        episodes = load_dataset(c.people_dataset, horizon)[0].episodes
        criteria = people_criteria(task, names, np.asarray(episodes.observations), np.asarray(episodes.lengths), horizon)

    pre = load_pretrained(c.checkpoint, c.step)
    planner, norm = pre.trainer.planner, pre.normalizer
    cfg = EvalConfig(episodes=c.episodes, seeds=tuple(range(c.first_seed, c.first_seed + c.seeds)), n_steps=c.n_steps,
                     chunk_episodes=c.chunk_episodes, keep_episodes=c.gif_episodes if c.gif else 0, progress=c.progress)
    if method == "ple":
        zw = jnp.stack([jnp.asarray(ples[n][0]) for n in names])
        zl = jnp.stack([jnp.asarray(ples[n][1]) for n in names])
        states, builder = ple_states(zw, zl, c.sample.u, c.sample.v), ple_eps_builder(planner)
    else:
        states, builder = None, null_eps_builder(planner)
    agent = diffusion_agent(planner, pre.params, pre.trainer.schedule, c.sample, norm, builder, c.replan_every, name=method)
    if expert_fn is not None:
        reference = measure_reference(env, policy_agent(expert_fn, name="expert"), cfg.replace(keep_episodes=0))
        print(f"measured reference: random {reference.random:.1f}, expert {reference.expert:.1f}")
    # each user's sampling noise keyed by a stable id of its name (as in compare), not by its place in --users / the PLE file
    run = run_evaluation(env, agent, states, cfg, n_users=len(names) if states is None else None, criteria=criteria,
                         user_ids=user_ids(names, str(c.ple)))
    config = {
        "checkpoint": str(c.checkpoint),
        "checkpoint_step": pre.step,
        "model": meta["model"],
        "diffusion": meta["diffusion"],
        "dataset": meta.get("dataset"),
        "sample": to_dict(c.sample),
        "replan_every": c.replan_every,
        "ple": None if c.ple is None else str(c.ple),
        "users": names,
        "people_dataset": None if c.people_dataset is None else str(c.people_dataset),
    }
    doc = results_from_run(run, names, task, method, reference, cfg, config=config, n_query=c.n_query)
    write_results(c.out, doc)
    print(format_summary(doc))
    if criteria is not None:
        for name, cell in doc["users"].items():
            u = cell["criteria"]["utility"]
            print(f"{name:<16} own utility " + ("n/a (no full segment)" if u["mean"] is None else
                  f"{u['mean']:.2f}" + ("" if u["se"] is None else f" ± {u['se']:.2f}")) + f" over {u['n']} episodes")
    print(f"results -> {c.out}  ({run.wall_s:.1f} s, compile {run.compile_s:.1f} s, {run.env_steps / max(run.wall_s - run.compile_s, 1e-9):,.0f} env steps/s)")
    if c.gif is not None:
        tr = run.trajectories
        every = c.gif_every or max(1, int(round(1.0 / (30 * env.dt))))
        for i, name in enumerate(names):
            for e in range(min(c.gif_episodes, tr.qpos.shape[1])):
                stem = Path(c.gif) / f"{task}_{method}_{name}_seed{cfg.seeds[0]}_ep{e}"
                ret = float(np.asarray(tr.returns)[i, e])
                render_episode(env.mj_model, tr.qpos[i, e], stem.with_suffix(".gif"), plane=view_plane(task), every=every, dt=env.dt,
                               label=f"{name}  return {ret:.0f}", alive=tr.alive[i, e])
                if c.html:
                    save_brax_html(env.mj_model, tr.qpos[i, e][: max(int(tr.alive[i, e].sum()), 1)], stem.with_suffix(".html"), every=every)
        print(f"GIFs -> {c.gif}/")
    return doc


def format_summary(doc: dict) -> str:
    norm = doc["reference"] is not None
    lines = [f"{doc['task']} · {doc['method']} · {doc['summary']['episodes']} episodes ({len(doc['seeds'])} seeds × {doc['episodes_per_seed']})",
             f"{'user':<16} {'normalized':>18} {'return':>20} {'length':>8} {'NaN actions':>12}"]
    fmt = lambda m, s: "n/a" if m is None else f"{m:.1f} ± {s:.1f}"
    for name, cell in doc["users"].items():
        n = fmt(cell["normalized_mean"], cell["normalized_se"]) if norm else "n/a"
        lines.append(f"{name:<16} {n:>18} {fmt(cell['return_mean'], cell['return_se']):>20} {cell['length_mean']:>8.1f} {cell['nan_actions_total']:>12d}")
    if norm:
        s = doc["summary"]
        lines.append(f"{'all':<16} {fmt(s['normalized_mean'], s['normalized_se']):>18}   (reference: {doc['reference']['source']})")
    return "\n".join(lines)
