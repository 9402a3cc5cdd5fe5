"""The dataset builder on hopper with the committed CPU smoke policy run: D4RL layout, byte-identical
rebuilds, episode splitting against the env's own health rule, medium-expert = medium ∥ expert, medium-replay
budget shares, and the CLI's bad-input contract.

One compiled rollout program serves every build here (same task, network, num_envs, chunk_steps and
episode_length); episode_length=80 so that tiny datasets hold time-limit truncations as well as terminations.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import ple_jax.envs  # noqa: F401  (mujoco-mjx prints import warnings once; keep them out of the CLI checks)
from ple_jax.behavior import read_index
from ple_jax.cli import main
from ple_jax.data import build_all
from ple_jax.data.build import DTYPES, BuildConfig, build_dataset, plan_parts, read_summary
from ple_jax.data.d4rl import load_d4rl
from ple_jax.envs import HOPPER
from ple_jax.errors import PleInputError

SMOKE = Path(__file__).resolve().parents[2] / "experiments" / "behavior_policies" / "hopper_cpu_smoke"
CFG = BuildConfig(num_envs=4, chunk_steps=40, episode_length=80, hdf5_chunk_rows=64)
SIZES = {"random": 160, "medium": 160, "expert": 160, "medium-expert": 320, "medium-replay": 160}


def healthy(qpos_no_x: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """gymnasium Hopper-v5's rule: z > 0.7, |angle| < 0.2, |(qpos[2:], qvel)| < 100 (HOPPER's ranges)."""
    z, angle = qpos_no_x[:, 0], qpos_no_x[:, 1]
    state = np.concatenate([qpos_no_x[:, 1:], qvel], -1)
    (zlo, zhi), (alo, ahi), (slo, shi) = HOPPER.healthy_z_range, HOPPER.healthy_angle_range, HOPPER.healthy_state_range
    return (zlo < z) & (z < zhi) & (alo < angle) & (angle < ahi) & ((slo < state) & (state < shi)).all(-1)


def md5(p: Path) -> str:
    return hashlib.md5(p.read_bytes()).hexdigest()


def arrays(p: Path) -> dict[str, np.ndarray]:
    with h5py.File(p, "r") as f:
        return {k: f[k][()] for k in DTYPES}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("build")
    out = {}
    for kind, n in SIZES.items():
        out[kind] = d / f"hopper-{kind}.hdf5"
        build_dataset(f"hopper-{kind}", out[kind], policies=SMOKE, size=n, config=CFG, progress=False)
    return d, out


def test_layout_keys_dtypes_and_shapes_are_d4rls(built):
    _, out = built
    n = SIZES["medium"]
    with h5py.File(out["medium"], "r") as f:
        keys = set()
        f.visit(lambda k: keys.add(k) if isinstance(f[k], h5py.Dataset) else None)
        assert keys == set(DTYPES)
        shapes = {k: f[k].shape for k in keys}
        assert {k: f[k].dtype for k in keys} == DTYPES
        assert DTYPES["observations"] == np.float32 and DTYPES["terminals"] == np.bool_ and DTYPES["infos/qpos"] == np.float64
        assert shapes == {"observations": (n, 11), "next_observations": (n, 11), "actions": (n, 3), "rewards": (n,),
                          "terminals": (n,), "timeouts": (n,), "infos/qpos": (n, 6), "infos/qvel": (n, 6)}
        assert f.attrs["name"] == "hopper-medium" and f.attrs["num_transitions"] == n and f.attrs["seed"] == 0
    a = arrays(out["medium"])
    # infos/qpos, qvel are the state each action was taken in: gymnasium's observation of them is the row's.
    np.testing.assert_allclose(a["observations"], np.concatenate([a["infos/qpos"][:, 1:], np.clip(a["infos/qvel"], -10, 10)], -1), atol=1e-6)
    assert np.abs(a["actions"]).max() <= 1.0


def test_episodes_split_at_terminals_and_timeouts(built):
    _, out = built
    limit_hits = {}
    init = np.asarray(ple_jax.envs.make_env("hopper").init_qpos)
    for kind in ("random", "medium", "expert", "medium-replay"):
        a, s = arrays(out[kind]), read_summary(out[kind])
        data, report = load_d4rl(out[kind])
        lengths = np.asarray(data.episodes.lengths)
        assert report.num_episodes == s["num_episodes"] and report.num_open == 0 and lengths.sum() == SIZES[kind]
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        ends = starts + lengths - 1
        flags = a["terminals"] | a["timeouts"]
        np.testing.assert_array_equal(np.flatnonzero(flags), ends)  # one flag per episode, on its last step
        for e in range(len(lengths)):  # the loader's episodes are the file's rows between flags
            np.testing.assert_array_equal(np.asarray(data.episodes.observations[e, : lengths[e]]), a["observations"][starts[e] : ends[e] + 1])
        # Within an episode the next row continues the state; across a flag a fresh initial state starts.
        inner = np.setdiff1d(np.arange(SIZES[kind] - 1), ends)
        np.testing.assert_array_equal(a["next_observations"][inner], a["observations"][inner + 1])
        assert np.abs(a["infos/qpos"][starts] - init).max() <= 0.005 + 1e-6  # gymnasium's reset noise
        assert len(np.unique(a["infos/qpos"][starts, 1])) == len(starts)
        # terminals are exactly the env's unhealthy next states (next row's state inside an episode).
        assert healthy(a["infos/qpos"][inner + 1, 1:], a["infos/qvel"][inner + 1]).all() and not a["terminals"][inner].any()
        term = np.flatnonzero(a["terminals"])
        nxt = a["next_observations"][term]  # qpos[1:], clip(qvel, ±10): enough for the rule at these states
        assert not healthy(nxt[:, :5], nxt[:, 5:]).any()
        # timeouts: the 80-step limit, or the budget cut of a part's last episode (shorter than the limit)
        end_term, end_timeout = a["terminals"][ends], a["timeouts"][ends]
        assert (end_term ^ end_timeout).all() and (lengths <= CFG.episode_length).all()
        cut = end_timeout & (lengths < CFG.episode_length)
        part_ends = np.cumsum([p["transitions"] for p in s["parts"]]) - 1
        assert np.isin(ends[cut], part_ends).all()
        # measured returns: every episode but the cut ones, from the file's rewards
        rets = np.add.reduceat(a["rewards"].astype(np.float64), starts)
        assert s["complete_episodes"] == (~cut).sum()
        np.testing.assert_allclose(s["return_mean"], rets[~cut].mean(), rtol=1e-9)
        limit_hits[kind] = int((end_timeout & ~cut).sum())
    assert limit_hits["expert"] > 0 and limit_hits["random"] == 0  # the limit is reached, by the better policy only


def test_rebuild_is_byte_identical_and_seed_matters(built, tmp_path):
    _, out = built
    time.sleep(1.1)  # HDF5 timestamps have 1 s resolution: a second build must not differ by them
    again = tmp_path / "again.hdf5"
    build_dataset("hopper-medium", again, policies=SMOKE, size=SIZES["medium"], config=CFG, progress=False)
    assert md5(again) == md5(out["medium"])
    other = tmp_path / "seed1.hdf5"
    build_dataset("hopper-medium", other, policies=SMOKE, size=SIZES["medium"], seed=1, config=CFG, progress=False)
    assert not np.array_equal(arrays(other)["observations"], arrays(out["medium"])["observations"])


def test_medium_expert_is_medium_then_expert(built, tmp_path):
    _, out = built
    me, m, e = arrays(out["medium-expert"]), arrays(out["medium"]), arrays(out["expert"])
    for k in DTYPES:
        np.testing.assert_array_equal(me[k], np.concatenate([m[k], e[k]]), err_msg=k)
    s, sm, se = (read_summary(out[k]) for k in ("medium-expert", "medium", "expert"))
    assert [p["snapshot"]["name"] for p in s["parts"]] == [sm["parts"][0]["snapshot"]["name"], se["parts"][0]["snapshot"]["name"]]
    n = sm["complete_episodes"] + se["complete_episodes"]
    np.testing.assert_allclose(s["return_mean"], (sm["return_mean"] * sm["complete_episodes"] + se["return_mean"] * se["complete_episodes"]) / n)
    # built from the two files instead of new rollouts: the same bytes
    copy = tmp_path / "me.hdf5"
    build_dataset("hopper-medium-expert", copy, policies=SMOKE, size=SIZES["medium-expert"], config=CFG, progress=False,
                  reuse={"medium": out["medium"], "expert": out["expert"]})
    assert md5(copy) == md5(out["medium-expert"])


def test_medium_replay_spreads_the_budget_over_snapshots_up_to_medium(built):
    _, out = built
    index = read_index(SMOKE)  # snapshots at 32864, 57536 (= medium), 82208 (expert), 106880 env steps
    parts = plan_parts("hopper", "medium-replay", 300, index)
    # shares ∝ env steps each snapshot stands for: 32864 : 24672 of 300 (>= 1 each, largest remainder)
    assert [(p.snapshot, p.transitions) for p in parts] == [("step_000032864", 171), ("step_000057536", 129)]
    s = read_summary(out["medium-replay"])
    assert [(p["snapshot"]["name"], p["transitions"]) for p in s["parts"]] == [("step_000032864", 91), ("step_000057536", 69)]
    toy = {"labels": {"medium": "b", "expert": "c"}, "snapshots": [{"name": n, "env_steps": t} for n, t in (("c", 30), ("a", 10), ("b", 20))]}
    assert [(p.snapshot, p.transitions) for p in plan_parts("hopper", "medium-replay", 7, toy)] == [("a", 4), ("b", 3)]


def test_a_separate_medium_run_supplies_the_medium_kinds(built, tmp_path):
    """D4RL's medium policy and medium-replay buffer come from their own early-stopped run: with medium_policies
    (here the CPU smoke run) the medium kinds roll out that run's snapshots, medium-expert pairs its medium with
    the expert run's expert, and build_all keeps such a file only while that medium run is the one it finds."""
    _, out = built
    expert_run = SMOKE.parent / "hopper"
    smoke, hopper = read_index(SMOKE), read_index(expert_run)
    parts = plan_parts("hopper", "medium-replay", 300, hopper, smoke)
    assert [(p.snapshot, p.transitions, p.run) for p in parts] == [("step_000032864", 171, "medium_policies"), ("step_000057536", 129, "medium_policies")]
    me = tmp_path / "me.hdf5"
    s = build_dataset("hopper-medium-expert", me, policies=expert_run, medium_policies=SMOKE, size=SIZES["medium-expert"], config=CFG, progress=False)
    assert (s["policy_run"]["name"], s["medium_policy_run"]["name"]) == ("hopper", "hopper_cpu_smoke")
    med, exp = (p["snapshot"] for p in s["parts"])
    assert (med["run"], med["name"], med["sha256"]) == ("hopper_cpu_smoke", smoke["labels"]["medium"], hashlib.sha256((SMOKE / med["file"]).read_bytes()).hexdigest())
    assert "run" not in exp and exp["name"] == hopper["labels"]["expert"]
    # the medium half is the smoke run's medium dataset row for row (same key stream and policy); the expert half is not its expert
    mine, medium_file, expert_file = arrays(me), arrays(out["medium"]), arrays(out["expert"])
    half = SIZES["medium-expert"] // 2
    for k in DTYPES:
        np.testing.assert_array_equal(mine[k][:half], medium_file[k])
    assert not np.array_equal(mine["actions"][half:], expert_file["actions"])
    assert build_all._policies_unchanged(me, expert_run, SMOKE) and not build_all._policies_unchanged(me, expert_run, None)
    assert not build_all._policies_unchanged(out["medium-expert"], SMOKE, SMOKE)  # built without a medium run: rebuilt
    row = next(r for r in build_all.table({"hopper-medium-expert": s}, "CMD").splitlines() if r.startswith("| hopper-medium-expert"))
    assert "| hopper_cpu_smoke: 57536; hopper: 1106432 |" in row, row


def bad(capsys, argv, pattern):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert re.search(pattern, err), err


def test_cli_builds_the_same_file_and_refuses_bad_input(built, tmp_path, capsys):
    _, out = built
    cli = tmp_path / "random.hdf5"
    base = ["--num-envs", "4", "--chunk-steps", "40", "--episode-length", "80", "--size", str(SIZES["random"]), "--no-progress"]
    # the CLI's file layout settings are the defaults; the library's with the same rollouts gives the same bytes
    lib = tmp_path / "random_lib.hdf5"
    build_dataset("hopper-random", lib, size=SIZES["random"], config=BuildConfig(num_envs=4, chunk_steps=40, episode_length=80), progress=False)
    assert main(["data", "build", "hopper-random", "--out", str(cli), *base]) == 0
    assert md5(cli) == md5(lib)
    capsys.readouterr()
    assert main(["data", "info", str(cli)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["name"] == "hopper-random" and info["parts"][0]["actions"] == "uniform"

    before = md5(cli)
    bad(capsys, ["data", "build", "hopper-medium", "--out", str(cli), "--policies", str(SMOKE), *base], r"already exists; pass --overwrite")
    assert md5(cli) == before
    bad(capsys, ["data", "build", "hopper-sprint", "--out", str(tmp_path / "x.hdf5")], r"unknown dataset 'hopper-sprint'; known: hopper-random")
    bad(capsys, ["data", "build", "hopper-medium", "--out", str(tmp_path / "x.hdf5"), "--policies", str(tmp_path / "nope")],
        r"nope: policy directory not found")
    wrong = tmp_path / "walker_run"
    wrong.mkdir()
    index = json.loads((SMOKE / "index.json").read_text())
    (wrong / "index.json").write_text(json.dumps({**index, "task": "walker2d"}))
    bad(capsys, ["data", "build", "hopper-expert", "--out", str(tmp_path / "x.hdf5"), "--policies", str(wrong)], r"for task 'walker2d', not 'hopper'")
    bad(capsys, ["data", "build", "hopper-medium-replay", "--out", str(tmp_path / "x.hdf5"), "--policies", str(SMOKE), "--size", "1"],
        r"size 1 is smaller than the 2 snapshots")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["random.hdf5", "random_lib.hdf5", "walker_run"]  # no temp files left


def test_build_all_keeps_matching_files_and_writes_the_table(built, tmp_path):
    d, out = built
    c = build_all.BuildAll(out=d, size=SIZES["medium"], policy_dirs=(f"hopper={SMOKE}",), progress=False)
    log = []
    assert build_all.build_task("hopper", c, CFG, log=log.append) == [f"hopper-{k}" for k in build_all.ORDER]
    assert all(line.startswith(f"hopper-{k}: kept") for line, k in zip(log, build_all.ORDER)), log  # nothing rebuilt
    some = dataclasses.replace(c, kinds=("expert", "random"))
    assert build_all.build_task("hopper", some, CFG, log=log.append) == ["hopper-random", "hopper-expert"]  # build order
    with pytest.raises(PleInputError, match=r"--kinds: unknown \['medium_replay'\]"):
        build_all.main(dataclasses.replace(some, kinds=("medium_replay",), table_only=True))
    found = build_all.summarise(d)
    assert sorted(found) == sorted(f"hopper-{k}" for k in SIZES)
    lo, hi = build_all.own_references(found)["hopper"]
    assert (lo, hi) == (found["hopper-random"]["return_mean"], found["hopper-expert"]["return_mean"])
    md = tmp_path / "DATASETS.md"
    md.write_text(f"intro\n{build_all.BEGIN}\nold table\n{build_all.END}\noutro\n")
    build_all.rewrite_table(md, build_all.table(found, "CMD"))
    text = md.read_text()
    assert text.startswith("intro\n") and text.endswith("outro\n") and "old table" not in text
    rows = [r for r in text.splitlines() if r.startswith("| ") and not r.startswith("| dataset")]
    assert len(rows) == 15 and sum("to be filled by `CMD`" in r for r in rows) == 10
    expert = next(r for r in rows if r.startswith("| hopper-expert"))
    assert expert.startswith("| hopper-expert†‡ | 160 |") and "| 100.0 |" in expert  # our refs: expert scores 100
    (tmp_path / "x.md").write_text("no markers")
    with pytest.raises(PleInputError, match="x.md: needs the markers"):
        build_all.rewrite_table(tmp_path / "x.md", "t")


def test_rollout_writes_episodes_in_slot_order_so_lengths_are_not_biased_to_early_ends():
    """A fake rollout program: even slots run 10-step episodes, odd slots 90-step ones (mean 50). With more
    slots × steps than the budget, writing episodes in the order they end would fill the budget with short
    ones (builder /1); the round-robin slot order writes slot 0's, slot 1's, … first episodes."""
    from types import SimpleNamespace

    import jax

    from ple_jax.data.build import BuildConfig, _Programs, _rollout_part

    cfg = BuildConfig(num_envs=8, chunk_steps=10)
    length = np.where(np.arange(8) % 2 == 0, 10, 90)

    def chunk(params, flag, state, key, reset_key, begin):
        t0 = int(state)
        t = t0 + np.arange(cfg.chunk_steps)[:, None]  # [T, 1] global step of each slot
        end = (t + 1) % length[None, :] == 0  # [T, B]
        ep_id = (t // length[None, :]).astype(np.float32)
        tr = SimpleNamespace(obs=np.repeat(ep_id[..., None], 2, -1), action=np.zeros((10, 8, 1)), reward=np.ones((10, 8)),
                             terminated=end, truncated=np.zeros((10, 8), bool), next_obs=np.zeros((10, 8, 2)),
                             qpos=np.zeros((10, 8, 1)), qvel=np.zeros((10, 8, 1)))
        return t0 + cfg.chunk_steps, tr

    written = []
    stats = _rollout_part(_Programs(0, chunk), {}, False, jax.random.PRNGKey(0), 380, cfg, written.append, None)
    lengths = [ep["rewards"].shape[0] for ep in written]
    # every slot's first episode in slot order, the last one cut by the budget (end order: 38 ten-step episodes)
    assert lengths == [10, 90, 10, 90, 10, 90, 10, 70] and stats.transitions == 380 and stats.episodes == 8
    assert all((ep["observations"][:, 0] == 0).all() for ep in written)  # episode 0 of each slot
    assert written[-1]["timeouts"][-1] and not written[-1]["terminals"][-1]  # the budget cut is a truncation
    assert all(ep["terminals"][-1] for ep in written[:-1]) and len(stats.returns) == 7


def test_pinned_snapshots_rebuild_a_dataset_after_its_run_moves_on(built, tmp_path):
    """--snapshot expert=NAME: pinned to the label's own snapshot, the same bytes; pinned to another snapshot, that
    one is rolled out (and recorded); a snapshot the run does not hold, a label other than medium/expert, or a
    malformed flag is refused before any rollout."""
    _, out = built
    index = read_index(SMOKE)
    expert = index["labels"]["expert"]
    same = tmp_path / "same.hdf5"
    build_dataset("hopper-expert", same, policies=SMOKE, size=SIZES["expert"], config=CFG, progress=False, snapshots={"expert": expert})
    assert md5(same) == md5(out["expert"])
    other = next(r["name"] for r in index["snapshots"] if r["name"] != expert)
    moved = tmp_path / "moved.hdf5"
    build_dataset("hopper-expert", moved, policies=SMOKE, size=SIZES["expert"], config=CFG, progress=False, snapshots={"expert": other})
    assert read_summary(moved)["parts"][0]["snapshot"]["name"] == other
    assert not np.array_equal(arrays(moved)["observations"], arrays(out["expert"])["observations"])
    for pins, match in (({"expert": "step_999"}, "no snapshot 'step_999'"), ({"final": expert}, "only the medium and expert")):
        with pytest.raises(PleInputError, match=match):
            build_dataset("hopper-expert", tmp_path / "bad.hdf5", policies=SMOKE, size=160, config=CFG, progress=False, snapshots=pins)
    assert main(["data", "build", "hopper-expert", "--policies", str(SMOKE), "--snapshot", "expert", "--out", str(tmp_path / "x.hdf5")]) == 2
    assert not (tmp_path / "bad.hdf5").exists() and not (tmp_path / "x.hdf5").exists()
