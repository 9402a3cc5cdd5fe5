"""ple_jax.behavior on CPU: SAC equals brax's trainer, resumes bit for bit, writes snapshots that reload and act.

Training runs on brax's `fast` toy env (obs [2] = (position, velocity), action [1], reward = position;
velocity grows by 0.02 per step where action > 0): the full train_behavior path (SACProgram, evaluation,
snapshot files, labels, checkpoints) at a few seconds of compile. MJX tasks cost ~25 s per compiled
step program here; the committed hopper policies are checked in test_committed_policies.py.
"""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax import envs

from ple_jax.behavior import (
    FORMAT,
    PolicyNetwork,
    SACConfig,
    find_record,
    label_snapshots,
    load_policy,
    load_snapshot,
    make_episode_returns,
    make_policy_fn,
    read_index,
    train_behavior,
)
from ple_jax.behavior.snapshots import SnapshotWriter, sac_networks_for
from ple_jax.errors import PleInputError

COMMITTED = Path(__file__).resolve().parents[2] / "experiments" / "behavior_policies"

TINY = SACConfig(
    num_timesteps=64, num_evals=3, num_envs=4, num_eval_envs=4, batch_size=8, grad_updates_per_step=2,
    min_replay_size=8, max_replay_size=256, episode_length=16, hidden_layer_sizes=(8,), seed=0,
)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("behavior") / "fast"
    seen = []
    result = train_behavior(envs.get_environment("fast"), TINY, out, task="fast", progress=seen.append)
    return result, seen


def test_snapshots_and_index_are_written(run):
    result, seen = run
    index = read_index(result.directory)
    assert index == json.loads((result.directory / "index.json").read_text()) == result.index
    assert index["format"] == FORMAT and index["status"] == "done" and index["task"] == "fast"
    assert index["network"] == {"obs_size": 2, "action_size": 1, "hidden_layer_sizes": [8], "normalize_observations": True,
                                "distribution": "tanh_normal"}
    # brax evaluates before training and num_evals - 1 times after; the first of the two epochs
    # includes the 8-step prefill (2 actor steps of 4 envs) and rounds up to whole actor steps
    steps = [e["env_steps"] for e in index["curve"]]
    assert steps[0] == 0 and steps[-1] >= TINY.num_timesteps and len(steps) == TINY.num_evals
    assert [e["env_steps"] for e in seen] == steps and seen[0]["snapshot"] is None
    names = [r["name"] for r in index["snapshots"]]
    assert names == [f"step_{s:09d}" for s in steps[1:]] == [e["snapshot"] for e in seen[1:]]
    for r in index["snapshots"]:
        f = result.directory / r["file"]
        assert f.is_file() and 0 < f.stat().st_size < 2000  # 8-unit policy: a few hundred bytes
        assert np.isfinite(r["eval_return"]) and r["eval_length"] == 16.0  # fast never terminates
    assert index["labels"] == label_snapshots(index["snapshots"], TINY.medium_fraction)
    # the learner checkpoint of the last epoch stays (4 MB at full size); the replay part is dropped at the end
    assert [p.name for p in sorted((result.directory / ".resume").iterdir())] == ["learner", "replay"]
    assert not any((result.directory / ".resume" / "replay").iterdir())


def _same_bytes(a, b) -> bool:
    return all(jax.tree.leaves(jax.tree.map(lambda x, y: np.array_equal(np.asarray(x), np.asarray(y)), tuple(a), tuple(b))))


def test_sac_equals_brax_sac_train(run):
    # SACProgram is brax's sac.train without pmap: same parts, same key schedule, so the same params
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as brax_sac

    from ple_jax.behavior.train import training_wrapper
    from ple_jax.compat import ensure_brax_compat

    ensure_brax_compat()
    factory = lambda **kw: sac_networks.make_sac_networks(hidden_layer_sizes=TINY.hidden_layer_sizes, **kw)  # noqa: E731
    _, params, _ = brax_sac.train(environment=envs.get_environment("fast"), wrap_env_fn=training_wrapper(TINY.fresh_resets),
                                  network_factory=factory, **{**TINY.brax_kwargs(), "max_replay_size": min(TINY.max_replay_size, TINY.num_timesteps)})
    result, _ = run
    assert _same_bytes(result.params, params)


def test_stopped_run_resumes_to_the_bytes_of_an_uninterrupted_one(run, tmp_path):
    result, _ = run
    out = tmp_path / "resumed"
    first = train_behavior(envs.get_environment("fast"), TINY.replace(max_wall_s=1e-6), out, task="fast")
    assert first.index["status"] == "stopped: max_wall_s" and first.params is None
    assert [e["env_steps"] for e in first.index["curve"]] == [e["env_steps"] for e in result.index["curve"][:2]]
    # as if killed after the next evaluation was recorded but before its checkpoint landed: redone on resume
    index = read_index(out)
    ghost = dict(index["curve"][-1], env_steps=50)
    index["curve"].append(ghost)
    index["snapshots"].append({**ghost, "name": "step_000000050", "file": "step_000000050.msgpack"})
    (out / "index.json").write_text(json.dumps(index))
    second = train_behavior(envs.get_environment("fast"), TINY, out, task="fast", resume=True)
    assert second.index["status"] == "done"
    assert [e["env_steps"] for e in second.index["curve"]] == [e["env_steps"] for e in result.index["curve"]]
    assert [r["name"] for r in second.index["snapshots"]] == [r["name"] for r in result.index["snapshots"]]
    assert second.index["resumes"] == [{"epoch": 1, "env_steps": 36, "replay": True, "device": "cpu"}]
    assert _same_bytes(second.params, result.params)
    for r in result.index["snapshots"]:
        assert (out / r["file"]).read_bytes() == (result.directory / r["file"]).read_bytes()
    # a finished run resumes to itself, training nothing
    again = train_behavior(envs.get_environment("fast"), TINY, out, task="fast", resume=True)
    assert again.index == read_index(out) and again.params is None


def test_resume_without_replay_refills_and_finishes(run, tmp_path):
    import shutil

    out = tmp_path / "no-replay"
    train_behavior(envs.get_environment("fast"), TINY.replace(max_wall_s=1e-6), out, task="fast")
    shutil.rmtree(out / ".resume" / "replay")  # e.g. the learner part carried to another machine
    done = train_behavior(envs.get_environment("fast"), TINY, out, task="fast", resume=True)
    assert done.index["status"] == "done" and done.index["resumes"][0]["replay"] is False
    assert done.index["curve"][-1]["env_steps"] > done.index["curve"][1]["env_steps"]
    # it continued from the saved learner (not from scratch) but on a refilled buffer: other bytes
    result, _ = run
    assert not _same_bytes(done.params, result.params)


def test_resume_refuses_another_config(run, tmp_path):
    out = tmp_path / "other"
    train_behavior(envs.get_environment("fast"), TINY.replace(max_wall_s=1e-6), out, task="fast")
    with pytest.raises(PleInputError, match="batch_size: checkpoint 8 vs requested 16"):
        train_behavior(envs.get_environment("fast"), TINY.replace(batch_size=16), out, task="fast", resume=True)
    with pytest.raises(PleInputError, match="already holds index.json"):
        train_behavior(envs.get_environment("fast"), TINY, out, task="fast")  # without resume: never overwritten
    # a medium run (labels from another run's target) keeps its target: resuming without it is refused
    med = tmp_path / "medium"
    first = train_behavior(envs.get_environment("fast"), TINY.replace(max_wall_s=1e-6), med, task="fast", medium_return=-5.0)
    assert first.index["medium_return"] == -5.0
    assert first.index["labels"] == label_snapshots(first.index["snapshots"], TINY.medium_fraction, -5.0)
    with pytest.raises(PleInputError, match="started with medium_return -5.0, not None"):
        train_behavior(envs.get_environment("fast"), TINY, med, task="fast", resume=True)


def test_final_snapshot_equals_brax_params_and_brax_policy(run):
    result, _ = run
    snap = load_snapshot(result.directory, "final")
    same = jax.tree.map(lambda a, b: np.array_equal(np.asarray(a), np.asarray(b)), tuple(snap.params), tuple(result.params))
    assert all(jax.tree.leaves(same))
    obs = jnp.array([[0.0, 0.0], [0.3, 0.1], [-1.0, 2.0]])
    key = jax.random.PRNGKey(1)
    from brax.training.agents.sac import networks as sac_networks

    brax_policy = sac_networks.make_inference_fn(sac_networks_for(snap.network))
    for deterministic in (True, False):
        ours = load_policy(result.directory, "final", deterministic=deterministic)
        want, _ = brax_policy(result.params, deterministic=deterministic)(obs, key)
        np.testing.assert_allclose(np.asarray(ours(obs, key)), np.asarray(want), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(np.asarray(jax.jit(ours)(obs, key)), np.asarray(want), rtol=1e-5, atol=1e-6)


def test_policies_act(run):
    result, _ = run
    obs = jnp.zeros((5, 2))
    det = jax.jit(load_policy(result.directory, "expert", deterministic=True))
    sto = jax.jit(load_policy(result.directory, "expert", deterministic=False))
    a0, a1 = det(obs, jax.random.PRNGKey(0)), det(obs, jax.random.PRNGKey(1))
    assert a0.shape == (5, 1) and bool(jnp.all(jnp.abs(a0) <= 1.0))
    np.testing.assert_array_equal(np.asarray(a0), np.asarray(a1))  # deterministic ignores the key
    s0, s0b, s1 = sto(obs, jax.random.PRNGKey(0)), sto(obs, jax.random.PRNGKey(0)), sto(obs, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(np.asarray(s0), np.asarray(s0b))
    assert not np.allclose(np.asarray(s0), np.asarray(s1)) and bool(jnp.all(jnp.abs(s0) <= 1.0))
    assert det(jnp.zeros((2,)), jax.random.PRNGKey(0)).shape == (1,)  # unbatched obs [O] -> [A]
    # and it runs in the env: a full episode of the deterministic expert, returns finite
    snap = load_snapshot(result.directory, "expert")
    stats = jax.jit(make_episode_returns(envs.get_environment("fast"), make_policy_fn(snap.network, True), 3, 16))(
        snap.params, jax.random.PRNGKey(0))
    assert stats.returns.shape == (3,) and bool(jnp.all(jnp.isfinite(stats.returns)))
    np.testing.assert_array_equal(np.asarray(stats.lengths), [16, 16, 16])


def test_snapshots_found_by_label_name_and_steps(run):
    result, _ = run
    index = read_index(result.directory)
    final = index["snapshots"][-1]
    assert find_record(index, "final") == find_record(index, final["name"]) == find_record(index, final["env_steps"]) == final
    with pytest.raises(PleInputError, match="no snapshot 'nope'"):
        find_record(index, "nope")


def test_rollout_returns_known_answer():
    # action +1 every step: velocity 0.02 t, position 0.0004 t(t+1)/2; return over L steps 0.0002 L(L+1)(L+2)/3
    net = PolicyNetwork(obs_size=2, action_size=1)
    push = lambda params, obs, key: jnp.ones(obs.shape[:-1] + (1,))
    idle = lambda params, obs, key: -jnp.ones(obs.shape[:-1] + (1,))
    env = envs.get_environment("fast")
    for L in (5, 12):
        stats = make_episode_returns(env, push, 2, L)(None, jax.random.PRNGKey(0))
        np.testing.assert_allclose(np.asarray(stats.returns), [0.0002 * L * (L + 1) * (L + 2) / 3] * 2, rtol=1e-5)
        np.testing.assert_array_equal(np.asarray(stats.lengths), [L, L])
    np.testing.assert_array_equal(np.asarray(make_episode_returns(env, idle, 2, 5)(None, jax.random.PRNGKey(0)).returns), [0, 0])
    assert net.to_json()["hidden_layer_sizes"] == [256, 256]


def test_labels_known_answer():
    recs = [{"name": f"s{i}", "eval_return": r} for i, r in enumerate([10.0, 300.0, 900.0, 2400.0, 3000.0, 2800.0])]
    # best 3000 (s4); medium: closest to 1000 among s0..s4 is 900 (s2); final s5
    assert label_snapshots(recs, 1 / 3) == {"expert": "s4", "medium": "s2", "final": "s5"}
    assert label_snapshots(recs, 0.8) == {"expert": "s4", "medium": "s3", "final": "s5"}
    assert label_snapshots([], 1 / 3) == {}
    # a medium run: the target comes from another run's expert (1/3 of 3600 = 1200), not from its own best
    assert label_snapshots(recs, 1 / 3, medium_return=1200.0) == {"expert": "s4", "medium": "s2", "final": "s5"}
    assert label_snapshots(recs, 1 / 3, medium_return=2000.0) == {"expert": "s4", "medium": "s3", "final": "s5"}


def test_medium_target_of_an_expert_run_is_a_third_of_its_best():
    from ple_jax.behavior import medium_target_of

    index = read_index(COMMITTED / "hopper")
    best = max(r["eval_return"] for r in index["snapshots"])
    assert medium_target_of(COMMITTED / "hopper") == pytest.approx(best / 3)
    with pytest.raises(PleInputError, match="no index.json"):
        medium_target_of(COMMITTED)


def test_bad_directories_are_refused(run, tmp_path):
    result, _ = run
    with pytest.raises(PleInputError, match="no index.json"):
        read_index(tmp_path)
    with pytest.raises(PleInputError, match="already holds index.json"):
        SnapshotWriter(result.directory, PolicyNetwork(2, 1), {}, 1 / 3)
    # a damaged snapshot file is reported with its path, not as a msgpack traceback
    broken = tmp_path / "broken"
    broken.mkdir()
    index = read_index(result.directory)
    (broken / "index.json").write_text(json.dumps(index))
    for r in index["snapshots"]:
        (broken / r["file"]).write_bytes(b"\x00not msgpack")
    with pytest.raises(PleInputError, match="not a policy snapshot"):
        load_snapshot(broken, "final")
    # a snapshot of another network shape is refused
    other = dict(index, network=dict(index["network"], hidden_layer_sizes=[4]))
    (broken / "index.json").write_text(json.dumps(other))
    for r in index["snapshots"]:
        (broken / r["file"]).write_bytes((result.directory / r["file"]).read_bytes())
    with pytest.raises(PleInputError, match="shapes differ"):
        load_snapshot(broken, "final")


def test_refill_copes_with_a_reset_state_that_repeats_an_array():
    """The MJX envs' batched reset state holds one array in two leaves (obs and info['final_obs']); the refill of a
    resume without replay donates its state to the prefill, so it must copy each leaf first (it failed with
    "Attempt to donate the same buffer twice" on a halfcheetah expert's resume)."""
    from ple_jax.behavior import sac
    from ple_jax.behavior.train import training_wrapper

    program = sac.SACProgram(envs.get_environment("fast"), TINY, training_wrapper(TINY.fresh_resets))
    batched = program.env

    class ObsTwice:  # the batched env, its reset state's final_obs the very array of its obs
        def __getattr__(self, name):
            return getattr(batched, name)

        def reset(self, rng):
            s = batched.reset(rng)
            return s.replace(info={**s.info, "final_obs": s.obs})

    state = program.start()
    program.env = ObsTwice()
    state = program.refill(state)
    assert int(state.resumed_without_replay) == 1 and np.isfinite(np.asarray(state.buffer.data)).all()
