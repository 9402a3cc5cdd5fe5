"""What a real study needs beyond labelling, each with a known answer: a segment length chosen by the
experimenter (independent of the planner's horizon), taking a label back, instructions shown first, and the
whole study exported in one file."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

SEGMENT = 16  # the toy planner's horizon is 8: each side of a pair shows two of its windows


@pytest.fixture(scope="module")
def long_backend(toy_files, backend):
    from ple_jax.label.backend import LabelBackend

    return LabelBackend(toy_files[0], toy_files[1], dataclasses.replace(backend.cfg, segment_length=SEGMENT))


def label(client, name: str, choices: list[str]) -> list[dict]:
    """Label the next pairs with these choices -> the pairs shown."""
    shown = []
    for choice in choices:
        p = client.ok("GET", f"/api/users/{name}/next")
        client.ok("POST", f"/api/users/{name}/labels", {"pair_id": p["pair_id"], "choice": choice})
        shown.append(p)
    return shown


def test_segments_are_as_long_as_the_experimenter_says_and_adaptation_uses_their_windows(make_server, long_backend, backend, tmp_path):
    from ple_jax.adapt import adapt_users
    from ple_jax.data.labels import PreferenceLabels, load_labels, user_id
    from ple_jax.errors import PleInputError
    from ple_jax.label.backend import pad_pairs
    from ple_jax.label.server import create_app
    from ple_jax.label.store import LabelStore

    h = backend.horizon
    assert long_backend.horizon == h == 8 and long_backend.segment_length == SEGMENT
    server, store = make_server("segments.sqlite", store_backend=long_backend)
    info = server.experimenter.ok("GET", "/api/info")
    assert info["segment_length"] == SEGMENT and info["horizon"] == h
    alice, _ = server.experimenter.participant("alice")
    shown = label(alice, "alice", ["left", "right", "tie", "right"])
    rows = store.read("SELECT * FROM pairs WHERE user_id = ? ORDER BY position", (store.user_id("alice"),))
    assert {r["horizon_1"] for r in rows} == {r["horizon_2"] for r in rows} == {SEGMENT}
    for p, r in zip(shown, rows):  # the page shows the whole segment: SEGMENT steps of the dataset, both sides
        assert p["pair_id"] == r["id"]
        for side, e, s in (("left", r["episode_1"], r["start_1"]), ("right", r["episode_2"], r["start_2"])):
            assert len(p[side]["segments"]) == SEGMENT
            np.testing.assert_allclose(p[side]["observations"], long_backend.obs[e, s:s + SEGMENT], atol=1e-5)
            assert s + SEGMENT <= long_backend.lengths[e]

    # known answer: the planner's objective sees each segment as its two aligned H-step windows, both with the label
    value = {"left": 1.0, "right": 0.0, "tie": 0.5}
    windows = [(r["episode_1"], r["start_1"] + k * h, r["episode_2"], r["start_2"] + k * h, value[c])
               for r, c in zip(rows, ["left", "right", "tie", "right"]) for k in range(SEGMENT // h)]
    doc = alice.ok("POST", "/api/users/alice/adapt")
    assert doc["n_labels"] == 4  # pairs the person labelled, not windows
    cols = [jnp.asarray(np.asarray(c)) for c in zip(*windows)]
    labels = PreferenceLabels(*cols[:4], label=cols[4].astype(jnp.float32))
    state, _ = adapt_users(long_backend.adapter, long_backend.pre.params, long_backend.data.diffused,
                           pad_pairs(labels, backend.cfg.pairs * SEGMENT // h), jnp.asarray([user_id("alice")]),
                           jax.random.PRNGKey(backend.cfg.seed), progress=False, anchors=long_backend.anchors)
    np.testing.assert_allclose(doc["z_w"], np.asarray(state.z_w[0]), atol=1e-6)
    np.testing.assert_allclose(doc["z_l"], np.asarray(state.z_l[0]), atol=1e-6)

    # the labels file is over the planner's horizon, so `ple-jax adapt` takes it as it is
    store.export_labels(tmp_path / "labels.json")
    users, horizon = load_labels(tmp_path / "labels.json")
    assert horizon == h
    got = list(zip(*(np.asarray(getattr(users["alice"], k)).tolist() for k in ("episode_1", "start_1", "episode_2", "start_2", "label"))))
    assert got == windows

    # the database remembers its segment length: another one is refused
    with pytest.raises(PleInputError, match=f"segments of {SEGMENT} steps, not {h}; pass --segment-length {SEGMENT}"):
        create_app(LabelStore(store.path), backend)


def test_a_label_is_taken_back_until_an_adaptation_used_it(make_server):
    server, store = make_server()
    ann, _ = server.experimenter.participant("ann")
    status, doc = ann.post("/api/users/ann/undo")
    assert status == 409 and "no label to take back" in doc["error"]
    shown = label(ann, "ann", ["left", "right", "left"])
    back = ann.ok("POST", "/api/users/ann/undo")
    assert back == {"pair_id": shown[2]["pair_id"], "labelled": 2, "total": store.progress(store.user_id("ann"))[1]}
    assert ann.ok("GET", "/api/users/ann/next")["pair_id"] == shown[2]["pair_id"]  # the previous pair, again
    assert ann.ok("POST", "/api/users/ann/undo")["pair_id"] == shown[1]["pair_id"]  # and the one before
    assert ann.ok("GET", "/api/users/ann/next")["position"] == 1
    label(ann, "ann", ["tie", "right"])
    uid = store.user_id("ann")
    assert store.labelled_pairs(uid)["label"].tolist() == [1.0, 0.5, 0.0]
    undone = store.read("SELECT p.position, u.choice FROM undone u JOIN pairs p ON p.id = u.pair_id ORDER BY u.id")
    assert [(r["position"], r["choice"]) for r in undone] == [(2, "left"), (1, "right")]  # kept, with what was said
    # the adaptation used all three: they are final; a later label is not
    assert ann.ok("POST", "/api/users/ann/adapt")["n_labels"] == 3
    before = store.counts()
    status, doc = ann.post("/api/users/ann/undo")
    assert status == 409 and "first 3 labels" in doc["error"] and store.counts() == before
    fourth = label(ann, "ann", ["left"])[0]
    assert ann.ok("POST", "/api/users/ann/undo")["pair_id"] == fourth["pair_id"]
    assert ann.post("/api/users/ann/undo")[0] == 409
    assert ann.ok("GET", "/api/me")["adapted_labels"] == 3


def test_instructions_come_first_and_reading_them_is_recorded(make_server):
    text = "Thank you for taking part.\n\nChoose the motion you like better."
    server, store = make_server("instructions.sqlite", instructions=text)
    assert server.experimenter.ok("GET", "/api/info")["instructions"] is True
    bea, _ = server.experimenter.participant("bea")
    assert bea.ok("GET", "/api/instructions") == {"text": text, "sha256": hashlib.sha256(text.encode()).hexdigest()}
    assert bea.ok("GET", "/api/me")["instructions_read"] is False
    assert bea.ok("POST", "/api/users/bea/instructions") == {"instructions_read": True}
    assert bea.ok("GET", "/api/me")["instructions_read"] is True
    assert store.instructions_read(store.user_id("bea"), hashlib.sha256(text.encode()).hexdigest())
    assert bea.__class__(server.url).get("/api/instructions")[0] == 401  # only with a link
    plain, _ = make_server("plain.sqlite")
    cy, _ = plain.experimenter.participant("cy")
    assert cy.ok("GET", "/api/instructions")["text"] is None and cy.ok("GET", "/api/me")["instructions_read"] is True
    assert cy.post("/api/users/cy/instructions")[0] == 409


def test_the_whole_study_exports_to_one_file(make_server, backend, tmp_path):
    from ple_jax.cli import main

    text = "Pick the better motion."
    server, store = make_server("study.sqlite", instructions=text)
    exp = server.experimenter
    ann, _ = exp.participant("ann")
    ben, _ = exp.participant("ben")
    ann.ok("POST", "/api/users/ann/instructions")
    shown = label(ann, "ann", ["left", "right", "tie"])
    ann.ok("POST", "/api/users/ann/undo")
    label(ann, "ann", ["left"])
    ann.ok("POST", "/api/users/ann/criterion", {"text": "East."})
    ann.ok("POST", "/api/users/ann/criterion", {"text": "East, briskly."})
    adapted = ann.ok("POST", "/api/users/ann/adapt")
    item = ann.ok("POST", "/api/users/ann/survey")
    vote = ann.ok("POST", f"/api/users/ann/survey/{item['item_id']}", {"option": 1})
    label(ben, "ben", ["right"])

    status, doc = exp.request("GET", "/api/export/study")
    assert status == 200 and doc["format"] == "ple_jax.label_study/1"
    assert doc["dataset"] == store.dataset() and doc["horizon"] == doc["segment_length"] == backend.horizon
    assert doc["instructions"] == text and list(doc["participants"]) == ["ann", "ben"]
    a = doc["participants"]["ann"]
    assert len(a["pairs"]) == backend.cfg.pairs
    assert [(p["position"], p["choice"], p["label"]) for p in a["pairs"][:4]] == [(0, "left", 1.0), (1, "right", 0.0), (2, "left", 1.0), (3, None, None)]
    for p, s in zip(a["pairs"], shown):
        assert (p["episode_1"], p["start_1"]) == tuple(store.read("SELECT episode_1, start_1 FROM pairs WHERE id = ?", (s["pair_id"],))[0])
    assert [(u["position"], u["choice"]) for u in a["undone"]] == [(2, "tie")]
    assert [c["text"] for c in a["criteria"]] == ["East.", "East, briskly."]
    assert len(a["adaptations"]) == 1 and a["adaptations"][0]["z_w"] == adapted["z_w"] and a["adaptations"][0]["n_labels"] == 3
    (s,) = a["survey"]
    assert s["item_id"] == item["item_id"] and s["methods"] == vote["methods"] and s["option"] == 1 and s["method"] == vote["chosen"]
    np.testing.assert_allclose(np.asarray(s["plans"]), [o["observations"] for o in item["options"]], atol=1e-4)
    assert [r["sha256"] for r in a["instructions_read"]] == [hashlib.sha256(text.encode()).hexdigest()]
    assert [p["choice"] for p in doc["participants"]["ben"]["pairs"] if p["choice"]] == ["right"]
    assert doc["participants"]["ben"]["instructions_read"] == []
    assert doc["survey"] == exp.ok("GET", "/api/survey/results")
    raw = json.dumps(doc)
    assert not any(r["hash"] in raw for r in store.read("SELECT hash FROM tokens"))  # no token, no hash of one
    # the command line writes the same document
    (tmp_path / "instructions.txt").write_text(text + "\n")
    assert main(["label-export", "--db", str(store.path), "--out", str(tmp_path / "study.json"), "--study",
                 "--instructions", str(tmp_path / "instructions.txt")]) == 0
    cli = json.loads((tmp_path / "study.json").read_text())
    assert {k: v for k, v in cli.items() if k != "exported_at"} == {k: v for k, v in doc.items() if k != "exported_at"}
