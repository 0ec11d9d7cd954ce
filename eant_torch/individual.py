"""An individual: a genome with the fitness its weights earned."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from eant_torch.genome import Genome


@dataclass(frozen=True)
class Individual:
    """A genome and its (train) fitness; higher is better.

    ``fevals`` counts the fitness evaluations spent to obtain these weights
    (one per candidate weight vector evaluated); ``stats`` is a flat summary
    from the optimiser that produced it (e.g. ``generations``, ``sigma``,
    ``stop``, ``improvement``), JSON-serialisable.
    """

    genome: Genome
    fitness: float
    fevals: int = 0
    stats: Mapping[str, Any] = field(default_factory=dict)
