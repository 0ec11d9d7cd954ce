"""The result of one optimisation run: a genome with the fitness its weights earned."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from eant_torch.genome import Genome


@dataclass(frozen=True)
class RunResult:
    """A genome and its (train) fitness, as one exploitation run left it; higher is better.

    ``fevals`` counts the fitness evaluations the run spent (one per candidate
    weight vector evaluated); ``solved``: the run's genome solves the task
    (tasks that can be solved), found at the job's ``fevals_at_solve``-th
    evaluation; ``stats`` is a flat, JSON-serialisable summary from the
    optimiser (e.g. ``generations``, ``sigma``, ``stop``, ``improvement``).
    """

    genome: Genome
    fitness: float
    fevals: int = 0
    stats: Mapping[str, Any] = field(default_factory=dict)
    solved: bool = False
    fevals_at_solve: int | None = None  # the job's evaluations up to and including the solving one
