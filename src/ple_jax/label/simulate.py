"""Simulated people labelling through the app's HTTP API, exactly as a browser would: create the person,
write their criterion, answer every query pair (Bradley–Terry noise), adapt, then vote in the blind
survey. Afterwards the survey's methods are revealed, so the driver can report each method's mean
utility for the person (their own utility, standardised features) next to the votes.
"""

from __future__ import annotations

import dataclasses
import json
import time
import urllib.error
import urllib.request

import jax
import numpy as np

from ple_jax.errors import PleInputError, require
from ple_jax.label.people import choose_option, choose_pair, person_utility
from ple_jax.tasks import SimulatedPerson


class ApiError(RuntimeError):
    def __init__(self, status: int, message: str):
        super().__init__(f"HTTP {status}: {message}")
        self.status = status
        self.message = message


class HttpClient:
    """JSON over HTTP (stdlib urllib): `get(path)`, `post(path, body)` -> (status, document). token: sent as
    `Authorization: Bearer <token>` (a participant's, or the experimenter's)."""

    def __init__(self, base_url: str, timeout: float = 600.0, token: str | None = None):
        self.base = base_url.rstrip("/")
        self.timeout = timeout
        self.token = token

    def as_token(self, token: str | None) -> "HttpClient":
        """The same server with another token."""
        return HttpClient(self.base, self.timeout, token)

    def request(self, method: str, path: str, body=None, raw: bytes | None = None, headers: dict | None = None) -> tuple[int, dict]:
        data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
        h = {"Content-Type": "application/json"} | ({"Authorization": f"Bearer {self.token}"} if self.token else {}) | dict(headers or {})
        req = urllib.request.Request(self.base + path, data=data, method=method, headers={k: v for k, v in h.items() if v is not None})
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                return r.status, json.loads(r.read() or b"{}")
        except urllib.error.HTTPError as e:
            text = e.read()
            try:
                return e.code, json.loads(text)
            except ValueError:
                return e.code, {"error": text.decode("utf-8", "replace")}

    def participant(self, name: str, reissue: bool = True) -> tuple["HttpClient", dict]:
        """As the experimenter: create `name` (or find them) and make their link -> (a client acting with their
        token, the answer). reissue: a person who has a link gets a new one (the old one stops working). With a
        server run `--auth none` there are no tokens: the client is this one."""
        doc = self.ok("POST", "/api/users", {"name": name, "reissue": reissue})
        return self.as_token(doc.get("token", self.token)), doc

    def get(self, path: str) -> tuple[int, dict]:
        return self.request("GET", path)

    def post(self, path: str, body=None) -> tuple[int, dict]:
        return self.request("POST", path, {} if body is None else body)

    def ok(self, method: str, path: str, body=None) -> dict:
        """The document of a 2xx answer; anything else raises ApiError."""
        status, doc = self.request(method, path, body if body is not None or method == "GET" else {})
        if not 200 <= status < 300:
            raise ApiError(status, doc.get("error", str(doc)))
        return doc


@dataclasses.dataclass(frozen=True)
class SimulationConfig:
    """temperature: Bradley–Terry T of the labels and Luce T of the survey votes · n_labels: pairs each person
    answers (None: all) · survey_items: blind items per person after adapting · tie_margin: |Δu| below which
    a person says "can't tell"."""

    temperature: float = 0.1
    n_labels: int | None = None
    survey_items: int = 10
    tie_margin: float = 0.0
    adapt: bool = True
    seed: int = 0


def run_person(client: HttpClient, person: SimulatedPerson, scaled, cfg: SimulationConfig, index: int = 0) -> dict:
    """One simulated person through the API -> their report (labels, agreement, adaptation, survey). client:
    with the experimenter token (or none, for a server run with --auth none); the person gets their own."""
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), index)
    k_label, k_vote = jax.random.split(key)
    t0 = time.time()
    client, doc = client.participant(person.name)  # from here on the person acts with their own link
    name = doc["user"]
    client.ok("POST", f"/api/users/{name}/criterion", {"text": person.criterion})
    n_target = doc["total"] if cfg.n_labels is None else min(cfg.n_labels, doc["total"])
    choices, agree, decided = [], 0, 0
    while doc["labelled"] < n_target:
        pair = client.ok("GET", f"/api/users/{name}/next")
        if pair["done"]:
            break
        left, right = np.asarray(pair["left"]["observations"]), np.asarray(pair["right"]["observations"])
        choice = choose_pair(jax.random.fold_in(k_label, pair["position"]), person, scaled, left, right, cfg.temperature, cfg.tie_margin)
        doc = client.ok("POST", f"/api/users/{name}/labels", {"pair_id": pair["pair_id"], "choice": choice})
        u_l, u_r = person_utility(person, scaled, np.stack([left, right]))
        if choice != "tie" and u_l != u_r:
            decided += 1
            agree += int((choice == "left") == (u_l > u_r))
        choices.append(choice)
    report = {
        "person": name,
        "criterion": person.criterion,
        "weights": list(person.weights),
        "labels": len(choices),
        "ties": choices.count("tie"),
        "label_agreement": agree / max(decided, 1),
        "label_seconds": time.time() - t0,
    }
    if not cfg.adapt:
        return report
    ad = client.ok("POST", f"/api/users/{name}/adapt")
    shown = np.asarray([t["observations"] for t in ad["trajectories"]])
    report["adapt"] = {k: ad[k] for k in ("adaptation_id", "n_labels", "final_loss", "seconds", "z_w", "z_l")}
    report["adapt"]["shown_utility"] = person_utility(person, scaled, shown).tolist()
    per_method: dict[str, list[float]] = {}
    votes: dict[str, int] = {}
    for i in range(cfg.survey_items):
        item = client.ok("POST", f"/api/users/{name}/survey")
        options = np.asarray([o["observations"] for o in item["options"]])
        pick = choose_option(jax.random.fold_in(k_vote, i), person, scaled, options, cfg.temperature)
        res = client.ok("POST", f"/api/users/{name}/survey/{item['item_id']}", {"option": pick})
        util = person_utility(person, scaled, options)
        for m, u in zip(res["methods"], util):
            per_method.setdefault(m, []).append(float(u))
        votes[res["methods"][pick]] = votes.get(res["methods"][pick], 0) + 1
    se = lambda v: float(np.std(v, ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0
    # paired: every method starts each item from the same state with the same noise
    gain = {m: np.asarray(per_method["ple"]) - np.asarray(v) for m, v in per_method.items() if m != "ple" and "ple" in per_method}
    report["survey"] = {
        "items": cfg.survey_items,
        "votes": votes,
        "mean_utility": {m: float(np.mean(v)) for m, v in per_method.items()},
        "se_utility": {m: se(v) for m, v in per_method.items()},
        "ple_gain": {m: {"mean": float(g.mean()), "se": se(g)} for m, g in gain.items()},
    }
    report["seconds"] = time.time() - t0
    return report


def run_people(client: HttpClient, people: list[SimulatedPerson], scaled, cfg: SimulationConfig) -> dict:
    """Every person in turn -> {'people': [reports], 'ple_ahead': n, 'config': ...}."""
    require(len(people) > 0, "no simulated people")
    try:
        reports = [run_person(client, p, scaled, cfg, i) for i, p in enumerate(people)]
    except ApiError as e:
        raise PleInputError(f"the labelling server refused a simulated person's request: {e}") from None
    ahead = [r for r in reports if "survey" in r and r["survey"]["mean_utility"].get("ple", -np.inf) > max(
        (u for m, u in r["survey"]["mean_utility"].items() if m != "ple"), default=np.inf)]
    return {"format": "ple_jax.label_simulation/1", "people": reports, "ple_ahead": len(ahead), "num_people": len(reports),
            "config": dataclasses.asdict(cfg)}
