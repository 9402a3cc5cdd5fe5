"""ple_jax.progress.host_loop: the one chunked host loop every trainer runs (pretraining, adaptation, baselines,
MAP-Elites) — its early stops, time budget, metrics history and bar."""

import io
import time

import jax.numpy as jnp
import numpy as np

from ple_jax.progress import host_loop, progress_bar


def _count(state):
    """A chunk that adds 1 and reports the new value as a metric."""
    return state + 1, {"loss": jnp.asarray([float(state + 1)])}


def test_runs_every_chunk_and_keeps_metrics_in_order():
    seen = []
    end = host_loop(_count, 0, 5, progress_bar(5, "t", "chunk", enabled=False),
                    after_chunk=lambda i, s, m, late: seen.append((i, s, float(m["loss"][0]), late)))
    assert end.state == 5 and not end.out_of_time
    assert [float(m["loss"][0]) for m in end.metrics] == [1, 2, 3, 4, 5]
    assert all(isinstance(m["loss"], np.ndarray) for m in end.metrics)  # on the host
    assert seen == [(i, i + 1, i + 1.0, False) for i in range(5)] and len(end.chunk_s) == 5


def test_stop_after_ends_early_without_the_time_budget_flag():
    end = host_loop(_count, 0, 10, progress_bar(10, "t", "chunk", enabled=False), stop_after=3)
    assert end.state == 3 and len(end.metrics) == 3 and not end.out_of_time


def test_time_budget_stops_at_the_first_chunk_boundary_and_tells_the_hook():
    flags = []
    end = host_loop(_count, 0, 10, progress_bar(10, "t", "chunk", enabled=False), time_budget_s=1.0,
                    started=time.perf_counter() - 5.0, after_chunk=lambda i, s, m, late: flags.append(late))
    assert end.state == 1 and end.out_of_time and flags == [True]
    # the last chunk is never "out of time": the run is complete there
    end = host_loop(_count, 0, 1, progress_bar(1, "t", "chunk", enabled=False), time_budget_s=1.0, started=time.perf_counter() - 5.0)
    assert end.state == 1 and not end.out_of_time


def test_bar_advances_by_units_or_to_the_state_position_and_closes():
    bar = progress_bar(12, "t", "step", file=io.StringIO())  # a disabled bar counts nothing
    host_loop(_count, 0, 3, bar, units_per_chunk=4, close_bar=False)
    assert bar.n == 12
    bar = progress_bar(100, "t", "step", initial=40, file=io.StringIO())
    end = host_loop(_count, 40, 2, bar, position=lambda s: s)  # resumed at 40: the bar follows the state's counter
    assert bar.n == 42 and end.state == 42 and bar.disable  # closed


def test_budget_before_chunk_stops_before_a_chunk_that_would_overrun(monkeypatch):
    clock = [0.0]  # a fake clock: every chunk takes one second
    monkeypatch.setattr("ple_jax.progress.time.perf_counter", lambda: clock[0])

    def chunk(s):
        clock[0] += 1.0
        return s + 1, {"loss": jnp.asarray([0.0])}

    # a 2.5 s budget: after two chunks (2 s) a third would end at 3 s, so it does not run
    end = host_loop(chunk, 0, 10, progress_bar(10, "t", "chunk", enabled=False), time_budget_s=2.5, started=0.0, budget_before_chunk=True)
    assert end.state == 2 and end.out_of_time and end.chunk_s == [1.0, 1.0]
    # the first chunk always runs, even with the budget already spent
    clock[0] = 0.0
    end = host_loop(chunk, 0, 10, progress_bar(10, "t", "chunk", enabled=False), time_budget_s=1e-6, started=0.0, budget_before_chunk=True)
    assert end.state == 1 and end.out_of_time
