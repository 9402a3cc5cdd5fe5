"""ple_jax.qd: the feet-contact descriptor on known poses, and MAP-Elites (QDax) with the committed SAC walker
policy as the seed genotype on a cheap walker-shaped env (pure JAX: an MJX walker compile costs minutes on
CI's CPU; the real task runs in `ple-jax qd train`): it fills cells, a killed run resumes to the
uninterrupted result, and the export is a loadable D4RL file whose infos name each step's cell."""

import json

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State
from flax import struct

from ple_jax.qd.map_elites import QDConfig, export_dataset, feet_contact, load_repertoire, plot_coverage, prune_repertoire, train_qd


def pose(z=1.2, pitch=0.0, right=(0.0, 0.0), left=(0.0, 0.0)):
    """walker2d obs [17] with torso height z, pitch, (thigh, knee) angles of each leg, zero velocities."""
    o = np.zeros(17, np.float32)
    o[0], o[1], o[2], o[3], o[5], o[6] = z, pitch, right[0], right[1], left[0], left[1]
    return o


def test_feet_contact_on_known_poses():
    # standing straight at z = 1.2: both ankles 1.2 − 0.2 − 0.45 − 0.5 = 0.05 m high, on the ground
    stand = np.stack([pose()] * 4)
    np.testing.assert_allclose(feet_contact(jnp.asarray(stand), jnp.ones(4), 0.08), [1.0, 1.0])
    # right knee bent by 90°: the right shin is horizontal, its ankle 0.5 m above the left one
    lifted = np.stack([pose(right=(0.0, 1.5708))] * 2 + [pose()] * 2)
    np.testing.assert_allclose(feet_contact(jnp.asarray(lifted), jnp.ones(4), 0.08), [0.5, 1.0], atol=1e-6)
    # steps after the episode ended don't count
    np.testing.assert_allclose(feet_contact(jnp.asarray(lifted), jnp.asarray([1.0, 0, 0, 0]), 0.08), [0.0, 1.0])


@struct.dataclass
class Pipe:
    qpos: jax.Array  # [9]
    qvel: jax.Array  # [9]


class ToyWalker(Env):
    """Walker2d-shaped (obs 17, action 6) kinematic toy: joint angles follow the actions; reward favours
    moving the first joint; never terminates. Compiles in a second."""

    episode_length = 12

    @property
    def observation_size(self):
        return 17

    @property
    def action_size(self):
        return 6

    @property
    def backend(self):
        return "toy"

    def _obs(self, q, v):
        return jnp.concatenate([q[1:], v])

    def reset(self, rng):
        q = jnp.zeros(9).at[1].set(1.2) + 0.01 * jax.random.normal(rng, (9,))
        p = Pipe(q, jnp.zeros(9))
        z = jnp.zeros(())
        return State(pipeline_state=p, obs=self._obs(q, p.qvel), reward=z, done=z, metrics={}, info={})

    def step(self, state, action):
        p = state.pipeline_state
        v = p.qvel.at[3:].set(action)
        q = p.qpos.at[3:].add(0.2 * action)
        return state.replace(pipeline_state=Pipe(q, v), obs=self._obs(q, v), reward=action[0] - 0.1 * jnp.sum(action**2), done=jnp.zeros(()))


TOY = ToyWalker()  # one instance: train_qd caches its compiled programs per (config, env)


@pytest.fixture(scope="module")
def qd_run(tmp_path_factory):
    """A full run seeded from a small SAC-shaped snapshot written here (16 × 16: the committed 256 × 256 walker
    policy compiles for longer; `ple-jax qd train` on the real MJX walker was smoke-run by hand)."""
    from ple_jax.behavior.config import PolicyNetwork
    from ple_jax.behavior.snapshots import SnapshotWriter, params_template

    d = tmp_path_factory.mktemp("qd")
    net = PolicyNetwork(17, 6, (16, 16), True)
    writer = SnapshotWriter(d / "policy", net, {"task": "walker2d"}, 1 / 3)
    writer.record_eval({"env_steps": 0, "eval_return": 0.0})
    writer.add(params_template(net), {"env_steps": 0, "eval_return": 0.0})
    cfg = QDConfig(policies=str(d / "policy"), iterations=4, batch_size=8, grid=4, episode_length=12, init_sigma=0.5, iso_sigma=0.2,
                   line_sigma=0.2, checkpoint_every=2)
    full = train_qd(cfg, d / "full", progress=False, env=TOY)
    return d, full, cfg


def test_map_elites_fills_cells_and_a_killed_run_resumes_to_the_same_repertoire(qd_run):
    d, full, CFG = qd_run
    assert full["filled"] >= 2 and np.isfinite(full["max_fitness"])  # the perturbed seed policies differ in gait
    cut = train_qd(CFG, d / "cut", progress=False, stop_after=1, env=TOY)  # "killed" after iteration 1 (checkpoint at 0)
    resumed = train_qd(CFG, d / "cut", progress=False, env=TOY)  # resumes from iteration 0
    assert cut["filled"] <= resumed["filled"]
    a, cfg_a, it_a = load_repertoire(d / "full")
    b, _, it_b = load_repertoire(d / "cut")
    assert it_a == it_b == 4 and cfg_a.grid == 4
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(Exception, match="another config"):
        train_qd(CFG.__class__(**{**CFG.__dict__, "grid": 5}), d / "cut", progress=False, env=TOY)


def test_a_time_budget_stops_with_a_checkpoint_and_a_rerun_ends_at_the_uninterrupted_repertoire(qd_run):
    d, _, CFG = qd_run
    train_qd(CFG, d / "budget", progress=False, env=TOY, max_minutes=0.0)  # out of time after the first iteration
    _, _, it = load_repertoire(d / "budget")
    assert it == 1  # checkpointed there although checkpoint_every is 2
    train_qd(CFG, d / "budget", progress=False, env=TOY)
    a, _, it_a = load_repertoire(d / "full")
    b, _, it_b = load_repertoire(d / "budget")
    assert it_a == it_b == 4
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_export_writes_a_d4rl_file_whose_infos_name_each_steps_cell(qd_run, tmp_path):
    from ple_jax.data.d4rl import load_d4rl

    d, full, _ = qd_run
    out = tmp_path / "walker-qd.hdf5"
    s = export_dataset(d / "full", out, episodes=10, env=TOY)
    assert s["episodes"] == 10 and s["transitions"] == 10 * 12 and not out.with_name(out.name + ".tmp").exists()
    data, report = load_d4rl(out, horizon=4)
    assert data.episodes.num_episodes == 10
    from ple_jax.data.build import dataset_info  # what `ple-jax data info` prints for a file without a build summary

    info = dataset_info(out)
    assert info["num_episodes"] == 10 and info["num_transitions"] == 120 and info["attrs"]["qd_run"]["iteration"] == 4
    payload, _, _ = load_repertoire(d / "full")
    fit = np.asarray(payload["fitnesses"])
    with h5py.File(out) as f:
        cells = f["infos/cell"][:]
        desc = f["infos/descriptor"][:]
        assert cells.shape == (120,) and desc.shape == (120, 2)
        assert np.isfinite(fit[cells]).all() and (fit[cells] >= s["min_return"]).all()  # only filled cells at or above the floor
        np.testing.assert_array_equal(desc, np.asarray(payload["descriptors"])[cells])
        assert f["qpos"].shape == (120, 9) if "qpos" in f else f["infos/qpos"].shape == (120, 9)
    chunked = tmp_path / "chunked.hdf5"
    export_dataset(d / "full", chunked, episodes=10, env=TOY, chunk_episodes=4)  # 3 calls, the last one padded
    with h5py.File(out) as f, h5py.File(chunked) as g:
        np.testing.assert_array_equal(f["infos/cell"][:], g["infos/cell"][:])
        for k in ("observations", "actions", "rewards"):  # the same episodes; a batch of another size rounds differently
            np.testing.assert_allclose(f[k][:], g[k][:], rtol=1e-6, atol=1e-6)
        assert json.loads(g.attrs["qd_run"])["chunk_episodes"] == 4
    plot_coverage(payload, QDConfig(grid=4), tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 3000


def test_a_pruned_repertoire_keeps_only_the_exported_elites_and_exports_the_same_dataset(qd_run, tmp_path):
    d, _, CFG = qd_run
    s = prune_repertoire(d / "full", tmp_path / "elites")
    full, _, it = load_repertoire(d / "full")
    pruned, _, it_p = load_repertoire(tmp_path / "elites")
    assert it_p == it and s["kept"] >= 1
    np.testing.assert_array_equal(np.asarray(full["fitnesses"]), np.asarray(pruned["fitnesses"]))
    fit = np.asarray(full["fitnesses"])
    kept = np.isfinite(fit) & (fit >= s["min_return"])
    for x, y in zip(jax.tree_util.tree_leaves(full["genotypes"]), jax.tree_util.tree_leaves(pruned["genotypes"])):
        np.testing.assert_array_equal(np.asarray(y)[kept], np.asarray(x)[kept])
        assert not np.asarray(y)[~kept].any()  # every other genotype is gone
    assert (~kept).any()  # the toy repertoire has cells below the median, so something was removed
    a, b = tmp_path / "a.hdf5", tmp_path / "b.hdf5"
    export_dataset(d / "full", a, episodes=6, env=TOY)
    export_dataset(tmp_path / "elites", b, episodes=6, env=TOY)
    with h5py.File(a) as f, h5py.File(b) as g:
        for k in ("observations", "actions", "rewards", "infos/cell"):
            np.testing.assert_array_equal(f[k][:], g[k][:])
    with pytest.raises(Exception, match="pruned"):
        export_dataset(tmp_path / "elites", tmp_path / "c.hdf5", episodes=2, env=TOY, min_return=s["min_return"] - 1.0)
    with pytest.raises(Exception, match="pruned"):
        train_qd(CFG, tmp_path / "elites", progress=False, env=TOY)
