"""One progress reporter for every long loop: pretraining, adaptation, the baselines' training, PT relabelling,
evaluation, sampling, dataset builds and MAP-Elites all show the same kind of bar (tqdm on stderr, the terminal's
width), and every command's `--no-progress` turns it off.

    bar = progress_bar(n_steps, "pretrain", "step", enabled=progress, initial=start)
    bar.update(k); bar.set_postfix(loss=f"{loss:.4f}"); bar.close()
    for batch in progress_iter(chunks, "sample", "call", enabled=progress): ...
"""

from __future__ import annotations

from typing import Iterable, TypeVar

from tqdm.auto import tqdm

T = TypeVar("T")


def progress_bar(total: int, desc: str, unit: str, enabled: bool = True, initial: int = 0, **options) -> tqdm:
    """A bar over `total` units (options: any other tqdm keyword, e.g. unit_scale, mininterval)."""
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True, **options)


def progress_iter(iterable: Iterable[T], desc: str, unit: str, enabled: bool = True) -> Iterable[T]:
    """The items of `iterable`, with a bar."""
    return tqdm(iterable, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True)
