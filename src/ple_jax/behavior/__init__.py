"""Behaviour policies for D4RL-style datasets: resumable SAC on the MJX tasks, snapshots, loadable policies.

    run = train_behavior("hopper", SACConfig(), out_dir, progress=print)           # train.py
    policy = load_policy(out_dir, "medium", deterministic=False)                   # snapshots.py
    action = jax.jit(policy)(obs, key)                                             # [..., O] -> [..., A]
    stats = make_episode_returns(env, make_policy_fn(net, False), 16)(params, key) # rollout.py

Modules: config (SACConfig, PolicyNetwork), sac (SACProgram: brax sac.train's algorithm with its
state checkpointed), train (train_behavior), snapshots (format, writer,
loaders, make_policy_fn), rollout (episode returns on the device), replay (the replay buffer as episodes).
"""

from ple_jax.behavior.config import PolicyNetwork, SACConfig
from ple_jax.behavior.replay import buffer_transitions, split_episodes
from ple_jax.behavior.rollout import EpisodeStats, make_episode_returns
from ple_jax.behavior.snapshots import (
    FORMAT,
    Snapshot,
    find_record,
    label_snapshots,
    load_policy,
    load_snapshot,
    make_policy_fn,
    params_template,
    prune_run,
    read_index,
)
from ple_jax.behavior.train import BehaviorRun, medium_target_of, train_behavior

__all__ = [
    "FORMAT",
    "BehaviorRun",
    "EpisodeStats",
    "PolicyNetwork",
    "SACConfig",
    "buffer_transitions",
    "Snapshot",
    "find_record",
    "label_snapshots",
    "load_policy",
    "load_snapshot",
    "make_episode_returns",
    "make_policy_fn",
    "medium_target_of",
    "params_template",
    "prune_run",
    "read_index",
    "split_episodes",
    "train_behavior",
]
