"""`ple-jax label | label-export | label-simulate`: the local labelling web app (docs/LABELLING.md)."""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import time
from pathlib import Path
from typing import Literal

import numpy as np

from ple_jax.checkpoint import write_json_atomic
from ple_jax.config import AdaptConfig, SampleConfig
from ple_jax.data.sources import load_dataset
from ple_jax.errors import PleInputError, require
from ple_jax.label.access import Access, is_loopback, new_token
from ple_jax.label.backend import LabelBackend
from ple_jax.label.config import AppConfig
from ple_jax.label.people import panel, standardiser
from ple_jax.label.server import LabelServer, add_participants, check_names, create_app
from ple_jax.label.simulate import HttpClient, SimulationConfig, run_people
from ple_jax.label.store import LabelStore
from ple_jax.tasks import task_names

Task = Literal[("auto", *task_names())]  # the registry's names, as tyro's choices
TOKEN_ENV = "PLE_JAX_LABEL_TOKEN"  # the experimenter token, when it is not made fresh at start


@dataclasses.dataclass(frozen=True)
class Label:
    """Serve the labelling page for a dataset and a pretrained checkpoint (127.0.0.1 by default)."""

    dataset: Path
    checkpoint: Path
    db: Path = Path("labels.sqlite")
    host: str = "127.0.0.1"
    port: int = 8000
    pairs: int = 100
    """query pairs per person"""
    segment_length: int | None = None
    """steps each side of a pair shows (default: the planner's horizon; at least the horizon; PT used 100)"""
    participants: tuple[str, ...] = ()
    """create these participants and print a link (with their secret token) for each one who has none yet"""
    reissue: bool = False
    """new links for --participants who already have one (their old link stops working)"""
    links: Path | None = None
    """also write the new links to this file, one 'name<TAB>link' a line (readable by you only)"""
    instructions: Path | None = None
    """a text file of study instructions, shown to every participant before their first pair"""
    auth: Literal["tokens", "none"] = "tokens"
    """tokens: each participant's link acts for them only, the experimenter token (env PLE_JAX_LABEL_TOKEN, or
    printed at start) for the rest; none: names only, anyone acts as anyone (one machine, loopback only)"""
    allowed_hosts: tuple[str, ...] = ()
    """other names of this machine that people's browsers use (with --host 0.0.0.0), e.g. lab-pc.local"""
    task: Task = "auto"
    """body to draw; auto: from the observation size (and file names for the 17-dimensional tasks)"""
    adapt: AdaptConfig = AppConfig.adapt
    sample: SampleConfig = AppConfig.sample
    show: int = 4
    """trajectories generated for a person after "adapt" """
    chain: int = 4
    """plans chained into each generated trajectory"""
    methods: tuple[str, ...] = AppConfig.methods
    """survey methods: ple, diffuser and any of ple_jax.baselines' guided, dpo, lora (their own training configs)"""
    seed: int = 0
    warmup: bool = True
    """compile adaptation and sampling before serving, so the first click takes seconds"""


@dataclasses.dataclass(frozen=True)
class LabelExport:
    """Write every person's labels from a labels database as `ple_jax.labels/1` (for `ple-jax adapt`), or
    with --study the whole study (pairs, labels, criteria, adaptations, survey) as `ple_jax.label_study/1`."""

    db: Path
    out: Path
    study: bool = False
    """the whole study in one file instead of the labels file"""
    instructions: Path | None = None
    """with --study: the instructions file the study showed, recorded in the file"""


@dataclasses.dataclass(frozen=True)
class LabelSimulate:
    """Simulated people label through the app's HTTP API, adapt, and vote in the blind survey.

    With --url they use a running `ple-jax label`; otherwise the app is started here on a free loopback port.
    """

    out: Path
    dataset: Path | None = None
    checkpoint: Path | None = None
    url: str | None = None
    """a running `ple-jax label` (its experimenter token in env PLE_JAX_LABEL_TOKEN, unless it runs --auth none)"""
    db: Path | None = None
    """default: <out without suffix>.sqlite"""
    people: tuple[str, ...] = ()
    """names from label/people.py (default: all of the task's)"""
    task: Task = "auto"
    pairs: int = 100
    temperature: float = 0.1
    n_labels: int | None = None
    survey_items: int = 10
    tie_margin: float = 0.0
    adapt: AdaptConfig = AppConfig.adapt
    sample: SampleConfig = AppConfig.sample
    chain: int = 4
    methods: tuple[str, ...] = AppConfig.methods
    seed: int = 0


def _app_config(c) -> AppConfig:
    return AppConfig(pairs=c.pairs, segment_length=getattr(c, "segment_length", None), adapt=c.adapt, sample=c.sample,
                     show=getattr(c, "show", 4), chain=c.chain, methods=tuple(c.methods), seed=c.seed).validate()


def _read_instructions(path: Path | None) -> str | None:
    if path is None:
        return None
    require(Path(path).is_file(), f"{path}: instructions file not found")
    try:
        text = Path(path).read_text(encoding="utf-8").strip()
    except UnicodeDecodeError as e:
        raise PleInputError(f"{path}: instructions must be UTF-8 text ({e})") from None
    require(bool(text), f"{path}: instructions file is empty")
    return text


def _experimenter_token() -> str:
    return os.environ.get(TOKEN_ENV) or new_token()


def run_label(c: Label) -> None:
    require(0 <= c.port < 65536, f"--port must be in [0, 65535], got {c.port}")
    check_names(c.participants)
    require(c.auth == "tokens" or is_loopback(c.host), f"--auth none lets anyone act as anyone: it serves loopback only, not --host {c.host}")
    require(c.auth == "tokens" or not c.participants, "--participants needs --auth tokens (links carry their tokens)")
    instructions = _read_instructions(c.instructions)
    backend = LabelBackend(c.dataset, c.checkpoint, _app_config(c), c.task)
    store = LabelStore(c.db)
    token = _experimenter_token() if c.auth == "tokens" else None
    app = create_app(store, backend, Access(c.auth, token, tuple(c.allowed_hosts)), instructions)
    server = LabelServer(app, c.host, c.port)
    base = server.url if c.host not in ("0.0.0.0", "::") else f"http://{socket.gethostname()}:{server.port}"  # links for other machines
    if not is_loopback(c.host):
        print(f"warning: listening on {c.host}, reachable from other machines (plain HTTP: use it on a trusted network)")
    links = add_participants(store, backend, c.participants, c.reissue)
    new = {n: f"{base}/#token={t}" for n, t in links.items() if t is not None}
    for n, t in links.items():
        print(f"participant {n}: " + (new[n] if t is not None else "has a link already (pass --reissue for a new one; the old one stops working)"))
    if c.links is not None and new:
        fd = os.open(c.links, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        os.fchmod(fd, 0o600)  # an existing file too: the links are the participants' passwords
        with os.fdopen(fd, "a") as f:
            f.writelines(f"{n}\t{link}\n" for n, link in new.items())
        print(f"{len(new)} links appended to {c.links}")
    if c.warmup:
        print("compiling adaptation and sampling …", flush=True)
        print(f"ready after {backend.warmup():.1f} s", flush=True)
    print(f"{backend.task}: {backend.lengths.shape[0]} episodes, segments of {backend.segment_length} steps (planner horizon "
          f"{backend.horizon}), {c.pairs} pairs per person; labels in {c.db}")
    if token is not None:
        given = "from $" + TOKEN_ENV if os.environ.get(TOKEN_ENV) else "new at this start"
        print(f"experimenter page (participants, links, results, exports; token {given}): {base}/experimenter#token={token}")
        print("participants open the link made for them; add people on the experimenter page or with --participants", flush=True)
    else:
        print("--auth none: no tokens, anyone at this machine can act as anyone", flush=True)
    print(f"open {server.url}/   (Ctrl-C stops; export with: ple-jax label-export --db {c.db} --out labels.json [--study])", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        store.close()


def run_label_export(c: LabelExport) -> None:
    require(Path(c.db).is_file(), f"{c.db}: labels database not found")
    require(c.study or c.instructions is None, "--instructions goes with --study")
    if c.study:
        doc = LabelStore(c.db).study(_read_instructions(c.instructions))
        write_json_atomic(c.out, doc)
        people = doc["participants"].values()
        print(f"study: {len(people)} people, {sum(p['choice'] is not None for u in people for p in u['pairs'])} labels, "
              f"{sum(len(u['survey']) for u in people)} survey items -> {c.out}")
        return
    counts = LabelStore(c.db).export_labels(c.out)
    print(f"{sum(counts.values())} labels of {len(counts)} people -> {c.out}")


def run_label_simulate(c: LabelSimulate) -> None:
    require(c.url is not None or (c.dataset is not None and c.checkpoint is not None),
            "pass --url of a running `ple-jax label`, or --dataset and --checkpoint to start one here")
    require(c.dataset is not None, "--dataset is needed (the people standardise their gait features over it)")
    sim = SimulationConfig(temperature=c.temperature, n_labels=c.n_labels, survey_items=c.survey_items, tie_margin=c.tie_margin, seed=c.seed)
    require(sim.temperature >= 0 and sim.survey_items >= 0, "--temperature and --survey-items must be >= 0")

    server = store = None
    t0 = time.time()
    if c.url is None:
        backend = LabelBackend(c.dataset, c.checkpoint, _app_config(c), c.task)
        db = Path(c.db or Path(c.out).with_suffix(".sqlite"))
        require(not db.exists(), f"{db}: exists; a simulation starts from an empty labels database (remove it or pass another --db)")
        store = LabelStore(db)
        logging.getLogger("werkzeug").setLevel(logging.WARNING)  # no access log line per simulated click
        token = new_token()
        server = LabelServer(create_app(store, backend, Access("tokens", token)), "127.0.0.1", 0).start()
        print(f"labelling app on {server.url} (compiling …)", flush=True)
        backend.warmup()
        url, task, horizon = server.url, backend.task, backend.horizon
        obs, lengths = backend.obs, backend.lengths
    else:
        url, token = c.url, os.environ.get(TOKEN_ENV)
        info = HttpClient(url).ok("GET", "/api/info")
        require(info.get("auth", "none") == "none" or token, f"{url} runs with tokens: set {TOKEN_ENV} to its experimenter token")
        task, horizon = info["task"], info["horizon"]
        data, _ = load_dataset(c.dataset, horizon)
        obs, lengths = np.asarray(data.episodes.observations), np.asarray(data.episodes.lengths)
        require(c.task in ("auto", task), f"--task {c.task} but the server at {url} shows {task}")
    p = panel(task if c.task == "auto" else c.task)
    people = [p.person(n) for n in c.people] if c.people else list(p.people)
    scaled = standardiser(p.features, obs, lengths, horizon)
    try:
        result = run_people(HttpClient(url, token=token), people, scaled, sim)
    finally:
        if server is not None:
            server.stop()
            store.close()
    result.update(task=p.task, feature_names=list(p.feature_names), url=url, dataset=str(c.dataset), checkpoint=str(c.checkpoint),
                  seconds=time.time() - t0, app={"pairs": c.pairs, "chain": c.chain, "adapt": dataclasses.asdict(c.adapt), "sample": dataclasses.asdict(c.sample)})
    write_json_atomic(c.out, result)
    methods = list(c.methods)
    others = [m for m in methods if m != "ple"]
    print(f"{'person':<12} {'labels':>6} {'agree':>6}  " + "  ".join(f"{m:>16}" for m in methods)
          + "  " + "  ".join(f"{'ple − ' + m:>16}" for m in others) + "  votes")
    for r in result["people"]:
        s = r.get("survey", {"mean_utility": {}, "se_utility": {}, "votes": {}, "ple_gain": {}})
        cells = "  ".join(f"{s['mean_utility'].get(m, float('nan')):>8.2f} ± {s['se_utility'].get(m, 0.0):<5.2f}" for m in methods)
        gains = "  ".join(f"{s['ple_gain'].get(m, {}).get('mean', float('nan')):>8.2f} ± {s['ple_gain'].get(m, {}).get('se', 0.0):<5.2f}" for m in others)
        print(f"{r['person']:<12} {r['labels']:>6} {r['label_agreement']:>6.2f}  {cells}  {gains}  {s['votes']}")
    print(f"PLE ahead on the person's own utility for {result['ple_ahead']}/{result['num_people']} people -> {c.out}")


COMMANDS = {
    "label": (Label, run_label),
    "label-export": (LabelExport, run_label_export),
    "label-simulate": (LabelSimulate, run_label_simulate),
}
