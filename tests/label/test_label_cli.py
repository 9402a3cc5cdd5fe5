"""`ple-jax label` starts from the command line on loopback and stops cleanly; bad arguments are one
`error:` line and exit status 2, before any work."""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
import urllib.request

from ple_jax.cli import main


def test_label_serves_on_loopback_and_stops_on_ctrl_c(toy_files, backend, tmp_path):
    import jax

    dataset, run = toy_files
    # the session's compile cache (tests/conftest.py) already holds what the backend fixture compiled
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(jax.config.jax_compilation_cache_dir or ""),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5")
    db = tmp_path / "cli.sqlite"
    # Ctrl-C as in a terminal, even when the suite runs as a background job (`make test &` ignores SIGINT in
    # every child); SIGUSR1 makes the server print every thread's stack, so a shutdown that hangs says where.
    boot = ("import faulthandler, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "faulthandler.register(signal.SIGUSR1); from ple_jax.cli import main; sys.exit(main())")
    links = tmp_path / "links.tsv"
    instructions = tmp_path / "instructions.txt"
    instructions.write_text("Welcome.\n\nPick the better one.\n")
    cmd = [sys.executable, "-c", boot, "label", "--dataset", str(dataset), "--checkpoint", str(run), "--db", str(db), "--port", "0",
           "--pairs", str(backend.cfg.pairs), "--no-warmup", "--participants", "alice", "bob", "--links", str(links),
           "--segment-length", "16", "--instructions", str(instructions)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines = []
    try:
        url = None
        end = time.monotonic() + 300
        while url is None and time.monotonic() < end:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r"open (http://127\.0\.0\.1:\d+)/", line)
            url = m.group(1) if m else None
        assert url, "".join(lines)
        out = "".join(lines)
        info = json.loads(urllib.request.urlopen(url + "/api/info", timeout=30).read())
        assert info["task"] == "pointmass" and info["pairs"] == backend.cfg.pairs and info["horizon"] == 8
        assert info["auth"] == "tokens" and "users" not in info  # no one's name without the experimenter token
        assert info["segment_length"] == 16 and info["instructions"] is True

        def get(path, token):
            req = urllib.request.Request(url + path, headers={"Authorization": f"Bearer {token}"})
            return json.loads(urllib.request.urlopen(req, timeout=30).read())

        # the links printed for --participants sign in as that person, the experimenter link as the experimenter
        printed = dict(re.findall(r"participant (\w+): http://127\.0\.0\.1:\d+/#token=([\w-]+)", out))
        assert set(printed) == {"alice", "bob"} and printed["alice"] != printed["bob"], out
        assert get("/api/me", printed["alice"])["user"] == "alice" and get("/api/me", printed["bob"])["user"] == "bob"
        assert get("/api/instructions", printed["alice"])["text"] == "Welcome.\n\nPick the better one."
        assert len(get("/api/users/bob/next", printed["bob"])["left"]["segments"]) == 16
        assert {l.split("\t")[0]: l.split("#token=")[1] for l in links.read_text().splitlines()} == printed
        assert links.stat().st_mode & 0o077 == 0  # readable by the experimenter only
        experimenter = re.search(r"experimenter page .*: (http://\S+)/experimenter#token=([\w-]+)", out).group(2)
        assert get("/api/me", experimenter)["role"] == "experimenter"
        assert get("/api/info", experimenter)["users"] == ["alice", "bob"]
        page = urllib.request.urlopen(url + "/", timeout=30).read().decode()
        assert 'id="choose-left"' in page and "/static/app.js" in page
        assert b"class Animation" in urllib.request.urlopen(url + "/static/app.js", timeout=30).read()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)
            time.sleep(2)
            proc.kill()
            out = "still running 120 s after Ctrl-C; its threads:\n" + proc.communicate()[0]
    assert proc.returncode == 0, "".join(lines) + out
    assert db.is_file()
    stored = {r[0] for r in sqlite3.connect(db).execute("SELECT hash FROM tokens")}
    assert stored == {hashlib.sha256(t.encode()).hexdigest() for t in printed.values()}  # hashes only


def test_bad_arguments_are_one_error_line(toy_files, tmp_path, capsys):
    dataset, run = toy_files
    cases = [
        (["label", "--dataset", str(tmp_path / "none.hdf5"), "--checkpoint", str(run)], "none.hdf5: dataset file not found"),
        (["label", "--dataset", str(dataset), "--checkpoint", str(tmp_path / "norun")], "norun"),
        (["label", "--dataset", str(dataset), "--checkpoint", str(run), "--pairs", "0"], "pairs must be > 0"),
        (["label", "--dataset", str(dataset), "--checkpoint", str(run), "--port", "70000"], "--port must be in [0, 65535]"),
        (["label", "--dataset", str(dataset), "--checkpoint", str(run), "--task", "walker2d"], "not walker2d's"),
        (["label", "--dataset", str(dataset), "--checkpoint", str(run), "--segment-length", "4"], "segment_length 4 is shorter than the planner's horizon 8"),
        (["label", "--dataset", str(dataset), "--checkpoint", str(run), "--segment-length", "400"], "no episode is longer than the segment length 400"),
        (["label", "--dataset", str(dataset), "--checkpoint", str(run), "--auth", "none", "--host", "0.0.0.0"], "--auth none lets anyone act as anyone"),
        (["label", "--dataset", str(dataset), "--checkpoint", str(run), "--instructions", str(tmp_path / "none.txt")], "none.txt: instructions file not found"),
        (["label", "--dataset", str(dataset), "--checkpoint", str(run), "--participants", "ok", "bad\nname"], "participant names ['bad\\nname']"),
        (["label-export", "--db", str(tmp_path / "none.sqlite"), "--out", str(tmp_path / "l.json")], "none.sqlite: labels database not found"),
        (["label-simulate", "--out", str(tmp_path / "s.json")], "pass --url of a running `ple-jax label`"),
    ]
    for argv, words in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and words in err[0], (argv, err)
    assert not (tmp_path / "l.json").exists() and not (tmp_path / "s.json").exists()
    print(f"\n{len(cases)} bad command lines, each one error line, exit 2")
