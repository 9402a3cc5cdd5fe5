"""How far z steers a planner toward a simulated person (analysis/steer.py, `ple-jax steer`): per-episode utilities,
the clean oracle pairs, and a report whose conditions share their start states and noise, on the untrained toy
checkpoint (its conditioning is random, not ignored, so different z's give different plans)."""

import json

import numpy as np
import pytest

from ple_jax.analysis.steer import CONDITIONS, SteerConfig, episode_utilities, draw_clean_pairs, steer_report
from ple_jax.cli import main
from ple_jax.data.labels import save_labels
from ple_jax.data.teacher import scripted_teacher
from ple_jax.errors import PleInputError

PEOPLE = ("eastbound", "westbound")


def test_episode_utility_is_the_mean_over_whole_segments():
    obs = np.zeros((3, 10, 2))
    obs[0, :, 0] = np.arange(10)  # segments of 4: [0..3], [4..7]; steps 8, 9 are left over
    obs[1, :, 0] = 5.0
    lengths = np.array([10, 6, 3])  # episode 1 has one whole segment, episode 2 none
    util = lambda seg: seg[..., 0].mean(-1)  # [N, H, S] -> [N]
    got = episode_utilities(util, obs, lengths, 4)
    np.testing.assert_allclose(got[:2], [(1.5 + 5.5) / 2, 5.0])
    assert np.isnan(got[2])


def test_clean_pairs_take_winners_from_top_and_losers_from_bottom():
    lengths = np.array([20, 30, 12, 40, 25, 18])
    pairs = draw_clean_pairs(np.random.default_rng(0), [np.array([0, 1]), np.array([5])], [np.array([3]), np.array([2, 4])],
                         lengths, 8, counts=[7, 3], n=9)
    assert pairs.episode_w.shape == (2, 9)
    np.testing.assert_array_equal(np.asarray(pairs.valid).sum(-1), [7, 3])
    assert set(pairs.episode_w[0]) <= {0, 1} and set(pairs.episode_l[0]) == {3}
    assert set(pairs.episode_w[1]) == {5} and set(pairs.episode_l[1]) <= {2, 4}
    for e, s in ((pairs.episode_w, pairs.start_w), (pairs.episode_l, pairs.start_l)):
        assert (s >= 0).all() and (s + 8 <= lengths[e]).all()  # whole segments of their episode


@pytest.fixture(scope="module")
def toy(scored_toy, tmp_path_factory):
    from ple_jax.data.d4rl import load_d4rl
    from ple_jax.pretrain import load_pretrained

    data, run, _ = scored_toy
    d = tmp_path_factory.mktemp("steer")
    pre = load_pretrained(run)
    episodes = load_d4rl(data, horizon=8)[0].episodes
    labels = {n: scripted_teacher(i, episodes, 12, query_length=8) for i, n in enumerate(PEOPLE)}
    save_labels(d / "people.json", labels, horizon=8)
    return data, run, d, pre, episodes, labels


def test_report_pairs_its_conditions_and_ranks_each_persons_episodes(toy):
    from ple_jax.analysis.latent import episode_embeddings
    from ple_jax.config import AdaptConfig, SampleConfig
    from ple_jax.label.people import panel, person_utility, standardiser
    from ple_jax.pretrain import prepare_data

    data, run, d, pre, episodes, labels = toy
    cfg = SteerConfig(top=2, plans=8, chain=2, seed=3, sample=SampleConfig(n_steps=4, u=0.02, v=1.0),
                      adapt=AdaptConfig(n_steps=20, batch_size=4, chunk_size=10, lr=2e-2), u_values=(0.02, 3.0))
    doc = steer_report(pre, episodes, labels, "pointmass", cfg, progress=lambda s: None)
    assert list(doc["people"]) == list(PEOPLE)
    obs, lengths = np.asarray(episodes.observations), np.asarray(episodes.lengths)
    scaled = standardiser(panel("pointmass").features, obs, lengths, 8)
    z_all = np.asarray(episode_embeddings(pre.trainer.planner, pre.params, prepare_data(episodes, pre.trainer.model_cfg, pre.normalizer)))
    for name, r in doc["people"].items():
        assert list(r["conditions"]) == list(CONDITIONS) + ["ple@u=0.02", "ple@u=3"]
        # the top / bottom episodes are the person's best and worst, by their utility of each episode's segments
        person = panel("pointmass").person(name)
        per_ep = [np.mean([person_utility(person, scaled, obs[e, s : s + 8][None])[0] for s in range(0, lengths[e] - 7, 8)])
                  for e in range(len(lengths))]
        order = np.argsort(per_ep)
        assert set(r["top_episodes"]) == set(order[-2:]) and set(r["bottom_episodes"]) == set(order[:2])
        assert r["episode_utility"]["top"] > r["episode_utility"]["all"] > r["episode_utility"]["bottom"]
        # the same z's, u, start states and noise give the same plans: 'ple@u=0.02' is 'ple' exactly
        assert r["conditions"]["ple@u=0.02"] == r["conditions"]["ple"]
        # a different u or z gives different plans (z reaches the network row by row)
        assert r["conditions"]["ple@u=3"] != r["conditions"]["ple"]
        assert r["conditions"]["oracle-top"] != r["conditions"]["oracle-bottom"]
        paired = r["reach"]["mean"]
        assert paired == pytest.approx(r["conditions"]["oracle-top"]["mean"] - r["conditions"]["oracle-bottom"]["mean"], abs=1e-5)
        # z_w's position on the axis from the bottom episodes' mean f(τ_full) (0) to the top's (1)
        zt, zb = z_all[r["top_episodes"]].mean(0), z_all[r["bottom_episodes"]].mean(0)
        want = (np.asarray(r["z_w"]) - zb) @ (zt - zb) / ((zt - zb) @ (zt - zb))
        assert r["z_distance"]["z_w_along"] == pytest.approx(want, rel=1e-4, abs=1e-5)
        assert np.isfinite(r["clean_pairs"]["z_w_along"])
    # eastbound and westbound rank the episodes in opposite orders
    east, west = doc["people"]["eastbound"], doc["people"]["westbound"]
    assert set(east["top_episodes"]) == set(west["bottom_episodes"])
    assert east["conditions"]["diffuser"] != west["conditions"]["diffuser"]  # scored by different utilities
    with pytest.raises(PleInputError, match="multiple of top"):
        steer_report(pre, episodes, labels, "pointmass", SteerConfig(top=3, plans=8))
    with pytest.raises(PleInputError, match="unknown simulated person 'alice'"):
        steer_report(pre, episodes, {"alice": labels["eastbound"]}, "pointmass", cfg)
    with pytest.raises(PleInputError, match="no simulated people for task"):
        steer_report(pre, episodes, labels, "nosuchtask", cfg)


def test_steer_command_writes_report_and_plot(toy, capsys):
    data, run, d, *_ = toy
    out = d / "out"
    argv = ["steer", "--checkpoint", str(run), "--dataset", str(data), "--labels", str(d / "people.json"), "--out", str(out),
            "--task", "pointmass", "--top", "2", "--plans", "8", "--chain", "2", "--seed", "3", "--sample.n-steps", "4",
            "--adapt.n-steps", "20", "--adapt.chunk-size", "10", "--adapt.batch-size", "4", "--u-values", "0.02", "3"]
    assert main(argv) == 0
    doc = json.loads((out / "steer.json").read_text())
    assert doc["format"] == "ple_jax.steer/1" and doc["checkpoint_step"] == 0 and set(doc["people"]) == set(PEOPLE)
    assert doc["config"]["u_values"] == [0.02, 3.0] and doc["people"]["eastbound"]["conditions"]["ple@u=3"]["se"] > 0
    assert (out / "steer.png").stat().st_size > 5000
    # the clean pairs, as labels: winners from the person's top episodes, losers from their bottom ones
    from ple_jax.data.labels import load_labels

    clean, horizon = load_labels(out / "clean-pairs.json")
    assert horizon == 8 and set(clean) == set(PEOPLE)
    for name, lab in clean.items():
        r = doc["people"][name]
        assert lab.num_pairs == 12 and set(np.asarray(lab.label)) == {1.0}
        assert set(np.asarray(lab.episode_1)) <= set(r["top_episodes"]) and set(np.asarray(lab.episode_2)) <= set(r["bottom_episodes"])
    assert "PLE lift" in capsys.readouterr().out
    # each person's best episode's z as a PLE file (z_w = z_l), for `ple-jax evaluate --ple --people-dataset`
    from ple_jax.adapt.io import load_ple

    oracle = load_ple(out / "oracle-ple.json", d_e=4)
    for name, (zw, zl) in oracle.items():
        np.testing.assert_array_equal(zw, zl)
        np.testing.assert_allclose(zw, doc["people"][name]["z_top_episode"], rtol=1e-6)
    assert main(argv[:-3] + ["--top", "3"]) == 2
    assert "multiple of top" in capsys.readouterr().err
    save_labels(d / "h4.json", {"eastbound": scripted_teacher(0, toy[4], 4, query_length=4)}, horizon=4)
    assert main(["steer", "--checkpoint", str(run), "--dataset", str(data), "--labels", str(d / "h4.json"), "--out", str(out),
                 "--task", "pointmass"]) == 2
    assert "horizon 4" in capsys.readouterr().err
