"""One progress reporter for every long loop, and one chunked host loop for every trainer.

Pretraining, adaptation, the baselines' training, PT relabelling, evaluation, sampling, dataset builds and
MAP-Elites all show the same kind of bar (tqdm on stderr, the terminal's width), and every command's `--no-progress`
turns it off. The trainers (pretraining, adaptation, the baselines, MAP-Elites, SAC behaviour policies) run their
chunks through `host_loop`: metrics to the host, the bar, a time budget, an early stop and a per-chunk hook in one place.

    bar = progress_bar(n_steps, "pretrain", "step", enabled=progress, initial=start)
    bar.update(k); bar.set_postfix(loss=f"{loss:.4f}"); bar.close()
    for batch in progress_iter(chunks, "sample", "call", enabled=progress): ...
    end = host_loop(chunk, state, n_chunks, progress_bar(...), units_per_chunk=k, after_chunk=save)
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Iterable, TypeVar

import numpy as np
from tqdm.auto import tqdm

T = TypeVar("T")


def progress_bar(total: int, desc: str, unit: str, enabled: bool = True, initial: int = 0, **options) -> tqdm:
    """A bar over `total` units (options: any other tqdm keyword, e.g. unit_scale, mininterval)."""
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True, **options)


def progress_iter(iterable: Iterable[T], desc: str, unit: str, enabled: bool = True) -> Iterable[T]:
    """The items of `iterable`, with a bar."""
    return tqdm(iterable, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True)


@dataclasses.dataclass
class LoopEnd:
    """What `host_loop` ran: the last state, every chunk's metrics on the host (in order), each chunk's wall seconds,
    and whether the time budget ended it (then the caller says so and may save a checkpoint)."""

    state: Any
    metrics: list[dict[str, np.ndarray]]
    chunk_s: list[float]
    out_of_time: bool


def host_loop(
    chunk: Callable[[Any], tuple[Any, dict]],
    state: Any,
    n_chunks: int,
    bar: tqdm,
    *,
    units_per_chunk: int = 1,
    position: Callable[[Any], int] | None = None,
    postfix: Callable[[dict[str, np.ndarray]], dict[str, str]] | None = None,
    after_chunk: Callable[[int, Any, dict[str, np.ndarray], bool], None] | None = None,
    time_budget_s: float | None = None,
    started: float | None = None,
    stop_after: int | None = None,
    fetch: Callable[[dict], dict] | None = None,
    close_bar: bool = True,
    budget_before_chunk: bool = False,
) -> LoopEnd:
    """The one chunked host loop of every trainer (pretraining, adaptation, the baselines, MAP-Elites, SAC): call
    `chunk(state) -> (state, metrics)` `n_chunks` times, bring each chunk's metrics to the host (which waits for it),
    advance `bar` by `units_per_chunk` (or to `position(state)`, e.g. the state's own step counter when resuming),
    show `postfix(metrics)`, then `after_chunk(i, state, metrics, out_of_time)` (logging, checkpoints, checks that
    raise). Stops early after `stop_after` chunks (tests simulating an interrupted run) or at the first chunk boundary
    past `time_budget_s` wall seconds counted from `started` (default: the call). `fetch(metrics)`: how metrics reach
    the host (default np.asarray per leaf; adaptation gathers arrays spread over processes). Closes `bar` unless
    `close_bar` is False (a bar shared by several loops). budget_before_chunk: stop *before* a chunk that would end
    past the budget (elapsed + the fastest chunk so far; the first chunk always runs) rather than after the first
    chunk past it — for a lease that kills the process at its end. Not jittable."""
    started = time.perf_counter() if started is None else started
    history, times, out_of_time = [], [], False
    try:
        for i in range(n_chunks):
            if stop_after is not None and i >= stop_after:
                break
            if budget_before_chunk and time_budget_s is not None and times and time.perf_counter() - started + min(times) > time_budget_s:
                out_of_time = True
                break
            t0 = time.perf_counter()
            state, metrics = chunk(state)
            metrics = {k: np.asarray(v) for k, v in metrics.items()} if fetch is None else fetch(metrics)  # waits for the chunk
            times.append(time.perf_counter() - t0)
            history.append(metrics)
            bar.update(units_per_chunk if position is None else position(state) - bar.n)
            if postfix is not None:
                bar.set_postfix(postfix(metrics))
            out_of_time = (not budget_before_chunk and time_budget_s is not None and time.perf_counter() - started > time_budget_s
                           and i < n_chunks - 1)
            if after_chunk is not None:
                after_chunk(i, state, metrics, out_of_time)
            if out_of_time:
                break
    finally:
        if close_bar:
            bar.close()
    return LoopEnd(state, history, times, out_of_time)
