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

Ranking at a rung (``rank``): ``"own"``, by the best fitness of the
exploitation's own candidates (its start point, for a grown network the
parent's optimum, not counted: an offspring that merely kept its parent's
weights has shown nothing yet); ``"overall"``, by its best so far with the
start point counted, so that the offspring of a good parent, whose candidates
at a large step size are still far off, are not passed over for those of a
poor one that improve from a low start; ties by slot. A paused exploitation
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
RANKS = ("own", "overall")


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
    rank: str = "own"  # "own": by the best of the runs' own candidates; "overall": the start point counted

    def __post_init__(self) -> None:
        if self.rank not in RANKS:
            raise ValueError(f"halving.rank must be one of {RANKS}, got {self.rank!r}")
        if isinstance(self.rung, bool) or not isinstance(self.rung, int) or self.rung < 1:
            raise ValueError(f"halving.rung must be an integer >= 1, got {self.rung!r}")
        if isinstance(self.eta, bool) or not isinstance(self.eta, (int, float)) or not self.eta > 1:
            raise ValueError(f"halving.eta must be a number > 1, got {self.eta!r}")

    def pause_at(self, rung: int) -> int:
        """The generation at which the exploitations of rung ``rung`` (0 first) pause."""
        return int(round(self.rung * self.eta ** rung))

    def score(self, batch: PausedBatch) -> float:
        """What a rung ranks ``batch`` by (:attr:`rank`)."""
        return batch.own_best if self.rank == "own" else batch.best

    def promote(self, batches: Mapping[int, PausedBatch]) -> list[int]:
        """The slots, of those whose exploitation is still going, that continue: the best ``ceil(k / eta)``."""
        going = [slot for slot, batch in batches.items() if not batch.done]
        ranked = sorted(going, key=lambda s: (-self.score(batches[s]), s))
        return sorted(ranked[:math.ceil(len(ranked) / self.eta)])
