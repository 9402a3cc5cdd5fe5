"""kill -9 at a random point, resume, and end with exactly what an uninterrupted run gives (CPU).

What makes a partial file impossible to read as complete:
- pretraining checkpoints: Orbax writes each step into a temporary directory and renames it when complete;
  `CheckpointManager.all_steps()` lists finalised steps only (ple_jax.checkpoint). A step directory left
  half-written by the kill is ignored and overwritten on resume.
- metrics.jsonl: lines past the restored step (and a line cut by the kill) are dropped on resume.
- JSON outputs (PLE files, labels, results): temp file + os.replace (ple_jax.checkpoint.write_json_atomic).
- datasets: every part is its own finished file under <out>.partial/ (temp + rename, identity checked on
  reuse); the final file is assembled in that folder and renamed onto <out> (ple_jax.data.build).
"""

from __future__ import annotations

import hashlib
import random
from pathlib import Path

from ple_jax.cli import main
from ple_jax.pretrain import load_pretrained

from .conftest import CASES, TINY_MODEL, assert_trees_equal, cli, finished_steps, kill_when, run_to_end

PRETRAIN = ["--diffusion.n-steps", "20", "--pretrain.n-steps", "120", "--pretrain.chunk-size", "10",
            "--pretrain.checkpoint-every", "20", "--pretrain.batch-size", "8"]


def test_pretrain_killed_at_random_points_resumes_to_the_uninterrupted_result(toy_files, tmp_path):
    data = str(toy_files / "toy.hdf5")
    ref = tmp_path / "ref"
    # uninterrupted, and with one checkpoint (at the end: each write costs seconds; the cadence is no part of the
    # train state or metrics.jsonl, which must come out the same as the killed run's)
    assert main(["pretrain", "--dataset", data, "--run-dir", str(ref), *TINY_MODEL, *PRETRAIN, "--pretrain.checkpoint-every", "120"]) == 0
    run = tmp_path / "killed"
    cmd = cli("pretrain", "--dataset", data, "--run-dir", str(run), *TINY_MODEL, *PRETRAIN)
    rng = random.Random(9)
    kills = 0
    for attempt in range(2):  # each kill lands after one more finished checkpoint, at a random delay
        have = len(finished_steps(run))
        rc = kill_when(cmd, lambda: len(finished_steps(run)) > have, rng, max_delay_s=0.5)
        if rc != -9:
            break  # finished before the kill: the run is complete
        kills += 1
        steps = finished_steps(run)
        assert steps, "killed before any checkpoint finished"
        # the latest finalised checkpoint is complete and loads
        assert load_pretrained(run).step == steps[-1]
    CASES["kill -9 during pretraining"] += kills
    assert kills >= 2, f"only {kills} kills landed before the run finished"
    run_to_end(cmd)
    a, b = load_pretrained(ref), load_pretrained(run)
    assert a.step == b.step == 120
    assert_trees_equal(a.state, b.state, "train state after kill/resume")
    assert (ref / "metrics.jsonl").read_text() == (run / "metrics.jsonl").read_text()


ADAPT = ["--adapt.n-steps", "200", "--adapt.chunk-size", "10", "--adapt.batch-size", "4", "--resume-group", "1"]


def test_adapt_of_many_users_killed_resumes_to_the_uninterrupted_result(toy_files, tiny_run, tmp_path):
    data, labels = str(toy_files / "toy.hdf5"), str(toy_files / "labels.json")
    common = ["--checkpoint", str(tiny_run), "--dataset", data, "--labels", labels, *ADAPT]
    assert main(["adapt", *common, "--out", str(tmp_path / "ref.json")]) == 0
    out = tmp_path / "killed.json"
    partial = tmp_path / "killed.json.partial"
    groups = lambda: len(list(partial.glob("group_*.npz"))) if partial.is_dir() else 0
    rc = kill_when(cli("adapt", *common, "--out", str(out)), lambda: groups() >= 1, random.Random(3), max_delay_s=0.3)
    assert rc == -9, "the adaptation finished before the kill"
    CASES["kill -9 during adaptation"] += 1
    assert not out.exists()  # no final file from a killed run
    n_done = groups()
    assert 1 <= n_done < 6
    run_to_end(cli("adapt", *common, "--out", str(out)))
    assert out.read_bytes() == (tmp_path / "ref.json").read_bytes()
    assert not partial.exists()


SMOKE_POLICIES = Path(__file__).resolve().parents[2] / "experiments" / "behavior_policies" / "hopper_cpu_smoke"
BUILD = ["--policies", str(SMOKE_POLICIES), "--size", "1200", "--num-envs", "4", "--chunk-steps", "40", "--episode-length", "80",
         "--no-progress"]


def test_dataset_build_killed_at_random_points_resumes_to_the_same_bytes(tmp_path):
    ref = tmp_path / "ref.hdf5"
    assert main(["data", "build", "hopper-medium-replay", "--out", str(ref), *BUILD]) == 0  # 2 parts (2 snapshots)
    out = tmp_path / "killed.hdf5"
    partial = tmp_path / "killed.hdf5.partial"
    cmd = cli("data", "build", "hopper-medium-replay", "--out", str(out), *BUILD)
    rng = random.Random(5)
    # kill 1: somewhere in the first part (nothing finished); kill 2: after the first part's file is final
    points = [lambda: partial.is_dir(), lambda: (partial / "part-00.hdf5").is_file()]
    for ready in points:
        rc = kill_when(cmd, ready, rng, max_delay_s=0.3)
        assert rc == -9, "the build finished before the kill"
        CASES["kill -9 during a dataset build"] += 1
        assert not out.exists()  # never a final file from a killed build
    assert (partial / "part-00.hdf5").is_file() and not (partial / "part-01.hdf5").exists()
    done = run_to_end(cmd)
    assert "part 0 (" in done.stderr and "reusing" in done.stderr  # the finished part was copied, not rolled out again
    assert hashlib.sha256(out.read_bytes()).digest() == hashlib.sha256(ref.read_bytes()).digest()
    assert not partial.exists(), done.stdout
