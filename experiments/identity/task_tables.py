"""Dump what the task registry feeds (D4RL tables, simulated users' indices, score references, every task's people,
gait features on fixed random observations, drawn bodies, evaluate's task helpers) to one JSON, for the source tree
given: run it on two trees and compare the files byte for byte.

    python experiments/identity/task_tables.py OUT.json SRC_DIR      # e.g. SRC_DIR = src of this tree or an older one
"""
import sys, json
out_path = sys.argv[1]
sys.path.insert(0, sys.argv[2])
import numpy as np, jax.numpy as jnp
from ple_jax.data import build, users, scores
from ple_jax.label import people, render
out = {}
out["tr"] = build.D4RL_TRANSITIONS; out["ep"] = build.D4RL_EPISODES; out["tasks"] = list(build.TASKS); out["datasets"] = list(build.DATASETS)
out["idx"] = users.LOCOMOTION_INDICES
out["refs"] = {k: [v.random, v.expert, v.source] for k, v in sorted(scores.D4RL_REFERENCES.items())}
rng = np.random.default_rng(0)
pan = {}
for t in sorted(people.PANELS):
    p = people.PANELS[t]
    S = {"walker2d": 17, "hopper": 11, "halfcheetah": 17, "pointmass": 4}[t]
    obs = jnp.asarray(rng.normal(size=(3, 20, S)), jnp.float32)
    pan[t] = [p.feature_names, [(q.name, q.criterion, q.weights) for q in p.people], np.asarray(p.features(obs)).round(6).tolist()]
out["panels"] = pan
rend = {}
for t in sorted(render.TASKS):
    r = render.BodyRenderer(t)
    obs = rng.normal(size=(5, r.obs_dim)) * 0.1
    q = r.qpos_from_observations(obs)
    rend[t] = r.trajectory(q, obs)
out["render"] = dict(sorted(rend.items()))
from ple_jax.evaluate import tasks as et
out["eval"] = [et.canonical_task("Half_Cheetah"), et.view_plane("pointmass"), et.view_plane("hopper"), str(et.task_reference("walker2d")), str(et.task_reference("pointmass")), sorted(et.TASKS)]
json.dump(out, open(out_path, "w"), sort_keys=True, default=str)
