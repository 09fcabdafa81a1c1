"""Where the stages' independent per-run work runs: here, in a local process pool, or on a
dask.distributed cluster. The analysis takes a `mapper` argument (`mapper(fn, tasks)` ->
results in task order, like the builtin map) and stays free of processes; a stage opens an
`Executor` from the `parallel:` block of params.yaml and passes it as that mapper.

    with open_executor(parallel_params(params), scheduler=args.scheduler) as mapper:
        results = list(mapper(task_fn, tasks))

`parallel.scheduler` (or `--scheduler ADDRESS`, or the environment variable AIRCAP_SCHEDULER
that `aircap nightly --scheduler` sets for the stages it runs):

  processes        a pool of `parallel.workers` forked processes on this machine (1: in-process)
  local-cluster    a dask LocalCluster of `parallel.workers` one-thread worker processes
  tcp://HOST:8786  the dask scheduler of a cluster (also tls://, ws://, wss://)

The results are the same whichever runs them (tested byte for byte): the tasks are pure
functions of their arguments and come back in task order. On dask a task whose worker dies
is moved to another worker (up to `allowed_failures` times, then the run fails loudly with
ExecutorError); a task that raises is run again `retries` times, then its exception comes
back to the stage as if it had been raised here. Workers of a remote cluster must run the
same aircap code (checked: a fingerprint of the pipeline package's source, per task) and
see the project directory at the same absolute path (tasks run with it as working
directory, since the stages pass paths relative to it).

Every process that runs per-run work (the stage's own, pool workers, dask workers) runs
BLAS (numpy's and scipy's OpenBLAS) on one thread: the last bits of some results (least-squares
noise floors, fits) depend on the number of BLAS threads, which differs between a stage process
(one per core by default), a dask worker (dask sets one) and machines with other core counts.
One thread everywhere makes the bytes the same; the parallelism is over runs, not inside BLAS.
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import os
from collections import deque
from concurrent.futures import CancelledError
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.errors import AircapError, ParamsError

SCHEDULER_ENV = "AIRCAP_SCHEDULER"
PROCESSES, LOCAL_CLUSTER = "processes", "local-cluster"
_SCHEMES = ("tcp://", "tls://", "ws://", "wss://")
WINDOW_MIN = 32        # dask tasks in flight at least (arguments and results are small)


class ExecutorError(AircapError):
    """The per-run work could not be run: a worker died on it too often, the cluster is
    unreachable or runs other code."""


@dataclass(frozen=True)
class ParallelParams:
    """The `parallel:` block of params.yaml (how per-run work runs; never what it computes)."""

    scheduler: str = PROCESSES
    workers: int = 2
    retries: int = 2
    allowed_failures: int = 3
    connect_timeout_s: float = 30.0

    def check(self, where: str) -> None:
        check_scheduler(self.scheduler, f"{where}.scheduler")
        if not 1 <= self.workers <= 256:
            raise ParamsError(f"{where}.workers = {self.workers} must be in [1, 256]")
        if not 0 <= self.retries <= 100:
            raise ParamsError(f"{where}.retries = {self.retries} must be in [0, 100]")
        if not 0 <= self.allowed_failures <= 100:
            raise ParamsError(f"{where}.allowed_failures = {self.allowed_failures} must be "
                              "in [0, 100]")
        if not self.connect_timeout_s > 0:
            raise ParamsError(f"{where}.connect_timeout_s = {self.connect_timeout_s} must be > 0")


def check_scheduler(value: str, where: str) -> str:
    """`value` if it names a scheduler (processes, local-cluster, tcp://HOST:PORT, ...)."""
    if value in (PROCESSES, LOCAL_CLUSTER) or (value.startswith(_SCHEMES)
                                                and len(value.split("://", 1)[1]) > 0):
        return value
    raise ParamsError(f"{where} = {value!r}: expected {PROCESSES}, {LOCAL_CLUSTER} or a dask "
                      "scheduler address such as tcp://HOST:8786")


def parallel_params(params: dict[str, Any]) -> ParallelParams:
    """ParallelParams from a params.yaml mapping (its `parallel` block). Raises ParamsError."""
    from pipeline.params import block, build

    return build(ParallelParams, block(params, "parallel"), "parallel")


def add_arguments(parser) -> None:
    """The --scheduler option every stage with per-run work takes."""
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="where the per-run work runs: processes, local-cluster or a dask "
                             f"scheduler tcp://HOST:8786 (default: ${SCHEDULER_ENV}, else "
                             "parallel.scheduler of params.yaml)")


def resolve_scheduler(pp: ParallelParams, option: str | None = None) -> str:
    """The scheduler to use: `option` (--scheduler), else $AIRCAP_SCHEDULER, else params."""
    if option:
        return check_scheduler(option, "--scheduler")
    env = os.environ.get(SCHEDULER_ENV, "")
    if env:
        return check_scheduler(env, SCHEDULER_ENV)
    return pp.scheduler


# --------------------------------------------------------------------------- worker side

_BLAS_PINNED = False


def pin_blas_threads() -> None:
    """Run BLAS on one thread in this process from now on (module docstring); idempotent."""
    global _BLAS_PINNED
    if not _BLAS_PINNED:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1, user_api="blas")
        _BLAS_PINNED = True

@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """sha256 of the pipeline package's Python source (paths and contents): a worker whose
    code differs from the client's would compute other results."""
    pkg = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(pkg.rglob("*.py")):
        h.update(str(p.relative_to(pkg)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def _remote_call(fn: Callable, arg: Any, cwd: str, fingerprint: str) -> Any:
    """Run fn(arg) on a dask worker: same code as the client, in the project directory,
    BLAS on one thread."""
    mine = code_fingerprint()
    if mine != fingerprint:
        import socket

        raise ExecutorError(f"dask worker on {socket.gethostname()} runs other aircap code "
                            f"(source fingerprint {mine[:12]}, the client's {fingerprint[:12]}):"
                            " install the same version on every worker")
    if os.getcwd() != cwd:
        try:
            os.chdir(cwd)
        except OSError as exc:
            import socket

            raise ExecutorError(f"dask worker on {socket.gethostname()} cannot enter the "
                                f"project directory {cwd} ({exc.strerror}): the workers need "
                                "it at the same path (a shared file system)") from None
    pin_blas_threads()
    return fn(arg)


# --------------------------------------------------------------------------- client side

class Executor:
    """A mapper over the chosen scheduler, started on first use with more than one task and
    kept for the next calls; closed (pool, client, LocalCluster) when the context ends."""

    def __init__(self, pp: ParallelParams, scheduler: str):
        self.pp, self.scheduler = pp, scheduler
        pin_blas_threads()           # here (serial work, forked pool workers inherit it)
        self._pool = None
        self._client = None
        self._cluster = None
        self._stack = contextlib.ExitStack()

    # -- the mapper
    def __call__(self, fn: Callable, tasks: Iterable) -> Iterator:
        """fn over tasks, results in task order. On the pool or a cluster the tasks start at
        this call (the caller may do other work before it reads the results); serially, as
        they are read."""
        tasks = list(tasks)
        if not tasks:
            return iter(())
        if self.scheduler == PROCESSES:
            if self.pp.workers <= 1 or len(tasks) <= 1:
                return map(fn, tasks)
            return self._pool_map(fn, tasks)
        if self.scheduler == LOCAL_CLUSTER and len(tasks) <= 1:
            return map(fn, tasks)                  # not worth starting a cluster for
        return self._dask_map(fn, tasks)

    def _pool_map(self, fn, tasks) -> Iterator:
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = self._stack.enter_context(ProcessPoolExecutor(
                min(self.pp.workers, len(tasks)), mp_context=multiprocessing.get_context("fork"),
                initializer=pin_blas_threads))
        return self._pool_results(self._pool.map(fn, tasks))   # submitted now, read in order

    @staticmethod
    def _pool_results(results) -> Iterator:
        from concurrent.futures.process import BrokenProcessPool

        try:
            yield from results
        except BrokenProcessPool as exc:
            raise ExecutorError(f"a worker process died ({exc}); the local process pool does "
                                "not retry: use parallel.scheduler local-cluster for that") from None

    def _connect(self):
        if self._client is not None:
            return self._client
        import dask
        from distributed import Client, LocalCluster

        pp = self.pp
        if self.scheduler == LOCAL_CLUSTER:
            import logging

            with dask.config.set({"distributed.scheduler.allowed-failures": pp.allowed_failures}):
                self._cluster = self._stack.enter_context(LocalCluster(
                    n_workers=pp.workers, threads_per_worker=1, processes=True,
                    dashboard_address=None, silence_logs=logging.ERROR))
            target = self._cluster
        else:
            target = self.scheduler
        try:
            self._client = self._stack.enter_context(
                Client(target, timeout=pp.connect_timeout_s, set_as_default=False))
            self._client.wait_for_workers(1, timeout=pp.connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"dask scheduler {self.scheduler}: no scheduler with a worker "
                                f"within {pp.connect_timeout_s:g} s ({exc})") from None
        return self._client

    def _dask_map(self, fn, tasks) -> Iterator:
        client = self._connect()
        cwd, fingerprint = os.getcwd(), code_fingerprint()
        # a window of tasks in flight (not all at once): the scheduler holds a bounded number
        # of task arguments and results, however many runs a night has; wide enough that no
        # worker waits for the next task while a result travels back to here
        window = max(WINDOW_MIN, 4 * sum(client.nthreads().values()))
        todo, pending = iter(enumerate(tasks)), deque()

        def submit_next() -> None:
            for i, arg in todo:
                # everything bound into the callable, so that dask never reads a task's
                # argument as part of its graph
                call = functools.partial(_remote_call, fn, arg, cwd, fingerprint)
                pending.append((i, client.submit(call, pure=False, retries=self.pp.retries)))
                return

        for _ in range(window):
            submit_next()
        return self._dask_results(tasks, pending, submit_next)

    def _dask_results(self, tasks, pending, submit_next) -> Iterator:
        from distributed import KilledWorker

        try:
            while pending:
                i, fut = pending.popleft()
                try:
                    res = fut.result()
                except KilledWorker as exc:
                    raise ExecutorError(
                        f"task {i} of {len(tasks)} killed every dask worker that ran it, as "
                        f"many as the scheduler allows ({exc}); the stage stops") from None
                except CancelledError as exc:          # the scheduler went away, or was reset
                    raise ExecutorError(f"task {i} of {len(tasks)} was cancelled by the dask "
                                        f"scheduler {self.scheduler} ({exc})") from None
                finally:
                    fut.release()
                submit_next()
                yield res
        finally:
            for _, fut in pending:
                fut.cancel()

    def close(self) -> None:
        self._stack.close()


@contextlib.contextmanager
def open_executor(pp: ParallelParams, *, scheduler: str | None = None) -> Iterator[Executor]:
    """The mapper for a stage's per-run work (see the module docstring); nothing is started
    until it is given more than one task. `scheduler`: the --scheduler option, if given."""
    ex = Executor(pp, resolve_scheduler(pp, scheduler))
    try:
        yield ex
    finally:
        ex.close()
