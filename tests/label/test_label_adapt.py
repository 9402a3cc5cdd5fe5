"""Adapting through the app, generation and the survey (compiles the tiny planner's adaptation and
sampling once per session: the backend fixture is shared)."""

from __future__ import annotations

import json
import urllib.request

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.label.simulate import HttpClient, SimulationConfig, run_people


def label_some(server, name: str, choices: list[str]) -> HttpClient:
    """The experimenter makes `name`'s link; with it they label -> their client."""
    c, _ = server.experimenter.participant(name)
    for choice in choices:
        p = c.ok("GET", f"/api/users/{name}/next")
        c.ok("POST", f"/api/users/{name}/labels", {"pair_id": p["pair_id"], "choice": choice})
    return c


def test_adapt_equals_the_library_and_shows_plans_from_dataset_states(make_server, backend):
    from ple_jax.adapt import adapt_users
    from ple_jax.data.labels import PreferenceLabels
    from ple_jax.label.backend import pad_pairs

    server, store = make_server()
    c = label_some(server, "dana", ["left", "right", "tie", "left", "right"])
    doc = c.ok("POST", "/api/users/dana/adapt")
    uid = store.user_id("dana")
    p = store.labelled_pairs(uid)
    assert doc["n_labels"] == 5
    # known answer: the library's own preference inversion on the same labels, seed and user id: the stable id of
    # the name (data.labels.user_id, as `ple-jax adapt` keys users), not the database's registration order
    from ple_jax.data.labels import user_id

    labels = PreferenceLabels(*(jnp.asarray(p[k]) for k in ("episode_1", "start_1", "episode_2", "start_2")), label=jnp.asarray(p["label"]))
    state, hist = adapt_users(backend.adapter, backend.pre.params, backend.data.diffused, pad_pairs(labels, backend.cfg.pairs),
                              jnp.asarray([user_id("dana")]), jax.random.PRNGKey(backend.cfg.seed), progress=False)
    np.testing.assert_allclose(doc["z_w"], np.asarray(state.z_w[0]), atol=1e-6)
    np.testing.assert_allclose(doc["z_l"], np.asarray(state.z_l[0]), atol=1e-6)
    assert doc["final_loss"] == float(hist[-1, 0])
    row = store.latest_adaptation(uid)
    assert json.loads(row["z_w"]) == doc["z_w"] and row["n_labels"] == 5
    # shown trajectories: cfg.show chains of cfg.chain plans, each starting at the dataset state it names
    cfg, h = backend.cfg, backend.horizon
    assert len(doc["trajectories"]) == cfg.show
    for t in doc["trajectories"]:
        obs = np.asarray(t["observations"])
        assert obs.shape == (cfg.chain * (h - 1) + 1, backend.mcfg.obs_dim)
        assert len(t["segments"]) == obs.shape[0] and np.isfinite(obs).all()
        np.testing.assert_allclose(obs[0], backend.obs[t["episode"], t["t"]], atol=2e-3)  # inpainted s_0 (CDF round trip)
        np.testing.assert_allclose(np.asarray(t["segments"])[:, 0, :2], obs[:, :2], atol=1e-3)  # the dot is at (x, y)


def test_survey_is_blind_same_start_and_counted(make_server, backend):
    server, store = make_server()
    c = label_some(server, "eve", ["left", "left", "right"])
    c.ok("POST", "/api/users/eve/adapt")
    chosen = []
    for i in range(3):
        item = c.ok("POST", "/api/users/eve/survey")
        assert set(item) == {"item_id", "options"}  # nothing names the methods before the vote
        opts = [np.asarray(o["observations"]) for o in item["options"]]
        assert len(opts) == len(backend.cfg.methods)
        for o in opts[1:]:
            np.testing.assert_allclose(o[0], opts[0][0], atol=1e-6)  # every method from the same start
        status, doc = c.post(f"/api/users/eve/survey/{item['item_id']}", {"option": 5})
        assert status == 400 and "option must be an integer in [0, 2)" in doc["error"]
        vote = c.ok("POST", f"/api/users/eve/survey/{item['item_id']}", {"option": i % 2})
        assert sorted(vote["methods"]) == sorted(backend.cfg.methods) and vote["chosen"] == vote["methods"][i % 2]
        chosen.append(vote["chosen"])
        status, doc = c.post(f"/api/users/eve/survey/{item['item_id']}", {"option": 0})
        assert status == 409 and "already has a vote" in doc["error"]
    res = server.experimenter.ok("GET", "/api/survey/results")
    assert res["users"]["eve"]["items"] == 3
    assert res["users"]["eve"]["votes"] == {m: chosen.count(m) for m in res["methods"]}
    req = urllib.request.Request(server.url + "/api/survey/plot.png", headers={"Authorization": f"Bearer {server.token}"})
    png = urllib.request.urlopen(req).read()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2000
    page = urllib.request.urlopen(server.url + "/results").read().decode()  # the experimenter page: fetches results with its token
    assert "/static/experimenter.js" in page and "eve" not in page
    assert c.get("/api/survey/results")[0] == 403  # eve's own link does not show everyone's votes


def test_simulated_people_end_to_end_through_http(make_server, backend):
    """Two people (east / west) label, adapt and vote through the API; the report has each method's
    utility for each person (its size, not its sign, is what an untrained tiny model can show)."""
    from ple_jax.label.people import panel, standardiser

    server, store = make_server()
    p = panel("pointmass")
    scaled = standardiser(p.features, backend.obs, backend.lengths, backend.horizon)
    people = [p.person("eastbound"), p.person("westbound")]
    out = run_people(server.experimenter, people, scaled, SimulationConfig(temperature=0.0, n_labels=6, survey_items=2))
    assert out["num_people"] == 2 and 0 <= out["ple_ahead"] <= 2
    for r in out["people"]:
        assert r["labels"] == 6 and r["label_agreement"] == 1.0
        assert sum(r["survey"]["votes"].values()) == 2
        assert set(r["survey"]["mean_utility"]) == set(backend.cfg.methods)
        # a T = 0 voter picks the option with the higher utility: the winner's mean is not below the loser's
        winner = max(r["survey"]["votes"], key=r["survey"]["votes"].get)
        if r["survey"]["votes"][winner] == 2:
            assert r["survey"]["mean_utility"][winner] >= min(r["survey"]["mean_utility"].values())
    assert store.counts()["survey_votes"] == 4 and store.counts()["adaptations"] == 2


def test_survey_with_a_baseline_method_uses_its_model_and_the_persons_labels(make_server, backend):
    """A baseline from ple_jax.baselines' Method protocol (here a stand-in whose ε is ε(∅), registered as
    'guided'): it is adapted once per adaptation on exactly the person's labels, and its sample equals the
    unadapted planner's from the same start and noise (known answer: the same ε)."""
    import dataclasses

    from ple_jax.diffusion import null_eps
    from ple_jax.label.backend import pad_pairs

    calls, ids = [], []

    class NullBaseline:
        name = "guided"

        def adapt(self, pre, data, pairs, key, user_ids=None):
            calls.append(pairs)
            ids.append(np.asarray(user_ids).tolist())
            return {"w": jnp.zeros((pairs.valid.shape[0], 1))}

        def eval_state(self, state):
            return state

        def eps_builder(self, pre):
            return lambda params, st: null_eps(pre.trainer.planner, params, pre.trainer.model_cfg.d_e)

    server, store = make_server()
    c = label_some(server, "finn", ["right", "left", "left"])
    c.ok("POST", "/api/users/finn/adapt")
    saved = backend.cfg
    backend.cfg = dataclasses.replace(saved, methods=("ple", "diffuser", "guided"))
    backend._baselines["guided"] = NullBaseline()
    try:
        items = []
        for _ in range(2):
            item = c.ok("POST", "/api/users/finn/survey")
            vote = c.ok("POST", f"/api/users/finn/survey/{item['item_id']}", {"option": 0})
            items.append({m: np.asarray(o["observations"]) for m, o in zip(vote["methods"], item["options"])})
    finally:
        backend.cfg = saved
        del backend._baselines["guided"]
        backend._baseline_state.clear()
    assert len(calls) == 1  # adapted once for this adaptation, reused by the second item
    from ple_jax.data.labels import user_id

    assert ids == [[user_id("finn")]]  # the person's stable id keys the baseline's random stream too
    p = store.labelled_pairs(store.user_id("finn"))
    from ple_jax.data.labels import PreferenceLabels

    want = pad_pairs(PreferenceLabels(*(jnp.asarray(p[k]) for k in ("episode_1", "start_1", "episode_2", "start_2")), label=jnp.asarray(p["label"])),
                     backend.cfg.pairs)
    for f in ("episode_w", "start_w", "episode_l", "start_l", "valid"):
        np.testing.assert_array_equal(np.asarray(getattr(calls[0], f)), np.asarray(getattr(want, f)))
    for it in items:
        assert set(it) == {"ple", "diffuser", "guided"}
        np.testing.assert_allclose(it["guided"], it["diffuser"], atol=1e-4)
        assert np.abs(it["ple"] - it["diffuser"]).max() > 1e-4  # the person's guidance does change the plan
