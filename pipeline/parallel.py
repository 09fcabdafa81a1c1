"""Independent per-run work over worker processes, for the stages (the analysis takes a
`mapper` argument and stays free of processes)."""
from __future__ import annotations

import contextlib


@contextlib.contextmanager
def process_map(workers: int, n_tasks: int):
    """Yield a map over `workers` processes (results in input order), or the builtin map for
    one worker or one task. The pool is shut down on leaving, also on an error or interrupt.

    Processes are forked, so the callable and its arguments must be picklable top-level
    objects (no lambdas)."""
    if workers <= 1 or n_tasks <= 1:
        yield map
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(min(workers, n_tasks),
                             mp_context=multiprocessing.get_context("fork")) as pool:
        yield pool.map
