"""Independent per-item work (images, captures) spread over the machine's cores."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor

MAX_WORKERS = 8


def map_in_workers(
    fn: Callable,
    items: list,
    *,
    min_items: int = 2,
    chunks_per_worker: int = 8,
    initializer: Callable | None = None,
    initargs: tuple = (),
) -> Iterator:
    """fn over items, results in item order, in spawned worker processes (one per
    core, at most MAX_WORKERS); in this process when one core or fewer than
    min_items. ``initializer(*initargs)`` runs once in each worker to build the
    state fn needs, which the caller has already built in this process. fn must
    be a module-level function; results must not depend on the process (each
    item seeds its own noise)."""
    workers = min(os.cpu_count() or 1, MAX_WORKERS, len(items))
    if workers < 2 or len(items) < min_items:
        yield from map(fn, items)
        return
    chunk = max(1, len(items) // (chunks_per_worker * workers))
    with ProcessPoolExecutor(
        workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=initializer,
        initargs=initargs,
    ) as pool:
        try:
            yield from pool.map(fn, items, chunksize=chunk)
        finally:
            pool.shutdown(cancel_futures=True)
