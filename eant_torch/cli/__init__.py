"""Command-line tools over saved networks and runs: ``python -m eant_torch.cli.<tool>`` for
``evaluate``, ``baselines``, ``report``, ``prune`` and ``reoptimise``.

Every tool checks its arguments before it starts work and reports a bad one
as one line, ``error: ...``, with exit code 2 (:class:`ArgumentParser` for
the command line's syntax and ranges, the tools themselves for files and
tasks); a file it cannot write is one line too, with exit code 1.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any, NoReturn


class ArgumentParser(argparse.ArgumentParser):
    """``argparse`` whose usage errors are one line, ``error: ...`` (exit code 2), as the tools' other errors."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def integer(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[minimum, maximum]``."""
    expected = f"an integer >= {minimum:,}" if maximum is None else f"an integer in [{minimum:,}, {maximum:,}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {expected}, got {text!r}") from None
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"must be {expected}, got {value:,}")
        return value

    parse.__name__ = "integer"
    return parse


def number(*, low: float = -math.inf, high: float = math.inf, low_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number from ``low`` (excluded where ``low_open``) to ``high``."""
    expected = f"a finite number {'>' if low_open else '>='} {low:g}" if high == math.inf else \
        f"a number in {'(' if low_open else '['}{low:g}, {high:g}]"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {expected}, got {text!r}") from None
        if not (math.isfinite(value) and (value > low if low_open else value >= low) and value <= high):
            raise argparse.ArgumentTypeError(f"must be {expected}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


def check_fits(genome: Any, task: Any, task_name: str) -> None:
    """Refuse a genome whose inputs and outputs are not the task's (a 3 DOF network on a 6 DOF task)."""
    if (genome.n_inputs, genome.n_outputs) != (task.n_inputs, task.n_outputs):
        raise ValueError(f"the genome has {genome.n_inputs} inputs and {genome.n_outputs} outputs; task "
                         f"{task_name!r} needs {task.n_inputs} and {task.n_outputs}")


def fail(error: BaseException, code: int = 2) -> int:
    """Print ``error: <the error's first line>`` on stderr (a Hydra error appends its search path); ``code``."""
    import sys

    lines = [line for line in str(error).splitlines() if line.strip()] or [type(error).__name__]
    print(f"error: {lines[0]}", file=sys.stderr)
    return code
