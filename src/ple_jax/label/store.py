"""The labelling app's SQLite store (stdlib sqlite3, WAL journal, one transaction per write).

Tables (every row carries a unix-time `created_at`):

    meta         key, value                      dataset fingerprint, path, episodes, horizon (a DB serves one dataset)
    meta         also schema, segment_length (steps each side of a pair shows; ≥ the planner's horizon)
    users        id, name, created_at
    tokens       user_id (primary key), hash (SHA-256 of the participant's secret token; never the token)
    pairs        id, user_id, position, episode_1, start_1, horizon_1, episode_2, start_2, horizon_2
                 (horizon_i: the segment length shown)
    choices      pair_id (primary key: a pair is labelled once), user_id, choice ∈ {left, right, tie}
    criteria     id, user_id, text                (history; the latest row is the person's criterion)
    adaptations  id, user_id, n_labels, z_w, z_l (JSON [d_e]), final_loss, seconds
    survey_items id, user_id, adaptation_id, episode, start, methods (JSON, displayed order), plans (JSON)
    survey_votes item_id (primary key), user_id, option, method
    undone       id, pair_id, user_id, choice, labelled_at   (labels taken back with "previous pair")
    instructions_read  user_id, sha256 of the instructions text   (the person pressed "continue")

Side 1 of a pair is shown on the left: label 1.0 = left preferred, 0.0 = right, 0.5 = can't tell (tie).
Connections come from a pool, one thread at a time each; writers take the write lock up front
(BEGIN IMMEDIATE) and wait up to `busy_timeout_ms` for it, so concurrent labellers queue instead of
failing. synchronous=FULL: a label acknowledged over HTTP is on disk.
"""

from __future__ import annotations

import json
import queue
import sqlite3
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import jax.numpy as jnp
import numpy as np

from ple_jax.data.labels import PreferenceLabels, save_labels
from ple_jax.errors import PleInputError, require

SCHEMA_VERSION = "2"  # 2 adds tokens, undone, instructions_read to 1 (opened in place: only new tables)
CHOICES = {"left": 1.0, "right": 0.0, "tie": 0.5}
STUDY_FORMAT = "ple_jax.label_study/1"

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS users (
    id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS pairs (
    id INTEGER PRIMARY KEY, user_id INTEGER NOT NULL REFERENCES users(id), position INTEGER NOT NULL,
    episode_1 INTEGER NOT NULL, start_1 INTEGER NOT NULL, horizon_1 INTEGER NOT NULL,
    episode_2 INTEGER NOT NULL, start_2 INTEGER NOT NULL, horizon_2 INTEGER NOT NULL,
    created_at REAL NOT NULL, UNIQUE (user_id, position));
CREATE TABLE IF NOT EXISTS choices (
    pair_id INTEGER PRIMARY KEY REFERENCES pairs(id), user_id INTEGER NOT NULL REFERENCES users(id),
    choice TEXT NOT NULL CHECK (choice IN ('left', 'right', 'tie')), created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS criteria (
    id INTEGER PRIMARY KEY, user_id INTEGER NOT NULL REFERENCES users(id), text TEXT NOT NULL,
    created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS adaptations (
    id INTEGER PRIMARY KEY, user_id INTEGER NOT NULL REFERENCES users(id), n_labels INTEGER NOT NULL,
    z_w TEXT NOT NULL, z_l TEXT NOT NULL, final_loss REAL NOT NULL, seconds REAL NOT NULL,
    created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS survey_items (
    id INTEGER PRIMARY KEY, user_id INTEGER NOT NULL REFERENCES users(id),
    adaptation_id INTEGER NOT NULL REFERENCES adaptations(id), episode INTEGER NOT NULL,
    start INTEGER NOT NULL, methods TEXT NOT NULL, plans TEXT NOT NULL, created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS survey_votes (
    item_id INTEGER PRIMARY KEY REFERENCES survey_items(id), user_id INTEGER NOT NULL REFERENCES users(id),
    option INTEGER NOT NULL, method TEXT NOT NULL, created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS tokens (
    user_id INTEGER PRIMARY KEY REFERENCES users(id), hash TEXT NOT NULL UNIQUE, created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS undone (
    id INTEGER PRIMARY KEY, pair_id INTEGER NOT NULL REFERENCES pairs(id), user_id INTEGER NOT NULL REFERENCES users(id),
    choice TEXT NOT NULL, labelled_at REAL NOT NULL, created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS instructions_read (
    user_id INTEGER NOT NULL REFERENCES users(id), sha256 TEXT NOT NULL, created_at REAL NOT NULL,
    PRIMARY KEY (user_id, sha256));
CREATE INDEX IF NOT EXISTS pairs_user ON pairs (user_id, position);
CREATE INDEX IF NOT EXISTS choices_user ON choices (user_id);
"""

TABLES = ("users", "tokens", "pairs", "choices", "criteria", "adaptations", "survey_items", "survey_votes", "undone", "instructions_read")
SQL_INT = (-(2**63), 2**63 - 1)  # what an INTEGER column holds; a larger id names nothing


class Conflict(PleInputError):
    """A write that contradicts what is stored (a replayed pair, a second vote): HTTP 409."""


class NotFound(PleInputError):
    """An unknown user, pair or survey item: HTTP 404."""


class LabelStore:
    """Thread-safe access to one labels database (a connection per thread)."""

    def __init__(self, path: str | Path, busy_timeout_ms: int = 30_000):
        self.path = Path(path)
        self.busy_timeout_ms = busy_timeout_ms
        self._pool: queue.SimpleQueue[sqlite3.Connection] = queue.SimpleQueue()
        self._all: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with self._borrow() as c:
                c.executescript(SCHEMA)  # CREATE … IF NOT EXISTS: safe to repeat
            with self.write() as c:
                c.execute("INSERT OR IGNORE INTO meta VALUES ('schema', ?)", (SCHEMA_VERSION,))
                c.execute("UPDATE meta SET value = ? WHERE key = 'schema' AND value = '1'", (SCHEMA_VERSION,))  # 1 -> 2: new tables only
        except sqlite3.DatabaseError as e:
            raise PleInputError(f"{self.path}: not a usable SQLite database ({e})") from None
        schema = self.meta().get("schema")
        require(schema == SCHEMA_VERSION, f"{self.path}: labels schema {schema!r}, this ple_jax writes {SCHEMA_VERSION!r}")

    # ----- connections and transactions -----

    def _connect(self) -> sqlite3.Connection:
        c = sqlite3.connect(self.path, timeout=self.busy_timeout_ms / 1000, isolation_level=None, check_same_thread=False)
        c.row_factory = sqlite3.Row
        c.execute("PRAGMA journal_mode=WAL")
        c.execute("PRAGMA synchronous=FULL")
        c.execute("PRAGMA foreign_keys=ON")
        c.execute(f"PRAGMA busy_timeout={int(self.busy_timeout_ms)}")
        with self._lock:
            self._all.append(c)
        return c

    @contextmanager
    def _borrow(self) -> Iterator[sqlite3.Connection]:
        """A pooled connection, used by one thread at a time (the server runs a thread per request)."""
        try:
            c = self._pool.get_nowait()
        except queue.Empty:
            c = self._connect()
        try:
            yield c
        finally:
            self._pool.put(c)

    @contextmanager
    def write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction (BEGIN IMMEDIATE … COMMIT; ROLLBACK on any exception)."""
        with self._borrow() as c:
            c.execute("BEGIN IMMEDIATE")
            try:
                yield c
            except BaseException:
                c.execute("ROLLBACK")
                raise
            c.execute("COMMIT")

    def read(self, sql: str, args: tuple = ()) -> list[sqlite3.Row]:
        with self._borrow() as c:
            return c.execute(sql, args).fetchall()

    def close(self) -> None:
        """Close every connection (once no request is running)."""
        with self._lock:
            for c in self._all:
                c.close()
            self._all.clear()
        self._pool = queue.SimpleQueue()

    # ----- meta -----

    def meta(self) -> dict[str, str]:
        return {r["key"]: r["value"] for r in self.read("SELECT key, value FROM meta")}

    def bind_dataset(self, fingerprint: str, horizon: int, source: str, episodes: int | None = None, segment_length: int | None = None) -> None:
        """Record (first use) or check (later uses) which dataset, planner horizon and segment length the pairs
        index (episodes: its episode count, recorded too; a database bound before it was recorded gets it at its
        next use). segment_length: steps each side of a pair shows (default: the horizon; a database made
        before it was recorded has the horizon's)."""
        seg = int(horizon if segment_length is None else segment_length)
        with self.write() as c:
            fresh = c.execute("SELECT COUNT(*) FROM meta WHERE key = 'horizon'").fetchone()[0] == 0
            c.execute("INSERT OR IGNORE INTO meta VALUES ('dataset_fingerprint', ?)", (fingerprint,))
            c.execute("INSERT OR IGNORE INTO meta VALUES ('horizon', ?)", (str(int(horizon)),))
            c.execute("INSERT OR IGNORE INTO meta VALUES ('dataset', ?)", (source,))
            c.execute("INSERT OR IGNORE INTO meta VALUES ('segment_length', ?)", (str(seg if fresh else int(horizon)),))
        m = self.meta()
        require(
            m["dataset_fingerprint"] == fingerprint,
            f"{self.path}: its pairs index another dataset ({m.get('dataset')}, fingerprint {m['dataset_fingerprint'][:12]}…), "
            f"not {source} ({fingerprint[:12]}…); use another --db",
        )
        require(int(m["horizon"]) == int(horizon), f"{self.path}: pairs have horizon {m['horizon']}, the checkpoint's model.horizon is {horizon}")
        require(int(m["segment_length"]) == seg,
                f"{self.path}: its pairs show segments of {m['segment_length']} steps, not {seg}; pass --segment-length {m['segment_length']} or use another --db")
        if episodes is not None:
            with self.write() as c:
                c.execute("INSERT OR IGNORE INTO meta VALUES ('episodes', ?)", (str(int(episodes)),))

    def dataset(self) -> dict | None:
        """The bound dataset's identity as label files record it: {"path", "episodes" (None if never
        recorded), "fingerprint"}; None before any dataset is bound."""
        m = self.meta()
        if "dataset_fingerprint" not in m:
            return None
        return {"path": m.get("dataset"), "episodes": int(m["episodes"]) if "episodes" in m else None, "fingerprint": m["dataset_fingerprint"]}

    @property
    def horizon(self) -> int:
        h = self.meta().get("horizon")
        require(h is not None, f"{self.path}: no dataset bound yet (no pairs)")
        return int(h)

    @property
    def segment_length(self) -> int:
        """Steps each side of a pair shows (the horizon in a database made before it was recorded)."""
        m = self.meta()
        return int(m.get("segment_length", self.horizon))

    # ----- users and pairs -----

    def user_id(self, name: str) -> int:
        rows = self.read("SELECT id FROM users WHERE name = ?", (name,))
        if not rows:
            raise NotFound(f"unknown user {name!r}")
        return int(rows[0]["id"])

    def users(self) -> list[str]:
        return [r["name"] for r in self.read("SELECT name FROM users ORDER BY id")]

    def ensure_user(self, name: str, make_pairs, n_pairs: int, length: int) -> tuple[int, bool]:
        """Create `name` (or find it) and top its pairs up to n_pairs of `length`-step segments; -> (user id, created).

        make_pairs(name, first, n) -> (e1, s1, e2, s2) int arrays [n]: pairs first … first+n−1, a pure
        function of (name, position). They are drawn before the write lock is taken; a concurrent request
        for the same person inserts the same rows, which INSERT OR IGNORE keeps once.
        """
        rows = self.read("SELECT u.id, (SELECT COUNT(*) FROM pairs p WHERE p.user_id = u.id) AS n FROM users u WHERE u.name = ?", (name,))
        have = int(rows[0]["n"]) if rows else 0
        if rows and have >= n_pairs:
            return int(rows[0]["id"]), False
        e1, s1, e2, s2 = (np.asarray(a).tolist() for a in make_pairs(name, have, n_pairs - have))
        now = time.time()
        with self.write() as c:
            created = c.execute("INSERT OR IGNORE INTO users (name, created_at) VALUES (?, ?)", (name, now)).rowcount == 1
            uid = c.execute("SELECT id FROM users WHERE name = ?", (name,)).fetchone()["id"]
            c.executemany(
                "INSERT OR IGNORE INTO pairs (user_id, position, episode_1, start_1, horizon_1, episode_2, start_2, horizon_2, created_at)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(uid, have + i, e1[i], s1[i], length, e2[i], s2[i], length, now) for i in range(len(e1))],
            )
        return int(uid), created

    # ----- tokens (only their hashes: access.token_hash) -----

    def set_token(self, uid: int, token_hash: str, replace: bool = False) -> None:
        """Give a participant the token of this hash; one who has one keeps it unless `replace` (the old
        link stops working)."""
        with self.write() as c:
            if replace:
                c.execute("DELETE FROM tokens WHERE user_id = ?", (uid,))
            try:
                c.execute("INSERT INTO tokens (user_id, hash, created_at) VALUES (?, ?, ?)", (uid, token_hash, time.time()))
            except sqlite3.IntegrityError:
                name = c.execute("SELECT name FROM users WHERE id = ?", (uid,)).fetchone()["name"]
                raise Conflict(f"participant {name!r} already has a link (only its hash is stored, so it cannot be shown again); "
                               "reissue it to revoke the old link and make a new one") from None

    def has_token(self, name: str) -> bool:
        return bool(self.read("SELECT 1 FROM tokens t JOIN users u ON u.id = t.user_id WHERE u.name = ?", (name,)))

    def user_for_token(self, token_hash: str) -> tuple[int, str] | None:
        """(user id, name) of the participant holding the token of this hash, or None."""
        rows = self.read("SELECT u.id, u.name FROM tokens t JOIN users u ON u.id = t.user_id WHERE t.hash = ?", (token_hash,))
        return (int(rows[0]["id"]), rows[0]["name"]) if rows else None

    def participants(self) -> list[dict]:
        """Everyone's progress, for the experimenter: name, labelled, total, adaptations, votes, link (has a token)."""
        rows = self.read(
            "SELECT u.name, (SELECT COUNT(*) FROM choices c WHERE c.user_id = u.id) AS labelled,"
            " (SELECT COUNT(*) FROM pairs p WHERE p.user_id = u.id) AS total,"
            " (SELECT COUNT(*) FROM adaptations a WHERE a.user_id = u.id) AS adaptations,"
            " (SELECT COUNT(*) FROM survey_votes v WHERE v.user_id = u.id) AS votes,"
            " EXISTS (SELECT 1 FROM tokens t WHERE t.user_id = u.id) AS link FROM users u ORDER BY u.id"
        )
        return [{"name": r["name"], "labelled": r["labelled"], "total": r["total"], "adaptations": r["adaptations"],
                 "votes": r["votes"], "link": bool(r["link"])} for r in rows]

    def progress(self, uid: int) -> tuple[int, int]:
        """(labelled, total) pairs of a user."""
        total = self.read("SELECT COUNT(*) FROM pairs WHERE user_id = ?", (uid,))[0][0]
        done = self.read("SELECT COUNT(*) FROM choices WHERE user_id = ?", (uid,))[0][0]
        return int(done), int(total)

    def next_pair(self, uid: int) -> sqlite3.Row | None:
        rows = self.read(
            "SELECT p.* FROM pairs p LEFT JOIN choices c ON c.pair_id = p.id "
            "WHERE p.user_id = ? AND c.pair_id IS NULL ORDER BY p.position LIMIT 1",
            (uid,),
        )
        return rows[0] if rows else None

    def add_choice(self, uid: int, pair_id: int, choice: str) -> None:
        """Store one label in its own transaction; a pair of another user is NotFound, a labelled one a Conflict."""
        require(choice in CHOICES, f"choice must be one of {sorted(CHOICES)}, got {choice!r}")
        with self.write() as c:
            row = c.execute("SELECT user_id FROM pairs WHERE id = ?", (pair_id,)).fetchone()
            if row is None or row["user_id"] != uid:
                raise NotFound(f"pair {pair_id} is not one of this user's pairs")
            try:
                c.execute("INSERT INTO choices (pair_id, user_id, choice, created_at) VALUES (?, ?, ?, ?)", (pair_id, uid, choice, time.time()))
            except sqlite3.IntegrityError:
                raise Conflict(f"pair {pair_id} is already labelled (labels are final)") from None

    def undo_last(self, uid: int) -> int:
        """Take back the person's latest label ("previous pair"): it moves to `undone` (kept, with when it was
        given) and its pair is unlabelled again; -> the pair id. Labels an adaptation used stay final, so every
        adaptation's labels (its first n_labels) are unchanged (Conflict)."""
        with self.write() as c:
            row = c.execute("SELECT pair_id, choice, created_at FROM choices WHERE user_id = ? ORDER BY created_at DESC, rowid DESC LIMIT 1",
                            (uid,)).fetchone()
            if row is None:
                raise Conflict("no label to take back")
            n = c.execute("SELECT COUNT(*) FROM choices WHERE user_id = ?", (uid,)).fetchone()[0]
            used = c.execute("SELECT COALESCE(MAX(n_labels), 0) FROM adaptations WHERE user_id = ?", (uid,)).fetchone()[0]
            if n <= used:
                raise Conflict(f"your adaptation used your first {used} labels: they are final")
            c.execute("INSERT INTO undone (pair_id, user_id, choice, labelled_at, created_at) VALUES (?, ?, ?, ?, ?)",
                      (row["pair_id"], uid, row["choice"], row["created_at"], time.time()))
            c.execute("DELETE FROM choices WHERE pair_id = ?", (row["pair_id"],))
            return int(row["pair_id"])

    def labelled_pairs(self, uid: int, first: int | None = None) -> dict[str, np.ndarray]:
        """The user's labelled pairs in labelling order (the first `first` of them, if given):
        episode_1, start_1, episode_2, start_2, length (steps shown) [N] int, label [N] float."""
        rows = self.read(
            "SELECT p.episode_1, p.start_1, p.episode_2, p.start_2, p.horizon_1 AS length, c.choice FROM choices c JOIN pairs p ON p.id = c.pair_id "
            "WHERE c.user_id = ? ORDER BY c.created_at, c.rowid LIMIT ?",
            (uid, -1 if first is None else int(first)),
        )
        out = {k: np.asarray([r[k] for r in rows], np.int32) for k in ("episode_1", "start_1", "episode_2", "start_2", "length")}
        out["label"] = np.asarray([CHOICES[r["choice"]] for r in rows], np.float32)
        return out

    # ----- instructions -----

    def mark_instructions_read(self, uid: int, sha256: str) -> None:
        with self.write() as c:
            c.execute("INSERT OR IGNORE INTO instructions_read (user_id, sha256, created_at) VALUES (?, ?, ?)", (uid, sha256, time.time()))

    def instructions_read(self, uid: int, sha256: str) -> bool:
        return bool(self.read("SELECT 1 FROM instructions_read WHERE user_id = ? AND sha256 = ?", (uid, sha256)))

    # ----- criterion -----

    def set_criterion(self, uid: int, text: str) -> None:
        with self.write() as c:
            c.execute("INSERT INTO criteria (user_id, text, created_at) VALUES (?, ?, ?)", (uid, text, time.time()))

    def criterion(self, uid: int) -> str:
        rows = self.read("SELECT text FROM criteria WHERE user_id = ? ORDER BY id DESC LIMIT 1", (uid,))
        return rows[0]["text"] if rows else ""

    # ----- adaptation and survey -----

    def add_adaptation(self, uid: int, n_labels: int, z_w, z_l, final_loss: float, seconds: float) -> int:
        with self.write() as c:
            return int(
                c.execute(
                    "INSERT INTO adaptations (user_id, n_labels, z_w, z_l, final_loss, seconds, created_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (uid, n_labels, json.dumps(np.asarray(z_w).tolist()), json.dumps(np.asarray(z_l).tolist()), float(final_loss), seconds, time.time()),
                ).lastrowid
            )

    def latest_adaptation(self, uid: int) -> sqlite3.Row | None:
        rows = self.read("SELECT * FROM adaptations WHERE user_id = ? ORDER BY id DESC LIMIT 1", (uid,))
        return rows[0] if rows else None

    def add_survey_item(self, uid: int, adaptation_id: int, episode: int, start: int, methods: list[str], plans: list) -> int:
        with self.write() as c:
            return int(
                c.execute(
                    "INSERT INTO survey_items (user_id, adaptation_id, episode, start, methods, plans, created_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (uid, adaptation_id, episode, start, json.dumps(methods), json.dumps(plans), time.time()),
                ).lastrowid
            )

    def add_vote(self, uid: int, item_id: int, option: int) -> list[str]:
        """Record which displayed option the person found closest; -> the item's methods in displayed order
        (revealed only once the vote is in)."""
        with self.write() as c:
            row = c.execute("SELECT user_id, methods FROM survey_items WHERE id = ?", (item_id,)).fetchone()
            if row is None or row["user_id"] != uid:
                raise NotFound(f"survey item {item_id} is not one of this user's")
            methods = json.loads(row["methods"])
            require(isinstance(option, int) and not isinstance(option, bool) and 0 <= option < len(methods),
                    f"option must be an integer in [0, {len(methods)}), got {option!r}")
            try:
                c.execute("INSERT INTO survey_votes (item_id, user_id, option, method, created_at) VALUES (?, ?, ?, ?, ?)",
                          (item_id, uid, option, methods[option], time.time()))
            except sqlite3.IntegrityError:
                raise Conflict(f"survey item {item_id} already has a vote") from None
            return methods

    def survey_results(self) -> dict:
        """{'methods': [...], 'users': {name: {'items', 'votes': {method: n}}}, 'total': {method: n}}."""
        methods: list[str] = []
        for r in self.read("SELECT methods FROM survey_items"):
            for m in json.loads(r["methods"]):
                if m not in methods:
                    methods.append(m)
        users: dict[str, dict] = {}
        for r in self.read(
            "SELECT u.name, COUNT(v.item_id) AS n FROM users u JOIN survey_votes v ON v.user_id = u.id GROUP BY u.id ORDER BY u.id"
        ):
            users[r["name"]] = {"items": int(r["n"]), "votes": {m: 0 for m in methods}}
        for r in self.read("SELECT u.name, v.method, COUNT(*) AS n FROM survey_votes v JOIN users u ON u.id = v.user_id GROUP BY u.id, v.method"):
            users[r["name"]]["votes"][r["method"]] = int(r["n"])
        total = {m: sum(u["votes"][m] for u in users.values()) for m in methods}
        return {"methods": methods, "users": users, "total": total}

    # ----- export and counts -----

    def counts(self) -> dict[str, int]:
        """Row count of every table (tests compare these before and after bad requests)."""
        return {t: int(self.read(f"SELECT COUNT(*) FROM {t}")[0][0]) for t in TABLES}

    def export_labels(self, path: str | Path, include_empty: bool = False) -> dict[str, int]:
        """Write every user's labels as `ple_jax.labels/1` (data/labels.save_labels) with the bound dataset's
        identity (`dataset`), over the planner's horizon (segments longer than it become their H-step windows,
        `segment_windows`); -> {user: n pairs written}."""
        users = {}
        for name in self.users():
            p = segment_windows(self.labelled_pairs(self.user_id(name)), self.horizon)
            if p["label"].size or include_empty:
                users[name] = PreferenceLabels(*(jnp.asarray(p[k]) for k in ("episode_1", "start_1", "episode_2", "start_2")), label=jnp.asarray(p["label"]))
        require(bool(users), f"{self.path}: no labels to export yet")
        save_labels(path, users, self.horizon, dataset=self.dataset())
        return {n: l.num_pairs for n, l in users.items()}

    def study(self, instructions: str | None = None) -> dict:
        """The whole study as one JSON document (`ple_jax.label_study/1`): the dataset, horizon and segment
        length, the instructions shown, and per participant every pair shown (with its label, if any, and
        when), labels taken back, criteria (history), adaptations, survey items (methods in displayed order,
        the plans shown) with their votes, and when they read the instructions; plus the survey counts.
        No token hashes."""
        people = {}
        for u in self.read("SELECT id, name, created_at FROM users ORDER BY id"):
            uid = int(u["id"])
            pairs = self.read("SELECT p.*, c.choice, c.created_at AS labelled_at FROM pairs p LEFT JOIN choices c ON c.pair_id = p.id "
                              "WHERE p.user_id = ? ORDER BY p.position", (uid,))
            position = {int(r["id"]): int(r["position"]) for r in pairs}
            items = self.read("SELECT s.*, v.option, v.method, v.created_at AS voted_at FROM survey_items s "
                              "LEFT JOIN survey_votes v ON v.item_id = s.id WHERE s.user_id = ? ORDER BY s.id", (uid,))
            people[u["name"]] = {
                "created_at": u["created_at"],
                "pairs": [{"position": r["position"], "episode_1": r["episode_1"], "start_1": r["start_1"], "episode_2": r["episode_2"],
                           "start_2": r["start_2"], "length": r["horizon_1"], "choice": r["choice"], "label": CHOICES.get(r["choice"]),
                           "labelled_at": r["labelled_at"]} for r in pairs],
                "undone": [{"position": position[int(r["pair_id"])], "choice": r["choice"], "labelled_at": r["labelled_at"], "undone_at": r["created_at"]}
                           for r in self.read("SELECT * FROM undone WHERE user_id = ? ORDER BY id", (uid,))],
                "criteria": [{"text": r["text"], "created_at": r["created_at"]}
                             for r in self.read("SELECT text, created_at FROM criteria WHERE user_id = ? ORDER BY id", (uid,))],
                "adaptations": [{"id": r["id"], "n_labels": r["n_labels"], "z_w": json.loads(r["z_w"]), "z_l": json.loads(r["z_l"]),
                                 "final_loss": r["final_loss"], "seconds": r["seconds"], "created_at": r["created_at"]}
                                for r in self.read("SELECT * FROM adaptations WHERE user_id = ? ORDER BY id", (uid,))],
                "survey": [{"item_id": r["id"], "adaptation_id": r["adaptation_id"], "episode": r["episode"], "start": r["start"],
                            "methods": json.loads(r["methods"]), "plans": json.loads(r["plans"]), "option": r["option"], "method": r["method"],
                            "created_at": r["created_at"], "voted_at": r["voted_at"]} for r in items],
                "instructions_read": [{"sha256": r["sha256"], "created_at": r["created_at"]}
                                      for r in self.read("SELECT sha256, created_at FROM instructions_read WHERE user_id = ?", (uid,))],
            }
        m = self.meta()
        return {"format": STUDY_FORMAT, "exported_at": time.time(), "dataset": self.dataset(),
                "horizon": int(m["horizon"]) if "horizon" in m else None,
                "segment_length": self.segment_length if "horizon" in m else None,
                "instructions": instructions, "participants": people, "survey": self.survey_results()}


def segment_windows(p: dict[str, np.ndarray], horizon: int) -> dict[str, np.ndarray]:
    """Labelled pairs of L-step segments (LabelStore.labelled_pairs) -> pairs of the planner's H-step windows:
    each side's ⌊L/H⌋ aligned windows start + k·H, window k of side 1 against window k of side 2, each with the
    pair's label (the person judged the whole segment; the planner's objective scores H steps at a time). L = H
    leaves the pairs as they are. Pair-major order, so a person's first n pairs stay the first windows."""
    length = np.asarray(p["length"], np.int64)
    require(bool((length >= horizon).all()), f"segments of {length.min() if length.size else 0} steps are shorter than the horizon {horizon}")
    k = length // horizon
    idx = np.repeat(np.arange(length.size), k)
    offset = (np.arange(idx.size) - np.repeat(np.cumsum(k) - k, k)) * horizon
    out = {f: np.asarray(p[f])[idx] for f in ("episode_1", "episode_2", "label")}
    for f in ("start_1", "start_2"):
        out[f] = (np.asarray(p[f])[idx] + offset).astype(np.int32)
    out["length"] = np.full(idx.size, horizon, np.int32)
    return out
