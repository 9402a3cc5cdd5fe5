"""Run `ple-jax compare` (three methods with --people; the contrastive-simplex PLE with the scripted teacher) and
`ple-jax ablate` (--people, an N_adapt sweep) on the test suite's toy point-mass fixture, into OUT: the files a
refactor must leave unchanged. Run it from the repository root of each tree to compare (PYTHONPATH=<that tree>/src:<that tree>),
then `python experiments/identity/compare_runs.py OUT_BEFORE OUT_AFTER`.

    PYTHONPATH=src:. python experiments/identity/run_fixture.py runs/identity/after
"""
import sys
from pathlib import Path
out = Path(sys.argv[1]); out.mkdir(parents=True, exist_ok=True)
import numpy as np, jax.numpy as jnp
from ple_jax.data.d4rl import save_d4rl
from ple_jax.data.toy import style_episodes
from ple_jax.data.labels import PreferenceLabels, save_labels
from tests.label.conftest import TINY_MODEL, write_untrained_checkpoint
from ple_jax.cli import main
ep, _ = style_episodes(n_episodes=40, length=40, n_styles=4, seed=2)
ep = ep.replace(rewards=ep.observations[..., 2] * ep.mask)
save_d4rl(out / "toy.hdf5", ep)
write_untrained_checkpoint(out / "run", ep, TINY_MODEL)
rng = np.random.default_rng(0)
lengths = np.full(40, 20)
users = {}
for name in ("eastbound", "westbound"):
    e1, e2 = rng.integers(0, 40, 10), rng.integers(0, 40, 10)
    s1, s2 = rng.integers(0, lengths[e1] - 8 + 1), rng.integers(0, lengths[e2] - 8 + 1)
    users[name] = PreferenceLabels(*(jnp.asarray(x) for x in (e1, s1, e2, s2)), label=jnp.asarray(rng.integers(0, 2, 10).astype(np.float32)))
save_labels(out / "people.json", users, 8)
save_labels(out / "east.json", {"eastbound": users["eastbound"]}, 8)
data, run = str(out / "toy.hdf5"), str(out / "run")
assert main(["compare", "--checkpoint", run, "--dataset", data, "--task", "pointmass", "--out", str(out / "cmp"),
             "--labels", str(out / "people.json"), "--people", "--methods", "ple", "diffuser", "guided", "--n-adapt", "7",
             "--adapt.batch-size", "4", "--episodes", "2", "--n-steps", "16", "--sample.n-steps", "2",
             "--reference-random", "0", "--reference-expert", "1", "--no-progress"]) == 0
assert main(["compare", "--checkpoint", run, "--dataset", data, "--task", "pointmass", "--out", str(out / "cmp-teacher"),
             "--teacher-queries", "12", "--methods", "ple", "--adapt.objective", "contrastive", "--adapt.space", "simplex", "--n-adapt", "5",
             "--adapt.batch-size", "4", "--episodes", "2", "--n-steps", "16", "--sample.n-steps", "2", "--no-progress"]) == 0
assert main(["ablate", "--checkpoint", run, "--dataset", data, "--task", "pointmass", "--out", str(out / "abl"), "--no-progress",
             "--labels", str(out / "east.json"), "--people", "--n-adapt", "6", "--n-adapt-sweep", "2",
             "--u", "0", "0.5", "--seeds", "2", "--episodes", "2", "--n-steps", "16", "--adapt.batch-size", "4",
             "--adapt.chunk-size", "2", "--adapt.lr", "0.05", "--sample.n-steps", "2"]) == 0
