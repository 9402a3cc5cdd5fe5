"""Load: 20 concurrent clients label on loopback for a bounded time; every acknowledged label is stored
(count in = count stored), checked through a fresh connection after the server has stopped."""

from __future__ import annotations

import sqlite3
import threading
import time

from ple_jax.label.simulate import HttpClient

CLIENTS = 20
SECONDS = 10.0


def test_twenty_clients_for_ten_seconds_keep_every_label(make_server):
    server, store = make_server("load.sqlite")
    stop = time.monotonic() + SECONDS
    acked = [0] * CLIENTS
    refused = [0] * CLIENTS
    errors: list[str] = []

    def client(i: int) -> None:
        exp = HttpClient(server.url, timeout=60, token=server.token)
        n = 0
        try:
            while time.monotonic() < stop:
                name = f"c{i}-{n}"  # a new person whenever one has labelled all their pairs
                c, _ = exp.participant(name)
                while time.monotonic() < stop:
                    p = c.ok("GET", f"/api/users/{name}/next")
                    if p["done"]:
                        break
                    choice = ("left", "right", "tie")[p["position"] % 3]
                    status, _ = c.post(f"/api/users/{name}/labels", {"pair_id": p["pair_id"], "choice": choice})
                    if status == 200:
                        acked[i] += 1
                    else:
                        refused[i] += 1
                    if p["position"] % 5 == 0:  # replay: must be refused and not stored twice
                        status, _ = c.post(f"/api/users/{name}/labels", {"pair_id": p["pair_id"], "choice": "left"})
                        refused[i] += int(status == 409)
                        assert status == 409
                n += 1
        except Exception as e:  # reported below; a thread's exception would otherwise vanish
            errors.append(f"client {i}: {type(e).__name__}: {e}")

    threads = [threading.Thread(target=client, args=(i,)) for i in range(CLIENTS)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=SECONDS + 120)
    wall = time.monotonic() - t0
    server.stop()
    store.close()
    with sqlite3.connect(store.path) as fresh:
        stored = fresh.execute("SELECT COUNT(*) FROM choices").fetchone()[0]
        users = fresh.execute("SELECT COUNT(*) FROM users").fetchone()[0]
        dup = fresh.execute("SELECT COUNT(*) - COUNT(DISTINCT pair_id) FROM choices").fetchone()[0]
        mismatched = fresh.execute(
            "SELECT COUNT(*) FROM choices c JOIN pairs p ON p.id = c.pair_id WHERE c.choice != "
            "CASE p.position % 3 WHEN 0 THEN 'left' WHEN 1 THEN 'right' ELSE 'tie' END"
        ).fetchone()[0]
    print(f"\nload: {CLIENTS} clients, {wall:.1f} s: {sum(acked)} labels acknowledged (in), {stored} stored, "
          f"{sum(refused)} replays refused, {users} people")
    assert not errors, errors[:3]
    assert sum(acked) > 0
    assert stored == sum(acked)
    assert dup == 0 and mismatched == 0
    assert sum(refused) > 0  # every replay was refused (position 0 of each person is replayed)
