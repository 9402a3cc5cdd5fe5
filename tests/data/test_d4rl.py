"""D4RL HDF5 reader/writer: splitting rule, validation messages, atomic deterministic writes, round trip."""

from __future__ import annotations

import hashlib
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from ple_jax.data import d4rl
from ple_jax.data.d4rl import load_d4rl, save_d4rl
from ple_jax.data.episodes import from_arrays
from ple_jax.errors import PleInputError


def write_raw(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f.create_dataset(k, data=v)
    return path


def raw_dataset(n: int = 9, s: int = 3, a: int = 2) -> dict[str, np.ndarray]:
    """9 steps: episode 0 = rows 0-3 (timeout on 3), episode 1 = rows 4-5 (terminal on 5), 2 = rows 6-8 (open)."""
    rows = np.arange(n, dtype=np.float32)
    terminals = np.zeros(n, bool)
    timeouts = np.zeros(n, bool)
    timeouts[3] = True
    terminals[5] = True
    return {
        "observations": rows[:, None] + np.arange(s) / 10.0,
        "actions": -rows[:, None] - np.arange(a) / 10.0,
        "rewards": rows * 2.0,
        "terminals": terminals,
        "timeouts": timeouts,
        "infos/qpos": rows[:, None] * np.ones((1, 4)),
        "infos/qvel": rows[:, None] * np.ones((1, 5)) + 0.5,
    }


def test_split_rule_flagged_step_is_last_of_its_episode(tmp_path):
    data, report = load_d4rl(write_raw(tmp_path / "d.hdf5", raw_dataset()), horizon=3)
    ep = data.episodes
    np.testing.assert_array_equal(np.asarray(ep.lengths), [4, 2, 3])
    np.testing.assert_array_equal(np.asarray(data.terminated), [False, True, False])
    np.testing.assert_array_equal(np.asarray(data.timed_out), [True, False, False])
    # observations[e, t] is raw row starts[e] + t; padding is zero
    starts = [0, 4, 6]
    for e, (s0, n) in enumerate(zip(starts, [4, 2, 3])):
        np.testing.assert_allclose(np.asarray(ep.observations[e, :n, 0]), np.arange(s0, s0 + n))
        np.testing.assert_allclose(np.asarray(ep.rewards[e, :n]), 2.0 * np.arange(s0, s0 + n))
        np.testing.assert_allclose(np.asarray(data.qpos[e, :n, 0]), np.arange(s0, s0 + n))
        np.testing.assert_allclose(np.asarray(data.qvel[e, :n, 0]), np.arange(s0, s0 + n) + 0.5)
        assert not np.asarray(ep.observations[e, n:]).any()
    assert data.qpos.shape == (3, 4, 4) and data.qvel.shape == (3, 4, 5) and data.next_observations is None
    assert (report.num_steps, report.num_episodes, report.max_length) == (9, 3, 4)
    assert (report.num_terminated, report.num_timed_out, report.num_open) == (1, 1, 1)
    assert report.num_short == 1 and report.num_usable == 2  # the 2-step episode is shorter than horizon 3


def _mutations():
    def drop(key):
        return lambda d: {k: v for k, v in d.items() if k != key}

    def setv(key, fn):
        return lambda d: {**d, key: fn(d[key])}

    def nan_at(a, i=5):
        a = a.copy()
        a.flat[i] = np.nan
        return a

    def both(d):
        t = d["terminals"].copy()
        t[3] = True
        return {**d, "terminals": t}

    return [
        ("missing timeouts", drop("timeouts"), ["timeouts", "missing"]),
        ("missing observations", drop("observations"), ["observations", "missing"]),
        ("actions too short", setv("actions", lambda a: a[:-1]), ["'actions'", "8 steps"]),
        ("observations 1-D", setv("observations", lambda a: a[:, 0]), ["'observations'", "[N, dim]"]),
        ("rewards 2-D", setv("rewards", lambda a: a[:, None]), ["'rewards'", "[N]"]),
        ("qpos too long", setv("infos/qpos", lambda a: np.concatenate([a, a[:1]])), ["'infos/qpos'", "10 steps"]),
        ("nan reward", setv("rewards", nan_at), ["'rewards'", "NaN", "step 5"]),
        ("inf observation", setv("observations", lambda a: np.where(a == 7.0, np.inf, a)), ["'observations'", "NaN/inf", "step 7"]),
        ("nan qvel", setv("infos/qvel", nan_at), ["'infos/qvel'", "NaN"]),
        ("both flags", both, ["'terminals' and 'timeouts'", "step 3"]),
        ("flag not 0/1", setv("terminals", lambda a: a.astype(np.float32) * 2), ["'terminals'", "0/1"]),
    ]


@pytest.mark.parametrize("name,mutate,needles", _mutations(), ids=[m[0] for m in _mutations()])
def test_bad_files_raise_clear_errors_naming_file_and_key(tmp_path, name, mutate, needles):
    path = write_raw(tmp_path / "bad.hdf5", mutate(raw_dataset()))
    with pytest.raises(PleInputError) as err:
        load_d4rl(path)
    msg = str(err.value)
    assert str(path) in msg
    for needle in needles:
        assert needle in msg, msg


def test_not_found_not_hdf5_and_no_long_enough_episode(tmp_path):
    with pytest.raises(PleInputError, match="not found"):
        load_d4rl(tmp_path / "nope.hdf5")
    junk = tmp_path / "junk.hdf5"
    junk.write_text("not hdf5")
    with pytest.raises(PleInputError, match="not a readable HDF5"):
        load_d4rl(junk)
    with pytest.raises(PleInputError, match="horizon=5"):
        load_d4rl(write_raw(tmp_path / "d.hdf5", raw_dataset()), horizon=5)


def _md5(p: Path) -> str:
    return hashlib.md5(p.read_bytes()).hexdigest()


def test_save_is_deterministic_atomic_and_round_trips(tmp_path, monkeypatch):
    src, _ = load_d4rl(write_raw(tmp_path / "src.hdf5", raw_dataset()))
    a, b = tmp_path / "a.hdf5", tmp_path / "out" / "b.hdf5"
    args = dict(terminated=src.terminated, timed_out=src.timed_out, qpos=src.qpos, qvel=src.qvel)
    save_d4rl(a, src.episodes, **args)
    time.sleep(1.1)  # a timestamp anywhere in the file would now differ
    save_d4rl(b, src.episodes, **args)
    assert _md5(a) == _md5(b)
    back, report = load_d4rl(a)
    for x, y in ((src.episodes.observations, back.episodes.observations), (src.qpos, back.qpos), (src.qvel, back.qvel)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(back.terminated), np.asarray(src.terminated))
    np.testing.assert_array_equal(np.asarray(back.timed_out), np.asarray(src.timed_out))
    assert report.num_open == 1
    with h5py.File(a) as f:  # the flat layout D4RL readers expect
        np.testing.assert_array_equal(f["timeouts"][()], raw_dataset()["timeouts"])
        np.testing.assert_array_equal(f["terminals"][()], raw_dataset()["terminals"])
        assert f["terminals"].dtype == bool and f["observations"].dtype == np.float32

    # a failure mid-write leaves the previous file untouched and no temp file behind
    before = _md5(a)

    def boom(*_a, **_k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(d4rl, "_create_group", boom)
    with pytest.raises(RuntimeError):
        save_d4rl(a, src.episodes, **args)
    assert _md5(a) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.hdf5", "out", "src.hdf5"]


def test_save_refuses_inconsistent_flags(tmp_path):
    ep = from_arrays(np.zeros((2, 3, 2)), np.zeros((2, 3, 1)), lengths=[3, 2])
    with pytest.raises(PleInputError, match="episode 0 has neither flag"):
        save_d4rl(tmp_path / "x.hdf5", ep, terminated=[False, False], timed_out=[False, True])
    with pytest.raises(PleInputError, match="episode 1 is both"):
        save_d4rl(tmp_path / "x.hdf5", ep, terminated=[False, True], timed_out=[True, True])
    empty = from_arrays(np.zeros((2, 3, 2)), np.zeros((2, 3, 1)), lengths=[3, 0])
    with pytest.raises(PleInputError, match="episode 1 has no real steps"):
        save_d4rl(tmp_path / "x.hdf5", empty)
    assert not list(tmp_path.iterdir())


@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    lengths=st.lists(st.integers(1, 9), min_size=1, max_size=6),
    kinds=st.lists(st.sampled_from(["terminal", "timeout"]), min_size=6, max_size=6),
    open_last=st.booleans(),
    with_next=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_random_episode_splits_round_trip(lengths, kinds, open_last, with_next, seed):
    e, l = len(lengths), max(lengths)
    rng = np.random.default_rng(seed)
    obs, act, rew = rng.normal(size=(e, l, 3)), rng.normal(size=(e, l, 2)), rng.normal(size=(e, l))
    mask = np.arange(l)[None] < np.asarray(lengths)[:, None]
    obs, act, rew = obs * mask[..., None], act * mask[..., None], rew * mask
    ep = from_arrays(obs, act, rew, lengths=lengths)
    terminated = np.asarray([k == "terminal" for k in kinds[:e]])
    timed_out = ~terminated
    if open_last:
        terminated[-1] = timed_out[-1] = False
    nxt = (rng.normal(size=(e, l, 3)) * mask[..., None]).astype(np.float32) if with_next else None
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "rt.hdf5"
        save_d4rl(path, ep, terminated=terminated, timed_out=timed_out, next_observations=nxt)
        back, report = load_d4rl(path)
    np.testing.assert_array_equal(np.asarray(back.episodes.lengths), lengths)
    for x, y in ((ep.observations, back.episodes.observations), (ep.actions, back.episodes.actions), (ep.rewards, back.episodes.rewards)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(back.terminated), terminated)
    np.testing.assert_array_equal(np.asarray(back.timed_out), timed_out)
    if with_next:
        np.testing.assert_array_equal(np.asarray(back.next_observations), nxt)
    else:
        assert back.next_observations is None
    assert report.num_steps == sum(lengths) and report.num_open == int(open_last)


def test_integer_observations_and_actions_convert_with_a_warning_naming_the_key(tmp_path):
    import warnings

    raw = raw_dataset()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # float arrays load without a word
        load_d4rl(write_raw(tmp_path / "float.hdf5", raw))
    for key, dtype in (("observations", np.int64), ("actions", np.int32), ("actions", np.uint8)):
        ints = {**raw, key: np.abs(raw[key]).round().astype(dtype)}
        path = write_raw(tmp_path / f"{key}-{np.dtype(dtype).name}.hdf5", ints)
        with pytest.warns(UserWarning, match=rf"{path}: '{key}' holds integers \(dtype {np.dtype(dtype).name}\); converted to float32"):
            data, _ = load_d4rl(path)
        arr = data.episodes.observations if key == "observations" else data.episodes.actions
        assert arr.dtype == np.float32
        np.testing.assert_array_equal(np.asarray(arr)[0, :4], ints[key][:4].astype(np.float32))  # episode 0 = rows 0-3


def test_boolean_observations_or_actions_are_refused_naming_the_key(tmp_path):
    raw = raw_dataset()
    for key in ("observations", "actions"):
        path = write_raw(tmp_path / f"{key}.hdf5", {**raw, key: raw[key] > 3})
        with pytest.raises(PleInputError, match=rf"{path}: '{key}' holds booleans"):
            load_d4rl(path)
