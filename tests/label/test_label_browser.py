"""A real browser: Selenium drives headless Chromium from Debian's packages (/usr/bin/chromium and
/usr/bin/chromedriver; Selenium Manager is kept offline, so no browser or driver is ever downloaded).
A participant opens their personal link, reads the study's instructions, labels pairs by click and keyboard,
pauses and scrubs the playback, takes a label back, writes a criterion, adapts, sees the new trajectories
move and votes in the survey; the experimenter page shows them. A pair labelled in another tab moves the
page on; a page of another origin cannot write a label.

Without Chromium the test skips with the install line, except under CI (env CI set), where it fails:
`make test` installs `chromium chromium-driver` with apt-get when they are missing."""

from __future__ import annotations

import hashlib
import json
import os
import time

import pytest

from ple_jax.label.simulate import HttpClient

CHROMIUM = os.environ.get("PLE_JAX_CHROMIUM", "/usr/bin/chromium")
CHROMEDRIVER = os.environ.get("PLE_JAX_CHROMEDRIVER", "/usr/bin/chromedriver")


def _missing() -> str | None:
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install 'selenium>=4.20,<5')"
    for path in (CHROMIUM, CHROMEDRIVER):
        if not (os.path.isfile(path) and os.access(path, os.X_OK)):
            return f"{path} not found: apt-get install chromium chromium-driver (Debian packages)"
    return None


@pytest.fixture(scope="module")
def downloads(tmp_path_factory):
    return tmp_path_factory.mktemp("downloads")


@pytest.fixture(scope="module")
def browser(downloads):
    reason = _missing()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"browser test cannot run in CI: {reason}")
        pytest.skip(reason)
    os.environ["SE_OFFLINE"] = "true"  # Selenium Manager: never download a browser or driver
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1200,1800"):
        opts.add_argument(a)
    opts.add_experimental_option("prefs", {"download.default_directory": str(downloads), "download.prompt_for_download": False})
    driver = webdriver.Chrome(options=opts, service=Service(CHROMEDRIVER))
    driver.set_script_timeout(30)
    yield driver
    driver.quit()


def wait_for(driver, condition, timeout: float = 240.0, what: str = ""):
    """Poll condition(driver) until truthy (the page's own work — an adaptation — has no fixed duration)."""
    end = time.monotonic() + timeout
    while True:
        try:
            value = condition(driver)
        except Exception:  # element not there yet
            value = None
        if value:
            return value
        if time.monotonic() > end:
            logs = driver.find_element("id", "adapt-status").text if what == "adapt" else ""
            raise AssertionError(f"timed out waiting for {what or condition} {logs}")
        time.sleep(0.1)


INK = """
const c = arguments[0], d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;"""


def open_link(d, server, name: str):
    """The experimenter makes `name`'s link; the browser opens it -> their HttpClient (the same token)."""
    client, doc = server.experimenter.participant(name)
    d.get(doc["link"])
    return client


def pair_drawn(d, frames: int) -> bool:
    return all(d.find_element("id", s).get_attribute("data-frames") == str(frames) and d.find_element("id", s).get_attribute("data-frame") is not None
               for s in ("left", "right"))


def frames_seen(d, canvas: str = "left", n: int = 30) -> set[str]:
    return {d.find_element("id", canvas).get_attribute("data-frame") for _ in range(n) if not time.sleep(0.05)}


INSTRUCTIONS = "Welcome to the study.\n\nPick the motion you prefer; press the middle button when you cannot tell."


def test_label_adapt_and_survey_in_chromium(browser, make_server, backend, downloads):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    server, store = make_server("browser.sqlite", instructions=INSTRUCTIONS)
    d = browser
    open_link(d, server, "grace")
    # the study's instructions come first; the link's token leaves the address bar
    wait_for(d, lambda d: d.find_element(By.ID, "instructions").is_displayed(), 30, "instructions")
    assert [p.text for p in d.find_elements(By.CSS_SELECTOR, "#instructions-text p")] == INSTRUCTIONS.split("\n\n")
    assert not d.find_element(By.ID, "app").is_displayed()
    assert d.execute_script("return location.hash") == "" and "token" not in d.current_url
    assert "pointmass" in d.find_element(By.ID, "info").text
    d.find_element(By.ID, "instructions-done").click()
    wait_for(d, lambda d: pair_drawn(d, backend.segment_length), 30, "first pair drawn")
    assert store.instructions_read(store.user_id("grace"), hashlib.sha256(INSTRUCTIONS.encode()).hexdigest())
    # the pair is drawn and moves: ink on both canvases, the frame index advances
    for side in ("left", "right"):
        assert d.execute_script(INK, d.find_element(By.ID, side)) > 50
    assert len(frames_seen(d)) > 1
    total = backend.cfg.pairs
    assert d.find_element(By.ID, "progress").text == f"0 / {total}"

    # pause: the frame stays; scrub: both sides show the frame the bar says; play: it moves again
    d.find_element(By.ID, "play").click()
    time.sleep(0.2)
    still = frames_seen(d)
    assert len(still) == 1 and d.find_element(By.ID, "play").text.startswith("▶"), still
    scrub = d.find_element(By.ID, "scrub")
    assert scrub.get_attribute("max") == str(backend.segment_length - 1)
    scrub.send_keys(Keys.HOME, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT)
    wait_for(d, lambda d: {d.find_element(By.ID, s).get_attribute("data-frame") for s in ("left", "right")} == {"3"}, 5, "scrubbed to frame 3")
    assert frames_seen(d, "right") == {"3"}
    d.find_element(By.ID, "play").click()
    assert len(frames_seen(d)) > 1

    def labelled(n):  # the label is stored and the next pair is on screen (input waits for it)
        return lambda d: d.find_element(By.ID, "progress").text == f"{n} / {total}" and d.execute_script("return !window.pleState.busy")

    assert not d.find_element(By.ID, "undo").is_enabled()  # nothing to take back yet
    d.find_element(By.ID, "choose-left").click()
    wait_for(d, labelled(1), 20, "label 1 (click)")
    body = d.find_element(By.TAG_NAME, "body")
    body.send_keys(Keys.ARROW_RIGHT)
    wait_for(d, labelled(2), 20, "label 2 (→)")
    body.send_keys(Keys.ARROW_DOWN)
    wait_for(d, labelled(3), 20, "label 3 (↓)")
    d.find_element(By.ID, "choose-left").click()
    wait_for(d, labelled(4), 20, "label 4 (click)")
    # previous pair: label 4 is taken back, its pair is on screen again, and relabelled
    d.find_element(By.ID, "undo").click()
    wait_for(d, labelled(3), 20, "undo")
    assert d.execute_script("return window.pleState.pair.position") == 3
    d.find_element(By.ID, "choose-right").click()
    wait_for(d, labelled(4), 20, "label 4 again (click)")

    d.find_element(By.ID, "criterion").send_keys("Heads east, briskly.")
    d.find_element(By.ID, "save-criterion").click()
    wait_for(d, lambda d: "saved" in d.find_element(By.ID, "criterion-status").text, 20, "criterion")

    d.find_element(By.ID, "adapt").click()
    wait_for(d, lambda d: "adapted on 4 labels" in d.find_element(By.ID, "adapt-status").text, 300, "adapt")
    assert not d.find_element(By.ID, "undo").is_enabled()  # the adaptation used all 4: final
    shown = d.find_elements(By.CSS_SELECTOR, "#generated canvas")
    assert len(shown) == backend.cfg.show
    wait_for(d, lambda d: all(c.get_attribute("data-frame") is not None for c in shown), 10, "generated drawn")
    frames = backend.cfg.chain * (backend.horizon - 1) + 1
    for c in shown:
        assert c.get_attribute("data-frames") == str(frames)
        assert d.execute_script(INK, c) > 50

    d.find_element(By.ID, "survey").click()
    wait_for(d, lambda d: len(d.find_elements(By.CSS_SELECTOR, "#survey-options canvas")) == len(backend.cfg.methods), 120, "survey")
    d.find_elements(By.CSS_SELECTOR, "#survey-options button.vote")[0].click()
    wait_for(d, lambda d: "vote recorded" in d.find_element(By.ID, "survey-status").text, 20, "vote")

    # what the person did is what the database holds
    uid = store.user_id("grace")
    rows = store.read("SELECT p.position, c.choice FROM choices c JOIN pairs p ON p.id = c.pair_id WHERE c.user_id = ? ORDER BY p.position", (uid,))
    assert [(r["position"], r["choice"]) for r in rows] == [(0, "left"), (1, "right"), (2, "tie"), (3, "right")]
    undone = store.read("SELECT p.position, u.choice FROM undone u JOIN pairs p ON p.id = u.pair_id WHERE u.user_id = ?", (uid,))
    assert [(r["position"], r["choice"]) for r in undone] == [(3, "left")]
    assert store.criterion(uid) == "Heads east, briskly."
    assert store.counts()["adaptations"] == 1 and store.counts()["survey_votes"] == 1

    # the participant's page links nowhere else; the experimenter's page (its own link) shows everyone
    assert not d.find_elements(By.CSS_SELECTOR, "a[href*='export'], a[href*='results']")
    d.get(f"{server.url}/experimenter#token={server.token}")
    wait_for(d, lambda d: "grace" in d.find_element(By.ID, "results").text, 30, "results table")
    assert "grace" in d.find_element(By.ID, "participants").text and "4 / " in d.find_element(By.ID, "participants").text
    wait_for(d, lambda d: d.execute_script("return document.getElementById('plot').naturalWidth") > 100, 30, "plot")
    # a new participant's link, made on the page, signs that person in
    d.find_element(By.ID, "new-name").send_keys("henry")
    d.find_element(By.ID, "create").click()
    wait_for(d, lambda d: "henry: http" in d.find_element(By.ID, "new-link").text, 20, "henry's link")
    henrys = d.find_element(By.ID, "new-link").text.split(": ", 1)[1]
    assert HttpClient(server.url, token=henrys.split("#token=")[1]).ok("GET", "/api/me")["user"] == "henry"
    wait_for(d, lambda d: "henry" in d.find_element(By.ID, "participants").text, 20, "henry listed")
    # adapt on grace's behalf
    row = next(r for r in d.find_elements(By.CSS_SELECTOR, "#participants tbody tr") if r.text.startswith("grace"))
    row.find_element(By.TAG_NAME, "button").click()
    wait_for(d, lambda d: store.counts()["adaptations"] == 2 and "grace: adapted on 4 labels" in d.find_element(By.ID, "create-status").text, 120, "adapt for grace")
    # the whole study, downloaded by the page
    d.find_element(By.ID, "export-study").click()
    wait_for(d, lambda d: (downloads / "study.json").is_file() and (downloads / "study.json").stat().st_size > 0, 30, "study.json")
    study = json.loads((downloads / "study.json").read_text())
    assert study["format"] == "ple_jax.label_study/1" and set(study["participants"]) == {"grace", "henry"}
    assert [a["n_labels"] for a in study["participants"]["grace"]["adaptations"]] == [4, 4]
    d.execute_script("sessionStorage.clear()")


def test_a_pair_labelled_in_another_tab_moves_the_page_on(browser, make_server, backend):
    """The page labels a pair that another tab (the same link) has labelled meanwhile: the answer is 409, and
    the page shows the next pair instead of staying stuck on the labelled one."""
    from selenium.webdriver.common.by import By

    server, store = make_server("tabs.sqlite")
    d = browser
    other_tab = open_link(d, server, "hana")
    wait_for(d, lambda d: pair_drawn(d, backend.segment_length), 30, "first pair drawn")
    shown = d.execute_script("return window.pleState.pair")
    assert shown["position"] == 0
    other_tab.ok("POST", "/api/users/hana/labels", {"pair_id": shown["pair_id"], "choice": "right"})
    d.find_element(By.ID, "choose-left").click()
    total = backend.cfg.pairs
    wait_for(d, lambda d: d.execute_script("return window.pleState.pair && window.pleState.pair.position") == 1
             and d.find_element(By.ID, "progress").text == f"1 / {total}", 20, "the next pair after a 409")
    assert "already labelled" in d.find_element(By.ID, "label-status").text
    d.find_element(By.ID, "choose-left").click()
    wait_for(d, lambda d: d.find_element(By.ID, "progress").text == f"2 / {total}", 20, "label the next pair")
    rows = store.read("SELECT p.position, c.choice FROM choices c JOIN pairs p ON p.id = c.pair_id ORDER BY p.position")
    assert [(r["position"], r["choice"]) for r in rows] == [(0, "right"), (1, "left")]  # the other tab's label stands
    # without a link, or with a revoked one, the page asks for the link and shows no pair
    d.execute_script("sessionStorage.clear()")
    for url in (server.url + "/", server.url + "/#token=" + "x" * 43):
        d.get(url)
        wait_for(d, lambda d: d.find_element(By.ID, "nolink").is_displayed(), 20, f"ask for the link ({url[-10:]})")
        assert not d.find_element(By.ID, "app").is_displayed()
    d.execute_script("sessionStorage.clear()")


ATTACK = """<!doctype html><title>attacker</title><script>
const target = "{target}", body = JSON.stringify({{pair_id: {pair_id}, choice: "left"}});
Promise.allSettled([
  fetch(target, {{method: "POST", mode: "no-cors", headers: {{"Content-Type": "text/plain"}}, body}}),
  fetch(target, {{method: "POST", mode: "no-cors", headers: {{"Content-Type": "application/json"}}, body}}),  // dropped by no-cors
  fetch(target, {{method: "POST", headers: {{"Content-Type": "application/json"}}, body}}),  // preflight: no CORS answer
]).then(() => {{ navigator.sendBeacon(target, new Blob([body], {{type: "text/plain"}})); document.title = "sent"; }});
</script>"""


def test_a_page_of_another_origin_cannot_write_labels(browser, make_server, backend):
    """Cross-site request forgery in a real browser: a page served from another local port POSTs a label
    (`no-cors` fetch of text/plain, a beacon, a CORS fetch of JSON) to the app. Against `--auth none` (no
    token to steal: only the Origin and Content-Type checks stand in the way) the requests reach the server,
    which refuses every one, and no label is stored."""
    import http.server
    import threading

    from selenium.webdriver.common.by import By

    server, store = make_server("csrf.sqlite", auth="none")
    seen = []
    app = server._server.app
    inner = app.wsgi_app

    def logging_app(environ, start_response):  # what reached the server, and its answer
        def start(status, headers, exc_info=None):
            seen.append((environ["REQUEST_METHOD"], environ["PATH_INFO"], environ.get("HTTP_ORIGIN"), int(status.split()[0])))
            return start_response(status, headers, exc_info)
        return inner(environ, start)

    app.wsgi_app = logging_app
    c = HttpClient(server.url)
    c.ok("POST", "/api/users", {"name": "ivy"})
    pair = c.ok("GET", "/api/users/ivy/next")["pair_id"]
    page = ATTACK.format(target=f"{server.url}/api/users/ivy/labels", pair_id=pair).encode()

    class Attacker(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *args):
            pass

    evil = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Attacker)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    evil_origin = f"http://127.0.0.1:{evil.server_port}"
    try:
        d = browser
        d.get(evil_origin + "/")
        wait_for(d, lambda d: d.title == "sent", 20, "the attacker's requests")
        wait_for(d, lambda d: sum(1 for m, p, o, _ in seen if m == "POST" and o == evil_origin) >= 3, 10, "the forged POSTs to arrive")
    finally:
        evil.shutdown()
        evil.server_close()
    forged = [(m, st) for m, p, o, st in seen if o == evil_origin]
    print(f"\nforged requests that reached the server and their answers: {forged}")
    assert all(st in (403, 415) for m, st in forged if m == "POST"), forged
    assert store.counts()["choices"] == 0
    # the app's own page still labels through the same checks (Origin = its own)
    d.get(server.url + "/")
    d.find_element(By.ID, "name").send_keys("ivy")
    d.find_element(By.ID, "start").click()
    wait_for(d, lambda d: pair_drawn(d, backend.segment_length), 30, "the app's own page")
    d.find_element(By.ID, "choose-left").click()
    wait_for(d, lambda d: store.counts()["choices"] == 1, 20, "a same-origin label")
