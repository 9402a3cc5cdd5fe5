"""Who may do what, and which requests get in at all (label/access.py), on a live server on loopback:
a participant's link acts for that participant only and shows nobody else's data; the experimenter token
is needed for everyone's data; the store keeps hashes of tokens, never a token; forged cross-site requests,
rebound Host names, look-alike names, repeated keys, huge ids and over-long (chunked) bodies are refused
with a 4xx and write nothing. Raw requests go through http.client, so every header is the test's own."""

from __future__ import annotations

import hashlib
import http.client
import json

from ple_jax.label.simulate import HttpClient


def send(server, method: str, path: str, body: bytes | None = None, headers: dict | None = None, chunks: list[bytes] | None = None):
    """One raw request -> (status, JSON document). chunks: sent with Transfer-Encoding: chunked."""
    conn = http.client.HTTPConnection(server.host, server.port, timeout=60)
    try:
        h = dict(headers or {})
        if chunks is not None:
            conn.request(method, path, body=iter(chunks), headers=h | {"Transfer-Encoding": "chunked"}, encode_chunked=True)
        else:
            conn.request(method, path, body=body, headers=h)
        r = conn.getresponse()
        text = r.read()
    finally:
        conn.close()
    try:
        return r.status, json.loads(text)
    except ValueError:
        return r.status, {"error": text.decode("utf-8", "replace")}


def test_a_participants_link_acts_for_them_only_and_shows_no_one_else(make_server):
    server, store = make_server()
    exp = server.experimenter
    alice, _ = exp.participant("alice")
    bob, _ = exp.participant("bob")
    nobody = HttpClient(server.url)
    forged = HttpClient(server.url, token="x" * 43)
    bobs_pair = bob.ok("GET", "/api/users/bob/next")["pair_id"]
    bob.ok("POST", "/api/users/bob/labels", {"pair_id": bobs_pair, "choice": "left"})
    bob.ok("POST", "/api/users/bob/criterion", {"text": "Bob's own words."})
    alices_pair = alice.ok("GET", "/api/users/alice/next")["pair_id"]
    before = store.counts()

    bobs = [("GET", "/api/users/bob", None), ("GET", "/api/users/bob/next", None),
            ("POST", "/api/users/bob/labels", {"pair_id": bobs_pair + 1, "choice": "right"}),
            ("POST", "/api/users/bob/criterion", {"text": "Alice writes for Bob."}), ("POST", "/api/users/bob/adapt", {}),
            ("POST", "/api/users/bob/undo", {}), ("POST", "/api/users/bob/survey", {}), ("POST", "/api/users/bob/survey/1", {"option": 0}),
            ("POST", "/api/users/bob/instructions", {})]
    everyone = [("GET", "/api/users", None), ("GET", "/api/survey/results", None), ("GET", "/api/survey/plot.png", None),
                ("GET", "/api/export", None), ("GET", "/api/export/study", None), ("POST", "/api/users", {"name": "mallory"})]
    for method, path, body in bobs:
        assert alice.request(method, path, body)[0] == 403, (method, path)  # alice's link, bob's data
        assert nobody.request(method, path, body)[0] == 401, (method, path)
        assert forged.request(method, path, body)[0] == 401, (method, path)
    for method, path, body in everyone:
        status, doc = alice.request(method, path, body)
        assert status == 403 and "experimenter token" in doc["error"], (path, status, doc)
        assert nobody.request(method, path, body)[0] == 401, path
    # the experimenter reads everyone's progress and may adapt for them, but never labels, votes or writes for them
    for method, path, body in [("POST", "/api/users/alice/labels", {"pair_id": alices_pair, "choice": "left"}),
                               ("POST", "/api/users/alice/criterion", {"text": "x"}), ("GET", "/api/users/alice/next", None),
                               ("POST", "/api/users/alice/survey", {}), ("POST", "/api/users/alice/survey/1", {"option": 0})]:
        status, doc = exp.request(method, path, body)
        assert status == 403 and "only their own link" in doc["error"], (path, status, doc)
    assert store.counts() == before
    # what a participant does see is their own
    assert "users" not in alice.ok("GET", "/api/info") and "users" not in nobody.ok("GET", "/api/info")
    assert exp.ok("GET", "/api/info")["users"] == ["alice", "bob"]
    assert alice.ok("GET", "/api/me")["user"] == "alice" and bob.ok("GET", "/api/me")["criterion"] == "Bob's own words."
    assert [u["name"] for u in exp.ok("GET", "/api/users")["users"]] == ["alice", "bob"]
    assert exp.ok("GET", "/api/users/bob")["labelled"] == 1
    done = exp.ok("POST", "/api/users/bob/adapt")  # on bob's behalf
    assert done["n_labels"] == 1 and store.counts()["adaptations"] == 1

    # only hashes are stored: no token is in the database files, its SHA-256 is
    tokens = [alice.token, bob.token]
    stored = {r["hash"] for r in store.read("SELECT hash FROM tokens")}
    assert stored == {hashlib.sha256(t.encode()).hexdigest() for t in tokens}
    files = b"".join(p.read_bytes() for p in store.path.parent.glob(store.path.name + "*"))
    assert not any(t.encode() in files for t in tokens + [server.token])
    # a link is shown once: asking again is refused; a reissued link replaces the old one
    status, doc = exp.request("POST", "/api/users", {"name": "alice"})
    assert status == 409 and "already has a link" in doc["error"]
    alice2, doc = exp.participant("alice", reissue=True)
    assert not doc["created"] and alice2.token != alice.token and doc["link"].endswith("/#token=" + alice2.token)
    assert alice.request("GET", "/api/me")[0] == 401 and alice2.ok("GET", "/api/me")["user"] == "alice"


def test_the_experimenter_exports_and_reads_the_survey(make_server):
    server, store = make_server()
    ann, _ = server.experimenter.participant("ann")
    p = ann.ok("GET", "/api/users/ann/next")
    ann.ok("POST", "/api/users/ann/labels", {"pair_id": p["pair_id"], "choice": "right"})
    status, labels = server.experimenter.request("GET", "/api/export")
    assert status == 200 and [r["label"] for r in labels["users"]["ann"]] == [0.0]
    assert server.experimenter.ok("GET", "/api/survey/results") == {"methods": [], "users": {}, "total": {}}
    assert ann.request("GET", "/api/export")[0] == 403


def test_forged_cross_site_and_rebound_requests_are_refused(make_server):
    """With --auth none nothing but these checks stands between another site and the labels: a body that is
    not declared JSON (what a form or a `no-cors` fetch can send), another Origin, a Referer from elsewhere, an
    opaque Origin, a Host name that is not the server's (DNS rebinding) -> 4xx, nothing stored; the same
    label from the app's own origin is stored."""
    server, store = make_server(auth="none")
    own = f"http://127.0.0.1:{server.port}"
    status, _ = send(server, "POST", "/api/users", json.dumps({"name": "ivy"}).encode(), {"Content-Type": "application/json", "Origin": own})
    assert status == 201
    pair = HttpClient(server.url).ok("GET", "/api/users/ivy/next")["pair_id"]
    label = json.dumps({"pair_id": pair, "choice": "left"}).encode()
    path = "/api/users/ivy/labels"
    json_type = {"Content-Type": "application/json"}
    forged = [
        ({"Content-Type": "text/plain"}, 415, "content-type must be application/json"),
        ({"Content-Type": "text/plain;charset=UTF-8"}, 415, "content-type"),
        ({"Content-Type": "application/x-www-form-urlencoded"}, 415, "content-type"),
        ({"Content-Type": "multipart/form-data; boundary=x"}, 415, "content-type"),
        ({}, 415, "content-type"),
        (json_type | {"Origin": "http://127.0.0.1:1"}, 403, "cross-site request refused: origin"),
        (json_type | {"Origin": "http://evil.example"}, 403, "cross-site"),
        (json_type | {"Origin": "null"}, 403, "cross-site"),
        ({"Content-Type": "text/plain", "Origin": "http://evil.example"}, 403, "cross-site"),
        (json_type | {"Referer": "http://evil.example/page.html"}, 403, "referer from http://evil.example"),
        (json_type | {"Host": f"evil.example:{server.port}"}, 400, "is not this server's address"),
        (json_type | {"Host": f"evil.example:{server.port}", "Origin": f"http://evil.example:{server.port}"}, 400, "not this server's"),
        (json_type | {"Host": "127.0.0.1:1"}, 400, "not this server's"),
    ]
    for headers, want, words in forged:
        status, doc = send(server, "POST", path, label, headers)
        assert status == want and words in doc["error"].lower(), (headers, status, doc)
    # reading through a rebound name gets nothing either
    status, doc = send(server, "GET", "/api/users/ivy/next", headers={"Host": f"attacker.example:{server.port}"})
    assert status == 400 and "left" not in doc
    assert send(server, "GET", "/api/export", headers={"Host": f"attacker.example:{server.port}"})[0] == 400
    assert store.counts()["choices"] == 0
    # the app's own origin, by either loopback name
    assert send(server, "POST", path, label, json_type | {"Origin": own})[0] == 200
    assert store.counts()["choices"] == 1
    second = HttpClient(server.url).ok("GET", "/api/users/ivy/next")["pair_id"]
    local = {"Host": f"localhost:{server.port}", "Origin": f"http://localhost:{server.port}", "Referer": f"http://localhost:{server.port}/"}
    assert send(server, "POST", path, json.dumps({"pair_id": second, "choice": "tie"}).encode(), json_type | local)[0] == 200
    assert store.counts()["choices"] == 2


def test_a_token_does_not_let_another_origin_in(make_server):
    """A request carrying a valid token but another site's Origin is refused too (the checks come first)."""
    server, store = make_server()
    ann, _ = server.experimenter.participant("ann")
    pair = ann.ok("GET", "/api/users/ann/next")["pair_id"]
    headers = {"Content-Type": "application/json", "Authorization": f"Bearer {ann.token}", "Origin": "http://evil.example"}
    status, doc = send(server, "POST", "/api/users/ann/labels", json.dumps({"pair_id": pair, "choice": "left"}).encode(), headers)
    assert status == 403 and store.counts()["choices"] == 0


def test_huge_ids_look_alike_names_repeated_keys_and_long_chunked_bodies_are_refused(make_server):
    server, store = make_server(auth="none")
    json_type = {"Content-Type": "application/json"}
    c = HttpClient(server.url)
    c.ok("POST", "/api/users", {"name": "alice"})
    first = c.ok("GET", "/api/users/alice/next")["pair_id"]
    before = store.counts()
    cases = [
        # (path, raw body, status, words)
        ("/api/users/alice/labels", json.dumps({"pair_id": 2**70, "choice": "left"}), 400, "out of range"),
        ("/api/users/alice/labels", json.dumps({"pair_id": -(2**70), "choice": "left"}), 400, "out of range"),
        ("/api/users/alice/labels", json.dumps({"pair_id": 2**63, "choice": "left"}), 400, "out of range"),
        ("/api/users/alice/survey/" + str(2**70), json.dumps({"option": 0}), 404, "is not one of this user's"),
        ("/api/users/alice/survey/1", json.dumps({"option": 2**70}), 400, "out of range"),
        ("/api/users", json.dumps({"name": "alice\n"}), 400, "1–64 letters"),
        ("/api/users", json.dumps({"name": "bob\n"}), 400, "1–64 letters"),
        ("/api/users", json.dumps({"name": "\nbob"}), 400, "1–64 letters"),
        ("/api/users/alice/labels", f'{{"pair_id": {first + 1}, "pair_id": {first}, "choice": "left"}}', 400, "'pair_id' appears more than once"),
        ("/api/users/alice/labels", f'{{"pair_id": {first}, "choice": "right", "choice": "left"}}', 400, "'choice' appears more than once"),
        ("/api/users", '{"name": "carol", "name": "dave"}', 400, "appears more than once"),
    ]
    for path, raw, want, words in cases:
        status, doc = send(server, "POST", path, raw.encode(), json_type)
        assert status == want and words in doc["error"], (path, raw[:60], status, doc)
    assert c.request("GET", "/api/users/alice%0A")[0] == 404  # no look-alike account was made
    # a body over 64 KiB is 413 whether it says its length or comes in chunks; the chunked one would be a
    # valid label if cut at the limit (64 KiB of it are the label and spaces)
    padded = json.dumps({"pair_id": first, "choice": "left"}).encode() + b" " * 80_000
    assert send(server, "POST", "/api/users/alice/labels", padded, json_type)[0] == 413
    status, doc = send(server, "POST", "/api/users/alice/labels", headers=json_type, chunks=[padded[i:i + 4096] for i in range(0, len(padded), 4096)])
    assert status == 413 and "over 65536 bytes" in doc["error"], (status, doc)
    assert store.counts() == before and store.users() == ["alice"]
    # a chunked body within the limit is read whole
    small = json.dumps({"pair_id": first, "choice": "tie"}).encode()
    status, doc = send(server, "POST", "/api/users/alice/labels", headers=json_type, chunks=[small[:10], small[10:]])
    assert status == 200 and doc["labelled"] == 1
    assert store.labelled_pairs(store.user_id("alice"))["label"].tolist() == [0.5]


def test_a_database_from_before_links_opens_in_place_and_its_people_get_links(make_server, backend, tmp_path):
    """A schema-1 database (no tokens, no segment length) keeps its labels; its people get links."""
    import sqlite3

    from ple_jax.label.server import add_participants, create_app
    from ple_jax.label.store import LabelStore

    store = LabelStore(tmp_path / "v1.sqlite")
    create_app(store, backend)
    uid, _ = store.ensure_user("old", backend.make_pairs, backend.cfg.pairs, backend.horizon)
    store.add_choice(uid, store.next_pair(uid)["id"], "left")
    store.close()
    with sqlite3.connect(tmp_path / "v1.sqlite") as c:  # what schema 1 had
        c.executescript("DROP TABLE tokens; DROP TABLE undone; DROP TABLE instructions_read; "
                        "DELETE FROM meta WHERE key = 'segment_length'; UPDATE meta SET value = '1' WHERE key = 'schema';")
    store = LabelStore(tmp_path / "v1.sqlite")
    assert store.meta()["schema"] == "2" and store.counts()["tokens"] == 0
    create_app(store, backend)
    assert store.segment_length == backend.horizon
    token = add_participants(store, backend, ["old"])["old"]
    assert store.user_for_token(hashlib.sha256(token.encode()).hexdigest()) == (uid, "old")
    assert store.labelled_pairs(uid)["label"].tolist() == [1.0]
    store.close()
