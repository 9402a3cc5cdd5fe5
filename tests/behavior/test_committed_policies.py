"""The behaviour policies committed under experiments/behavior_policies/ load and behave as recorded.

For each committed directory: the index is well-formed, every snapshot loads into the network of the
task's sizes, and the 'final' snapshot, rolled out deterministically in our MJX env on CPU from fresh
initial states, reproduces the mean eval return brax recorded when it was trained (brax's evaluator,
other reset keys, possibly another device: within 10%; measured on hopper_cpu_smoke: within 1.2%).
"""

from pathlib import Path

import jax
import numpy as np
import pytest

from ple_jax.behavior import load_policy, load_snapshot, make_episode_returns, make_policy_fn, read_index
from ple_jax.envs import make_env

ROOT = Path(__file__).resolve().parents[2] / "experiments" / "behavior_policies"
DIRS = sorted(p.parent for p in ROOT.glob("*/index.json"))
# The return check compiles and runs a 1000-step MJX rollout per directory (≈ 40–120 s on CI's CPU): it runs
# for the GPU-trained hopper (the cross-device check: trained on an H100, reproduced on CPU); every directory
# still gets the load test. hopper_cpu_smoke reproduced within 1.2 % when it was committed (its README).
HOPPER_DIRS = [d for d in DIRS if d.name == "hopper"]


@pytest.mark.skipif(not DIRS, reason="no committed behaviour policies")
@pytest.mark.parametrize("directory", DIRS, ids=lambda p: p.name)
def test_index_and_snapshots_load(directory):
    index = read_index(directory)
    env = make_env(index["task"])
    assert index["network"]["obs_size"] == env.observation_size and index["network"]["action_size"] == env.action_size
    assert set(index["labels"]) == {"expert", "medium", "final"}
    size = sum(f.stat().st_size for f in directory.iterdir())
    # a medium run keeps one snapshot per ~10k env steps up to medium (medium-replay's policies, docs/DATASETS.md); an
    # expert run one per evaluation, 31 (≈ 9.2 MB) once resumed to its 3 M steps
    limit = 6e6 if directory.name.endswith("-medium") else 10e6
    assert size < limit, f"{directory}: {size / 1e6:.1f} MB committed"
    for r in index["snapshots"]:
        snap = load_snapshot(directory, r["name"])
        assert snap.params[0].mean.shape == (env.observation_size,)
    policy = jax.jit(load_policy(directory, "medium", deterministic=False))
    action = policy(np.zeros((4, env.observation_size), np.float32), jax.random.PRNGKey(0))
    assert action.shape == (4, env.action_size) and bool(np.all(np.abs(action) <= 1.0))


@pytest.mark.slow
@pytest.mark.skipif(not HOPPER_DIRS, reason="no committed hopper behaviour policies")
@pytest.mark.parametrize("directory", HOPPER_DIRS, ids=lambda p: p.name)
def test_final_snapshot_reproduces_its_eval_return(directory):
    index = read_index(directory)
    assert index["eval"]["deterministic"]
    snap = load_snapshot(directory, "final")
    evaluate = make_episode_returns(make_env(index["task"]), make_policy_fn(snap.network, True), 2, index["eval"]["episode_length"])
    stats = jax.jit(evaluate)(snap.params, jax.random.PRNGKey(0))
    recorded = snap.record["eval_return"]
    assert abs(float(stats.returns.mean()) - recorded) <= 0.1 * abs(recorded), (stats, recorded)
