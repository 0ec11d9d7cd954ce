"""Successive halving: a generation's exploitation budget goes to its most promising offspring.

Without it, every offspring's exploitation runs to its own stop criteria, and
most of a servo run's evaluations go to structures that end no better than
their parent (docs/results/search/budget_eant_plus.md). With it, every
offspring first gets ``rung`` CMA-ES generations; the best ``1/eta`` of those
still going continue to ``rung * eta`` generations, the best ``1/eta`` of
those to ``rung * eta^2``, and so on until one is left, which runs to its stop
criteria (Jamieson & Talwalkar 2016, with a generation's offspring as the
arms). The others end with their best so far (stop ``"halved"``) and become
members like any other result. A rung in which a run solved the task, or
after which the run's budget is spent, is the last (the exploitations still
going end with ``"solved_by_other_job"`` or ``"max_fevals"``).

A rung ranks the exploitations by what they have shown (``PausedBatch.progress``): with
the exploiter's ``count_start=False``, the best fitness of their own candidates (the start
point, for a grown network the parent's optimum, not counted: an offspring that merely kept
its parent's weights has shown nothing yet); otherwise the best so far, start point counted.
Ties go by slot. A paused exploitation
continues exactly where it paused, so an offspring promoted at every rung gets
the result it would have got without halving.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from eant_torch.exploitation.base import Progress
from eant_torch.genome.linear import Genome
from eant_torch.exploitation.result import RunResult
from eant_torch.tasks.base import Task

HALVED = "halved"  # the stop of a run whose offspring was not promoted


class PausedBatch(Protocol):
    """An exploitation's runs between two generations."""

    @property
    def done(self) -> bool:
        """Every run has stopped."""
        ...

    @property
    def solved(self) -> bool:
        """A run solved the task."""
        ...

    @property
    def own_best(self) -> float:
        """The best fitness of the runs' own candidates so far (the start point not counted)."""
        ...

    @property
    def best(self) -> float:
        """The best fitness so far, the start point counted."""
        ...

    @property
    def progress(self) -> float:
        """What a rung ranks the batch by: :attr:`best` or :attr:`own_best`, as its exploiter counts the start."""
        ...

    fevals: int  # evaluations so far, the start point included


@runtime_checkable
class Pausable(Protocol):
    """An exploiter whose runs can pause after any generation and continue later (CMA-ES)."""

    def begin(self, genome: Genome, task: Task, seeds: Sequence[np.random.SeedSequence]) -> PausedBatch:
        """The runs before their first generation."""
        ...

    def advance(self, batch: PausedBatch, task: Task, *, pause_at: int | None = None,
                max_fevals: int | None = None, progress: Progress | None = None) -> PausedBatch:
        """Continue until every run stopped or the batch has done ``pause_at`` generations."""
        ...

    def results(self, batch: PausedBatch, *, stop: str = "paused") -> list[RunResult]:
        """Every run's result; a run still going ends with ``stop``."""
        ...


@dataclass(frozen=True)
class Halving:
    """Successive halving of each generation's exploitations (keyword-only; see the module docstring)."""

    rung: int  # CMA-ES generations of the first rung
    eta: float = 2.0  # each rung keeps 1/eta of the offspring still going, for eta times the generations

    def __post_init__(self) -> None:
        if isinstance(self.rung, bool) or not isinstance(self.rung, int) or self.rung < 1:
            raise ValueError(f"halving.rung must be an integer >= 1, got {self.rung!r}")
        if isinstance(self.eta, bool) or not isinstance(self.eta, (int, float)) or not self.eta > 1:
            raise ValueError(f"halving.eta must be a number > 1, got {self.eta!r}")

    def pause_at(self, rung: int) -> int:
        """The generation at which the exploitations of rung ``rung`` (0 first) pause."""
        return int(round(self.rung * self.eta ** rung))

    def promote(self, batches: Mapping[int, PausedBatch]) -> list[int]:
        """The slots, of those whose exploitation is still going, that continue: the best ``ceil(k / eta)``."""
        going = [slot for slot, batch in batches.items() if not batch.done]
        ranked = sorted(going, key=lambda s: (-batches[s].progress, s))
        return sorted(ranked[:math.ceil(len(ranked) / self.eta)])
