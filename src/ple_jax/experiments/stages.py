"""The three stages on files (`ple-jax pretrain | adapt | sample` parse their flags; formats: ple_jax.cli's docstring).

    pretrain_from_files(PretrainRunConfig(run_dir=Path("runs/hopper"), dataset=Path("data/hopper-medium.hdf5")))
    adapt_from_files(AdaptRunConfig(checkpoint=run, dataset=data, labels=Path("labels.json"), out=Path("ple.json")))
    sample_from_files(SampleRunConfig(checkpoint=run, ple=Path("ple.json"), dataset=data, out=Path("plans.npz")))
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.adapt import adapt_users, anchors_for, make_adapt
from ple_jax.adapt.io import load_ple, write_ple
from ple_jax.checkpoint import write_json_atomic
from ple_jax.config import to_dict
from ple_jax.data.episodes import dataset_identity
from ple_jax.data.labels import check_labels_dataset, load_label_file, to_winner_loser, user_ids, validate_labels
from ple_jax.data.normalization import KINDS
from ple_jax.data.sources import load_dataset, resolve_dataset
from ple_jax.diffusion import ple_guided_eps, sample
from ple_jax.errors import PleInputError, require
from ple_jax.experiments.configs import AdaptRunConfig, PretrainRunConfig, SampleRunConfig
from ple_jax.parallel import user_mesh
from ple_jax.pretrain import fit, load_pretrained, make_pretrain, prepare_data, recorded_datasets, run_meta


def pretrain_from_files(c: PretrainRunConfig) -> None:
    """Pretrain (or resume) the run of c.run_dir on c.dataset. Nothing is created (no run directory) unless every check of the configs and the dataset passes."""
    meta = run_meta(c.run_dir)
    was = None if meta is None else next(iter(recorded_datasets(meta)), None)
    if c.dataset is None:  # derived_defaults found no dataset
        require(meta is not None, f"--dataset is needed: {c.run_dir} has no checkpoint to continue from")
        raise PleInputError(f"{c.run_dir}: the run's dataset {was!r} (recorded in its checkpoint) is not found; pass --dataset"
                            if was else f"{c.run_dir}: its checkpoint records no dataset; pass --dataset")
    stored_seed = None if meta is None else (meta.get("run") or {}).get("seed")
    require(stored_seed is None or stored_seed == c.seed, f"{c.run_dir}: the run was started with --seed {stored_seed}; a resumed run keeps its seed, got --seed {c.seed}")
    trainer = make_pretrain(c.model, c.diffusion, c.pretrain)  # validates the configs first
    require(c.normalizer in KINDS, f"--normalizer must be one of {'|'.join(KINDS)}, got {c.normalizer!r}")
    require(c.max_minutes is None or c.max_minutes > 0, f"--max-minutes must be > 0, got {c.max_minutes}")
    path = resolve_dataset(c.dataset)
    d4rl, report = load_dataset(c.dataset, c.model.horizon)
    episodes = d4rl.episodes
    print(f"{c.dataset}: {episodes.num_episodes} episodes ({report.num_short} shorter than horizon {c.model.horizon}, skipped)")
    budget = None if c.max_minutes is None else 60.0 * c.max_minutes
    # fit records the dataset's name and, resuming, refuses another: the run's own name when this is its file
    same = was is not None and Path(was).resolve() == path.resolve()
    name = meta["dataset"]["name"] if same else str(c.dataset)
    run_info = {"dataset": str(c.dataset), "dataset_path": str(path.absolute()), "seed": c.seed}
    state, _ = fit(trainer, episodes, jax.random.PRNGKey(c.seed), run_dir=c.run_dir, normalizer_kind=c.normalizer,
                   dataset_name=name, time_budget_s=budget, progress=c.progress, run_info=run_info)
    print(f"pretrained to step {int(state.step)} of {c.pretrain.n_steps}: {c.run_dir}/checkpoints")


def adapt_from_files(c: AdaptRunConfig) -> None:
    """Invert every user of the label file in one compiled call (resumable by user groups) and write the PLE file."""
    c.adapt.validate()
    pre = load_pretrained(c.checkpoint)
    mcfg = pre.trainer.model_cfg
    users, horizon, recorded = load_label_file(c.labels)
    require(horizon == mcfg.horizon, f"{c.labels}: horizon {horizon} but the checkpoint's model.horizon is {mcfg.horizon}")
    episodes = load_dataset(c.dataset, mcfg.horizon)[0].episodes
    identity = dataset_identity(episodes)
    check_labels_dataset(recorded, identity, c.labels, c.dataset, c.allow_dataset_mismatch)
    for name, lab in users.items():
        validate_labels(lab, np.asarray(episodes.lengths), horizon, f"{c.labels} users.{name}")
    names = list(users)
    ids = user_ids(names, str(c.labels))  # [U]: each user's random stream is keyed by its name, not its row
    require(c.resume_group > 0, f"--resume-group must be > 0, got {c.resume_group}")
    data = prepare_data(episodes, mcfg, pre.normalizer)
    adapter = make_adapt(c.adapt, pre.trainer.planner, pre.trainer.schedule)
    anchors = anchors_for(c.adapt, pre.trainer.planner, pre.params, data.context)
    pairs = to_winner_loser([users[n] for n in names])
    partial = _PartialAdapt(Path(str(c.out) + ".partial"), {
        "checkpoint": str(Path(c.checkpoint).absolute()), "checkpoint_step": pre.step, "dataset": str(Path(c.dataset).absolute()),
        "labels_sha256": hashlib.sha256(Path(c.labels).read_bytes()).hexdigest(), "adapt": to_dict(c.adapt), "seed": c.seed,
        "users": len(names), "resume_group": c.resume_group, "user_ids": "labels.user_id(name)",
    })
    key = jax.random.PRNGKey(c.seed)
    mesh = user_mesh() if jax.device_count() > 1 else None  # users sharded over every local device
    groups = [np.arange(a, min(a + c.resume_group, len(names))) for a in range(0, len(names), c.resume_group)]
    done = partial.done()
    if done:
        print(f"resuming: {len(done)} of {len(groups)} user groups already adapted in {partial.directory}")
    for g, rows in enumerate(groups):
        if g in done:
            continue
        st, h = adapt_users(adapter, pre.params, data.diffused, jax.tree_util.tree_map(lambda a: a[rows], pairs), jnp.asarray(ids[rows]),
                            key, c.max_users_per_call, c.progress, mesh=mesh, anchors=anchors)
        partial.save(g, np.asarray(st.z_w), np.asarray(st.z_l), np.asarray(h[-1]))
    parts = [partial.load(g) for g in range(len(groups))]
    z_w, z_l, last = (np.concatenate([p[i] for p in parts]) for i in range(3))
    write_ple(c.out, c.checkpoint, pre.step, c.labels, to_dict(c.adapt), c.seed, names, z_w, z_l, last, dataset={"path": str(c.dataset), **identity})
    partial.remove()
    print(f"adapted {len(names)} users -> {c.out}")


class _PartialAdapt:
    """Finished user groups of an interrupted `ple-jax adapt`: <dir>/manifest.json (what the run is) and
    group_<g>.npz (z_w, z_l, final loss), each written to a temp file and renamed, so a file that exists is
    complete. A rerun with another manifest is refused rather than mixing two runs."""
    def __init__(self, directory: Path, manifest: dict):
        self.directory = directory
        path = directory / "manifest.json"
        if path.exists():
            try:
                saved = json.loads(path.read_text())
            except json.JSONDecodeError:
                saved = None
            require(saved == json.loads(json.dumps(manifest)),
                    f"{directory}: holds a partial adaptation of another run (other checkpoint, labels, config or seed); remove it to start over")
        else:
            write_json_atomic(path, manifest)

    def done(self) -> set[int]:
        return {int(p.stem.split("_")[1]) for p in self.directory.glob("group_*.npz")}

    def save(self, g: int, z_w: np.ndarray, z_l: np.ndarray, loss: np.ndarray) -> None:
        tmp = self.directory / f".group_{g}.tmp.npz"
        np.savez(tmp, z_w=z_w, z_l=z_l, loss=loss)
        os.replace(tmp, self.directory / f"group_{g}.npz")

    def load(self, g: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with np.load(self.directory / f"group_{g}.npz") as f:
            return f["z_w"], f["z_l"], f["loss"]

    def remove(self) -> None:
        shutil.rmtree(self.directory, ignore_errors=True)


def sample_from_files(c: SampleRunConfig) -> None:
    """Plans [U, n, H, ·] for users of a PLE file from start states of the dataset's episodes, written as .npz."""
    c.sample.validate()
    require(c.n > 0, f"--n must be > 0, got {c.n}")
    pre = load_pretrained(c.checkpoint)
    mcfg = pre.trainer.model_cfg
    ples = load_ple(c.ple, mcfg.d_e)
    names = list(c.users) or list(ples)
    unknown = [n for n in names if n not in ples]
    require(not unknown, f"{c.ple}: unknown users {unknown}; known: {sorted(ples)}")
    episodes = load_dataset(c.dataset, mcfg.horizon)[0].episodes
    rng = np.random.default_rng(c.seed)
    starts = np.asarray(episodes.observations)[rng.integers(0, episodes.num_episodes, c.n), 0]  # [n, S]
    s, d = mcfg.obs_dim, mcfg.transition_dim
    norm = pre.normalizer
    x = norm.slice(0, s).normalize(jnp.asarray(starts))
    x_cond = jnp.concatenate([x, jnp.zeros((c.n, d - s))], -1) if d > s else x

    @jax.jit
    def plans(zw, zl, key):
        eps = ple_guided_eps(pre.trainer.planner, pre.params, zw, zl, c.sample.u, c.sample.v)
        return sample(eps, pre.trainer.schedule, c.sample, key, x_cond, mcfg.horizon, s, clip=norm.bounded)

    obs, act = [], []
    for i, n in enumerate(names):
        zw, zl = (jnp.broadcast_to(jnp.asarray(z), (c.n, mcfg.d_e)) for z in ples[n])
        p = plans(zw, zl, jax.random.fold_in(jax.random.PRNGKey(c.seed), i))
        obs.append(np.asarray(norm.slice(0, s).unnormalize(p[..., :s])))
        if mcfg.variant == "joint":
            act.append(np.asarray(norm.slice(s, d).unnormalize(p[..., s:])))
        else:
            a = pre.trainer.planner.inverse(pre.params, p[:, :-1, :s], p[:, 1:, :s])
            act.append(np.asarray(norm.slice(s, s + mcfg.act_dim).unnormalize(a)))
    out = Path(c.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, users=np.asarray(names), observations=np.stack(obs), actions=np.stack(act), start_observations=starts)
    print(f"{len(names)} users × {c.n} plans of {mcfg.horizon} steps -> {out}")
