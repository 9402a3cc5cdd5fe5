"""Deterministic D4RL-style datasets from MJX rollouts of the behaviour policies.

    summary = build_dataset("hopper-medium-replay", "data/hopper-medium-replay.hdf5", seed=0)
    # = ple-jax data build hopper-medium-replay --out data/hopper-medium-replay.hdf5

The 15 datasets are {hopper, walker2d, halfcheetah} x {random, medium, medium-replay, medium-expert,
expert}, built the way D4RL built its v2 MuJoCo data; substitutions are marked (*):

    random         uniform random actions in the actuator range (* D4RL v2: a randomly initialised policy)
    medium         the policy run's `medium` snapshot (≈ 1/3 of expert), stochastic (tanh-Gaussian sample)
    expert         the run's `expert` snapshot (best eval return), stochastic
    medium-expert  medium rows then expert rows, half the budget each: the same rollouts (same keys) as
                   the medium and expert datasets of that seed, so the file is their concatenation
    medium-replay  (*) D4RL dumped SAC's replay buffer up to the medium policy. We keep the snapshots
                   along training instead, and roll out every snapshot up to and including `medium`, in
                   training order, stochastic, each for a share of the budget proportional to the env
                   steps it stands for (s_i - s_{i-1}, s_0 = 0; largest-remainder rounding, >= 1 each)

D4RL trained its medium policy in a separate SAC run stopped early, and medium-replay is that run's
buffer. A medium run (`<task>-medium` beside the task's run, or medium_policies=; trained with
experiments/train_behavior.py --medium-of <expert run>, which labels 'medium' at 1/3 of that expert's
return) supplies medium, medium-replay and the medium half of medium-expert; without one they come from
the expert run's own snapshots, of which only the first one or two are at or below medium.

Sizes (transitions) are D4RL's: 1M; medium-expert 2M; medium-replay hopper 402k, walker2d 302k,
halfcheetah 202k (`size=` overrides, e.g. for tests).

Rollouts: `num_envs` env slots under `FreshAutoResetWrapper` (a fresh initial state per episode, the
1000-step time limit of gymnasium), `chunk_steps` env steps per compiled call (jax.vmap of env.step
inside lax.scan). One compiled program per (task, policy network, num_envs, chunk_steps) serves every
dataset of a task: the policy's params are an argument and uniform-random actions are selected inside
the same program. On the host each slot's steps are cut into episodes at terminals | timeouts;
completed episodes are written round-robin over the slots in each slot's own episode order (slot 0's
first episode, slot 1's first, ..., then every slot's second, ...) until the budget is filled, so the
episode lengths are those of the policy, not biased towards episodes that end early (_rollout_part). The
episode that crosses the budget is cut there and flagged `timeouts` (a truncation), so every episode of a
file ends with a flag and concatenating two files never merges episodes; other slots' episodes are
dropped. Host memory holds the finished episodes that wait for their turn and the running ones (a few
chunks of num_envs slots), not the dataset: rows go to the HDF5 file as they are written.

File layout (D4RL v2, dtypes as TFDS's d4rl_mujoco_*/v2 catalog lists them):

    observations, next_observations [N, S] f32 · actions [N, A] f32 · rewards [N] f32
    terminals, timeouts [N] bool · infos/qpos [N, nq], infos/qvel [N, nv] f64 (from MJX's float32 state)

`terminals` is the env's termination (unhealthy Hopper/Walker2d; never HalfCheetah), `timeouts` the
time limit (or the budget cut above). Root attributes: name, task, kind, seed, builder_version,
num_transitions, num_episodes, mean_return (NaN when no episode completed) and `build`, a JSON document
(`summary`): parts with their policy snapshot (name, env steps, eval return, sha256 of the file) and the
measured return statistics of their completed episodes, the D4RL-normalised mean return, the config.

Determinism: the same name, seed, policy files (by content) and BuildConfig give byte-identical files
on the CPU with the same library versions (GPU builds are not reproducible: unordered reductions; docs/DATASETS.md): HDF5 objects without timestamps, fixed chunk shapes and
compression, every chunk written exactly once in row order, written to a temp file then renamed.
Host-side, not jittable (the rollout chunks are).

Crash safety: each part is rolled out into its own file `<out>.partial/part-NN.hdf5` (temp + rename,
with the part's identity in its `build` attribute), then the parts are copied in order into
`<out>.partial/assemble.tmp`, which is renamed to `<out>` and the folder removed. A build killed at any
point leaves `out` untouched (absent or the old file); the same command again copies the finished parts
(when identity, policy bytes and config match) and rolls out the rest: the same bytes as an
uninterrupted build (tests/faults/test_crash_resume.py). A part cut by the kill is rolled out again.
"""

from __future__ import annotations

import collections
import functools
import hashlib
import json
import os
import shutil
import sys
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import NamedTuple

import h5py
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ple_jax.behavior import PolicyNetwork, load_snapshot, make_policy_fn, params_template, read_index
from ple_jax.data.d4rl import describe_d4rl
from ple_jax.data.scores import d4rl_reference
from ple_jax.envs import FreshAutoResetWrapper, make_env, step_transition
from ple_jax.errors import PleInputError, require
from ple_jax.progress import progress_bar
from ple_jax.tasks import REGISTRY, dataset_tasks

BUILDER_VERSION = "ple_jax.data.build/2"  # /2: episodes in per-slot order (unbiased lengths)
TASKS = dataset_tasks()  # hopper, walker2d, halfcheetah
KINDS = ("random", "medium", "medium-replay", "medium-expert", "expert")
DATASETS = tuple(f"{t}-{k}" for t in TASKS for k in KINDS)
_CHECKOUT_POLICIES = Path(__file__).resolve().parents[3] / "experiments" / "behavior_policies"
# the committed policies of a source checkout (an editable install), else ./experiments/... of the CWD
DEFAULT_POLICY_ROOT = _CHECKOUT_POLICIES if _CHECKOUT_POLICIES.is_dir() else Path("experiments/behavior_policies")

# D4RL v2 sizes (transitions) and episode counts per dataset name: each task's `d4rl_sizes` (ple_jax.tasks).
D4RL_TRANSITIONS = {f"{t}-{k}": n for t in TASKS for k, (n, _) in REGISTRY[t].d4rl_sizes.items()}
D4RL_EPISODES = {f"{t}-{k}": e for t in TASKS for k, (_, e) in REGISTRY[t].d4rl_sizes.items()}

# (file key, Transition field, dtype), in the order the datasets are created.
FIELDS = (
    ("observations", "obs", np.float32),
    ("actions", "action", np.float32),
    ("rewards", "reward", np.float32),
    ("terminals", "terminated", np.bool_),
    ("timeouts", "truncated", np.bool_),
    ("next_observations", "next_obs", np.float32),
    ("infos/qpos", "qpos", np.float64),
    ("infos/qvel", "qvel", np.float64),
)
DTYPES = {key: np.dtype(dt) for key, _, dt in FIELDS}


@struct.dataclass
class BuildConfig:
    """How rollouts are batched and the file is laid out (all static; part of the dataset's identity).

    num_envs: env slots stepped together (vmap); chunk_steps: env steps per compiled call;
    episode_length: time limit (D4RL/gymnasium: 1000); hdf5_chunk_rows: rows per HDF5 chunk;
    gzip_level: HDF5 gzip level (with the shuffle filter), 0 = uncompressed.
    """

    num_envs: int = struct.field(pytree_node=False, default=32)
    chunk_steps: int = struct.field(pytree_node=False, default=100)
    episode_length: int = struct.field(pytree_node=False, default=1000)
    hdf5_chunk_rows: int = struct.field(pytree_node=False, default=16384)
    gzip_level: int = struct.field(pytree_node=False, default=1)

    def validate(self) -> "BuildConfig":
        require(self.num_envs > 0, f"build: num_envs must be > 0, got {self.num_envs}")
        require(self.chunk_steps > 0, f"build: chunk_steps must be > 0, got {self.chunk_steps}")
        require(self.episode_length > 0, f"build: episode_length must be > 0, got {self.episode_length}")
        require(self.hdf5_chunk_rows > 0, f"build: hdf5_chunk_rows must be > 0, got {self.hdf5_chunk_rows}")
        require(0 <= self.gzip_level <= 9, f"build: gzip_level must be in 0..9, got {self.gzip_level}")
        return self

    def to_json(self) -> dict:
        return {n: getattr(self, n) for n in self.__dataclass_fields__}

    @classmethod
    def for_backend(cls, backend: str | None = None, num_envs: int | None = None, chunk_steps: int | None = None, **kw) -> "BuildConfig":
        """Defaults by jax backend where num_envs / chunk_steps are None: CPU 32 x 100, accelerators 2048 x 500.

        On CPU, MJX's constraint solver iterates (under vmap) until the slowest slot converges, so
        wide batches cost more per env step: on this project's 2-core CPU (load ~10, rough) 16 and 64
        slots gave ~200 and ~290 transitions/s, 256 slots ~120, 4 slots ~110.
        """
        cpu = (backend or jax.default_backend()) == "cpu"
        return cls(num_envs=num_envs or (32 if cpu else 2048), chunk_steps=chunk_steps or (100 if cpu else 500), **kw)


class Part(NamedTuple):
    """One rollout stream of a dataset: its key stream (tag, index), policy snapshot and budget."""

    label: str  # 'random', 'medium', 'expert', 'medium-replay/<snapshot>'
    tag: str  # key stream: 'random' | 'medium' | 'expert' | 'medium-replay'
    index: int  # position within the tag's streams
    snapshot: str | None  # snapshot name in the policy run; None for uniform actions
    transitions: int
    run: str = "policies"  # which run holds the snapshot: 'policies' (expert run) or 'medium_policies'


def parse_name(name: str) -> tuple[str, str]:
    """'hopper-medium-replay' -> ('hopper', 'medium-replay'); PleInputError listing the names otherwise."""
    key = name.strip().lower()
    if key.endswith("-v2"):
        key = key[:-3]
    if key not in DATASETS:
        raise PleInputError(f"unknown dataset {name!r}; known: {', '.join(DATASETS)}")
    task, kind = key.split("-", 1)
    return task, kind


def part_key(seed: int, part: Part) -> jax.Array:
    """The PRNG key of a part: fold_in(fold_in(PRNGKey(seed), crc32(tag)), index)."""
    tag = zlib.crc32(part.tag.encode()) & 0x7FFFFFFF
    return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), tag), part.index)


def _largest_remainder(total: int, weights: np.ndarray) -> np.ndarray:
    """Integers >= 1 summing to total, proportional to weights (ties to the earlier entry)."""
    k = weights.shape[0]
    spare = total - k
    raw = spare * weights / weights.sum()
    base = np.floor(raw).astype(np.int64)
    order = np.argsort(-(raw - base), kind="stable")
    base[order[: spare - int(base.sum())]] += 1
    return base + 1


def pin_labels(task: str, index: dict, pins: Mapping[str, str]) -> dict:
    """`index` with some labels pointed at named snapshots ({'expert': 'step_000806912'}), so that a dataset built from
    a run keeps its snapshots after the run is resumed and its labels move. Refuses a snapshot the run does not hold."""
    names = {r["name"] for r in index.get("snapshots", [])}
    for label, name in pins.items():
        require(label in ("medium", "expert"), f"{task}: only the medium and expert labels can be pinned, got {label!r}")
        require(name in names, f"policy run for {task}: no snapshot {name!r} to pin {label!r} to (snapshots: {sorted(names)})")
    return {**index, "labels": {**index.get("labels", {}), **pins}}


def plan_parts(task: str, kind: str, size: int, index: dict | None, medium_index: dict | None = None) -> list[Part]:
    """The parts of dataset task-kind with `size` transitions in all (index: the policy run's index.json;
    medium_index: a separate medium run's, for medium, medium-replay and medium-expert's medium half)."""
    if kind == "random":
        return [Part("random", "random", 0, None, size)]
    med, med_run = (index, "policies") if medium_index is None else (medium_index, "medium_policies")
    needs = {"medium": [(med, "medium")], "medium-replay": [(med, "medium")], "expert": [(index, "expert")],
             "medium-expert": [(med, "medium"), (index, "expert")]}[kind]
    for ix, label in needs:
        assert ix is not None
        require(label in ix.get("labels", {}), f"policy run for {task}: index.json has no '{label}' label (labels: {sorted(ix.get('labels', {}))})")
    if kind == "expert":
        return [Part(kind, kind, 0, index["labels"]["expert"], size)]
    if kind == "medium":
        return [Part(kind, kind, 0, med["labels"]["medium"], size, med_run)]
    if kind == "medium-expert":
        require(size >= 2, f"{task}-medium-expert: size must be >= 2 (half medium, half expert), got {size}")
        half = size // 2
        return [Part("medium", "medium", 0, med["labels"]["medium"], half, med_run),
                Part("expert", "expert", 0, index["labels"]["expert"], size - half)]
    records = sorted(med["snapshots"], key=lambda r: int(r["env_steps"]))
    medium_steps = next(int(r["env_steps"]) for r in records if r["name"] == med["labels"]["medium"])
    used = [r for r in records if int(r["env_steps"]) <= medium_steps]
    require(size >= len(used), f"{task}-medium-replay: size {size} is smaller than the {len(used)} snapshots it spreads over")
    steps = np.asarray([int(r["env_steps"]) for r in used], np.float64)
    weights = np.diff(np.concatenate([[0.0], steps]))
    require(bool((weights > 0).all()), f"policy run for {task}: snapshots' env_steps must increase, got {steps.tolist()}")
    shares = _largest_remainder(size, weights)
    return [Part(f"medium-replay/{r['name']}", "medium-replay", i, r["name"], int(n), med_run)
            for i, (r, n) in enumerate(zip(used, shares))]


# -- rollouts ------------------------------------------------------------------------------------


class _Programs(NamedTuple):
    placeholder: object  # zeros shaped like State [num_envs]: the `state` argument of a part's first chunk
    chunk: Callable  # (params, use_random, state, key, reset_key, begin) -> (State, Transition [T, num_envs, ...])


@functools.lru_cache(maxsize=8)
def _programs(task: str, network, num_envs: int, chunk_steps: int, episode_length: int) -> _Programs:
    """The jitted rollout chunk for one task, network shape and batching (cached per process).

    chunk(params, use_random, state, key, reset_key, begin): where `begin`, the slots start from
    vmap(env.reset)(split(reset_key, num_envs)) instead of `state` (one program, not a second one for
    resets: an MJX compile costs minutes on a loaded 2-core CPU); then chunk_steps steps with actions
    uniform in the actuator range (use_random) or sampled from the policy, keys fold_in(key, t).
    """
    env = FreshAutoResetWrapper(make_env(task, episode_length=episode_length), episode_length)
    ctrl = np.asarray(env.env.mj_model.actuator_ctrlrange, np.float32)  # [A, 2]
    low, high = jnp.asarray(ctrl[:, 0]), jnp.asarray(ctrl[:, 1])
    act = make_policy_fn(network, deterministic=False)
    step = jax.vmap(functools.partial(step_transition, env))

    def reset(key):
        return jax.vmap(env.reset)(jax.random.split(key, num_envs))

    def chunk(params, use_random, state, key, reset_key, begin):
        state = jax.tree.map(lambda fresh, old: jnp.where(begin, fresh, old), reset(reset_key), state)

        def body(state, t):
            k_policy, k_uniform = jax.random.split(jax.random.fold_in(key, t))
            a_policy = act(params, state.obs, k_policy)  # [B, A]
            a_uniform = jax.random.uniform(k_uniform, a_policy.shape, a_policy.dtype, low, high)
            return step(state, jnp.where(use_random, a_uniform, a_policy))

        return jax.lax.scan(body, state, jnp.arange(chunk_steps))

    placeholder = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(reset, jax.random.PRNGKey(0)))
    return _Programs(placeholder, jax.jit(chunk))


class PartStats(NamedTuple):
    transitions: int
    episodes: int
    returns: list  # returns of the episodes that ended by the env (terminal or time limit), not the cut one


def _rollout_part(progs: _Programs, params, use_random: bool, key, budget: int, cfg: BuildConfig, sink, bar) -> PartStats:
    """Roll out until `budget` transitions are handed to sink(dict of file key -> rows).

    Episodes are written round-robin over the slots in the order of each slot's own episodes (slot 0's
    first, slot 1's first, ..., slot 0's second, ...), waiting for a slot whose next episode is still
    running. Every slot's k-th episode is an independent draw of the policy's episode distribution, so any
    prefix of this order is an unbiased sample of it. (Writing episodes in the order they *end* would fill a
    budget with the episodes that end first, i.e. the short ones, when num_envs × episode length exceeds the
    budget: builder /1 did that, which on a GPU's 2048 slots gave a 200k hopper set of falls.)"""
    # Plain, non-weak arrays: params_template holds a Python float where snapshots hold float32, and
    # any difference in leaf types would compile the chunk program again.
    params = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), params)
    reset_key, act_key = jax.random.split(key)
    state, flag = progs.placeholder, jnp.asarray(use_random)
    pending: list[dict | None] = [None] * cfg.num_envs
    done: list[collections.deque] = [collections.deque() for _ in range(cfg.num_envs)]  # finished, not yet written
    turn = 0  # the slot whose next episode is written next
    written, episodes, returns, c = 0, 0, [], 0
    while written < budget:
        state, tr = progs.chunk(params, flag, state, jax.random.fold_in(act_key, c), reset_key, jnp.asarray(c == 0))
        c += 1
        host = {key: np.asarray(getattr(tr, field)).astype(DTYPES[key], copy=False) for key, field, _ in FIELDS}  # [T, B, ...]
        before = written
        for b in range(cfg.num_envs):
            seq = {k: v[:, b] for k, v in host.items()}
            if pending[b] is not None:
                seq = {k: np.concatenate([pending[b][k], seq[k]]) for k in seq}
            start = 0
            for e in np.flatnonzero(seq["terminals"] | seq["timeouts"]):
                done[b].append({k: v[start : int(e) + 1] for k, v in seq.items()})
                start = int(e) + 1
            pending[b] = {k: v[start:] for k, v in seq.items()}
        while written < budget and done[turn]:
            ep = done[turn].popleft()
            length = ep["rewards"].shape[0]
            take = min(length, budget - written)
            if take < length:  # the budget cuts this episode: a truncation
                ep = {k: v[:take] for k, v in ep.items()}
                ep["terminals"] = ep["terminals"].copy()
                ep["timeouts"] = ep["timeouts"].copy()
                ep["terminals"][-1], ep["timeouts"][-1] = False, True
            else:
                returns.append(float(ep["rewards"].sum(dtype=np.float64)))
            sink(ep)
            episodes += 1
            written += take
            turn = (turn + 1) % cfg.num_envs
        if bar is not None:
            bar.update(written - before)
    return PartStats(written, episodes, returns)


# -- the HDF5 file --------------------------------------------------------------------------------


def _group(parent: h5py.Group, name: str) -> h5py.Group:
    gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
    gcpl.set_obj_track_times(False)
    return h5py.Group(h5py.h5g.create(parent.id, name.encode(), gcpl=gcpl))


class _RowWriter:
    """Preallocated D4RL datasets of n rows, filled in order; every HDF5 chunk is written once, whole."""

    def __init__(self, f: h5py.File, n: int, dims: Mapping[str, tuple[int, ...]], cfg: BuildConfig):
        self.n, self.rows, self.offset = n, min(cfg.hdf5_chunk_rows, n), 0
        groups: dict[str, h5py.Group] = {}
        self.datasets: dict[str, h5py.Dataset] = {}
        filters = {"compression": "gzip", "compression_opts": cfg.gzip_level, "shuffle": True} if cfg.gzip_level else {}
        for key, _, dtype in FIELDS:
            parent: h5py.Group = f
            leaf = key
            if "/" in key:
                gname, leaf = key.split("/", 1)
                if gname not in groups:
                    groups[gname] = _group(f, gname)
                parent = groups[gname]
            shape = dims[key]
            self.datasets[key] = parent.create_dataset(
                leaf, shape=(n, *shape), dtype=dtype, chunks=(self.rows, *shape), track_times=False, **filters
            )
        self.buffer: dict[str, list[np.ndarray]] = {k: [] for k in self.datasets}
        self.buffered = 0

    def append(self, rows: Mapping[str, np.ndarray]) -> None:
        m = next(iter(rows.values())).shape[0]
        require(self.offset + self.buffered + m <= self.n, f"build: more than the {self.n} rows planned")
        for k in self.datasets:
            self.buffer[k].append(np.asarray(rows[k], DTYPES[k]))
        self.buffered += m
        if self.buffered >= self.rows:
            self._flush(final=False)

    def _flush(self, final: bool) -> None:
        if not self.buffered:
            return
        m = self.buffered if final else (self.buffered // self.rows) * self.rows
        for k, parts in self.buffer.items():
            block = np.concatenate(parts) if len(parts) > 1 else parts[0]
            self.datasets[k][self.offset : self.offset + m] = block[:m]
            self.buffer[k] = [block[m:]] if m < block.shape[0] else []
        self.offset += m
        self.buffered -= m

    def close(self) -> None:
        self._flush(final=True)
        require(self.offset == self.n, f"build: wrote {self.offset} of {self.n} rows")


# -- stats and provenance --------------------------------------------------------------------------


def _return_stats(returns) -> dict:
    r = np.asarray(returns, np.float64)
    if r.size == 0:
        return {"complete_episodes": 0, "return_mean": None, "return_std": None, "return_min": None, "return_max": None}
    return {"complete_episodes": int(r.size), "return_mean": float(r.mean()), "return_std": float(r.std()),
            "return_min": float(r.min()), "return_max": float(r.max())}


def _pooled(parts: list[dict]) -> dict:
    """Return statistics of all parts' completed episodes together (population std)."""
    full = [p for p in parts if p["complete_episodes"]]
    if not full:
        return _return_stats([])
    n = np.asarray([p["complete_episodes"] for p in full], np.float64)
    m = np.asarray([p["return_mean"] for p in full])
    s = np.asarray([p["return_std"] for p in full])
    mean = float((n * m).sum() / n.sum())
    var = float((n * (s**2 + m**2)).sum() / n.sum() - mean**2)
    return {"complete_episodes": int(n.sum()), "return_mean": mean, "return_std": float(np.sqrt(max(var, 0.0))),
            "return_min": min(p["return_min"] for p in full), "return_max": max(p["return_max"] for p in full)}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "h5py", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    out["hdf5"] = h5py.version.hdf5_version
    return out


def read_summary(path: str | os.PathLike) -> dict:
    """The `build` JSON document of a file written by build_dataset (PleInputError otherwise)."""
    path = Path(path)
    require(path.is_file(), f"{path}: dataset file not found")
    try:
        with h5py.File(path, "r") as f:
            doc = f.attrs.get("build")
    except OSError as e:
        raise PleInputError(f"{path}: not a readable HDF5 file ({e})") from None
    require(doc is not None, f"{path}: no 'build' attribute (not written by ple_jax.data.build)")
    doc = json.loads(doc)
    require(doc.get("builder_version") == BUILDER_VERSION, f"{path}: built by {doc.get('builder_version')!r}, expected {BUILDER_VERSION!r}")
    return doc


def dataset_info(path: str | os.PathLike) -> dict:
    """`ple-jax data info`: the build summary of a built dataset, else what describe_d4rl reads from the file."""
    try:
        with h5py.File(path, "r") as f:
            built = "build" in f.attrs
    except OSError:
        built = True  # missing or unreadable: read_summary says which, in one line
    return read_summary(path) if built else describe_d4rl(path)


# -- the builder ----------------------------------------------------------------------------------


def default_policies(task: str) -> Path:
    return DEFAULT_POLICY_ROOT / task


def default_medium_policies(task: str, root: Path = DEFAULT_POLICY_ROOT) -> Path | None:
    """A task's medium run, <root>/<task>-medium, when it holds a run (index.json); else None."""
    d = Path(root) / f"{task}-medium"
    return d if (d / "index.json").is_file() else None


MEDIUM_KINDS = ("medium", "medium-replay", "medium-expert")


def _load_run(task: str, policies: Path) -> dict:
    """index.json of a policy run, checked against the task's env."""

    require(policies.is_dir(), f"{policies}: policy directory not found (train one with experiments/train_behavior.py, or pass --policies DIR)")
    index = read_index(policies)
    run_task = str(index.get("task", ""))
    require(run_task.lower() == task, f"{policies}/index.json: a policy run for task {run_task!r}, not {task!r}")
    require(bool(index.get("snapshots")), f"{policies}/index.json: no snapshots")
    net = index.get("network", {})
    sizes = _env_sizes(task)
    require(
        (net.get("obs_size"), net.get("action_size")) == sizes[:2],
        f"{policies}/index.json: network is for (obs, action) sizes {(net.get('obs_size'), net.get('action_size'))}, {task} has {sizes[:2]}",
    )
    return index


@functools.lru_cache(maxsize=None)
def _env_sizes(task: str) -> tuple[int, int, int, int]:
    """(S, A, nq, nv) of a task."""

    m = make_env(task).mj_model
    return m.nq - 1 + m.nv, m.nu, m.nq, m.nv


def build_dataset(
    name: str,
    out: str | os.PathLike,
    *,
    seed: int = 0,
    policies: str | os.PathLike | None = None,
    medium_policies: str | os.PathLike | None = None,
    size: int | None = None,
    overwrite: bool = False,
    config: BuildConfig | None = None,
    reuse: Mapping[str, str | os.PathLike] | None = None,
    progress: bool = True,
    snapshots: Mapping[str, str] | None = None,
) -> dict:
    """Build dataset `name` into the HDF5 file `out`; returns its summary (the file's `build` attribute).

    policies: the policy run directory (index.json + snapshots); default experiments/behavior_policies/<task>;
    unused for random. medium_policies: a separate medium run for medium, medium-replay and medium-expert's
    medium half (default: <task>-medium beside the default policies when it exists and `policies` is not
    given; else the medium label of `policies`). size: total transitions (default D4RL's). overwrite: replace an existing `out`.
    config: batching and file layout (default BuildConfig.for_backend()).
    reuse: {part tag: file} of datasets built earlier with the same seed, policies and config (e.g.
    {'medium': m.hdf5, 'expert': e.hdf5} for medium-expert): a part found there with the same key stream,
    snapshot (sha256), budget, config and library versions is copied instead of rolled out again, which
    gives the same bytes. Every check runs before any rollout; a failed build leaves `out` as it was.
    snapshots: {'medium' | 'expert': snapshot name} used instead of the runs' labels (pin_labels): a dataset of record
    rebuilt after its policy run was resumed.
    """

    task, kind = parse_name(name)
    name = f"{task}-{kind}"
    out = Path(out)
    cfg = (BuildConfig.for_backend() if config is None else config).validate()
    require(not out.is_dir(), f"{out}: is a directory; --out must name a file")
    require(overwrite or not out.exists(), f"{out}: already exists; pass --overwrite to replace it")
    require(isinstance(seed, int) and 0 <= seed < 2**31, f"--seed must be an integer in [0, 2^31), got {seed}")
    size = D4RL_TRANSITIONS[name] if size is None else int(size)
    require(size >= 1, f"--size must be >= 1, got {size}")
    obs_size, action_size, nq, nv = _env_sizes(task)

    dirs: dict[str, Path] = {}
    if kind != "random":
        if medium_policies is None and policies is None:
            medium_policies = default_medium_policies(task)
        if medium_policies is not None and kind in MEDIUM_KINDS:
            dirs["medium_policies"] = Path(medium_policies)
        if kind in ("expert", "medium-expert") or "medium_policies" not in dirs:
            dirs["policies"] = default_policies(task) if policies is None else Path(policies)
    indexes = {role: _load_run(task, d) for role, d in dirs.items()}
    planned = dict(indexes)
    for label, snapshot in (snapshots or {}).items():  # medium from the medium run when there is one; expert from the policies
        role = "medium_policies" if label == "medium" and "medium_policies" in planned else "policies"
        require(role in planned, f"{name}: --snapshot {label}=... names no policy run this dataset reads")
        planned[role] = pin_labels(task, planned[role], {label: snapshot})
    parts = plan_parts(task, kind, size, planned.get("policies"), planned.get("medium_policies"))
    snaps = {}
    for p in parts:
        if p.snapshot is not None and (p.run, p.snapshot) not in snaps:
            snap = load_snapshot(dirs[p.run], p.snapshot)
            snaps[(p.run, p.snapshot)] = (snap, _sha256(dirs[p.run] / snap.record["file"]))
    run_docs = {role: {"name": dirs[role].resolve().name, "task": ix.get("task"), "status": ix.get("status"),
                       "labels": ix.get("labels", {}), "network": ix.get("network")} for role, ix in indexes.items()}
    if snaps:
        network = next(iter(snaps.values()))[0].network
        others = {json.dumps(snap.network.to_json(), sort_keys=True) for snap, _ in snaps.values()}
        require(len(others) == 1, f"{task}: the medium run's policy network differs from the expert run's ({sorted(others)})")
    else:
        network = PolicyNetwork(obs_size, action_size)  # shape only: random shares the policies' program

    ref = d4rl_reference(task)
    part_docs = []
    for p in parts:
        snap, sha = snaps.get((p.run, p.snapshot), (None, None))
        part_docs.append({
            "label": p.label, "key": [p.tag, p.index], "transitions": p.transitions,
            "actions": "uniform" if snap is None else "stochastic policy (tanh-Gaussian sample)",
            "snapshot": None if snap is None else {
                "name": snap.record["name"], "file": snap.record["file"], "env_steps": int(snap.record["env_steps"]),
                "eval_return": snap.record.get("eval_return"), "sha256": sha,
                # only a medium run's parts name their run: files of one run keep the layout of earlier builds
                **({"run": run_docs[p.run]["name"]} if p.run == "medium_policies" else {})},
        })
    identity = {"builder_version": BUILDER_VERSION, "task": task, "seed": seed, "config": cfg.to_json(),
                "backend": jax.default_backend(), "versions": _versions()}
    sources = {tag: Path(path) for tag, path in (reuse or {}).items()}

    partial = out.with_name(out.name + ".partial")
    partial.mkdir(parents=True, exist_ok=True)
    tmp = partial / "assemble.tmp"
    dims = {"observations": (obs_size,), "next_observations": (obs_size,), "actions": (action_size,),
            "rewards": (), "terminals": (), "timeouts": (), "infos/qpos": (nq,), "infos/qvel": (nv,)}
    bar = progress_bar(size, name, " transitions", enabled=progress, unit_scale=True, mininterval=2.0)
    try:
        found = []
        for i, (p, doc) in enumerate(zip(parts, part_docs)):  # every part into its own finished file
            bar.set_postfix_str(p.label)
            part_file = partial / f"part-{i:02d}.hdf5"
            source = _matching_part(sources.get(p.tag), doc, identity)
            if source is None and (source := _matching_part(part_file, doc, identity)) is not None:
                print(f"{name}: part {i} ({p.label}) already built by an interrupted run, reusing {part_file}", file=sys.stderr)
            if source is None:
                snap = snaps.get((p.run, p.snapshot), (None, None))[0]
                params = params_template(network) if snap is None else snap.params
                progs = _programs(task, network, cfg.num_envs, cfg.chunk_steps, cfg.episode_length)
                part_tmp = partial / f"part-{i:02d}.tmp"
                with h5py.File(part_tmp, "w") as pf:
                    pw = _RowWriter(pf, p.transitions, dims, cfg)
                    st = _rollout_part(progs, params, snap is None, part_key(seed, p), p.transitions, cfg, pw.append, bar)
                    pw.close()
                    pf.attrs["build"] = json.dumps({**identity, "parts": [{**doc, "episodes": st.episodes, **_return_stats(st.returns)}]}, sort_keys=True)
                os.replace(part_tmp, part_file)
                source = _matching_part(part_file, doc, identity)
            else:
                bar.update(p.transitions)
            found.append(source)
        with h5py.File(tmp, "w") as f:
            writer = _RowWriter(f, size, dims, cfg)
            for source, doc in zip(found, part_docs):
                doc.update(_copy_part(source, writer, None))
            writer.close()
            total = _pooled(part_docs)
            mean = total["return_mean"]
            summary = {
                **identity, "name": name, "kind": kind, "num_transitions": size,
                "num_episodes": sum(d["episodes"] for d in part_docs), **total,
                "d4rl_reference": {"random": ref.random, "expert": ref.expert},
                "normalized_score_d4rl": None if mean is None else 100.0 * (mean - ref.random) / (ref.expert - ref.random),
                "policy_run": run_docs.get("policies", run_docs.get("medium_policies")), "parts": part_docs,
                **({"medium_policy_run": run_docs["medium_policies"]} if "medium_policies" in run_docs else {}),
                "env": f"ple_jax.envs.make_env({task!r}): gymnasium v5 physics on MJX; FreshAutoResetWrapper, "
                       f"{cfg.episode_length}-step limit",
            }
            for k in ("name", "task", "kind", "seed", "num_transitions", "num_episodes", "builder_version"):
                f.attrs[k] = summary[k]
            f.attrs["mean_return"] = np.nan if mean is None else mean
            f.attrs["build"] = json.dumps(summary, sort_keys=True)
        os.replace(tmp, out)
        shutil.rmtree(partial)
    except PleInputError:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    finally:
        bar.close()
    return summary


def _matching_part(path: Path | None, doc: dict, identity: dict) -> tuple[Path, int, dict] | None:
    """(file, first row, its part doc) when `path` holds exactly this part (same keys, policy, config)."""
    if path is None or not path.is_file():
        return None
    try:
        other = read_summary(path)
    except PleInputError:
        return None
    if any(other.get(k) != v for k, v in identity.items()):
        return None
    row = 0
    for q in other["parts"]:
        same = all(q.get(k) == doc[k] for k in ("label", "key", "transitions", "actions", "snapshot"))
        if same:
            return path, row, q
        row += q["transitions"]
    return None


def _copy_part(source: tuple[Path, int, dict], writer: _RowWriter, bar) -> dict:
    """Copy a part's rows from an earlier file (see build_dataset's reuse); returns its stats."""
    path, row, q = source
    n = q["transitions"]
    with h5py.File(path, "r") as f:
        for lo in range(row, row + n, writer.rows):
            hi = min(lo + writer.rows, row + n)
            writer.append({key: f[key][lo:hi] for key, _, _ in FIELDS})
            if bar is not None:
                bar.update(hi - lo)
    return {k: q[k] for k in ("episodes", "complete_episodes", "return_mean", "return_std", "return_min", "return_max")}


__all__ = [
    "BUILDER_VERSION",
    "BuildConfig",
    "D4RL_EPISODES",
    "D4RL_TRANSITIONS",
    "DATASETS",
    "DTYPES",
    "FIELDS",
    "KINDS",
    "Part",
    "TASKS",
    "build_dataset",
    "default_medium_policies",
    "default_policies",
    "parse_name",
    "part_key",
    "pin_labels",
    "plan_parts",
    "dataset_info",
    "read_summary",
]
