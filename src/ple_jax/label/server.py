"""The labelling app's HTTP API and page (Flask; served by Werkzeug's threaded server on loopback).

    GET  /                                   the labelling page (static/index.html)
    GET  /results                            survey results page (table + plot)
    GET  /api/info                           task, horizon, pairs per person, survey methods, users
    POST /api/users               {name}     create (or resume) a person; their query pairs are drawn now
    GET  /api/users/<name>                   progress, criterion, whether adapted
    GET  /api/users/<name>/next              the next unlabelled pair (both sides drawable) or {done: true}
    POST /api/users/<name>/labels {pair_id, choice: left|right|tie}    one label, one transaction
    POST /api/users/<name>/criterion {text}  the person's own description of what they prefer
    POST /api/users/<name>/adapt             preference inversion now -> new trajectories generated for them
    POST /api/users/<name>/survey            a blind item: one trajectory per method, shuffled
    POST /api/users/<name>/survey/<item> {option}   the option closest to their criterion
    GET  /api/survey/results                 votes per person and method (JSON); /api/survey/plot.png
    GET  /api/export                         every label as `ple_jax.labels/1` (for `ple-jax adapt`)

Errors are JSON `{"error": message}`: 400 malformed body or field, 404 unknown person/pair/item, 409 a
replayed pair or second vote (labels are final), 413 a body over `MAX_BODY` bytes. A refused request
writes nothing (each write is one transaction, validated first).
"""

from __future__ import annotations

import html
import json
import re
import tempfile
import threading
from pathlib import Path

import numpy as np
from flask import Flask, Response, jsonify, request, send_from_directory
from werkzeug.exceptions import HTTPException

from ple_jax.data.labels import user_id
from ple_jax.errors import PleInputError
from ple_jax.label.store import CHOICES, Conflict, LabelStore, NotFound

STATIC = Path(__file__).parent / "static"
MAX_BODY = 64 * 1024
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")


class BadRequest(PleInputError):
    """A malformed body or field: HTTP 400."""


def _body(allowed: dict[str, type | tuple[type, ...]], required: tuple[str, ...] = ()) -> dict:
    """The request's JSON object, with only `allowed` keys of the given types (bool is not an int)."""
    raw = request.get_data(cache=True)  # raises 413 past MAX_CONTENT_LENGTH
    try:
        doc = json.loads(raw.decode("utf-8")) if raw.strip() else {}
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BadRequest(f"request body is not valid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise BadRequest(f"request body must be a JSON object, got {type(doc).__name__}")
    unknown = sorted(set(doc) - set(allowed))
    if unknown:
        raise BadRequest(f"unknown fields {unknown}; allowed: {sorted(allowed)}")
    missing = [k for k in required if k not in doc]
    if missing:
        raise BadRequest(f"missing fields {missing}")
    for k, v in doc.items():
        types = allowed[k] if isinstance(allowed[k], tuple) else (allowed[k],)
        if not isinstance(v, types) or (isinstance(v, bool) and bool not in types):
            raise BadRequest(f"field {k!r} must be {'/'.join(t.__name__ for t in types)}, got {type(v).__name__}")
    return doc


def create_app(store: LabelStore, backend) -> Flask:
    """The app for one store and one LabelBackend (label/backend.py)."""
    cfg = backend.cfg
    store.bind_dataset(backend.fingerprint, backend.horizon, backend.dataset_name, int(backend.lengths.shape[0]))
    app = Flask(__name__, static_folder=str(STATIC), static_url_path="/static")
    app.config["MAX_CONTENT_LENGTH"] = MAX_BODY
    app.json.sort_keys = False
    user_locks: dict[int, threading.Lock] = {}
    locks_guard = threading.Lock()

    def user_lock(uid: int) -> threading.Lock:
        with locks_guard:
            return user_locks.setdefault(uid, threading.Lock())

    def uid_of(name: str) -> int:
        return store.user_id(name)  # NotFound -> 404

    def user_doc(name: str, uid: int) -> dict:
        done, total = store.progress(uid)
        a = store.latest_adaptation(uid)
        return {"user": name, "labelled": done, "total": total, "criterion": store.criterion(uid), "adapted": a is not None}

    @app.errorhandler(PleInputError)
    def _input_error(e):
        code = 409 if isinstance(e, Conflict) else 404 if isinstance(e, NotFound) else 400
        return jsonify(error=str(e)), code

    @app.errorhandler(HTTPException)
    def _http_error(e):
        msg = f"request body over {MAX_BODY} bytes" if e.code == 413 else e.description
        return jsonify(error=msg), e.code

    @app.get("/")
    def index():
        return send_from_directory(STATIC, "index.html")

    @app.get("/favicon.ico")
    def favicon():
        return Response(status=204)

    @app.get("/api/info")
    def info():
        return jsonify(
            task=backend.task,
            view=backend.renderer.view,
            horizon=backend.horizon,
            pairs=cfg.pairs,
            methods=list(cfg.methods),
            dataset=backend.dataset_name,
            episodes=int(backend.lengths.shape[0]),
            max_text=cfg.max_text,
            users=store.users(),
        )

    @app.post("/api/users")
    def create_user():
        name = _body({"name": str}, ("name",))["name"]
        if not NAME.match(name):
            raise BadRequest(f"name {name!r}: 1–64 letters, digits, '_', '.', '-', starting with a letter or digit")
        uid, created = store.ensure_user(name, backend.make_pairs, cfg.pairs, backend.horizon)
        return jsonify(user_doc(name, uid) | {"created": created}), 201 if created else 200

    @app.get("/api/users/<name>")
    def get_user(name):
        return jsonify(user_doc(name, uid_of(name)))

    @app.get("/api/users/<name>/next")
    def next_pair(name):
        uid = uid_of(name)
        done, total = store.progress(uid)
        row = store.next_pair(uid)
        if row is None:
            return jsonify(done=True, labelled=done, total=total)
        return jsonify(
            done=False,
            pair_id=row["id"],
            position=row["position"],
            labelled=done,
            total=total,
            left=backend.segment(row["episode_1"], row["start_1"]),
            right=backend.segment(row["episode_2"], row["start_2"]),
        )

    @app.post("/api/users/<name>/labels")
    def add_label(name):
        uid = uid_of(name)
        doc = _body({"pair_id": int, "choice": str}, ("pair_id", "choice"))
        if doc["choice"] not in CHOICES:
            raise BadRequest(f"choice must be one of {sorted(CHOICES)}, got {doc['choice']!r}")
        store.add_choice(uid, doc["pair_id"], doc["choice"])
        done, total = store.progress(uid)
        return jsonify(labelled=done, total=total)

    @app.post("/api/users/<name>/criterion")
    def set_criterion(name):
        uid = uid_of(name)
        text = _body({"text": str}, ("text",))["text"].strip()
        if len(text) > cfg.max_text:
            raise BadRequest(f"criterion: at most {cfg.max_text} characters, got {len(text)}")
        store.set_criterion(uid, text)
        return jsonify(criterion=text)

    @app.post("/api/users/<name>/adapt")
    def adapt(name):
        from ple_jax.data.labels import PreferenceLabels

        uid = uid_of(name)
        _body({})
        with user_lock(uid):
            p = store.labelled_pairs(uid)
            if p["label"].size == 0:
                raise Conflict("label some pairs before adapting")
            labels = PreferenceLabels(p["episode_1"], p["start_1"], p["episode_2"], p["start_2"], p["label"])
            try:
                z_w, z_l, loss, secs = backend.adapt(user_id(name), labels)  # keyed by the name, not the registration order
            except PleInputError as e:
                raise Conflict(str(e)) from None
            aid = store.add_adaptation(uid, int(p["label"].size), z_w, z_l, loss, secs)
            shown = backend.show(z_w, z_l, aid)
        return jsonify(adaptation_id=aid, n_labels=int(p["label"].size), final_loss=loss, seconds=secs,
                       z_w=z_w.tolist(), z_l=z_l.tolist(), trajectories=shown)

    @app.post("/api/users/<name>/survey")
    def new_survey_item(name):
        from ple_jax.data.labels import PreferenceLabels

        uid = uid_of(name)
        _body({})
        with user_lock(uid):
            a = store.latest_adaptation(uid)
            if a is None:
                raise Conflict("adapt first: the survey compares your adapted planner with the others")
            n = int(store.read("SELECT COUNT(*) FROM survey_items WHERE user_id = ?", (uid,))[0][0])
            p = store.labelled_pairs(uid, first=int(a["n_labels"]))  # the labels that adaptation used
            labels = PreferenceLabels(p["episode_1"], p["start_1"], p["episode_2"], p["start_2"], p["label"])
            try:
                ep, t, methods, obs = backend.survey(json.loads(a["z_w"]), json.loads(a["z_l"]), user_id(name), n, int(a["id"]), labels)
            except PleInputError as e:
                raise Conflict(str(e)) from None
            item = store.add_survey_item(uid, int(a["id"]), ep, t, methods, np.round(obs, 5).tolist())
        return jsonify(item_id=item, options=[backend.draw(o) for o in obs])

    @app.post("/api/users/<name>/survey/<int:item_id>")
    def vote(name, item_id):
        uid = uid_of(name)
        doc = _body({"option": int}, ("option",))
        methods = store.add_vote(uid, item_id, doc["option"])
        return jsonify(recorded=True, methods=methods, chosen=methods[doc["option"]])

    @app.get("/api/survey/results")
    def survey_results():
        return jsonify(store.survey_results())

    @app.get("/api/survey/plot.png")
    def survey_plot():
        from ple_jax.label.survey import plot_png

        return Response(plot_png(store.survey_results()), mimetype="image/png")

    @app.get("/results")
    def results_page():
        r = store.survey_results()
        head = "".join(f"<th>{html.escape(m)}</th>" for m in r["methods"])
        rows = "".join(
            f"<tr><td>{html.escape(n)}</td><td>{u['items']}</td>" + "".join(f"<td>{u['votes'][m]}</td>" for m in r["methods"]) + "</tr>"
            for n, u in r["users"].items()
        )
        total = "".join(f"<td><b>{r['total'][m]}</b></td>" for m in r["methods"])
        page = (STATIC / "results.html").read_text()
        return page.replace("{{HEAD}}", head).replace("{{ROWS}}", rows).replace("{{TOTAL}}", total)

    @app.get("/api/export")
    def export():
        with tempfile.TemporaryDirectory() as d:
            store.export_labels(Path(d) / "labels.json")
            text = (Path(d) / "labels.json").read_text()
        return Response(text, mimetype="application/json", headers={"Content-Disposition": "attachment; filename=labels.json"})

    return app


class LabelServer:
    """The app on a Werkzeug threaded server in a background thread (tests, `label-simulate`)."""

    def __init__(self, app: Flask, host: str = "127.0.0.1", port: int = 0):
        from werkzeug.serving import make_server

        try:
            self._server = make_server(host, port, app, threaded=True)
        except OSError as e:
            raise PleInputError(f"cannot listen on {host}:{port} ({e}); pass another --port") from None
        self.host, self.port = host, self._server.server_port
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, name="ple-jax-label", daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def start(self) -> "LabelServer":
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self._server.serve_forever()

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        if self._thread.is_alive():
            self._thread.join(timeout=10)

    def __enter__(self) -> "LabelServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
