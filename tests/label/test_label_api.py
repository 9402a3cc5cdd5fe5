"""The labelling server's API on loopback: bad input gets a clear 4xx and leaves the database as it was;
labels round-trip to `ple_jax.labels/1`; concurrent labellers lose nothing. No model computation here
(adaptation and sampling are in test_adapt_api.py)."""

from __future__ import annotations

import json
import sqlite3
import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ple_jax.label.simulate import HttpClient


def integrity(store) -> str:
    return store.read("PRAGMA integrity_check")[0][0]


def test_bad_requests_get_clear_4xx_and_leave_the_database_intact(make_server, backend):
    APP_PAIRS = backend.cfg.pairs
    server, store = make_server()
    exp = server.experimenter
    alice_c, alice = exp.participant("alice")
    carol_c, carol = exp.participant("carol")
    assert alice["total"] == carol["total"] == APP_PAIRS and alice["created"]
    first = alice_c.ok("GET", "/api/users/alice/next")
    alice_c.ok("POST", "/api/users/alice/labels", {"pair_id": first["pair_id"], "choice": "right"})
    carols = carol_c.ok("GET", "/api/users/carol/next")["pair_id"]
    alices_next = alice_c.ok("GET", "/api/users/alice/next")["pair_id"]
    before = store.counts()
    assert before["choices"] == 1 and before["users"] == 2 and before["pairs"] == 2 * APP_PAIRS and before["tokens"] == 2

    L = "/api/users/alice/labels"
    a, e = alice_c, exp
    cases = [
        # (client, method, path, json body or raw bytes, status, words the error must contain)
        (e, "POST", "/api/users/bob/adapt", {}, 404, "unknown user 'bob'"),
        (e, "GET", "/api/users/bob", None, 404, "unknown user"),
        (a, "POST", "/api/users/bob/labels", {"pair_id": alices_next, "choice": "left"}, 403, "this link is 'alice''s"),
        (a, "GET", "/api/users/bob/next", None, 403, "cannot act for 'bob'"),
        (a, "POST", "/api/users/carol/criterion", {"text": "x"}, 403, "cannot act for 'carol'"),
        (a, "POST", L, {"pair_id": alices_next, "choice": "up"}, 400, "choice must be one of ['left', 'right', 'tie']"),
        (a, "POST", L, {"pair_id": alices_next, "choice": 1}, 400, "field 'choice' must be str"),
        (a, "POST", L, {"pair_id": alices_next, "choice": None}, 400, "field 'choice' must be str"),
        (a, "POST", L, {"pair_id": alices_next}, 400, "missing fields ['choice']"),
        (a, "POST", L, {"pair_id": str(alices_next), "choice": "left"}, 400, "field 'pair_id' must be int"),
        (a, "POST", L, {"pair_id": True, "choice": "left"}, 400, "field 'pair_id' must be int"),
        (a, "POST", L, {"pair_id": 1.5, "choice": "left"}, 400, "field 'pair_id' must be int"),
        (a, "POST", L, {"pair_id": alices_next, "choice": "left", "extra": 1}, 400, "unknown fields ['extra']"),
        (a, "POST", L, {"pair_id": first["pair_id"], "choice": "left"}, 409, "already labelled"),  # replayed pair
        (a, "POST", L, {"pair_id": carols, "choice": "left"}, 404, "not one of this user's pairs"),
        (a, "POST", L, {"pair_id": 10**9, "choice": "left"}, 404, "not one of this user's pairs"),
        (a, "POST", L, {"pair_id": -1, "choice": "left"}, 404, "not one of this user's pairs"),
        (a, "POST", L, b"{not json", 400, "not valid JSON"),
        (a, "POST", L, b"[1, 2]", 400, "must be a JSON object"),
        (a, "POST", L, b"\xff\xfe\x00", 400, "not valid JSON"),
        (a, "POST", L, b'"left"', 400, "must be a JSON object"),
        (a, "POST", L, json.dumps({"pair_id": alices_next, "choice": "x" * 100_000}).encode(), 413, "over 65536 bytes"),
        (a, "POST", "/api/users/alice/criterion", {"text": "a" * 4001}, 400, "at most 4000 characters"),
        (a, "POST", "/api/users/alice/criterion", {"text": 5}, 400, "field 'text' must be str"),
        (a, "POST", "/api/users/alice/criterion", b"x" * 70_000, 413, "over 65536 bytes"),
        (e, "POST", "/api/users", {"name": "../etc/passwd"}, 400, "name '../etc/passwd'"),
        (e, "POST", "/api/users", {"name": ""}, 400, "1–64 letters"),
        (e, "POST", "/api/users", {"name": "z" * 65}, 400, "1–64 letters"),
        (e, "POST", "/api/users", {"name": "robert'); DROP TABLE users;--"}, 400, "1–64 letters"),
        (e, "POST", "/api/users", {}, 400, "missing fields ['name']"),
        (e, "POST", "/api/users", {"name": "alice"}, 409, "already has a link"),
        (a, "POST", "/api/users", {"name": "mallory"}, 403, "needs the experimenter token"),
        (e, "POST", L, {"pair_id": alices_next, "choice": "left"}, 403, "only their own link"),
        (carol_c, "POST", "/api/users/carol/adapt", {}, 409, "label some pairs before adapting"),
        (a, "POST", "/api/users/alice/survey", {}, 409, "adapt first"),
        (a, "POST", "/api/users/alice/survey/1", {"option": 0}, 404, "survey item 1 is not one of this user's"),
        (a, "POST", "/api/users/alice/adapt", {"now": True}, 400, "unknown fields ['now']"),
        (a, "GET", "/api/nothing", None, 404, "not found"),
        (a, "PUT", L, {"pair_id": alices_next, "choice": "left"}, 405, "method is not allowed"),
    ]
    for client, method, path, body, status, words in cases:
        raw = body if isinstance(body, bytes) else None
        got, doc = client.request(method, path, None if raw is not None else body, raw=raw)
        assert got == status, (method, path, body if raw is None else raw[:40], got, doc)
        assert words.lower() in doc["error"].lower(), (path, doc)
    print(f"\n{len(cases)} bad requests, each a 4xx with its reason; database row counts unchanged: {before}")
    assert store.counts() == before
    assert integrity(store) == "ok"
    assert store.labelled_pairs(store.user_id("alice"))["label"].tolist() == [0.0]  # the one good label, unchanged


def test_fuzzed_label_bodies_never_store_a_wrong_label(make_server):
    """Arbitrary JSON bodies: a label is stored exactly when the body names an unlabelled pair of the
    person with a valid choice; everything else is a 4xx (never a 5xx) and changes nothing."""
    server, store = make_server()
    c, _ = server.experimenter.participant("fuzz")
    uid = store.user_id("fuzz")
    own = {r["id"] for r in store.read("SELECT id FROM pairs WHERE user_id = ?", (uid,))}
    labelled: dict[int, str] = {}
    tried = [0]
    scalar = st.one_of(st.none(), st.booleans(), st.integers(-3, max(own) + 3), st.floats(allow_nan=False), st.text(max_size=8),
                       st.sampled_from(["left", "right", "tie"]))
    junk = st.dictionaries(st.sampled_from(["pair_id", "choice", "extra"]), st.one_of(scalar, st.lists(scalar, max_size=2)), max_size=3)
    good = st.fixed_dictionaries({"pair_id": st.sampled_from(sorted(own)), "choice": st.sampled_from(["left", "right", "tie"])})
    body = st.one_of(junk, good)

    @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(body)
    def check(doc):
        tried[0] += 1
        before = store.counts()["choices"]
        status, out = c.post("/api/users/fuzz/labels", doc)
        valid = (set(doc) == {"pair_id", "choice"} and type(doc["pair_id"]) is int and doc["pair_id"] in own
                 and doc["pair_id"] not in labelled and doc["choice"] in ("left", "right", "tie"))
        if valid:
            assert status == 200, (doc, out)
            labelled[doc["pair_id"]] = doc["choice"]
        else:
            assert 400 <= status < 500 and out["error"], (doc, status, out)
        assert store.counts()["choices"] == before + int(valid)

    check()
    stored = {r["pair_id"]: r["choice"] for r in store.read("SELECT pair_id, choice FROM choices")}
    print(f"\n{tried[0]} fuzzed label bodies, {len(labelled)} valid ones stored")
    assert stored == labelled


def test_labels_export_to_the_library_format(make_server, backend, tmp_path):
    """Known answer: the exported file holds exactly the pairs shown and the choices made."""
    from ple_jax.cli import main
    from ple_jax.data.labels import load_labels, validate_labels

    server, store = make_server()
    made = {}
    for name, pattern in (("ann", ["left", "right", "tie"]), ("ben", ["right", "right"])):
        c, _ = server.experimenter.participant(name)
        made[name] = []
        for choice in pattern:
            p = c.ok("GET", f"/api/users/{name}/next")
            c.ok("POST", f"/api/users/{name}/labels", {"pair_id": p["pair_id"], "choice": choice})
            row = store.read("SELECT * FROM pairs WHERE id = ?", (p["pair_id"],))[0]
            made[name].append((row["episode_1"], row["start_1"], row["episode_2"], row["start_2"], {"left": 1.0, "right": 0.0, "tie": 0.5}[choice]))
            # what the page showed on the left is segment 1's observations
            np.testing.assert_allclose(p["left"]["observations"], backend.obs[row["episode_1"], row["start_1"]:row["start_1"] + backend.horizon], atol=1e-5)
    status, http_doc = server.experimenter.get("/api/export")
    assert status == 200
    assert main(["label-export", "--db", str(store.path), "--out", str(tmp_path / "labels.json")]) == 0
    users, horizon = load_labels(tmp_path / "labels.json")
    assert horizon == backend.horizon == http_doc["horizon"]
    assert json.loads((tmp_path / "labels.json").read_text()) == http_doc
    for name, rows in made.items():
        lab = users[name]
        got = list(zip(*(np.asarray(getattr(lab, k)).tolist() for k in ("episode_1", "start_1", "episode_2", "start_2", "label"))))
        assert got == rows
        validate_labels(lab, backend.lengths, horizon, name)


def test_concurrent_labellers_lose_no_label(make_server, backend):
    """8 people label at once, and 3 threads race on one person's pairs: every acknowledged label is
    stored once, every pair is labelled at most once (the losers of a race get 409)."""
    server, store = make_server()
    results: dict[str, list[int]] = {}
    lock = threading.Lock()

    links = {name: server.experimenter.participant(name)[0].token for name in [f"p{i}" for i in range(8)] + ["shared"]}

    def person(name):
        c = HttpClient(server.url, token=links[name])  # the 3 "shared" threads hold one link, like 3 tabs
        acked = []
        while True:
            p = c.ok("GET", f"/api/users/{name}/next")
            if p["done"]:
                break
            status, _ = c.post(f"/api/users/{name}/labels", {"pair_id": p["pair_id"], "choice": "left"})
            assert status in (200, 409)
            if status == 200:
                acked.append(p["pair_id"])
        with lock:
            results.setdefault(name, []).extend(acked)

    threads = [threading.Thread(target=person, args=(f"p{i}",)) for i in range(8)]
    threads += [threading.Thread(target=person, args=("shared",)) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    acked = sum(len(v) for v in results.values())
    stored = store.counts()["choices"]
    print(f"\nconcurrent labellers: {acked} labels acknowledged, {stored} stored")
    assert acked == stored == 9 * backend.cfg.pairs
    assert len(set(results["shared"])) == len(results["shared"]) == backend.cfg.pairs
    # a fresh connection (another process would see the same) reads every label
    with sqlite3.connect(store.path) as fresh:
        assert fresh.execute("SELECT COUNT(*) FROM choices").fetchone()[0] == stored


def test_a_database_of_another_dataset_is_refused(backend, tmp_path):
    from ple_jax.errors import PleInputError
    from ple_jax.label.server import create_app
    from ple_jax.label.store import LabelStore

    store = LabelStore(tmp_path / "other.sqlite")
    store.bind_dataset("0" * 64, backend.horizon, "other.hdf5")
    before = store.counts()
    with pytest.raises(PleInputError, match="index another dataset"):
        create_app(store, backend)
    (tmp_path / "junk.sqlite").write_bytes(b"not a database, just bytes" * 100)
    with pytest.raises(PleInputError, match="junk.sqlite: not a usable SQLite database"):
        LabelStore(tmp_path / "junk.sqlite")
    assert store.counts() == before
