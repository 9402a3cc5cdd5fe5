"""A SAC run's replay buffer as episodes: D4RL's medium-replay is SAC's replay buffer up to the medium policy.

    tr = buffer_transitions(program, state)              # every transition inserted, in order, [N, ...]
    ep = split_episodes(tr, cfg.num_envs, rows=medium_env_steps)
    # ep["observations"] [E, L, O] ... in buffer order; ple_jax.data.replay.save_replay writes them D4RL-style

brax's UniformSamplingQueue stores flattened Transitions in insertion order: each actor step appends one row per
env slot (B rows), the prefill's rows first. So row r is slot r % B at actor step r // B, and a slot's rows, read in
order, are its consecutive steps; an episode ends at a row whose discount is 0 (terminated, or truncated at the
episode length: then the truncation flag is set too). A slot's last, unfinished episode is kept and marked timed out
(D4RL's buffers end the same way). brax's auto-reset puts the next episode's first observation in the
next_observation of an episode's last row. Host-side numpy; the buffer is read once.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.flatten_util import ravel_pytree

from ple_jax.behavior import sac
from ple_jax.errors import require


def buffer_transitions(program: sac.SACProgram, state: sac.SACState) -> dict[str, np.ndarray]:
    """Every transition in the buffer, in insertion order: observation [N, O], action [N, A], reward [N], done [N]
    (discount 0), truncation [N], next_observation [N, O]. Refused unless the buffer holds the run's whole history
    (N equal to the env steps taken: no wrap-around, no refill after a resume without the replay part)."""
    n = int(state.buffer.insert_position)
    steps = sac.env_steps(state)
    require(int(state.resumed_without_replay) == 0,
            "replay: the buffer was refilled on a resume without its replay checkpoint, so it is not the run's history")
    require(n == steps, f"replay: the buffer holds {n} transitions but the run took {steps} env steps "
            f"(max_replay_size {program.max_replay_size}: older ones were dropped)")
    _, unravel = ravel_pytree(program.dummy_transition)
    t = jax.device_get(jax.vmap(unravel)(state.buffer.data[:n]))
    return {"observation": np.asarray(t.observation, np.float32), "action": np.asarray(t.action, np.float32),
            "reward": np.asarray(t.reward, np.float32), "done": np.asarray(t.discount) == 0,
            "truncation": np.asarray(t.extras["state_extras"]["truncation"]) > 0,
            "next_observation": np.asarray(t.next_observation, np.float32)}


def split_episodes(tr: dict[str, np.ndarray], num_envs: int, rows: int | None = None) -> dict[str, np.ndarray]:
    """The first `rows` transitions (default all; a multiple of num_envs) as E episodes ordered by their first row:
    observations, next_observations [E, L, O], actions [E, L, A], rewards [E, L] (zero past each length), lengths [E],
    terminated [E] (ended by the env), timed_out [E] (truncated at the episode length, or still running at `rows`),
    start_row [E]."""
    n = len(tr["reward"]) if rows is None else int(rows)
    require(0 < n <= len(tr["reward"]) and n % num_envs == 0,
            f"replay: rows must be a positive multiple of num_envs ({num_envs}) up to {len(tr['reward'])}, got {n}")
    steps = n // num_envs
    by_slot = {k: v[:n].reshape((steps, num_envs) + v.shape[1:]) for k, v in tr.items()}  # [T, B, ...]
    spans = []  # (start row, slot, first step, last step inclusive, terminated, timed out)
    for b in range(num_envs):
        ends = np.flatnonzero(by_slot["done"][:, b])
        first = 0
        for e in ends:
            trunc = bool(by_slot["truncation"][e, b])
            spans.append((first * num_envs + b, b, first, int(e), not trunc, trunc))
            first = int(e) + 1
        if first < steps:
            spans.append((first * num_envs + b, b, first, steps - 1, False, True))
    spans.sort()
    lengths = np.array([last - first + 1 for _, _, first, last, _, _ in spans], np.int64)
    l_max = int(lengths.max())
    out = {}
    for key, name in (("observation", "observations"), ("next_observation", "next_observations"), ("action", "actions"), ("reward", "rewards")):
        x = by_slot[key]
        buf = np.zeros((len(spans), l_max) + x.shape[2:], x.dtype)
        for i, (_, b, first, last, _, _) in enumerate(spans):
            buf[i, : last - first + 1] = x[first : last + 1, b]
        out[name] = buf
    out["lengths"] = lengths
    out["terminated"] = np.array([s[4] for s in spans], bool)
    out["timed_out"] = np.array([s[5] for s in spans], bool)
    out["start_row"] = np.array([s[0] for s in spans], np.int64)
    return out


__all__ = ["buffer_transitions", "split_episodes"]
