"""A SAC run's replay buffer written as a D4RL-layout dataset (D4RL's medium-replay: the buffer up to medium).

    run = train_behavior("hopper", cfg, out, medium_return=medium_target_of(expert), keep_replay=True)
    save_replay("data/hopper-medium-replay.hdf5", run)      # rows up to the run's 'medium' snapshot

The episodes come from ple_jax.behavior.replay.split_episodes, in buffer order; next_observations are stored
(brax's auto-reset: an episode's last one is the next episode's first observation); infos/qpos and qvel are not
(the buffer holds observations only).
"""

from __future__ import annotations

import os

from ple_jax.behavior import BehaviorRun, find_record, split_episodes
from ple_jax.data.d4rl import save_d4rl
from ple_jax.data.episodes import from_arrays
from ple_jax.errors import require


def medium_rows(run: BehaviorRun) -> int:
    """The buffer rows up to the run's 'medium' snapshot: its env steps (the prefill's included)."""
    require("medium" in run.index.get("labels", {}), f"{run.directory}: no 'medium' snapshot to cut the replay buffer at")
    return int(find_record(run.index, "medium")["env_steps"])


def save_replay(path: str | os.PathLike, run: BehaviorRun, rows: int | None = None) -> dict:
    """Write the replay buffer of `run` (train_behavior(..., keep_replay=True)) up to `rows` (default: the medium
    snapshot's env steps) as a D4RL-layout file; returns {episodes, transitions, terminated, timed_out, rows}."""
    require(run.transitions is not None, f"{run.directory}: no replay buffer kept (train_behavior(..., keep_replay=True), run to done)")
    rows = medium_rows(run) if rows is None else rows
    ep = split_episodes(run.transitions, int(run.index["sac"]["num_envs"]), rows)
    episodes = from_arrays(ep["observations"], ep["actions"], ep["rewards"], ep["lengths"])
    save_d4rl(path, episodes, terminated=ep["terminated"], timed_out=ep["timed_out"], next_observations=ep["next_observations"])
    return {"episodes": int(len(ep["lengths"])), "transitions": int(ep["lengths"].sum()), "terminated": int(ep["terminated"].sum()),
            "timed_out": int(ep["timed_out"].sum()), "rows": int(rows)}


__all__ = ["medium_rows", "save_replay"]
