"""Executors run independent jobs and hand results back as each finishes.

One small interface, :meth:`Executor.run`, taking a function and a list of
argument tuples and yielding ``(index, result)`` pairs in completion order
(dynamic load balancing: a long job does not hold back the others). Results
depend only on the job's arguments, never on which worker ran it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any


class SerialExecutor:
    """Runs jobs one after another in this process (the default; what tests use)."""

    def __init__(self) -> None:
        self.workers = 1

    def run(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        for index, args in enumerate(jobs):
            yield index, fn(*args)

    def close(self) -> None:
        """Nothing to release."""

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
