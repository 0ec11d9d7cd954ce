"""Executors run independent jobs and hand results back as each finishes.

One small interface, :meth:`run`, taking a function and a list of argument
tuples and yielding ``(index, result)`` pairs in completion order (dynamic
load balancing: a long job does not hold back the others). Results depend
only on the job's arguments, never on which worker ran it or when.

- :class:`SerialExecutor`: in this process, one job after another (default).
- :class:`ProcessExecutor`: a local process pool; torch runs one thread per
  worker; a worker that dies has its job re-run on a fresh pool.
- :class:`RayExecutor`: Ray tasks (the ``ray`` extra), local or on a cluster;
  finished jobs are taken with ``ray.wait`` as they come; Ray re-runs a job
  whose worker or node was lost.

A job that raises stops the run with a :class:`JobError` naming the job.
"""

from __future__ import annotations

import concurrent.futures as futures
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

from eant_torch.checks import check_int


class JobError(RuntimeError):
    """A job raised; ``index`` is its place in the submitted list."""

    def __init__(self, index: int, error: BaseException):
        self.index, self.error = index, error
        super().__init__(f"job {index} failed: {type(error).__name__}: {error}")


class Executor(Protocol):
    """Runs independent jobs, handing back ``(index, result)`` pairs as each finishes."""

    workers: int  # jobs that run at the same time
    in_process: bool  # jobs run in this process (they may call back, e.g. to report progress)

    def run(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> Iterator[tuple[int, Any]]: ...

    def close(self) -> None: ...


class _Executor:
    workers = 1
    in_process = False

    def close(self) -> None:
        """Release the workers (idempotent)."""

    def __enter__(self) -> _Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SerialExecutor(_Executor):
    """Runs jobs one after another in this process (the default; what tests use)."""

    in_process = True  # jobs may report progress through callbacks

    def run(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        for index, args in enumerate(jobs):
            try:
                result = fn(*args)
            except Exception as error:
                raise JobError(index, error) from error
            yield index, result


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def _init_pool_worker() -> None:
    """A pool worker: one torch thread, and Ctrl-C left to the run (which stops the pool) instead of
    each worker printing its own traceback."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _init_worker()


def _worker_context() -> multiprocessing.context.BaseContext:
    """``forkserver`` with torch preloaded where available (POSIX), else ``spawn``."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["torch", "numpy"])
    return context


class ProcessExecutor(_Executor):
    """A local pool of ``workers`` processes (default: the number of cores).

    Workers are forked from a forkserver that has imported torch once
    (where the platform has one, else started with ``spawn``): both are safe
    with torch's thread pools, and a new pool (or a replaced worker) starts in
    a fraction of a second instead of re-importing torch. They are kept for
    the whole run. If a worker dies mid-job (killed, out of memory),
    the pool is rebuilt and the unfinished jobs are submitted again, up to
    ``max_restarts`` times per :meth:`run`.
    """

    def __init__(self, *, workers: int | None = None, max_restarts: int = 3):
        self.workers = check_int("workers", workers, 1, none_ok=True) or os.cpu_count() or 1
        self.max_restarts = check_int("max_restarts", max_restarts, 0)
        self._pool: futures.ProcessPoolExecutor | None = None

    def _ensure_pool(self) -> futures.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = futures.ProcessPoolExecutor(
                max_workers=self.workers, mp_context=_worker_context(), initializer=_init_pool_worker)
        return self._pool

    def worker_pids(self) -> list[int]:
        """Process ids of the live workers (for monitoring and fault tests)."""
        pool = self._pool
        return [] if pool is None else [p.pid for p in getattr(pool, "_processes", {}).values() if p.is_alive()]

    def run(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        remaining = set(range(len(jobs)))
        restarts = 0
        while remaining:
            pool = self._ensure_pool()
            try:  # submit raises too where a worker died since the last run
                pending = {pool.submit(fn, *jobs[i]): i for i in sorted(remaining)}
                for future in futures.as_completed(pending):
                    index = pending[future]
                    try:
                        result = future.result()
                    except futures.process.BrokenProcessPool:
                        raise
                    except Exception as error:
                        raise JobError(index, error) from error
                    remaining.discard(index)
                    yield index, result
            except KeyboardInterrupt:  # Ctrl-C: the workers' jobs are abandoned, not waited for
                self._terminate_pool()
                raise
            except futures.process.BrokenProcessPool:
                self._discard_pool()
                restarts += 1
                if restarts > self.max_restarts:
                    raise RuntimeError(f"worker processes died {restarts} times; giving up") from None

    def _discard_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def _terminate_pool(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _call(fn: Callable[..., Any], args: tuple) -> Any:
    _init_worker()
    return fn(*args)


class RayExecutor(_Executor):
    """Ray tasks, one per job, consumed with ``ray.wait`` as they finish.

    ``address``: empty to start a local Ray (``workers`` CPUs), ``"auto"`` or
    ``"ray://host:port"`` to join an existing cluster. Ray re-runs a task whose
    worker process or node died (``max_retries``); tasks are shipped small
    (task objects pickle as their constructor arguments and are rebuilt once
    per worker, see :mod:`eant_torch.tasks.base`).
    """

    def __init__(self, *, address: str = "", workers: int | None = None, max_retries: int = 3):
        try:
            import ray
        except ImportError:
            raise ValueError("executor=ray needs the ray extra: pip install 'eant-torch[ray]'") from None
        check_int("workers", workers, 1, none_ok=True)
        self._ray = ray
        self._started_here = not ray.is_initialized()
        if self._started_here:
            options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address:
                ray.init(address=address, **options)
            else:
                ray.init(num_cpus=workers or os.cpu_count(), **options)
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remote = ray.remote(num_cpus=1, max_retries=max_retries)(_call)

    def run(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        ray = self._ray
        refs = {self._remote.remote(fn, args): i for i, args in enumerate(jobs)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    index = refs[ref]
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as error:
                        cause = error.cause if isinstance(error.cause, BaseException) else error
                        raise JobError(index, cause) from None
                    yield index, result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        if self._started_here and self._ray.is_initialized():
            self._ray.shutdown()
            self._started_here = False
