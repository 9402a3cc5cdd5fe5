"""`ple-jax ablate`: prior × seed × N_adapt sweeps and every u in one rollout, on a toy point-mass checkpoint
(untrained: the command's plumbing and the adaptation's loss are what is checked, not a score)."""

import json

from ple_jax.cli import main


def _eastbound_labels(path, n: int) -> None:
    """n random labelled pairs of the toy's 8-step segments, for the simulated person 'eastbound'."""
    import jax.numpy as jnp
    import numpy as np

    from ple_jax.data.labels import PreferenceLabels, save_labels

    rng = np.random.default_rng(0)
    e1, e2 = rng.integers(0, 40, n), rng.integers(0, 40, n)
    s1, s2 = rng.integers(0, 20 - 8 + 1, n), rng.integers(0, 20 - 8 + 1, n)
    labels = PreferenceLabels(*(jnp.asarray(x) for x in (e1, s1, e2, s2)), label=jnp.asarray(rng.integers(0, 2, n).astype(np.float32)))
    save_labels(path, {path.stem: labels}, 8)


def test_ablate_rows_people_scores_tables_and_loss_falling_with_n_adapt(scored_toy, tmp_path, capsys):
    """The prior × seed × u grid and the N_adapt sweep in one run. --people: the label file's one user is a simulated
    person and every row is scored with their own utility of its executed episodes (eastbound: + standardised
    eastward motion); the per-row table is sorted by inversion loss; every row carries its inverted z pair."""
    import numpy as np

    data, run, _ = scored_toy
    _eastbound_labels(tmp_path / "eastbound.json", 12)
    out = tmp_path / "abl"
    base = ["ablate", "--checkpoint", str(run), "--dataset", str(data), "--task", "pointmass", "--out", str(out), "--no-progress"]
    argv = base + ["--labels", str(tmp_path / "eastbound.json"), "--people", "--n-adapt", "20", "--n-adapt-sweep", "2", "60",
                   "--u", "0", "0.5", "--seeds", "2", "--episodes", "2", "--n-steps", "16", "--adapt.batch-size", "4",
                   "--adapt.chunk-size", "2", "--adapt.lr", "0.05", "--sample.n-steps", "2"]
    assert main(argv) == 0
    doc = json.loads((out / "ablate.json").read_text())
    rows = doc["rows"]
    # 3 priors × 2 seeds × 2 u, then the N_adapt sweep at the default u 0.02: N = 2, 60 and (0.02 is not
    # among --u) N = 20, each for 2 seeds
    assert doc["person"] == "eastbound" and len(rows) == 12 + 6
    main_rows = [r for r in rows if r["n_adapt"] == 20 and r["u"] in (0.0, 0.5)]
    assert sorted({(r["prior"], r["seed"], r["u"]) for r in main_rows}) == sorted(
        (p, s, u) for p in ("uniform", "gaussian", "fixed") for s in (0, 1) for u in (0.0, 0.5))
    sweep = {(r["n_adapt"], r["seed"]): r["paired_loss"] for r in rows if r["u"] == 0.02}
    assert sorted(sweep) == [(n, s) for n in (2, 20, 60) for s in (0, 1)]
    for s in (0, 1):  # the inversion lowers its loss (scored on the same minibatches for every row) with more updates
        assert sweep[(60, s)] < sweep[(2, s)]
    assert all(len(r["returns"]) == 1 and len(r["returns"][0]) == 2 for r in rows)  # [seeds, episodes]
    pairs = {}  # each adaptation's inverted (z_w, z_l) in [0, 1], shared by its u rows, its own for every adaptation
    for r in rows:
        pairs.setdefault((r["prior"], r["seed"], r["n_adapt"]), set()).add((tuple(r["z_w"]), tuple(r["z_l"])))
    assert len(pairs) == 6 + 4 and all(len(v) == 1 for v in pairs.values())
    early = [next(iter(v)) for k, v in pairs.items() if k[2] <= 20]  # (at N = 60 both seeds reach the same corner of [0, 1]^4)
    assert len(set(early)) == len(early) == 8
    assert all(len(r["z_w"]) == len(r["z_l"]) == len(rows[0]["z_w"]) > 1 and 0 <= min(r["z_w"] + r["z_l"]) <= max(r["z_w"] + r["z_l"]) <= 1 for r in rows)
    for r in rows:  # scored with the person's own utility: their feature per episode
        assert r["utility"]["episodes"] == 2
        np.testing.assert_allclose(r["utility"]["per_episode"], r["features"]["eastward"], rtol=1e-5, atol=1e-6)
        assert r["utility"]["mean"] == np.mean(r["utility"]["per_episode"])
    md = (out / "ablate.md").read_text()
    tables, listed = md.split("Every row, by inversion loss")
    assert "eastbound's own utility" in tables and "N_adapt sweep" in tables
    assert tables.count("\n| uniform |") == tables.count("\n| gaussian |") == tables.count("\n| fixed |") == 1
    listed = [l for l in listed.splitlines() if l.split(" | ")[0] in ("| uniform", "| gaussian", "| fixed")]
    losses = [float(l.split(" | ")[4]) for l in listed]
    assert len(listed) == len(rows) and losses == sorted(losses)
    assert (out / "ablate.png").stat().st_size > 5000
    capsys.readouterr()
    assert main(base + ["--teacher-queries", "12", "--priors", "laplace"]) == 2
    assert "--priors must be distinct names" in capsys.readouterr().err
    assert main(base + ["--teacher-queries", "12", "--u", "-1"]) == 2
    assert "--u must be non-empty and >= 0" in capsys.readouterr().err
    assert main(base + ["--teacher-queries", "12", "--people"]) == 2
    assert "--people needs --labels" in capsys.readouterr().err
    _eastbound_labels(tmp_path / "alice.json", 12)
    assert main(base + ["--labels", str(tmp_path / "alice.json"), "--people"]) == 2  # refused before adapting
    assert "unknown simulated person 'alice'" in capsys.readouterr().err


def test_seed_summary_spread_over_seeds_and_rank_of_loss_against_utility():
    """Three seeds at one (N_adapt, u): the mean, between-seed s.d. and mean row s.e. of their utilities, the lowest-loss
    row's utility, the relative loss spread, Spearman's rank correlation (loss rising as utility falls: −1) and how far
    apart the seeds' z pairs lie; rows of another N_adapt at the same u are a group of their own."""
    import numpy as np
    import pytest

    from ple_jax.experiments.ablate import seed_summary
    from ple_jax.errors import PleInputError

    z_w, z_l = [[0.0, 0.0], [3.0, 4.0], [0.0, 4.0]], [[0.0, 1.0], [3.0, 4.0], [0.0, 4.0]]  # pairwise |Δz_w|: 5, 4, 3
    rows = [{"n_adapt": 300, "u": 0.02, "seed": s, "paired_loss": l, "utility": {"mean": m, "se": se}, "z_w": zw, "z_l": zl}
            for s, l, m, se, zw, zl in zip((0, 1, 2), (0.250, 0.252, 0.251), (1.0, 0.5, 0.8), (0.1, 0.2, 0.3), z_w, z_l)]
    more = [{"n_adapt": 5000, "u": 0.02, "seed": s, "paired_loss": 0.2 + s, "utility": {"mean": 2.0 - s, "se": 0.1}} for s in (0, 1)]
    two = [{"n_adapt": 300, "u": 2.0, "seed": 0, "paired_loss": 0.3, "utility": {"mean": None, "se": None}},
           {"n_adapt": 300, "u": 2.0, "seed": 1, "paired_loss": 0.3, "utility": {"mean": 1.0, "se": 0.1}}]
    got, other = seed_summary({"person": "upright", "rows": rows + more})
    assert (got["person"], got["n_adapt"], got["u"], got["seeds"]) == ("upright", 300, 0.02, 3)
    assert got["mean"] == pytest.approx(np.mean([1.0, 0.5, 0.8])) and got["between_sd"] == pytest.approx(np.std([1.0, 0.5, 0.8], ddof=1))
    assert got["within_se"] == pytest.approx(0.2) and (got["min"], got["max"]) == (0.5, 1.0)
    assert got["lowest_loss"] == 1.0 and got["loss_spread"] == pytest.approx(0.002 / 0.250) and got["spearman"] == pytest.approx(-1.0)
    assert got["z_w_spread"] == pytest.approx(4.0) and got["z_l_spread"] == pytest.approx((np.sqrt(18) + 3 + 3) / 3) and got["z_gap"] == pytest.approx(1 / 3)
    assert (other["n_adapt"], other["seeds"], other["mean"], other["spearman"]) == (5000, 2, 1.5, pytest.approx(-1.0)) and "z_gap" not in other
    with pytest.raises(PleInputError, match="N_adapt 300, u = 2 has 1 scored row"):
        seed_summary({"person": "upright", "rows": rows + two})
