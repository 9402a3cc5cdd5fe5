"""A SAC run's replay buffer read back as episodes (D4RL's medium-replay): rows de-interleaved per env slot, split at
terminations and truncations, ordered by their first row; each episode's steps are consecutive (its next observation
is its next step's observation) and the file holds exactly the buffer's rows up to the medium snapshot."""

import json
from pathlib import Path

import numpy as np
import pytest
from brax import envs

from ple_jax.behavior import SACConfig, buffer_transitions, load_snapshot, prune_run, read_index, sac, split_episodes, train_behavior
from ple_jax.behavior.train import training_wrapper
from ple_jax.data.d4rl import load_d4rl
from ple_jax.data.replay import medium_rows, save_replay
from ple_jax.errors import PleInputError


def test_split_episodes_known_answer():
    # 2 slots × 5 actor steps, rows interleaved (row = step · 2 + slot); slot 0 terminates at step 1, slot 1 is
    # truncated at step 2; everything else still running at the end
    t, b = 5, 2
    obs = np.arange(t * b, dtype=np.float32)[:, None]  # row number as the observation
    done = np.zeros(t * b, bool)
    trunc = np.zeros(t * b, bool)
    done[1 * b + 0] = True
    done[2 * b + 1] = trunc[2 * b + 1] = True
    tr = {"observation": obs, "next_observation": obs + 100, "action": obs * 2, "reward": obs[:, 0] * 3, "done": done, "truncation": trunc}
    ep = split_episodes(tr, b)
    # episodes by first row: slot0 [0, 2], slot1 [1, 3, 5], slot0 [4, 6, 8], slot1 [7, 9]
    assert ep["start_row"].tolist() == [0, 1, 4, 7]
    assert ep["lengths"].tolist() == [2, 3, 3, 2]
    assert ep["observations"][:, :, 0].tolist() == [[0, 2, 0], [1, 3, 5], [4, 6, 8], [7, 9, 0]]
    assert ep["terminated"].tolist() == [True, False, False, False]
    assert ep["timed_out"].tolist() == [False, True, True, True]
    assert ep["rewards"][2].tolist() == [12, 18, 24] and ep["actions"][3, :2, 0].tolist() == [14, 18]
    assert ep["next_observations"][1, :3, 0].tolist() == [101, 103, 105]
    assert split_episodes(tr, b, rows=4)["lengths"].tolist() == [2, 2]  # the first two actor steps only
    with pytest.raises(PleInputError, match="multiple of num_envs"):
        split_episodes(tr, b, rows=3)


def test_a_tiny_run_writes_its_buffer_up_to_medium(tmp_path):
    cfg = SACConfig(num_timesteps=96, num_evals=4, num_envs=4, num_eval_envs=4, batch_size=8, grad_updates_per_step=2,
                    min_replay_size=8, max_replay_size=256, episode_length=10, hidden_layer_sizes=(8,), seed=0)
    run = train_behavior(envs.get_environment("fast"), cfg, tmp_path / "run", task="fast", keep_replay=True)
    tr = run.transitions
    n = len(tr["reward"])
    assert n == run.index["snapshots"][-1]["env_steps"] and n % 4 == 0  # the whole history, the prefill's rows included
    ep = split_episodes(tr, 4)
    assert ep["lengths"].sum() == n
    assert ep["lengths"].max() <= 10 and ep["timed_out"][ep["lengths"] == 10].all()  # truncated at the episode length
    for i, length in enumerate(ep["lengths"]):  # consecutive steps: each next observation is the next step's observation
        np.testing.assert_array_equal(ep["next_observations"][i, : length - 1], ep["observations"][i, 1:length])
    rows = medium_rows(run)
    info = save_replay(tmp_path / "replay.hdf5", run)
    data, _ = load_d4rl(tmp_path / "replay.hdf5")
    assert info["rows"] == rows and info["transitions"] == rows == int(data.episodes.mask.sum())
    assert info["episodes"] == data.episodes.num_episodes
    first = split_episodes(tr, 4, rows)
    np.testing.assert_array_equal(np.asarray(data.episodes.observations)[0, : first["lengths"][0]], first["observations"][0, : first["lengths"][0]])


def test_brax_sized_buffer_drops_the_oldest_rows_and_is_refused():
    """brax sizes the buffer min(max_replay_size, num_timesteps); the prefill and rounding take the run past that, so
    its first rows are gone by the end: keep_history (train_behavior's keep_replay) sizes it to the whole run."""
    cfg = SACConfig(num_timesteps=96, num_evals=4, num_envs=4, num_eval_envs=4, batch_size=8, grad_updates_per_step=1,
                    min_replay_size=8, max_replay_size=256, episode_length=10, hidden_layer_sizes=(8,), seed=0)
    ends = {}
    for keep in (False, True):
        program = sac.SACProgram(envs.get_environment("fast"), cfg, training_wrapper(cfg.fresh_resets), keep_history=keep)
        state = program.start()
        for _ in range(program.num_epochs):
            state, _ = program.epoch(state)
        assert sac.env_steps(state) == program.total_env_steps > cfg.num_timesteps
        ends[keep] = (program, state)
    with pytest.raises(PleInputError, match="older ones were dropped"):
        buffer_transitions(*ends[False])
    assert len(buffer_transitions(*ends[True])["reward"]) == ends[True][0].total_env_steps


def test_prune_run_keeps_the_snapshots_up_to_medium_and_its_label(tmp_path):
    """prune_run: snapshots after 'medium' dropped (files and records), medium unchanged, final = medium,
    expert = the best kept, the curve whole; a non-empty destination or a running run is refused."""
    smoke = Path(__file__).resolve().parents[2] / "experiments" / "behavior_policies" / "hopper_cpu_smoke"
    src = read_index(smoke)
    index = prune_run(smoke, tmp_path / "p")
    medium = next(r for r in src["snapshots"] if r["name"] == src["labels"]["medium"])
    assert [r["name"] for r in index["snapshots"]] == [r["name"] for r in src["snapshots"] if r["env_steps"] <= medium["env_steps"]]
    assert index["labels"]["medium"] == index["labels"]["final"] == medium["name"]
    assert index["labels"]["expert"] == max(index["snapshots"], key=lambda r: r["eval_return"])["name"]
    assert index["curve"] == src["curve"] and index["pruned"]["from_labels"] == src["labels"]
    assert sorted(f.name for f in (tmp_path / "p").glob("*.msgpack")) == sorted(r["file"] for r in index["snapshots"])
    assert load_snapshot(tmp_path / "p", "medium").record["name"] == medium["name"]
    with pytest.raises(PleInputError, match="already holds"):
        prune_run(smoke, tmp_path / "p")
    running = tmp_path / "running"
    running.mkdir()
    (running / "index.json").write_text(json.dumps({**src, "status": "running"}))
    with pytest.raises(PleInputError, match="still running"):
        prune_run(running, tmp_path / "q")
