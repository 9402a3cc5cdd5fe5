"""`ple-jax compare`: bad input stops before any work with one clear line (exit 2); the table formats.

The happy path (all six methods on a toy point-mass checkpoint) is exercised by hand, not here: it
compiles every method and an MJX rollout per method (minutes on the 2-core CI machine)."""

import re

import pytest

from ple_jax.cli import main
from ple_jax.experiments.compare import COLUMNS, format_markdown, format_table


def bad(capsys, argv, pattern):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert re.search(pattern, err), err


def test_bad_inputs_exit_2_with_one_clear_line(capsys, tmp_path):
    base = ["compare", "--checkpoint", str(tmp_path / "run"), "--dataset", str(tmp_path / "d.hdf5"), "--task", "hopper", "--out", str(tmp_path / "o")]
    bad(capsys, base + ["--labels", "l.json", "--methods", "ple", "rlhf"], r"--methods: unknown \['rlhf'\]")
    bad(capsys, base + ["--labels", "l.json", "--teacher-queries", "10"], r"exactly one of --labels FILE or --teacher-queries N")
    bad(capsys, base, r"exactly one of --labels FILE or --teacher-queries N")
    bad(capsys, base[:5] + ["--task", "ant", "--out", "o", "--teacher-queries", "5"], r"unknown task 'ant'")
    bad(capsys, base + ["--teacher-queries", "5"], r"run.*no checkpoint directory")
    assert not (tmp_path / "o").exists()


def test_table_has_one_row_per_method_and_every_column():
    row = dict(method="ple", normalized_mean=71.234, normalized_se=2.5, return_mean=2300.0, return_se=80.0, adapt_wall_s=12.3,
               adapt_wall_s_per_user=1.23, adapt_steady_s_per_step=0.0021, trainable_params_per_user=32, bytes_per_user=128,
               train_state_bytes_per_user=512)
    rows = [row, dict(row, method="diffuser", adapt_steady_s_per_step=None, trainable_params_per_user=0, bytes_per_user=0)]
    text = format_table(rows)
    assert len(text.splitlines()) == 3 and "71.2 ± 2.5" in text and "2.10 ms" in text and "128 B" in text
    doc = {"task": "hopper", "n_query": 50, "users": ["a"], "labels": "l.json", "eval": {"episodes": 10, "seeds": [0]},
           "device": "cpu", "reference": {"source": "d4rl"}, "rows": rows}
    md = format_markdown(doc)
    table = [l for l in md.splitlines() if l.startswith("|")]
    assert len(table) == 4 and all(l.count("|") == len(COLUMNS) + 1 for l in table)


def test_compare_runs_end_to_end_scores_people_closed_loop_and_short_runs_fit_one_chunk(scored_toy, tmp_path):
    """The happy path on a toy point-mass checkpoint with the two cheapest methods and two simulated people's
    labels (--people): N_adapt 7 is below the default chunk (100) and runs exactly 7 updates in one chunk; each
    person's closed-loop utility is their own weights on their own episodes' features (eastbound = +eastward,
    westbound = −eastward)."""
    import json

    import jax.numpy as jnp
    import numpy as np

    from ple_jax.data.labels import PreferenceLabels, save_labels

    data, run, returns = scored_toy
    rng = np.random.default_rng(0)
    lengths = np.full(40, 20)  # every toy episode has at least 20 steps; segments of H = 8
    users = {}
    for name in ("eastbound", "westbound"):
        e1, e2 = rng.integers(0, 40, 10), rng.integers(0, 40, 10)
        s1, s2 = rng.integers(0, lengths[e1] - 8 + 1), rng.integers(0, lengths[e2] - 8 + 1)
        users[name] = PreferenceLabels(*(jnp.asarray(x) for x in (e1, s1, e2, s2)), label=jnp.asarray(rng.integers(0, 2, 10).astype(np.float32)))
    save_labels(tmp_path / "people.json", users, 8)
    out = tmp_path / "cmp"
    argv = ["compare", "--checkpoint", str(run), "--dataset", str(data), "--task", "pointmass", "--out", str(out),
            "--labels", str(tmp_path / "people.json"), "--people", "--methods", "ple", "diffuser", "--n-adapt", "7",
            "--adapt.batch-size", "4", "--episodes", "2", "--n-steps", "16", "--sample.n-steps", "2",
            "--reference-random", "0", "--reference-expert", "1", "--no-progress"]
    assert main(argv) == 0
    doc = json.loads((out / "compare.json").read_text())
    rows = {r["method"]: r for r in doc["rows"]}
    assert list(rows) == ["ple", "diffuser"] and doc["n_query"] == 10 and doc["users"] == ["eastbound", "westbound"] and doc["complete"]
    assert rows["ple"]["adapt_updates"] == 7 and len(rows["ple"]["adapt_chunk_s"]) == 1
    assert rows["ple"]["trainable_params_per_user"] == 2 * 4 and rows["ple"]["bytes_per_user"] == 2 * 4 * 4  # z_w, z_l [d_e = 4] float32
    assert rows["diffuser"]["trainable_params_per_user"] == 0 and rows["diffuser"]["adapt_updates"] == 0
    for name in rows:
        res = json.loads((out / "results" / f"{name}.json").read_text())
        assert res["method"] == name and res["summary"]["episodes"] == 4
        for person, sign in (("eastbound", 1.0), ("westbound", -1.0)):
            crit = res["users"][person]["criteria"]
            np.testing.assert_allclose(crit["utility"]["per_episode"], sign * np.asarray(crit["feature/eastward"]["per_episode"]), rtol=1e-5, atol=1e-6)
            assert rows[name]["people_utility"][person]["episodes"] == 2
            np.testing.assert_allclose(rows[name]["people_utility"][person]["mean"], crit["utility"]["mean"], rtol=1e-6)
            np.testing.assert_allclose(rows[name]["people_utility"][person]["per_episode"], np.ravel(crit["utility"]["per_episode"]), rtol=1e-6)
    md = (out / "compare.md").read_text()
    # PLE minus the unadapted planner, paired episode by episode (same seeds, same start states)
    from ple_jax.evaluate.results import paired_difference

    for person in ("eastbound", "westbound"):
        a, b = (np.asarray(rows[m]["people_utility"][person]["per_episode"]) for m in ("ple", "diffuser"))
        got = paired_difference(list(a), list(b))
        assert got["episodes"] == 2 and got["mean"] == pytest.approx(float((a - b).mean()))
        assert f"| {person} | {got['mean']:.2f} ± {got['se']:.2f} |" in md
    assert "| person | ple − diffuser |" in md
    assert len([l for l in md.splitlines() if l.startswith("| ple") or l.startswith("| diffuser")]) == 2
    assert "| eastbound |" in md and "| westbound |" in md
    from ple_jax.evaluate.plots import people_table

    table = people_table([doc])  # what the people.png written beside compare.json draws
    assert (out / "people.png").stat().st_size > 0
    for person in ("eastbound", "westbound"):
        for name in rows:
            (step, mean, _), = table[person][name]
            assert step == doc["checkpoint_step"] and mean == rows[name]["people_utility"][person]["mean"]
    # the inverted PLEs are kept as a PLE file: executing it with `evaluate` on the same seed reproduces PLE's episodes
    from ple_jax.adapt.io import load_ple

    ples = load_ple(out / "adapted-ple.json", 4)
    saved = json.loads((out / "adapted-ple.json").read_text())
    assert list(ples) == ["eastbound", "westbound"] and saved["seed"] == 0 and saved["adapt"]["n_steps"] == 7
    assert all(np.isfinite(u["final_loss"]) for u in saved["users"].values())
    again = tmp_path / "again.json"
    assert main(["evaluate", "--checkpoint", str(run), "--task", "pointmass", "--ple", str(out / "adapted-ple.json"), "--episodes", "2",
                 "--n-steps", "16", "--replan-every", "1", "--sample.n-steps", "2", "--people-dataset", str(data), "--out", str(again),
                 "--no-progress"]) == 0
    redone = json.loads(again.read_text())
    for person in ("eastbound", "westbound"):
        np.testing.assert_allclose(np.ravel(redone["users"][person]["criteria"]["utility"]["per_episode"]),
                                   rows["ple"]["people_utility"][person]["per_episode"], rtol=1e-5, atol=1e-6)
    # --adapt-seed draws another inversion (z initialisation, minibatches) and keeps the evaluation seed
    other = tmp_path / "cmp-adapt-seed"
    argv2 = [str(other) if a == str(out) else a for a in argv]
    i = argv2.index("--methods")
    argv2[i + 1:i + 3] = ["ple"]
    assert main(argv2 + ["--adapt-seed", "1"]) == 0
    resaved = json.loads((other / "adapted-ple.json").read_text())
    assert resaved["seed"] == 1 and json.loads((other / "compare.json").read_text())["eval"]["seeds"] == [0]
    for person in ("eastbound", "westbound"):
        assert not np.allclose(resaved["users"][person]["z_w"], saved["users"][person]["z_w"])
