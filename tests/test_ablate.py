"""`ple-jax ablate`: prior × seed × N_adapt sweeps and every u in one rollout, on a toy point-mass checkpoint
(untrained: the command's plumbing and the adaptation's loss are what is checked, not a score)."""

import json

from ple_jax.cli import main


def test_ablate_rows_tables_and_loss_falling_with_n_adapt(scored_toy, tmp_path, capsys):
    data, run, _ = scored_toy
    out = tmp_path / "abl"
    base = ["ablate", "--checkpoint", str(run), "--dataset", str(data), "--task", "pointmass", "--out", str(out),
            "--teacher-queries", "12", "--no-progress"]
    argv = base + ["--n-adapt", "20", "--n-adapt-sweep", "2", "60", "--u", "0", "0.5", "--seeds", "2", "--episodes", "2",
                   "--n-steps", "8", "--adapt.batch-size", "4", "--adapt.chunk-size", "2", "--adapt.lr", "0.05", "--sample.n-steps", "2"]
    assert main(argv) == 0
    doc = json.loads((out / "ablate.json").read_text())
    rows = doc["rows"]
    # 3 priors × 2 seeds × 2 u, then the N_adapt sweep at the default u 0.02: N = 2, 60 and (0.02 is not
    # among --u) N = 20, each for 2 seeds
    assert len(rows) == 12 + 6
    main_rows = [r for r in rows if r["n_adapt"] == 20 and r["u"] in (0.0, 0.5)]
    assert sorted({(r["prior"], r["seed"], r["u"]) for r in main_rows}) == sorted(
        (p, s, u) for p in ("uniform", "gaussian", "fixed") for s in (0, 1) for u in (0.0, 0.5))
    sweep = {(r["n_adapt"], r["seed"]): r["paired_loss"] for r in rows if r["u"] == 0.02}
    assert sorted(sweep) == [(n, s) for n in (2, 20, 60) for s in (0, 1)]
    for s in (0, 1):  # the inversion lowers its loss (scored on the same minibatches for every row) with more updates
        assert sweep[(60, s)] < sweep[(2, s)]
    assert all(len(r["returns"]) == 1 and len(r["returns"][0]) == 2 for r in rows)  # [seeds, episodes]
    md = (out / "ablate.md").read_text()
    assert md.count("\n| uniform |") == md.count("\n| gaussian |") == md.count("\n| fixed |") == 1 and "N_adapt sweep" in md
    assert (out / "ablate.png").stat().st_size > 5000
    capsys.readouterr()
    assert main(base + ["--priors", "laplace"]) == 2
    assert "--priors must be distinct names" in capsys.readouterr().err
    assert main(base + ["--u", "-1"]) == 2
    assert "--u must be non-empty and >= 0" in capsys.readouterr().err


def test_ablate_people_scores_every_row_with_the_persons_own_utility(scored_toy, tmp_path, capsys):
    """--people: the label file's one user is a simulated person and every row is scored with their own utility of
    its executed episodes (eastbound: + standardised eastward motion); the per-row table is sorted by inversion loss."""
    import jax.numpy as jnp
    import numpy as np

    from ple_jax.data.labels import PreferenceLabels, save_labels

    data, run, _ = scored_toy
    rng = np.random.default_rng(0)
    e1, e2 = rng.integers(0, 40, 10), rng.integers(0, 40, 10)
    s1, s2 = rng.integers(0, 20 - 8 + 1, 10), rng.integers(0, 20 - 8 + 1, 10)
    labels = PreferenceLabels(*(jnp.asarray(x) for x in (e1, s1, e2, s2)), label=jnp.asarray(rng.integers(0, 2, 10).astype(np.float32)))
    save_labels(tmp_path / "people.json", {"eastbound": labels}, 8)
    out = tmp_path / "abl"
    base = ["ablate", "--checkpoint", str(run), "--dataset", str(data), "--task", "pointmass", "--out", str(out), "--no-progress"]
    argv = base + ["--labels", str(tmp_path / "people.json"), "--people", "--priors", "uniform", "fixed", "--seeds", "2", "--u", "0.02",
                   "--n-adapt", "7", "--episodes", "2", "--n-steps", "16", "--adapt.batch-size", "4", "--sample.n-steps", "2"]
    assert main(argv) == 0
    doc = json.loads((out / "ablate.json").read_text())
    assert doc["person"] == "eastbound" and len(doc["rows"]) == 4
    for r in doc["rows"]:
        assert r["utility"]["episodes"] == 2
        np.testing.assert_allclose(r["utility"]["per_episode"], r["features"]["eastward"], rtol=1e-5, atol=1e-6)
        assert r["utility"]["mean"] == np.mean(r["utility"]["per_episode"])
    md = (out / "ablate.md").read_text()
    assert "eastbound's own utility" in md
    listed = [l for l in md.splitlines() if l.startswith("| uniform | ") or l.startswith("| fixed | ")][2:]  # after the prior table
    losses = [float(l.split(" | ")[4]) for l in listed]
    assert len(listed) == 4 and losses == sorted(losses)
    capsys.readouterr()
    assert main(base + ["--teacher-queries", "12", "--people"]) == 2
    assert "--people needs --labels" in capsys.readouterr().err
    save_labels(tmp_path / "alice.json", {"alice": labels}, 8)
    assert main(base + ["--labels", str(tmp_path / "alice.json"), "--people"]) == 2
    assert "unknown simulated person 'alice'" in capsys.readouterr().err


def test_seed_summary_spread_over_seeds_and_rank_of_loss_against_utility():
    """Three seeds at one u: the mean, between-seed s.d. and mean row s.e. of their utilities, the lowest-loss row's
    utility, the relative loss spread and Spearman's rank correlation (loss rising as utility falls: −1)."""
    import numpy as np
    import pytest

    from ple_jax.cli.ablate import seed_summary
    from ple_jax.errors import PleInputError

    rows = [{"u": 0.02, "seed": s, "paired_loss": l, "utility": {"mean": m, "se": se}}
            for s, l, m, se in ((0, 0.250, 1.0, 0.1), (1, 0.252, 0.5, 0.2), (2, 0.251, 0.8, 0.3))]
    (got,) = seed_summary({"person": "upright", "rows": rows + [{"u": 2.0, "seed": 0, "paired_loss": 0.3, "utility": {"mean": None, "se": None}},
                                                               {"u": 2.0, "seed": 1, "paired_loss": 0.3, "utility": {"mean": 1.0, "se": 0.1}},
                                                               {"u": 2.0, "seed": 2, "paired_loss": 0.2, "utility": {"mean": 2.0, "se": 0.1}}]})[:1]
    assert got["person"] == "upright" and got["u"] == 0.02 and got["seeds"] == 3
    assert got["mean"] == pytest.approx(np.mean([1.0, 0.5, 0.8])) and got["between_sd"] == pytest.approx(np.std([1.0, 0.5, 0.8], ddof=1))
    assert got["within_se"] == pytest.approx(0.2) and (got["min"], got["max"]) == (0.5, 1.0)
    assert got["lowest_loss"] == 1.0 and got["loss_spread"] == pytest.approx(0.002 / 0.250) and got["spearman"] == pytest.approx(-1.0)
    with pytest.raises(PleInputError, match="u = 2 has 1 scored row"):
        seed_summary({"person": "upright", "rows": rows + [{"u": 2.0, "seed": 0, "paired_loss": 0.3, "utility": {"mean": None, "se": None}},
                                                           {"u": 2.0, "seed": 1, "paired_loss": 0.3, "utility": {"mean": 1.0, "se": 0.1}}]})
