"""The labelling app's HTTP API and pages (Flask; served by Werkzeug's threaded server on loopback).

Who may call what (label/access.py): "self" is the participant whose token the request carries
(`Authorization: Bearer <token>`), "exp." the experimenter token; with `--auth none` anyone may call anything.

    GET  /                                   the participant's page (static/index.html; the link's #token=… signs in)
    GET  /experimenter, /results             the experimenter's page: participants, links, survey results, exports
    GET  /api/info                           task, horizon, segment length, pairs per person, methods (users: exp.)
    GET  /api/me                             who the token is (role; a participant's progress)
    GET  /api/instructions                   the study's instructions (text; null when there are none)
    POST /api/users               {name, reissue?}   exp.: create a participant and their link (token)
    GET  /api/users                          exp.: everyone's progress
    GET  /api/users/<name>                   self or exp.: progress, criterion, whether adapted
    GET  /api/users/<name>/next              self: the next unlabelled pair (both sides drawable) or {done: true}
    POST /api/users/<name>/labels {pair_id, choice: left|right|tie}    self: one label, one transaction
    POST /api/users/<name>/undo              self: take the latest label back (not one an adaptation used)
    POST /api/users/<name>/criterion {text}  self: the person's own description of what they prefer
    POST /api/users/<name>/instructions      self: the person has read the instructions
    POST /api/users/<name>/adapt             self or exp.: preference inversion now -> new trajectories for them
    POST /api/users/<name>/survey            self: a blind item: one trajectory per method, shuffled
    POST /api/users/<name>/survey/<item> {option}   self: the option closest to their criterion
    GET  /api/survey/results                 exp.: votes per person and method (JSON); /api/survey/plot.png
    GET  /api/export                         exp.: every label as `ple_jax.labels/1` (for `ple-jax adapt`)
    GET  /api/export/study                   exp.: the whole study as `ple_jax.label_study/1`

Errors are JSON `{"error": message}`: 400 malformed body or field (or a Host header that is not the server's),
401 no or unknown token, 403 a token acting for someone else or a request from another origin, 404 unknown
person/pair/item, 409 a replayed pair or second vote (labels are final), 413 a body over `MAX_BODY` bytes
(chunked or not), 415 a POST that is not `Content-Type: application/json`. A refused request writes nothing
(each write is one transaction, validated first).
"""

from __future__ import annotations

import hashlib
import json
import re
import tempfile
import threading
from pathlib import Path

import numpy as np
from flask import Flask, Response, jsonify, request, send_from_directory
from werkzeug.exceptions import HTTPException, RequestEntityTooLarge

from ple_jax.data.labels import PreferenceLabels, user_id
from ple_jax.errors import PleInputError, require
from ple_jax.label.access import Access, Forbidden, Identity, Unauthorized, WrongContentType, WrongHost, new_token, token_hash
from ple_jax.label.store import CHOICES, SQL_INT, Conflict, LabelStore, NotFound, segment_windows
from ple_jax.label.survey import plot_png

STATIC = Path(__file__).parent / "static"
MAX_BODY = 64 * 1024
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")  # whole name: fullmatch (a trailing newline is not a name)
STATUS = {Conflict: 409, NotFound: 404, Unauthorized: 401, Forbidden: 403, WrongContentType: 415, WrongHost: 400}


class BadRequest(PleInputError):
    """A malformed body or field: HTTP 400."""


def _refuse_repeats(pairs: list[tuple[str, object]]) -> dict:
    """json object_pairs_hook: a key given twice is refused (plain json.loads keeps the last one silently)."""
    doc: dict = {}
    for k, v in pairs:
        if k in doc:
            raise BadRequest(f"field {k!r} appears more than once in the request body")
        doc[k] = v
    return doc


def _raw_body() -> bytes:
    """The request body, at most MAX_BODY bytes: 413 for a longer one, whether it says its length or is chunked
    (Werkzeug's own limit cuts a chunked body at the limit without a word)."""
    n = request.content_length
    if n is not None and n > MAX_BODY:
        raise RequestEntityTooLarge()
    if "chunked" in request.headers.get("Transfer-Encoding", "").lower():
        stream, buf = request.environ["wsgi.input"], b""
        while len(buf) <= MAX_BODY:
            more = stream.read(MAX_BODY + 1 - len(buf))
            if not more:
                break
            buf += more
        if len(buf) > MAX_BODY:
            raise RequestEntityTooLarge()
        return buf
    return request.get_data(cache=True)


def _body(allowed: dict[str, type | tuple[type, ...]], required: tuple[str, ...] = ()) -> dict:
    """The request's JSON object, with only `allowed` keys of the given types (bool is not an int; an int
    must fit SQLite's 64 bits), each key once."""
    raw = _raw_body()
    try:
        doc = json.loads(raw.decode("utf-8"), object_pairs_hook=_refuse_repeats) if raw.strip() else {}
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
        if isinstance(v, int) and not isinstance(v, bool) and not SQL_INT[0] <= v <= SQL_INT[1]:
            raise BadRequest(f"field {k!r}: {v} is out of range (64-bit integers)")
    return doc


def create_app(store: LabelStore, backend, access: Access | None = None, instructions: str | None = None) -> Flask:
    """The app for one store and one LabelBackend (label/backend.py). access: who may do what (default: tokens,
    no experimenter token, so only participants the store already holds links for get in); instructions: text
    shown to every participant before their first pair (None: none). LabelServer binds `access` to its address."""
    access = access or Access()
    cfg = backend.cfg
    store.bind_dataset(backend.fingerprint, backend.horizon, backend.dataset_name, int(backend.lengths.shape[0]), backend.segment_length)
    app = Flask(__name__, static_folder=str(STATIC), static_url_path="/static")
    app.config["MAX_CONTENT_LENGTH"] = MAX_BODY
    app.json.sort_keys = False
    app.extensions["ple_label_access"] = access
    instructions_sha = None if instructions is None else hashlib.sha256(instructions.encode("utf-8")).hexdigest()
    user_locks: dict[int, threading.Lock] = {}
    locks_guard = threading.Lock()

    def user_lock(uid: int) -> threading.Lock:
        with locks_guard:
            return user_locks.setdefault(uid, threading.Lock())

    def uid_of(name: str) -> int:
        return store.user_id(name)  # NotFound -> 404

    def identity() -> Identity:
        if access.mode == "none":
            return Identity("local")
        scheme, _, token = request.headers.get("Authorization", "").partition(" ")
        token = token.strip()
        if scheme.lower() != "bearer" or not token:
            raise Unauthorized("this needs your personal link: open the link the experimenter gave you")
        if access.is_experimenter(token):
            return Identity("experimenter")
        who = store.user_for_token(token_hash(token))
        if who is None:
            raise Unauthorized("unknown or revoked link: ask the experimenter for yours")
        return Identity("participant", *who)

    def acting_for(name: str, experimenter: bool = False) -> int:
        """The user id `name` names, if the request may act for them: their own token (or mode none), or the
        experimenter's where `experimenter` allows it."""
        me = identity()
        if me.role == "participant":
            if me.name != name:
                raise Forbidden(f"this link is {me.name!r}'s: it cannot act for {name!r}")
            return me.user_id
        if me.role == "experimenter" and not experimenter:
            raise Forbidden("the experimenter token cannot do this for a participant: only their own link can")
        return uid_of(name)

    def experimenter_only() -> None:
        if identity().role == "participant":
            raise Forbidden("this needs the experimenter token")

    def user_doc(name: str, uid: int) -> dict:
        done, total = store.progress(uid)
        a = store.latest_adaptation(uid)
        read = instructions_sha is None or store.instructions_read(uid, instructions_sha)
        return {"user": name, "labelled": done, "total": total, "criterion": store.criterion(uid), "adapted": a is not None,
                "adapted_labels": 0 if a is None else int(a["n_labels"]), "instructions_read": read}

    def labels_of(uid: int, first: int | None = None):
        shown = store.labelled_pairs(uid, first)
        p = segment_windows(shown, backend.horizon)  # what the planner scores: H-step windows of the segments
        return int(shown["label"].size), PreferenceLabels(
            p["episode_1"], p["start_1"], p["episode_2"], p["start_2"], p["label"])

    @app.before_request
    def _guard():
        host = request.headers.get("Host")
        access.check_host(host)
        access.check_origin(request.method, host, request.headers.get("Origin"), request.headers.get("Referer"))
        access.check_content_type(request.method, request.mimetype)

    @app.after_request
    def _headers(resp):
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["X-Frame-Options"] = "DENY"  # no other site frames the page (clickjacking)
        resp.headers["Referrer-Policy"] = "no-referrer"
        resp.headers["Cache-Control"] = "no-store"
        resp.headers["Content-Security-Policy"] = ("default-src 'self'; img-src 'self' blob:; frame-ancestors 'none'; "
                                                   "base-uri 'none'; form-action 'self'")
        return resp

    @app.errorhandler(PleInputError)
    def _input_error(e):
        code = next((c for t, c in STATUS.items() if isinstance(e, t)), 400)
        resp = jsonify(error=str(e))
        if code == 401:
            resp.headers["WWW-Authenticate"] = "Bearer"
        return resp, code

    @app.errorhandler(HTTPException)
    def _http_error(e):
        msg = f"request body over {MAX_BODY} bytes" if e.code == 413 else e.description
        return jsonify(error=msg), e.code

    @app.get("/")
    def index():
        return send_from_directory(STATIC, "index.html")

    @app.get("/experimenter")
    @app.get("/results")
    def experimenter_page():
        return send_from_directory(STATIC, "experimenter.html")

    @app.get("/favicon.ico")
    def favicon():
        return Response(status=204)

    @app.get("/api/info")
    def info():
        doc = dict(
            task=backend.task,
            view=backend.renderer.view,
            horizon=backend.horizon,
            segment_length=backend.segment_length,
            pairs=cfg.pairs,
            methods=list(cfg.methods),
            dataset=backend.dataset_name,
            episodes=int(backend.lengths.shape[0]),
            max_text=cfg.max_text,
            auth=access.mode,
            instructions=instructions is not None,
        )
        if request.headers.get("Authorization") or access.mode == "none":
            if identity().role != "participant":
                doc["users"] = store.users()
        return jsonify(doc)

    @app.get("/api/me")
    def me():
        who = identity()
        if who.role != "participant":
            return jsonify(role=who.role)
        return jsonify(role=who.role, **user_doc(who.name, who.user_id))

    @app.get("/api/instructions")
    def get_instructions():
        identity()  # anyone with a link (the experimenter too)
        return jsonify(text=instructions, sha256=instructions_sha)

    @app.post("/api/users")
    def create_user():
        experimenter_only()
        doc = _body({"name": str, "reissue": bool}, ("name",))
        name = doc["name"]
        if not NAME.fullmatch(name):
            raise BadRequest(f"name {name!r}: 1–64 letters, digits, '_', '.', '-', starting with a letter or digit")
        if access.mode == "tokens" and not doc.get("reissue", False) and store.has_token(name):
            raise Conflict(f"participant {name!r} already has a link (only its hash is stored, so it cannot be shown again); "
                           "reissue it to revoke the old link and make a new one")
        uid, created = store.ensure_user(name, backend.make_pairs, cfg.pairs, backend.segment_length)
        out = user_doc(name, uid) | {"created": created}
        if access.mode == "tokens":
            token = new_token()
            store.set_token(uid, token_hash(token), replace=doc.get("reissue", False))  # Conflict: has a link already
            out |= {"token": token, "link": f"http://{request.host}/#token={token}"}
        return jsonify(out), 201 if created else 200

    @app.get("/api/users")
    def list_users():
        experimenter_only()
        return jsonify(users=store.participants())

    @app.get("/api/users/<name>")
    def get_user(name):
        return jsonify(user_doc(name, acting_for(name, experimenter=True)))

    @app.get("/api/users/<name>/next")
    def next_pair(name):
        uid = acting_for(name)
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
        uid = acting_for(name)
        doc = _body({"pair_id": int, "choice": str}, ("pair_id", "choice"))
        if doc["choice"] not in CHOICES:
            raise BadRequest(f"choice must be one of {sorted(CHOICES)}, got {doc['choice']!r}")
        store.add_choice(uid, doc["pair_id"], doc["choice"])
        done, total = store.progress(uid)
        return jsonify(labelled=done, total=total)

    @app.post("/api/users/<name>/undo")
    def undo(name):
        uid = acting_for(name)
        _body({})
        with user_lock(uid):  # not while an adaptation reads this person's labels
            pair = store.undo_last(uid)
        done, total = store.progress(uid)
        return jsonify(pair_id=pair, labelled=done, total=total)

    @app.post("/api/users/<name>/criterion")
    def set_criterion(name):
        uid = acting_for(name)
        text = _body({"text": str}, ("text",))["text"].strip()
        if len(text) > cfg.max_text:
            raise BadRequest(f"criterion: at most {cfg.max_text} characters, got {len(text)}")
        store.set_criterion(uid, text)
        return jsonify(criterion=text)

    @app.post("/api/users/<name>/instructions")
    def instructions_read(name):
        uid = acting_for(name)
        _body({})
        if instructions_sha is None:
            raise Conflict("this study has no instructions")
        store.mark_instructions_read(uid, instructions_sha)
        return jsonify(instructions_read=True)

    @app.post("/api/users/<name>/adapt")
    def adapt(name):
        uid = acting_for(name, experimenter=True)
        _body({})
        with user_lock(uid):
            n, labels = labels_of(uid)
            if n == 0:
                raise Conflict("label some pairs before adapting")
            try:
                z_w, z_l, loss, secs = backend.adapt(user_id(name), labels)  # keyed by the name, not the registration order
            except PleInputError as e:
                raise Conflict(str(e)) from None
            aid = store.add_adaptation(uid, n, z_w, z_l, loss, secs)
            shown = backend.show(z_w, z_l, aid)
        return jsonify(adaptation_id=aid, n_labels=n, final_loss=loss, seconds=secs,
                       z_w=z_w.tolist(), z_l=z_l.tolist(), trajectories=shown)

    @app.post("/api/users/<name>/survey")
    def new_survey_item(name):
        uid = acting_for(name)
        _body({})
        with user_lock(uid):
            a = store.latest_adaptation(uid)
            if a is None:
                raise Conflict("adapt first: the survey compares your adapted planner with the others")
            n = int(store.read("SELECT COUNT(*) FROM survey_items WHERE user_id = ?", (uid,))[0][0])
            _, labels = labels_of(uid, first=int(a["n_labels"]))  # the labels that adaptation used
            try:
                ep, t, methods, obs = backend.survey(json.loads(a["z_w"]), json.loads(a["z_l"]), user_id(name), n, int(a["id"]), labels)
            except PleInputError as e:
                raise Conflict(str(e)) from None
            item = store.add_survey_item(uid, int(a["id"]), ep, t, methods, np.round(obs, 5).tolist())
        return jsonify(item_id=item, options=[backend.draw(o) for o in obs])

    @app.post("/api/users/<name>/survey/<int:item_id>")
    def vote(name, item_id):
        uid = acting_for(name)
        doc = _body({"option": int}, ("option",))
        if not SQL_INT[0] <= item_id <= SQL_INT[1]:
            raise NotFound(f"survey item {item_id} is not one of this user's")
        methods = store.add_vote(uid, item_id, doc["option"])
        return jsonify(recorded=True, methods=methods, chosen=methods[doc["option"]])

    @app.get("/api/survey/results")
    def survey_results():
        experimenter_only()
        return jsonify(store.survey_results())

    @app.get("/api/survey/plot.png")
    def survey_plot():
        experimenter_only()
        return Response(plot_png(store.survey_results()), mimetype="image/png")

    @app.get("/api/export")
    def export():
        experimenter_only()
        with tempfile.TemporaryDirectory() as d:
            store.export_labels(Path(d) / "labels.json")
            text = (Path(d) / "labels.json").read_text()
        return Response(text, mimetype="application/json", headers={"Content-Disposition": "attachment; filename=labels.json"})

    @app.get("/api/export/study")
    def export_study():
        experimenter_only()
        return Response(json.dumps(store.study(instructions)), mimetype="application/json",
                        headers={"Content-Disposition": "attachment; filename=study.json"})

    return app


def check_names(names) -> None:
    """PleInputError unless every name is a participant name (NAME, whole) and none is given twice."""
    bad = [n for n in names if not NAME.fullmatch(n)]
    require(not bad, f"participant names {bad}: 1–64 letters, digits, '_', '.', '-', starting with a letter or digit")
    require(len(set(names)) == len(names), f"participant names given twice: {sorted({n for n in names if list(names).count(n) > 1})}")


def add_participants(store: LabelStore, backend, names, reissue: bool = False) -> dict[str, str | None]:
    """Create participants (pairs drawn now) and give each a fresh token -> {name: token}; a participant who
    already has a link gets None (only its hash is stored) unless `reissue`, which revokes the old one. The
    store must be bound to the backend's dataset (create_app does that)."""
    check_names(names)
    out: dict[str, str | None] = {}
    for name in names:
        if store.has_token(name) and not reissue:
            out[name] = None
            continue
        uid, _ = store.ensure_user(name, backend.make_pairs, backend.cfg.pairs, backend.segment_length)
        token = new_token()
        store.set_token(uid, token_hash(token), replace=reissue)
        out[name] = token
    return out


class LabelServer:
    """The app on a Werkzeug threaded server in a background thread (tests, `label-simulate`)."""

    def __init__(self, app: Flask, host: str = "127.0.0.1", port: int = 0):
        from werkzeug.serving import make_server

        try:
            self._server = make_server(host, port, app, threaded=True)
        except OSError as e:
            raise PleInputError(f"cannot listen on {host}:{port} ({e}); pass another --port") from None
        self.host, self.port = host, self._server.server_port
        access = app.extensions.get("ple_label_access")
        if access is not None:
            try:
                access.bind(host, self.port)  # the Host names it answers to
            except PleInputError:
                self._server.server_close()
                raise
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
