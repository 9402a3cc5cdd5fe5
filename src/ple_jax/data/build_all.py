"""Build all 15 datasets (or those of some tasks) and rewrite the table of docs/DATASETS.md.

    python -m ple_jax.data.build_all --out data --table docs/DATASETS.md                 # everything
    python -m ple_jax.data.build_all --out data --table docs/DATASETS.md --tasks hopper  # one task
    python -m ple_jax.data.build_all --out data --kinds random expert                    # some kinds
    python -m ple_jax.data.build_all --out data --table docs/DATASETS.md --table-only    # table from files

Per task, in this order: random, medium, expert, medium-expert (copied from the medium and expert
files just built: the same bytes as rolling them out again), medium-replay. A task without a policy
directory (<policies-root>/<task>/index.json) gets its random dataset only; a medium run
(<policies-root>/<task>-medium, see ple_jax.data.build) supplies the medium kinds when present, unless --policy-dirs
overrides the task's policies without naming a TASK-medium run. A file that already holds
the requested dataset (same builder, seed, config, library versions, size and policy files) is kept,
so an interrupted run continues where it stopped; --overwrite rebuilds. Afterwards every
<out>/<name>.hdf5 present is summarised into <out>/summary.json and the table between the markers of
--table. Normalised scores use D4RL's reference returns and ours (the task's random and expert
datasets' mean returns, when both exist). Host-side script; the rollouts run on jax's default device.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

from ple_jax.checkpoint import write_json_atomic
from ple_jax.data.build import (
    D4RL_EPISODES,
    D4RL_TRANSITIONS,
    KINDS,
    TASKS,
    MEDIUM_KINDS,
    BuildConfig,
    _sha256,
    build_dataset,
    default_medium_policies,
    read_summary,
)
from ple_jax.errors import PleInputError, require

BEGIN = "<!-- BEGIN datasets table: written by `python -m ple_jax.data.build_all` -->"
END = "<!-- END datasets table -->"
ORDER = ("random", "medium", "expert", "medium-expert", "medium-replay")  # build order (medium-expert reuses)


@dataclasses.dataclass(frozen=True)
class BuildAll:
    """Build the D4RL-style datasets of some tasks and rewrite the dataset table."""

    out: Path = Path("data")
    """folder for <name>.hdf5 and summary.json"""
    table: Path | None = None
    """markdown file whose table (between the BEGIN/END markers) is rewritten"""
    tasks: tuple[str, ...] = TASKS
    kinds: tuple[str, ...] = KINDS
    """which of each task's five datasets to build (the table summarises every file present)"""
    policies_root: Path = Path("experiments/behavior_policies")
    """policy runs are <policies-root>/<task>"""
    policy_dirs: tuple[str, ...] = ()
    """overrides as TASK=DIR or TASK-medium=DIR, e.g. hopper=experiments/behavior_policies/hopper_cpu_smoke"""
    seed: int = 0
    size: int | None = None
    """transitions per dataset instead of D4RL's (medium-expert: twice this); for quick runs"""
    num_envs: int | None = None
    """default: BuildConfig.for_backend (32 on CPU, 2048 on GPU)"""
    chunk_steps: int | None = None
    overwrite: bool = False
    table_only: bool = False
    """only summarise the files already in --out"""
    progress: bool = True


def _fmt(x, digits: int = 1) -> str:
    return "n/a" if x is None else f"{x:,.{digits}f}"


def _same_request(path: Path, want: dict) -> bool:
    try:
        s = read_summary(path)
    except PleInputError:
        return False
    return all(s.get(k) == v for k, v in want.items())


def build_task(task: str, c: BuildAll, cfg: BuildConfig, log=print) -> list[str]:
    """Build the datasets of one task (see the module docstring); returns the names built or kept."""
    overrides = _policy_dirs(c)
    policies = overrides.get(task, c.policies_root / task)
    # the root's medium run only beside the root's own policies (as build_dataset): TASK=DIR alone means DIR's snapshots
    medium = None if task in overrides else default_medium_policies(task, c.policies_root)
    if f"{task}-medium" in overrides:
        medium = overrides[f"{task}-medium"] if (overrides[f"{task}-medium"] / "index.json").is_file() else None
    have_policies = (policies / "index.json").is_file()
    done = []
    for kind in (k for k in ORDER if k in c.kinds):
        name = f"{task}-{kind}"
        if kind != "random" and not have_policies and not (medium is not None and kind in ("medium", "medium-replay")):
            log(f"{name}: skipped, no policy run at {policies}")
            continue
        size = None if c.size is None else (2 * c.size if kind == "medium-expert" else c.size)
        path = c.out / f"{name}.hdf5"
        reuse = {"medium": c.out / f"{task}-medium.hdf5", "expert": c.out / f"{task}-expert.hdf5"} if kind == "medium-expert" else None
        want = {"name": name, "seed": c.seed, "config": cfg.to_json(), "num_transitions": size or D4RL_TRANSITIONS[name]}
        if path.exists() and not c.overwrite and _same_request(path, want) and _policies_unchanged(path, policies, medium):
            log(f"{name}: kept {path}")
            done.append(name)
            continue
        t0 = time.perf_counter()
        s = build_dataset(name, path, seed=c.seed, policies=policies, medium_policies=medium, size=size, overwrite=True, config=cfg, reuse=reuse, progress=c.progress)
        log(f"{name}: {s['num_transitions']:,} transitions, {s['num_episodes']:,} episodes, mean return "
            f"{_fmt(s['return_mean'])} in {time.perf_counter() - t0:.0f} s -> {path}")
        done.append(name)
    return done


def _policy_dirs(c: BuildAll) -> dict[str, Path]:
    out = {}
    for item in c.policy_dirs:
        task, sep, d = item.partition("=")
        require(sep == "=" and task.removesuffix("-medium") in TASKS and d,
                f"--policy-dirs: expected TASK=DIR or TASK-medium=DIR with TASK in {list(TASKS)}, got {item!r}")
        out[task] = Path(d)
    return out


def _policies_unchanged(path: Path, policies: Path, medium: Path | None = None) -> bool:
    """Whether every snapshot a file was built from still has the same bytes in its run (`policies`, or
    `medium` for a medium run's parts), and the file used the medium run if and only if there is one."""
    summary = read_summary(path)
    if summary.get("kind") in MEDIUM_KINDS and ("medium_policy_run" in summary) != (medium is not None):
        return False
    for p in summary["parts"]:
        snap = p["snapshot"]
        if snap is None:
            continue
        if "run" in snap and (medium is None or snap["run"] != medium.resolve().name):
            return False
        f = (medium if "run" in snap else policies) / snap["file"]
        if not f.is_file() or _sha256(f) != snap["sha256"]:
            return False
    return True


def summarise(out: Path) -> dict[str, dict]:
    """{name: summary} of every dataset file present in `out`, plus our per-task reference returns."""
    found = {}
    for task in TASKS:
        for kind in KINDS:
            path = out / f"{task}-{kind}.hdf5"
            if path.is_file():
                found[f"{task}-{kind}"] = read_summary(path)
    return found


def own_references(found: dict[str, dict]) -> dict[str, tuple[float, float]]:
    """{task: (random mean return, expert mean return)} where both datasets exist and expert > random."""
    refs = {}
    for task in TASKS:
        r, e = found.get(f"{task}-random"), found.get(f"{task}-expert")
        if r and e and r["return_mean"] is not None and e["return_mean"] is not None and e["return_mean"] > r["return_mean"]:
            refs[task] = (r["return_mean"], e["return_mean"])
    return refs


def table(found: dict[str, dict], command: str) -> str:
    """The markdown table of all 15 datasets (rows without a file say how to build them)."""
    refs = own_references(found)
    lines = [
        "| dataset | transitions | episodes (complete) | policy run: snapshots (env steps) | mean return ± std "
        "| score, D4RL refs | score, our refs | D4RL v2: transitions, episodes |",
        "|---|---:|---:|---|---:|---:|---:|---:|",
    ]
    notes = set()
    for task in TASKS:
        for kind in KINDS:
            name = f"{task}-{kind}"
            d4rl = f"{D4RL_TRANSITIONS[name]:,}, {D4RL_EPISODES[name]:,}"
            s = found.get(name)
            if s is None:
                lines.append(f"| {name} | to be filled by `{command}` | | | | | | {d4rl} |")
                continue
            marks = ""
            run = s["policy_run"]
            runs = [r for r in (run, s.get("medium_policy_run")) if r is not None]
            if any("smoke" in r["name"] or not str(r.get("status", "")).startswith("done") for r in runs):
                marks += "†"
                notes.add("†")
            if s["num_transitions"] != D4RL_TRANSITIONS[name]:
                marks += "‡"
                notes.add("‡")
            by_run: dict[str, list[str]] = {}  # run name -> its snapshots' env steps, in part order
            for p in s["parts"]:
                snap = p["snapshot"]
                by_run.setdefault(_part_run(s, p) or "—", []).append(
                    "uniform actions" if snap is None else snap["name"].removeprefix("step_").lstrip("0") or "0")
            used = "; ".join(f"{who}: {', '.join(steps)}" for who, steps in by_run.items())
            mean = s["return_mean"]
            ours = "n/a"
            if mean is not None and task in refs:
                lo, hi = refs[task]
                ours = _fmt(100.0 * (mean - lo) / (hi - lo))
            ret = "n/a" if mean is None else f"{mean:,.1f} ± {s['return_std']:,.1f}"
            lines.append(
                f"| {name}{marks} | {s['num_transitions']:,} | {s['num_episodes']:,} ({s['complete_episodes']:,}) | "
                f"{used} | {ret} | {_fmt(s['normalized_score_d4rl'])} | {ours} | {d4rl} |"
            )
    backends = sorted({s["backend"] for s in found.values()})
    foot = [""]
    if found:
        configs = sorted({f"--num-envs {s['config']['num_envs']} --chunk-steps {s['config']['chunk_steps']}" for s in found.values()})
        foot.append(f"- Seed {', '.join(map(str, sorted({s['seed'] for s in found.values()})))}, backend {', '.join(backends)}, "
                    f"{'; '.join(configs)}, {next(iter(found.values()))['builder_version']}; snapshots are named by their env steps.")
    if "†" in notes:
        foot.append("- † built from a policy run that is not a finished training run, so NOT representative of D4RL's "
                    "medium/expert data: " + "; ".join(_run_notes(found)) + ".")
    if "‡" in notes:
        foot.append("- ‡ fewer transitions than D4RL's dataset (a `--size` run): episode counts are not comparable.")
    for task, (lo, hi) in refs.items():
        foot.append(f"- Our refs for {task}: random {lo:,.1f}, expert {hi:,.1f} (mean returns of {task}-random and {task}-expert).")
    return "\n".join(lines + foot)


def _part_run(summary: dict, part: dict) -> str | None:
    """The name of the run a part's snapshot came from (a medium run's parts name it); None for uniform actions."""
    snap = part["snapshot"]
    return None if snap is None else snap.get("run", summary["policy_run"]["name"])


def _run_notes(found: dict[str, dict]) -> list[str]:
    """One phrase per policy run used: name, status, best recorded eval return, medium/expert snapshots."""
    runs = {}
    for s in found.values():
        for run in (s["policy_run"], s.get("medium_policy_run")):
            if run is None:
                continue
            evals = [p["snapshot"]["eval_return"] for p in s["parts"] if p["snapshot"] and p["snapshot"]["eval_return"] is not None
                     and _part_run(s, p) == run["name"]]
            entry = runs.setdefault(run["name"], {"run": run, "best": None})
            if evals:
                entry["best"] = max(evals + ([entry["best"]] if entry["best"] is not None else []))
    out = []
    for name, e in sorted(runs.items()):
        labels = e["run"].get("labels", {})
        same = " (medium = expert snapshot)" if labels.get("medium") == labels.get("expert") else ""
        best = "" if e["best"] is None else f", best eval return used {e['best']:,.0f}"
        out.append(f"`{name}` status '{e['run'].get('status')}'{best}{same}")
    return out


def rewrite_table(path: Path, text: str) -> None:
    doc = path.read_text()
    require(BEGIN in doc and END in doc, f"{path}: needs the markers {BEGIN!r} and {END!r} around the table")
    head, rest = doc.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")


def main(c: BuildAll) -> int:
    cfg = BuildConfig.for_backend(num_envs=c.num_envs, chunk_steps=c.chunk_steps).validate()
    unknown = [t for t in c.tasks if t not in TASKS]
    require(not unknown, f"--tasks: unknown {unknown}; known: {list(TASKS)}")
    unknown = [k for k in c.kinds if k not in KINDS]
    require(not unknown, f"--kinds: unknown {unknown}; known: {list(KINDS)}")
    if c.table is not None:
        require(c.table.is_file(), f"{c.table}: table file not found")
        doc = c.table.read_text()
        require(BEGIN in doc and END in doc, f"{c.table}: needs the markers {BEGIN!r} and {END!r} around the table")
    _policy_dirs(c)
    c.out.mkdir(parents=True, exist_ok=True)
    if not c.table_only:
        for task in c.tasks:
            build_task(task, c, cfg, log=lambda m: print(m, flush=True))
    found = summarise(c.out)
    write_json_atomic(c.out / "summary.json", {"datasets": found, "own_references": own_references(found)})
    if c.table is not None:
        command = f"python -m ple_jax.data.build_all --out {c.out} --table {c.table}"
        rewrite_table(c.table, table(found, command))
        print(f"table: {c.table} ({len(found)} of 15 datasets)")
    return 0


def parse_args(argv: list[str] | None = None) -> BuildAll:
    """argparse, not tyro: this script also runs on GPU images that carry only the core wheels (+ h5py, tqdm)."""
    import argparse

    d = BuildAll()
    ap = argparse.ArgumentParser(prog="python -m ple_jax.data.build_all", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=d.out, help="folder for <name>.hdf5 and summary.json")
    ap.add_argument("--table", type=Path, default=None, help="markdown file whose table (between the markers) is rewritten")
    ap.add_argument("--tasks", nargs="+", default=list(d.tasks))
    ap.add_argument("--kinds", nargs="+", default=list(d.kinds), help=f"datasets of each task to build (default all: {' '.join(KINDS)})")
    ap.add_argument("--policies-root", type=Path, default=d.policies_root, help="policy runs are <root>/<task>")
    ap.add_argument("--policy-dirs", nargs="*", default=[], metavar="TASK=DIR",
                    help="per-task policy run overrides; TASK-medium=DIR for a task's medium run")
    ap.add_argument("--seed", type=int, default=d.seed)
    ap.add_argument("--size", type=int, default=None, help="transitions per dataset instead of D4RL's (medium-expert: twice)")
    ap.add_argument("--num-envs", type=int, default=None, help="default 32 on CPU, 2048 on GPU")
    ap.add_argument("--chunk-steps", type=int, default=None, help="default 100 on CPU, 500 on GPU")
    ap.add_argument("--overwrite", action="store_true")
    ap.add_argument("--table-only", action="store_true", help="only summarise the files already in --out")
    ap.add_argument("--no-progress", dest="progress", action="store_false")
    a = ap.parse_args(argv)
    return BuildAll(out=a.out, table=a.table, tasks=tuple(a.tasks), kinds=tuple(a.kinds), policies_root=a.policies_root,
                    policy_dirs=tuple(a.policy_dirs), seed=a.seed, size=a.size, num_envs=a.num_envs,
                    chunk_steps=a.chunk_steps, overwrite=a.overwrite, table_only=a.table_only, progress=a.progress)


if __name__ == "__main__":
    try:
        sys.exit(main(parse_args()))
    except PleInputError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
