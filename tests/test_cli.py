"""The ple-jax CLI end to end on a toy HDF5 dataset, and its bad-input contract (exit 2, one clear line, nothing overwritten)."""

import json
import sys

import numpy as np
import pytest

from ple_jax.cli import main
from ple_jax.data.d4rl import save_d4rl
from ple_jax.data.labels import PreferenceLabels, save_labels
from ple_jax.data.toy import style_episodes
from ple_jax.errors import PleInputError

MODEL = ["--model.obs-dim", "4", "--model.act-dim", "2", "--model.horizon", "8", "--model.dim", "16", "--model.dim-mults", "1", "2", "--model.d-e", "4"]
PRE = ["--diffusion.n-steps", "20", "--pretrain.n-steps", "20", "--pretrain.chunk-size", "10", "--pretrain.checkpoint-every", "10", "--pretrain.batch-size", "8"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    ep, style = style_episodes(12, 24, 2, seed=0)
    e = ep.num_episodes
    save_d4rl(d / "toy.hdf5", ep, terminated=np.zeros(e, bool), timed_out=np.ones(e, bool))
    lens = np.asarray(ep.lengths)
    mk = lambda e1, e2: PreferenceLabels(np.array(e1), np.zeros(len(e1), np.int32), np.array(e2), np.array([l - 8 for l in lens[e2]]), np.ones(len(e1), np.float32))
    save_labels(d / "labels.json", {"alice": mk([0, 2, 4], [1, 3, 5]), "bob": mk([1, 3], [0, 2])}, horizon=8)
    assert main(["pretrain", "--dataset", str(d / "toy.hdf5"), "--run-dir", str(d / "run"), *MODEL, *PRE, "--no-progress"]) == 0
    return d


def test_pretrain_adapt_sample_round_trip(files, capsys):
    d = files
    assert main(["adapt", "--checkpoint", str(d / "run"), "--dataset", str(d / "toy.hdf5"), "--labels", str(d / "labels.json"),
                 "--out", str(d / "ple.json"), "--adapt.n-steps", "10", "--adapt.chunk-size", "10", "--adapt.batch-size", "4", "--no-progress"]) == 0
    assert "user·step" not in capsys.readouterr().err  # --no-progress: no bar
    ple = json.loads((d / "ple.json").read_text())
    assert ple["format"] == "ple_jax.ple/1" and ple["checkpoint_step"] == 20 and set(ple["users"]) == {"alice", "bob"}
    assert all(len(u["z_w"]) == 4 and 0 <= min(u["z_w"]) and max(u["z_w"]) <= 1 for u in ple["users"].values())
    assert main(["sample", "--checkpoint", str(d / "run"), "--dataset", str(d / "toy.hdf5"), "--ple", str(d / "ple.json"),
                 "--out", str(d / "plans.npz"), "--n", "3", "--sample.n-steps", "4"]) == 0
    plans = np.load(d / "plans.npz")
    assert plans["observations"].shape == (2, 3, 8, 4) and plans["actions"].shape == (2, 3, 7, 2)
    np.testing.assert_allclose(plans["observations"][:, :, 0], np.broadcast_to(plans["start_observations"], (2, 3, 4)), atol=1e-3)


def bad(capsys, argv, pattern):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    import re

    assert re.search(pattern, err), err


def test_bad_inputs_exit_2_with_one_clear_line(files, capsys, tmp_path):
    d = files
    base = ["adapt", "--checkpoint", str(d / "run"), "--dataset", str(d / "toy.hdf5"), "--out", str(tmp_path / "p.json")]
    bad(capsys, base + ["--labels", str(tmp_path / "missing.json")], r"missing\.json: label file not found")
    (tmp_path / "broken.json").write_text("{not json")
    bad(capsys, base + ["--labels", str(tmp_path / "broken.json")], r"broken\.json: not valid JSON")
    doc = json.loads((d / "labels.json").read_text())
    doc["users"]["alice"][1]["episode_2"] = 99
    (tmp_path / "oob.json").write_text(json.dumps(doc))
    bad(capsys, base + ["--labels", str(tmp_path / "oob.json")], r"users\.alice.*pair 1: episode_2=99 does not exist \(dataset has 12 episodes\)")
    doc = json.loads((d / "labels.json").read_text())
    doc["horizon"] = 16
    (tmp_path / "h.json").write_text(json.dumps(doc))
    bad(capsys, base + ["--labels", str(tmp_path / "h.json")], r"horizon 16 but the checkpoint's model.horizon is 8")
    bad(capsys, base + ["--labels", str(d / "labels.json"), "--adapt.lr", "-1"], r"adapt.lr must be > 0")
    assert not (tmp_path / "p.json").exists()
    bad(capsys, ["sample", "--checkpoint", str(d / "run"), "--dataset", str(d / "toy.hdf5"), "--ple", str(tmp_path / "none.json"),
                 "--out", str(tmp_path / "x.npz"), "--sample.u", "-0.5"], r"sample.u must be >= 0")
    bad(capsys, ["pretrain", "--dataset", str(tmp_path / "nope.hdf5"), "--run-dir", str(tmp_path / "r"), *MODEL, *PRE], r"nope\.hdf5: dataset file not found")
    bad(capsys, ["pretrain", "--dataset", str(d / "toy.hdf5"), "--run-dir", str(tmp_path / "r"), *MODEL, "--model.d-e", "0", *PRE], r"model.d_e must be > 0")
    bad(capsys, ["adapt", "--checkpoint", str(tmp_path / "nowhere"), "--dataset", str(d / "toy.hdf5"), "--labels", str(d / "labels.json"),
                 "--out", str(tmp_path / "p.json")], r"nowhere.*no checkpoint directory")


def test_resume_with_another_config_is_refused(files, capsys):
    d = files
    before = sorted(p.name for p in (d / "run" / "checkpoints").iterdir())
    bad(capsys, ["pretrain", "--dataset", str(d / "toy.hdf5"), "--run-dir", str(d / "run"), *MODEL, "--model.d-e", "8", *PRE],
        r"another config \(d_e: checkpoint 4 vs requested 8\)")
    assert sorted(p.name for p in (d / "run" / "checkpoints").iterdir()) == before


def test_a_refused_pretrain_creates_no_run_directory(scored_toy, capsys, tmp_path):
    """Every refusal of `ple-jax pretrain` (a bad config, a dataset that does not fit) leaves no directory."""
    import jax

    from ple_jax.config import DiffusionConfig, PretrainConfig
    from ple_jax.data.d4rl import load_d4rl
    from ple_jax.pretrain import fit, make_pretrain
    from tests.label.conftest import TINY_MODEL

    data = str(scored_toy[0])
    run = tmp_path / "runs" / "r"
    argv = ["pretrain", "--dataset", data, "--run-dir", str(run), *MODEL, *PRE, "--no-progress"]
    bad(capsys, argv + ["--normalizer", "cfd"], r"normalizer.* must be one of .*gaussian.*cdf.*limits.*, got 'cfd'")
    bad(capsys, argv + ["--max-minutes", "0"], r"(--max-minutes|time budget) must be > 0")
    bad(capsys, argv + ["--model.obs-dim", "5"], r"toy\.hdf5: observations have 4 features, model\.obs_dim=5")
    bad(capsys, argv + ["--model.horizon", "64"], r"no episode is at least horizon=64")
    bad(capsys, argv + ["--model.d-e", "0"], r"model\.d_e must be > 0")
    assert not (tmp_path / "runs").exists()
    # the library entry too: fit checks everything before it makes run_dir
    trainer = make_pretrain(TINY_MODEL, DiffusionConfig(n_steps=10), PretrainConfig(n_steps=10, chunk_size=10, checkpoint_every=10))
    episodes = load_d4rl(data, horizon=TINY_MODEL.horizon)[0].episodes
    with pytest.raises(PleInputError, match="normalizer kind must be one of"):
        fit(trainer, episodes, jax.random.PRNGKey(0), run_dir=run, normalizer_kind="cfd", progress=False)
    assert not (tmp_path / "runs").exists()


def _cli(*args: str):
    """`python -m ple_jax.cli ARGS` in a fresh interpreter -> CompletedProcess (text stdout, stderr)."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "ple_jax.cli", *args], capture_output=True, text=True, timeout=600)


def test_stdout_is_only_the_commands_own_output(scored_toy):
    """`ple-jax data info FILE > info.json` writes JSON, and a command that imports mujoco.mjx (demo, through
    the MJX envs) keeps mjx's import notice ("Failed to import warp: ...", printed on stdout) off stdout."""
    import subprocess
    import sys

    from ple_jax.data.build import dataset_info

    info = _cli("data", "info", str(scored_toy[0]))
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout) == json.loads(json.dumps(dataset_info(scored_toy[0])))  # all of stdout is the JSON
    assert json.loads(info.stdout)["num_episodes"] == 40
    plain = subprocess.run([sys.executable, "-c", "import mujoco.mjx"], capture_output=True, text=True, timeout=300)
    demo = _cli("demo", "--help")
    assert demo.returncode == 0, demo.stderr
    assert demo.stdout.startswith("usage: ple-jax demo"), demo.stdout[:300]
    notices = [l for l in plain.stdout.splitlines() if l.startswith("Failed to import")]  # what mjx prints here when imported
    import importlib.util

    assert notices or importlib.util.find_spec("warp") is not None, plain.stdout  # without warp, mjx does print them
    assert not any(l in demo.stdout for l in notices)
    assert not any(l in demo.stderr for l in notices)  # "optional package not installed": dropped, not one more stderr line


def test_import_chatter_goes_to_stderr_less_the_optional_package_notices(tmp_path, monkeypatch, capsys):
    """import_chatter_to_stderr runs a chatty module's import with its prints sent to stderr, dropping only the
    notices that an optional package (warp) is not installed."""
    from ple_jax.cli import import_chatter_to_stderr

    (tmp_path / "chatty_fixture_mod.py").write_text(
        "print(\"Failed to import warp: No module named 'warp'\")\nprint('chatty: a real diagnostic')\nVALUE = 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with import_chatter_to_stderr(("chatty_fixture_mod",)):
        import chatty_fixture_mod
    assert chatty_fixture_mod.VALUE == 3
    out, err = capsys.readouterr()
    assert out == "" and err == "chatty: a real diagnostic\n"
    monkeypatch.delitem(sys.modules, "chatty_fixture_mod")


def test_top_level_help_imports_no_heavy_module():
    """`ple-jax --help` lists every subcommand from the CLI modules' source, importing none of them."""
    import subprocess
    import sys

    code = ("import sys\nfrom ple_jax.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('jax', 'flax', 'brax', 'mujoco', 'matplotlib', 'sklearn', 'qdax', 'h5py') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout[-500:]
    for name in ("pretrain", "adapt", "data", "demo", "label-export", "qd"):
        assert name in out.stdout


def test_the_command_index_read_from_source_equals_the_modules_commands():
    from ple_jax.cli import _commands, _index

    imported = {name: (run.__module__.rsplit(".", 1)[-1], doc) for name, (_, run, doc) in _commands().items()}
    assert _index() == imported
    assert list(_index()) == list(imported)  # the --help order too


ADAPT_TINY = ["--adapt.n-steps", "8", "--adapt.chunk-size", "8", "--adapt.batch-size", "4", "--no-progress"]


def _pairs(seed: int, lengths) -> PreferenceLabels:
    """4 pairs of horizon-8 segments of the toy dataset, labelled 1."""
    rng = np.random.default_rng(seed)
    e1, e2 = rng.integers(0, len(lengths), 4), rng.integers(0, len(lengths), 4)
    s1, s2 = (np.asarray([rng.integers(0, lengths[e] - 8 + 1) for e in e]) for e in (e1, e2))
    return PreferenceLabels(e1, s1, e2, s2, np.ones(4, np.float32))


def test_a_users_z_does_not_depend_on_the_other_users_of_the_label_file(scored_toy, tmp_path, capsys):
    """ple-jax adapt keys each user's random stream by a stable id of its name (data.labels.user_id): alice's
    (and bob's) z are the same alone, first, last and in the middle, with users added and removed around them."""
    from ple_jax.data.d4rl import load_d4rl

    data, run, _ = scored_toy
    lengths = np.asarray(load_d4rl(data, horizon=8)[0].episodes.lengths)
    labels = {n: _pairs(i, lengths) for i, n in enumerate(["alice", "bob", "carol", "dave", "erin"])}
    files = {"alone": ["alice"], "first": ["alice", "bob", "carol"], "last": ["bob", "carol", "dave", "alice"], "middle": ["dave", "alice", "erin"]}
    z = {}
    for case, names in files.items():  # 2 users per compiled call: alice also meets other partners within a call
        save_labels(tmp_path / f"{case}.json", {n: labels[n] for n in names}, horizon=8)
        assert main(["adapt", "--checkpoint", str(run), "--dataset", str(data), "--labels", str(tmp_path / f"{case}.json"),
                     "--out", str(tmp_path / f"{case}-ple.json"), "--max-users-per-call", "2", *ADAPT_TINY]) == 0
        users = json.loads((tmp_path / f"{case}-ple.json").read_text())["users"]
        assert set(users) == set(names)
        z[case] = {n: np.asarray(u["z_w"] + u["z_l"]) for n, u in users.items()}
    for case in ("first", "last", "middle"):
        np.testing.assert_allclose(z[case]["alice"], z["alone"]["alice"], rtol=0, atol=1e-6, err_msg=case)
    np.testing.assert_allclose(z["last"]["bob"], z["first"]["bob"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(z["middle"]["dave"], z["last"]["dave"], rtol=0, atol=1e-6)
    assert np.abs(z["first"]["alice"] - z["first"]["bob"]).max() > 1e-3  # users do get streams of their own


def test_user_names_whose_ids_collide_are_refused_naming_both(scored_toy, tmp_path, capsys):
    from ple_jax.data.d4rl import load_d4rl
    from ple_jax.data.labels import user_id

    data, run, _ = scored_toy
    assert user_id("plumless") == user_id("buckeroo")  # a known CRC-32 collision
    lengths = np.asarray(load_d4rl(data, horizon=8)[0].episodes.lengths)
    save_labels(tmp_path / "l.json", {n: _pairs(0, lengths) for n in ("alice", "plumless", "buckeroo")}, horizon=8)
    bad(capsys, ["adapt", "--checkpoint", str(run), "--dataset", str(data), "--labels", str(tmp_path / "l.json"), "--out", str(tmp_path / "p.json"),
                 *ADAPT_TINY], r"l\.json: users 'plumless' and 'buckeroo' have the same user id \d+")
    assert not (tmp_path / "p.json").exists() and not (tmp_path / "p.json.partial").exists()


def test_label_and_ple_files_record_their_dataset_and_another_dataset_is_refused(scored_toy, tmp_path, capsys):
    """Label files (label-export, save_labels) and PLE files (adapt) record the dataset's episode count and
    content hash; adapt and compare refuse a label file recorded on another dataset (even one with the same
    episode lengths, which validate_labels alone would accept) unless --allow-dataset-mismatch."""
    from ple_jax.data.d4rl import load_d4rl
    from ple_jax.data.episodes import dataset_identity
    from ple_jax.data.labels import load_label_file
    from ple_jax.label.store import LabelStore

    data, run, _ = scored_toy
    episodes = load_d4rl(data, horizon=8)[0].episodes
    identity = dataset_identity(episodes)
    assert identity["episodes"] == 40 and len(identity["fingerprint"]) == 64
    other = tmp_path / "other.hdf5"  # same episodes and lengths, one observation changed
    save_d4rl(other, episodes.replace(observations=episodes.observations.at[3, 5, 0].add(1.0)))
    assert dataset_identity(load_d4rl(other, horizon=8)[0].episodes)["fingerprint"] != identity["fingerprint"]
    lengths = np.asarray(episodes.lengths)
    recorded = tmp_path / "recorded.json"
    save_labels(recorded, {"alice": _pairs(0, lengths)}, horizon=8, dataset={"path": str(data), **identity})
    assert load_label_file(recorded)[2] == {"path": str(data), **identity}
    save_labels(tmp_path / "plain.json", {"alice": _pairs(0, lengths)}, horizon=8)  # no identity: still loads
    assert "dataset" not in json.loads((tmp_path / "plain.json").read_text()) and load_label_file(tmp_path / "plain.json")[2] is None

    adapt = ["adapt", "--checkpoint", str(run), "--labels", str(recorded), *ADAPT_TINY]
    refused = r"recorded\.json: its pairs index another dataset \(40 episodes, fingerprint [0-9a-f]{12}…, .*toy\.hdf5\) than .*other\.hdf5 \(40 episodes, fingerprint [0-9a-f]{12}…\); pass --allow-dataset-mismatch"
    bad(capsys, adapt + ["--dataset", str(other), "--out", str(tmp_path / "refused.json")], refused)
    assert not (tmp_path / "refused.json").exists()
    bad(capsys, ["compare", "--checkpoint", str(run), "--dataset", str(other), "--task", "pointmass", "--labels", str(recorded),
                 "--out", str(tmp_path / "cmp"), "--methods", "ple", "--no-progress"], refused)
    assert not (tmp_path / "cmp").exists()
    assert main(adapt + ["--dataset", str(data), "--out", str(tmp_path / "ple.json")]) == 0
    assert json.loads((tmp_path / "ple.json").read_text())["dataset"] == {"path": str(data), **identity}
    with pytest.warns(UserWarning, match="another dataset.*used anyway"):
        assert main(adapt + ["--dataset", str(other), "--out", str(tmp_path / "allowed.json"), "--allow-dataset-mismatch"]) == 0
    assert json.loads((tmp_path / "allowed.json").read_text())["dataset"]["fingerprint"] != identity["fingerprint"]

    # label-export writes the identity the labelling database is bound to
    store = LabelStore(tmp_path / "labels.sqlite")
    store.bind_dataset(identity["fingerprint"], 8, str(data), identity["episodes"])
    pairs = _pairs(1, lengths)
    uid, _ = store.ensure_user("bob", lambda name, first, n: tuple(np.asarray(a)[first:first + n] for a in
                                                                   (pairs.episode_1, pairs.start_1, pairs.episode_2, pairs.start_2)), 4, 8)
    store.add_choice(uid, store.next_pair(uid)["id"], "left")
    store.close()
    assert main(["label-export", "--db", str(tmp_path / "labels.sqlite"), "--out", str(tmp_path / "exported.json")]) == 0
    users, horizon, exported = load_label_file(tmp_path / "exported.json")
    assert list(users) == ["bob"] and horizon == 8 and exported == {"path": str(data), **identity}


def _toml(path, text: str):
    path.write_text(text)
    return str(path)


def test_config_file_sets_every_field_flags_override_it_and_the_run_dir_records_the_resolved_config(files, tmp_path, capsys):
    """--config-file FILE.toml: top-level fields and a table per nested config; a flag beats the file. The run
    directory's config.json holds every field as it ran, and running it again from that file (to another
    directory) repeats the run bit for bit."""
    from ple_jax.pretrain import load_pretrained

    d = files
    run = tmp_path / "run"
    cfg = _toml(tmp_path / "p.toml", f"""
dataset = "{d / 'toy.hdf5'}"
run-dir = "{run}"
progress = false
[model]
obs_dim = 4
act_dim = 2
horizon = 8
dim = 16
dim_mults = [1, 2]
d_e = 4
[diffusion]
n_steps = 20
[pretrain]
n_steps = 20
chunk_size = 10
checkpoint_every = 10
batch_size = 8
""")
    assert main(["pretrain", "--config-file", cfg, "--pretrain.n-steps", "10"]) == 0
    assert load_pretrained(run).step == 10  # the flag, not the file's 20
    doc = json.loads((run / "config.json").read_text())
    assert doc["ple-jax"]["command"] == "pretrain" and doc["pretrain"]["n_steps"] == 10 and doc["pretrain"]["batch_size"] == 8
    assert doc["model"]["dim_mults"] == [1, 2] and doc["dataset"] == str(d / "toy.hdf5") and doc["progress"] is False
    assert doc["diffusion"]["p_drop"] == 0.25  # fields the file leaves out: their defaults, written down too
    assert main(["pretrain", "--config-file", str(run / "config.json"), "--run-dir", str(tmp_path / "again")]) == 0
    for a, b in zip(jax_leaves(load_pretrained(run).params), jax_leaves(load_pretrained(tmp_path / "again").params)):
        np.testing.assert_array_equal(a, b)
    assert json.loads((tmp_path / "again" / "config.json").read_text())["run_dir"] == str(tmp_path / "again")

    # a nested subcommand's file holds that subcommand's fields
    capsys.readouterr()
    assert main(["data", "info", "--config-file", _toml(tmp_path / "i.toml", f'path = "{d / "toy.hdf5"}"\n')]) == 0
    assert json.loads(capsys.readouterr().out)["num_episodes"] == 12

    # bad files: one line naming the file and the field, nothing made
    new = tmp_path / "never"
    base = f'dataset = "{d / "toy.hdf5"}"\nrun_dir = "{new}"\n'
    bad(capsys, ["pretrain", "--config-file", _toml(tmp_path / "u.toml", base + "[model]\nobs_dims = 4\n")],
        r"u\.toml: unknown field\(s\) model\.obs_dims \(fields of model: obs_dim, act_dim")
    bad(capsys, ["pretrain", "--config-file", _toml(tmp_path / "t.toml", base + "seed = 'zero'\n")], r"t\.toml: seed: expected int, got 'zero'")
    bad(capsys, ["pretrain", "--config-file", _toml(tmp_path / "l.toml", base + "[model]\nvariant = 'both'\n")],
        r"l\.toml: model\.variant: must be one of states\|joint, got 'both'")
    bad(capsys, ["pretrain", "--config-file", _toml(tmp_path / "s.toml", base + "[model\n")], r"s\.toml: not valid TOML")
    bad(capsys, ["pretrain", "--config-file", str(tmp_path / "none.toml")], r"none\.toml: config file not found")
    bad(capsys, ["adapt", "--config-file", str(run / "config.json")], r"config\.json: a config of `ple-jax pretrain`, not of `ple-jax adapt`")
    bad(capsys, ["data", "--config-file", str(tmp_path / "i.toml")], r"--config-file needs the subcommand it configures: one of build \| info")
    bad(capsys, ["pretrain", "--config-file", _toml(tmp_path / "n.toml", base + "normalizer = 'cfd'\n" + MODEL_TOML + PRE_TOML)],
        r"normalizer.* must be one of")
    assert not new.exists()


MODEL_TOML = "[model]\nobs_dim = 4\nact_dim = 2\nhorizon = 8\ndim = 16\ndim_mults = [1, 2]\nd_e = 4\n"
PRE_TOML = "[diffusion]\nn_steps = 20\n[pretrain]\nn_steps = 20\nchunk_size = 10\ncheckpoint_every = 10\nbatch_size = 8\n"


def jax_leaves(tree):
    import jax

    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_a_command_with_an_out_folder_records_its_resolved_config_there(scored_toy, tmp_path, capsys):
    """diagnose --out DIR: DIR/config.json holds the fields as they ran (the file's and the flags'); a refused run
    writes none; a command whose --out is one file writes no config beside it."""
    data, run, _ = scored_toy
    cfg = _toml(tmp_path / "d.toml", f'checkpoint = "{run}"\ndataset = "{data}"\n[config]\nsegments = 8\nbuckets = 2\n')
    assert main(["diagnose", "--config-file", cfg, "--out", str(tmp_path / "diag"), "--config.buckets", "1"]) == 0
    doc = json.loads((tmp_path / "diag" / "config.json").read_text())
    assert doc["ple-jax"]["command"] == "diagnose" and doc["config"]["segments"] == 8 and doc["config"]["buckets"] == 1
    assert doc["out"] == str(tmp_path / "diag") and doc["labels"] is None
    assert json.loads((tmp_path / "diag" / "diagnose.json").read_text())["use_of_z"]  # the command's own output beside it
    (tmp_path / "refused").mkdir()
    bad(capsys, ["diagnose", "--config-file", cfg, "--out", str(tmp_path / "refused"), "--config.segments", "1"], r"segments must be >= 2")
    assert list((tmp_path / "refused").iterdir()) == []


def test_output_folders_are_the_run_dir_out_and_out_dir_fields_or_those_a_type_names(tmp_path):
    """qd train's --run is its output folder (OUTPUT_FIELDS); qd export's --run is an input and its --out a file."""
    from ple_jax.cli import output_dirs
    from ple_jax.cli.qd import Export, Train

    (tmp_path / "run").mkdir()
    (tmp_path / "f.hdf5").write_bytes(b"")
    assert output_dirs(Train(run=tmp_path / "run")) == [tmp_path / "run"]
    assert output_dirs(Export(run=tmp_path / "run", out=tmp_path / "f.hdf5")) == []


def test_pretrain_takes_model_sizes_from_the_dataset_and_a_run_dir_resumes_from_itself(files, tmp_path, capsys):
    """Without --model.obs-dim/--model.act-dim the sizes are the dataset's; `ple-jax pretrain --run-dir R` alone
    continues R with its stored config, dataset and seed, to the same parameters as an uninterrupted run."""
    import shutil

    from ple_jax.pretrain import load_pretrained

    data = tmp_path / "toy.hdf5"
    shutil.copy(files / "toy.hdf5", data)
    no_sizes = [a for i, a in enumerate(MODEL) if not (a in ("--model.obs-dim", "--model.act-dim") or MODEL[i - 1] in ("--model.obs-dim", "--model.act-dim"))]
    assert len(no_sizes) == len(MODEL) - 4
    run = tmp_path / "run"
    assert main(["pretrain", "--dataset", str(data), "--run-dir", str(run), *no_sizes, *PRE, "--max-minutes", "1e-9", "--no-progress"]) == 0
    cut = load_pretrained(run)
    assert cut.step == 10 and (cut.trainer.model_cfg.obs_dim, cut.trainer.model_cfg.act_dim) == (4, 2)  # the dataset's, not 17 / 6
    assert cut.meta["run"] == {"dataset": str(data), "dataset_path": str(data.absolute()), "seed": 0}
    assert main(["pretrain", "--run-dir", str(run)]) == 0  # no other flag: the run's own config and dataset
    resumed = load_pretrained(run)
    assert resumed.step == 20 and resumed.trainer.model_cfg == load_pretrained(files / "run").trainer.model_cfg
    for a, b in zip(jax_leaves(resumed.state), jax_leaves(load_pretrained(files / "run").state)):
        np.testing.assert_array_equal(a, b)  # = the fixture's uninterrupted run of the same config
    doc = json.loads((run / "config.json").read_text())  # the resolved config of the resumed call
    assert doc["dataset"] == str(data.absolute()) and doc["model"]["obs_dim"] == 4 and doc["pretrain"]["batch_size"] == 8
    capsys.readouterr()  # the resumed call's progress bar

    bad(capsys, ["pretrain", "--run-dir", str(tmp_path / "empty")], r"--dataset is needed: .*empty has no checkpoint to continue from")
    assert not (tmp_path / "empty").exists()
    bad(capsys, ["pretrain", "--run-dir", str(run), "--seed", "1"], r"run was started with --seed 0; a resumed run keeps its seed, got --seed 1")
    bad(capsys, ["pretrain", "--run-dir", str(run), "--model.d-e", "8"], r"another config \(d_e: checkpoint 4 vs requested 8\)")
    data.unlink()
    bad(capsys, ["pretrain", "--run-dir", str(run)], rf"run: the run's dataset '{data}' \(recorded in its checkpoint\) is not found; pass --dataset")
    assert load_pretrained(run).step == 20
