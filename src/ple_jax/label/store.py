"""The labelling app's SQLite store (stdlib sqlite3, WAL journal, one transaction per write).

Tables (every row carries a unix-time `created_at`):

    meta         key, value                      dataset fingerprint, path, episodes, horizon (a DB serves one dataset)
    users        id, name, created_at
    pairs        id, user_id, position, episode_1, start_1, horizon_1, episode_2, start_2, horizon_2
    choices      pair_id (primary key: a pair is labelled once), user_id, choice ∈ {left, right, tie}
    criteria     id, user_id, text                (history; the latest row is the person's criterion)
    adaptations  id, user_id, n_labels, z_w, z_l (JSON [d_e]), final_loss, seconds
    survey_items id, user_id, adaptation_id, episode, start, methods (JSON, displayed order), plans (JSON)
    survey_votes item_id (primary key), user_id, option, method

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

import numpy as np

from ple_jax.errors import PleInputError, require

SCHEMA_VERSION = "1"
CHOICES = {"left": 1.0, "right": 0.0, "tie": 0.5}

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
CREATE INDEX IF NOT EXISTS pairs_user ON pairs (user_id, position);
CREATE INDEX IF NOT EXISTS choices_user ON choices (user_id);
"""

TABLES = ("users", "pairs", "choices", "criteria", "adaptations", "survey_items", "survey_votes")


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

    def bind_dataset(self, fingerprint: str, horizon: int, source: str, episodes: int | None = None) -> None:
        """Record (first use) or check (later uses) which dataset and horizon the pairs index (episodes: its
        episode count, recorded too; a database bound before it was recorded gets it at its next use)."""
        with self.write() as c:
            c.execute("INSERT OR IGNORE INTO meta VALUES ('dataset_fingerprint', ?)", (fingerprint,))
            c.execute("INSERT OR IGNORE INTO meta VALUES ('horizon', ?)", (str(int(horizon)),))
            c.execute("INSERT OR IGNORE INTO meta VALUES ('dataset', ?)", (source,))
        m = self.meta()
        require(
            m["dataset_fingerprint"] == fingerprint,
            f"{self.path}: its pairs index another dataset ({m.get('dataset')}, fingerprint {m['dataset_fingerprint'][:12]}…), "
            f"not {source} ({fingerprint[:12]}…); use another --db",
        )
        require(int(m["horizon"]) == int(horizon), f"{self.path}: pairs have horizon {m['horizon']}, the checkpoint's model.horizon is {horizon}")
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

    # ----- users and pairs -----

    def user_id(self, name: str) -> int:
        rows = self.read("SELECT id FROM users WHERE name = ?", (name,))
        if not rows:
            raise NotFound(f"unknown user {name!r}")
        return int(rows[0]["id"])

    def users(self) -> list[str]:
        return [r["name"] for r in self.read("SELECT name FROM users ORDER BY id")]

    def ensure_user(self, name: str, make_pairs, n_pairs: int, horizon: int) -> tuple[int, bool]:
        """Create `name` (or find it) and top its pairs up to n_pairs; -> (user id, created).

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
                [(uid, have + i, e1[i], s1[i], horizon, e2[i], s2[i], horizon, now) for i in range(len(e1))],
            )
        return int(uid), created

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

    def labelled_pairs(self, uid: int, first: int | None = None) -> dict[str, np.ndarray]:
        """The user's labelled pairs in labelling order (the first `first` of them, if given):
        episode_1, start_1, episode_2, start_2 [N] int, label [N] float."""
        rows = self.read(
            "SELECT p.episode_1, p.start_1, p.episode_2, p.start_2, c.choice FROM choices c JOIN pairs p ON p.id = c.pair_id "
            "WHERE c.user_id = ? ORDER BY c.created_at, c.rowid LIMIT ?",
            (uid, -1 if first is None else int(first)),
        )
        out = {k: np.asarray([r[k] for r in rows], np.int32) for k in ("episode_1", "start_1", "episode_2", "start_2")}
        out["label"] = np.asarray([CHOICES[r["choice"]] for r in rows], np.float32)
        return out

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
        identity (`dataset`); -> {user: n labels}."""
        import jax.numpy as jnp

        from ple_jax.data.labels import PreferenceLabels, save_labels

        users = {}
        for name in self.users():
            p = self.labelled_pairs(self.user_id(name))
            if p["label"].size or include_empty:
                users[name] = PreferenceLabels(*(jnp.asarray(p[k]) for k in ("episode_1", "start_1", "episode_2", "start_2")), label=jnp.asarray(p["label"]))
        require(bool(users), f"{self.path}: no labels to export yet")
        save_labels(path, users, self.horizon, dataset=self.dataset())
        return {n: l.num_pairs for n, l in users.items()}
