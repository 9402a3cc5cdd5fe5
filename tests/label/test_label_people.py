"""Drawing and simulated people, with known answers: MuJoCo kinematics vs the planar walker chain, the
page's geometry vs qpos, and a simulated person whose every stored label follows their utility (T = 0)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ple_jax.label.people import choose_option, choose_pair, panel, person_utility, standardiser
from ple_jax.label.render import BodyRenderer
from ple_jax.tasks import SimulatedPerson, infer_task
from ple_jax.tasks.walker2d import walker_features, walker_feet
from ple_jax.label.simulate import SimulationConfig, run_person


def walker_states(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n random walker2d states within joint ranges -> (qpos [n, 9], obs [n, 17])."""
    rng = np.random.default_rng(seed)
    qpos = np.zeros((n, 9))
    qpos[:, 0] = rng.uniform(-2, 2, n)
    qpos[:, 1] = rng.uniform(0.9, 1.4, n)
    qpos[:, 2] = rng.uniform(-0.8, 0.8, n)
    qpos[:, [3, 6]] = rng.uniform(-2.5, 0, (n, 2))  # thighs: range [-150°, 0]
    qpos[:, [4, 7]] = rng.uniform(-2.5, 0, (n, 2))  # knees
    qpos[:, [5, 8]] = rng.uniform(-0.7, 0.7, (n, 2))  # feet
    qvel = rng.normal(0, 1, (n, 9))
    return qpos, np.concatenate([qpos[:, 1:], qvel], -1)


def test_walker_feet_match_mujoco_kinematics():
    r = BodyRenderer("walker2d")
    m, d = r.model, mujoco.MjData(r.model)
    qpos, obs = walker_states(16)
    right, left = (np.asarray(a) for a in walker_feet(jnp.asarray(obs)))
    jid = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ("foot_joint", "foot_left_joint")}
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)  # joint anchors (xanchor) are filled here
        for got, joint in ((right[i], "foot_joint"), (left[i], "foot_left_joint")):
            ankle = d.xanchor[jid[joint]]
            np.testing.assert_allclose(got, [ankle[0] - q[0], ankle[2]], atol=1e-5)


def test_renderer_geometry_is_the_body_pose():
    w = BodyRenderer("walker2d")
    standing = w.segments(w.model.qpos0[None])[0]
    names = [g["name"] for g in w.geoms()]
    torso = standing[names.index("torso_geom")]
    np.testing.assert_allclose(sorted([torso[1], torso[3]]), [1.05, 1.45], atol=1e-6)  # vertical, 0.2 either side of 1.25
    np.testing.assert_allclose([torso[0], torso[2]], [0.0, 0.0], atol=1e-6)
    foot = standing[names.index("foot_geom")]
    np.testing.assert_allclose([foot[1], foot[3]], [0.1, 0.1], atol=1e-6)  # flat on the ground, 0.2 long
    assert abs(foot[2] - foot[0]) == pytest.approx(0.2, abs=1e-6)
    # obs -> qpos: root x integrated from v_x at the task's time step
    qpos, obs = walker_states(5, seed=1)
    obs[:, 8] = 1.5
    rec = w.qpos_from_observations(obs, x0=2.0)
    np.testing.assert_allclose(rec[:, 1:], qpos[:, 1:], atol=1e-6)
    np.testing.assert_allclose(rec[:, 0], 2.0 + 1.5 * w.dt * np.arange(5), atol=1e-9)
    # the point mass is drawn where qpos puts it (top view)
    p = BodyRenderer("pointmass")
    xy = np.array([[0.0, 0.0], [0.3, -0.2], [1.0, 2.0]])
    seg = p.segments(xy)
    np.testing.assert_allclose(seg[:, 0, :2], xy, atol=1e-9)
    np.testing.assert_allclose(seg[:, 0, 2:], xy, atol=1e-9)
    assert infer_task(4) == "pointmass" and infer_task(11) == "hopper" and infer_task(17, ("walker2d-qd.hdf5",)) == "walker2d"
    from ple_jax.errors import PleInputError

    with pytest.raises(PleInputError, match="pass --task"):
        infer_task(17, ("data.hdf5",))


def test_walker_gait_features_known_values():
    qpos, obs = walker_states(1, seed=3)
    seg = np.repeat(obs, 4, 0)  # a still segment [4, 17]
    f = np.asarray(jax.jit(walker_features)(jnp.asarray(seg)))
    right, left = (np.asarray(a)[0] for a in jax.jit(walker_feet)(jnp.asarray(obs)))
    rear = right if right[0] < left[0] else left
    expect = [obs[0, 8], obs[0, 0], -abs(obs[0, 1]), rear[1], 0.5 * (abs(obs[0, 3]) + abs(obs[0, 6])),
              0.5 * (abs(obs[0, 11]) + abs(obs[0, 14])), abs(right[0] - left[0])]
    np.testing.assert_allclose(f, expect, rtol=1e-5, atol=1e-6)


def test_choices_follow_bradley_terry():
    person = SimulatedPerson("east", "Head east.", (1.0, 0.0, 0.0, 0.0))
    scaled = lambda o: panel("pointmass").features(o)
    t = np.arange(6)[:, None] * 0.1
    east = np.concatenate([t, 0 * t, np.ones_like(t), 0 * t], -1)  # moving east at 1 m/s
    west = east * np.array([-1, 1, -1, 1])
    key = jax.random.PRNGKey(0)
    assert choose_pair(key, person, scaled, east, west, 0.0) == "left"
    assert choose_pair(key, person, scaled, west, east, 0.0) == "right"
    assert choose_pair(key, person, scaled, east, east, 0.0) == "tie"
    assert choose_pair(key, person, scaled, east, west, 0.0, tie_margin=5.0) == "tie"
    # T > 0: the share of "left" over many keys is σ(Δu / T) (Δu = 2 here)
    picks = [choose_pair(jax.random.PRNGKey(i), person, scaled, east, west, 2.0) == "left" for i in range(200)]
    assert abs(np.mean(picks) - 1 / (1 + np.exp(-1.0))) < 0.1  # 3.2 s.e.
    options = np.stack([west, east, west])
    assert choose_option(key, person, scaled, options, 0.0) == 1


def test_a_simulated_person_labels_through_http_by_their_utility(make_server, backend):
    """T = 0: every stored label is the side with the higher utility (recomputed here from the stored
    pairs and the dataset, not from what the driver reports)."""
    server, store = make_server()
    p = panel("pointmass")
    scaled = standardiser(p.features, backend.obs, backend.lengths, backend.horizon)
    person = p.person("eastbound")
    report = run_person(server.experimenter, person, scaled, SimulationConfig(temperature=0.0, adapt=False))
    uid = store.user_id("eastbound")
    assert store.criterion(uid) == "Head east."
    lab = store.labelled_pairs(uid)
    h = backend.horizon
    seg = lambda e, s: backend.obs[e, s:s + h]
    u1 = np.array([person_utility(person, scaled, seg(e, s)) for e, s in zip(lab["episode_1"], lab["start_1"])])
    u2 = np.array([person_utility(person, scaled, seg(e, s)) for e, s in zip(lab["episode_2"], lab["start_2"])])
    expect = np.where(u1 > u2, 1.0, np.where(u1 < u2, 0.0, 0.5))
    assert lab["label"].size == backend.cfg.pairs == report["labels"]
    np.testing.assert_array_equal(lab["label"], expect)
    assert report["label_agreement"] == 1.0
    assert len(set(lab["label"].tolist())) > 1  # the toy data's two headings give both answers
