"""Bad input sweep: mutated label files, datasets, checkpoints, configs and CLI arguments.

Contract for every case: a PleInputError (CLI: one line `error: ...`, exit status 2) whose message names the
file and what is wrong, and nothing written or overwritten. Any other exception is a defect. Each test adds
its number of cases to the fault-injection summary.
"""

from __future__ import annotations

import copy
import json
import shutil

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ple_jax.cli import main
from ple_jax.config import AdaptConfig, DiffusionConfig, ModelConfig, PretrainConfig, SampleConfig
from ple_jax.data.d4rl import load_d4rl
from ple_jax.data.labels import load_labels, validate_labels
from ple_jax.errors import PleInputError
from ple_jax.pretrain import load_pretrained

from .conftest import CASES, TINY_MODEL

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
H = 8


# ---------------------------------------------------------------------------------------------- labels
def _label_doc(toy_files) -> dict:
    return json.loads((toy_files / "labels.json").read_text())


_BAD_VALUES = st.sampled_from([None, "x", -1, -10**9, 10**9, 1.5, float("nan"), float("inf"), True, [], {}, [1, 2]])
_FIELDS = st.sampled_from(["episode_1", "start_1", "episode_2", "start_2", "label"])


@st.composite
def label_mutation(draw):
    kind = draw(st.sampled_from(["field", "drop_field", "drop_top", "top_value", "truncate", "empty_user", "not_a_pair"]))
    return kind, draw(_FIELDS), draw(_BAD_VALUES), draw(st.sampled_from(["format", "horizon", "users"])), draw(st.integers(1, 200))


def _mutate_labels(doc: dict, mutation) -> str:
    kind, field, value, top, cut = mutation
    doc = copy.deepcopy(doc)
    pair = doc["users"]["user0"][1]
    if kind == "field":
        pair[field] = value
    elif kind == "drop_field":
        del pair[field]
    elif kind == "drop_top":
        del doc[top]
    elif kind == "top_value":
        doc[top] = value
    elif kind == "empty_user":
        doc["users"]["user0"] = []
    elif kind == "not_a_pair":
        doc["users"]["user0"][1] = value
    text = json.dumps(doc)
    return text[: len(text) * cut // 201] if kind == "truncate" else text


def test_label_file_mutations(toy_files, tmp_path_factory):
    good = _label_doc(toy_files)
    lengths = np.asarray(load_d4rl(toy_files / "toy.hdf5", horizon=H)[0].episodes.lengths)
    d = tmp_path_factory.mktemp("labels_sweep")
    seen = {"n": 0, "accepted": 0}

    @SETTINGS
    @given(label_mutation())
    def check(mutation):
        path = d / "labels.json"
        path.write_text(_mutate_labels(good, mutation))
        seen["n"] += 1
        try:
            users, horizon = load_labels(path)
            for name, lab in users.items():
                validate_labels(lab, lengths, horizon, f"{path} users.{name}")
            if horizon != H:
                raise PleInputError(f"{path}: horizon {horizon}")  # what `ple-jax adapt` checks against the checkpoint
            seen["accepted"] += 1  # a mutation that is still a valid file (e.g. a label of 1.5 → out of [0,1] is refused)
        except PleInputError as e:
            assert str(path) in str(e), f"error does not name the file: {e}"

    check()
    CASES["bad input: label files"] += seen["n"]
    assert seen["n"] >= 50 and seen["accepted"] < seen["n"] // 4


# ---------------------------------------------------------------------------------------------- datasets
_H5_KINDS = ["drop_key", "nan_obs", "inf_act", "wrong_rows", "wrong_ndim", "string_data", "empty", "garbage_file",
             "truncated_file", "flag_both", "flag_values"]


def _write_bad_h5(src, dst, kind: str, key: str, frac: float) -> None:
    if kind == "garbage_file":
        dst.write_bytes(bytes(range(256)) * 4)
        return
    if kind == "truncated_file":
        raw = src.read_bytes()
        dst.write_bytes(raw[: max(1, int(len(raw) * frac))])
        return
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        n = f["rewards"].shape[0]
        if kind == "drop_key":
            del f[key]
        elif kind == "nan_obs":
            o = f["observations"][...]
            o[int(frac * (n - 1)), 0] = np.nan
            f["observations"][...] = o
        elif kind == "inf_act":
            a = f["actions"][...]
            a[int(frac * (n - 1)), -1] = np.inf
            f["actions"][...] = a
        elif kind in ("wrong_rows", "wrong_ndim", "string_data", "empty"):
            data = f[key][...]
            del f[key]
            f[key] = {"wrong_rows": data[: max(1, n // 2)], "wrong_ndim": data.reshape(data.shape + (1, 1)) if data.ndim else data,
                      "string_data": np.array([b"x"] * n), "empty": data[:0]}[kind]
        elif kind == "flag_both":
            for k in ("terminals", "timeouts"):
                v = f[k][...]
                v[int(frac * (n - 1))] = True
                f[k][...] = v
        elif kind == "flag_values":
            v = f["terminals"][...].astype(np.float32)
            del f["terminals"]
            v[0] = 0.5
            f["terminals"] = v


def test_dataset_file_mutations(toy_files, tmp_path_factory):
    src = toy_files / "toy.hdf5"
    d = tmp_path_factory.mktemp("h5_sweep")
    seen = {"n": 0}

    @SETTINGS
    @given(st.sampled_from(_H5_KINDS), st.sampled_from(["observations", "actions", "rewards", "terminals", "timeouts"]), st.floats(0.0, 1.0))
    def check(kind, key, frac):
        dst = d / "bad.hdf5"
        _write_bad_h5(src, dst, kind, key, frac)
        before = dst.read_bytes()
        seen["n"] += 1
        with pytest.raises(PleInputError) as info:
            load_d4rl(dst, horizon=H)
        assert str(dst) in str(info.value), info.value
        assert dst.read_bytes() == before  # reading never writes

    check()
    CASES["bad input: dataset files"] += seen["n"]


# ---------------------------------------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def run_dir(tiny_run):
    return tiny_run


@pytest.fixture(scope="module")
def good_state(run_dir):
    """The undamaged run's restored train state, loaded once for every kind (the tests damage copies only)."""
    return load_pretrained(run_dir).state


def _damage(step_dir, kind: str, rng: np.random.Generator) -> None:
    files = sorted(p for p in step_dir.rglob("*") if p.is_file())
    state_files = [p for p in files if "/state/" in str(p) and p.stat().st_size > 0]
    if kind == "delete_state_file":
        rng.choice(state_files).unlink()
    elif kind == "corrupt_state_file":
        p = rng.choice(state_files)
        raw = bytearray(p.read_bytes())
        for i in rng.integers(0, len(raw), 8):
            raw[i] ^= 0xFF
        p.write_bytes(bytes(raw))
    elif kind == "truncate_state_file":
        p = rng.choice(state_files)
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    elif kind == "meta_not_json":
        (step_dir / "meta" / "metadata").write_text("{not json")
    elif kind == "meta_wrong_format":
        (step_dir / "meta" / "metadata").write_text(json.dumps({"format": "something/9"}))
    elif kind == "meta_bad_config":
        m = json.loads((step_dir / "meta" / "metadata").read_text())
        m["model"]["dim"] = "sixteen"
        (step_dir / "meta" / "metadata").write_text(json.dumps(m))
    elif kind == "meta_missing_model":
        m = json.loads((step_dir / "meta" / "metadata").read_text())
        del m["model"]
        (step_dir / "meta" / "metadata").write_text(json.dumps(m))
    elif kind == "drop_state_dir":
        shutil.rmtree(step_dir / "state")


_CKPT_KINDS = ["delete_state_file", "corrupt_state_file", "truncate_state_file", "meta_not_json", "meta_wrong_format",
               "meta_bad_config", "meta_missing_model", "drop_state_dir"]


@pytest.mark.parametrize("kind", _CKPT_KINDS)
def test_damaged_checkpoints_are_refused_naming_the_directory(run_dir, good_state, tmp_path, kind):
    """A damaged latest step either fails with a clear error naming the checkpoint directory, or (OCDBT
    keeps checksummed, redundant chunks) still restores exactly — it never returns silently wrong arrays."""
    import jax

    for seed in range(3):
        copy_dir = tmp_path / f"run{seed}"
        shutil.copytree(run_dir, copy_dir)
        _damage(copy_dir / "checkpoints" / "20", kind, np.random.default_rng(seed))
        CASES["bad input: damaged checkpoints"] += 1
        try:
            pre = load_pretrained(copy_dir)
        except PleInputError as e:
            assert "checkpoints" in str(e) and str(copy_dir) in str(e), e
            continue
        same = all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(jax.tree_util.tree_leaves(good_state), jax.tree_util.tree_leaves(pre.state)))
        assert same, f"{kind}: damaged checkpoint restored different arrays without an error"


# ---------------------------------------------------------------------------------------------- configs
_NUM = st.one_of(st.integers(-3, 3), st.sampled_from([0, -1, 10**7]))


@SETTINGS
@given(st.sampled_from(["model", "diffusion", "pretrain", "adapt", "sample"]), st.data())
def test_config_values_are_validated(which, data):
    cls = {"model": ModelConfig, "diffusion": DiffusionConfig, "pretrain": PretrainConfig, "adapt": AdaptConfig, "sample": SampleConfig}[which]
    base = cls()
    fields = [f for f in base.__dataclass_fields__ if isinstance(getattr(base, f), (int, float)) and not isinstance(getattr(base, f), bool)]
    name = data.draw(st.sampled_from(fields))
    value = data.draw(_NUM)
    CASES["bad input: config values"] += 1
    cfg = base.replace(**{name: type(getattr(base, name))(value)})
    try:
        cfg.validate()
    except PleInputError as e:
        assert name.split("_")[0] in str(e) or which in str(e), f"{which}.{name}={value}: {e}"
        return
    # accepted: then the value must be a sane one for that field
    zero_ok = {"p_drop", "inv_weight", "ema_decay", "ema_start", "noise_scale", "u", "v"}
    below_one = {"p_drop", "ema_decay"}
    assert (value > 0 or (value == 0 and name in zero_ok)) and not (name in below_one and value >= 1), f"{which}.{name}={value} was accepted"


# ---------------------------------------------------------------------------------------------- CLI
_CLI_CASES = [
    (["pretrain", "--dataset", "{missing}", "--run-dir", "{out}"], "dataset file not found"),
    (["pretrain", "--dataset", "{data}", "--run-dir", "{out}", "--model.obs-dim", "3"], "obs_dim"),
    (["pretrain", "--dataset", "{data}", "--run-dir", "{out}", *TINY_MODEL, "--pretrain.lr", "-1"], "lr"),
    (["adapt", "--checkpoint", "{missing}", "--dataset", "{data}", "--labels", "{labels}", "--out", "{sentinel}"], "checkpoint"),
    (["adapt", "--checkpoint", "{run}", "--dataset", "{data}", "--labels", "{garbage}", "--out", "{sentinel}"], "not valid JSON"),
    (["adapt", "--checkpoint", "{run}", "--dataset", "{garbage}", "--labels", "{labels}", "--out", "{sentinel}"], "HDF5"),
    (["adapt", "--checkpoint", "{run}", "--dataset", "{data}", "--labels", "{labels}", "--out", "{sentinel}", "--adapt.n-steps", "0"], "n_steps"),
    (["sample", "--checkpoint", "{run}", "--dataset", "{data}", "--ple", "{garbage}", "--out", "{sentinel}"], "not valid JSON"),
    (["sample", "--checkpoint", "{run}", "--dataset", "{data}", "--ple", "{labels}", "--out", "{sentinel}"], "format"),
]


@pytest.mark.parametrize("i", range(len(_CLI_CASES)))
def test_cli_bad_input_exits_2_and_overwrites_nothing(i, toy_files, run_dir, tmp_path, capsys):
    args, expected = _CLI_CASES[i]
    sentinel = tmp_path / "out.json"
    sentinel.write_text("precious")
    (tmp_path / "garbage").write_bytes(b"\x00\x01garbage")
    paths = {"missing": tmp_path / "nope", "out": tmp_path / "newrun", "data": toy_files / "toy.hdf5", "labels": toy_files / "labels.json",
             "run": run_dir, "garbage": tmp_path / "garbage", "sentinel": sentinel}
    argv = [a.format(**{k: str(v) for k, v in paths.items()}) for a in args]
    CASES["bad input: CLI invocations"] += 1
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and expected in err[0], err
    assert sentinel.read_text() == "precious"
    assert not (tmp_path / "newrun" / "checkpoints").exists() or not any((tmp_path / "newrun" / "checkpoints").iterdir())


def test_unknown_cli_options_exit_nonzero(capsys):
    for argv in (["pretrain", "--no-such-option", "1"], ["frobnicate"], ["adapt", "--adapt.batching", "sideways"]):
        CASES["bad input: CLI invocations"] += 1
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code != 0
