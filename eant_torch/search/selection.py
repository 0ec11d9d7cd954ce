"""Structural selection: which parents and offspring form the next generation.

A genome's *structure* is the genome without its weights and step sizes: the
number of inputs and outputs and, gene by gene in order, the kind, the
reference (neuron id, input index or jumper source id), the arity and the
activation. Every structural mutation (a new gene, a removed gene, a new
neuron id) and every crossover that brings in a part of the other parent
makes a different structure; an unchanged copy keeps its parent's.

Rule ``"paper"`` (the default; paper 5.2: "up to 2 optimisation results of
the same individual may be kept, so that a single structure cannot take over
the whole population in less than 5 generations"). The candidates are the
previous population and the kept results of this generation's
exploitations, best train fitness first (ties: the older member first). They
are admitted in that order until ``population`` are in, except that a
candidate is passed over when

- it is a *near-clone* of an admitted member: same structure and train
  fitness equal within ``clone_tolerance`` relative to the larger magnitude
  (``|f_a - f_b| <= tol * max(|f_a|, |f_b|)``, default ``1e-6``), or
- its structure already has ``2 * max(n, 1)`` admitted members, ``n`` being
  its number of members in the previous population.

So a structure's number of members at most doubles per generation (a new
structure starts from at most 2), and it needs at least
``ceil(log2(population))`` generations to fill the population (5 for 20:
1, 2, 4, 8, 16, 20). The population may stay below ``population`` when the
remaining candidates are all passed over. A member that solved the task is
considered first, so it always stays.

Weights are not compared: CMA-ES runs of one structure that end at the same
fitness (to 1e-8 relative) can differ by 10 in single weights along
directions the fitness hardly sees (measured on the minimal servo3dof
network: three runs, fitness -0.2154786715 to -0.2154786732, largest weight
difference 10.7), so equal structure and equal fitness is the test of "the
same network" that matches what the runs produce.

Rule ``"legacy"``: the best ``population`` of parents and results, with no
structure bound and no clone test (a parent survives beside the two results
of its unchanged copy, so a structure can triple per generation).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable, Sequence
from typing import Protocol, TypeVar

import numpy as np

from eant_torch.checks import check_choice
from eant_torch.genome.linear import Genome

T = TypeVar("T")

SELECTION_RULES = ("paper", "legacy")
CLONE_TOLERANCE = 1e-6


class Candidate(Protocol):
    """What selection needs of a member: its genome, train fitness and id."""

    id: int
    genome: Genome
    fitness: float


def structure_key(genome: Genome) -> Hashable:
    """The genome's structure (everything but weights and step sizes), hashable."""
    return (
        genome.n_inputs, genome.n_outputs,
        genome.kind.astype(np.int8).tobytes(), genome.ref.astype(np.int64).tobytes(),
        genome.arity.astype(np.int64).tobytes(), genome.activation.astype(np.int8).tobytes(),
    )


def near_clones(a: Candidate, b: Candidate, *, tolerance: float = CLONE_TOLERANCE) -> bool:
    """Same structure and train fitness equal within ``tolerance`` (relative)."""
    return _equal_fitness(a, b, tolerance) and structure_key(a.genome) == structure_key(b.genome)


def _equal_fitness(a: Candidate, b: Candidate, tolerance: float) -> bool:
    return abs(a.fitness - b.fitness) <= tolerance * max(abs(a.fitness), abs(b.fitness))


def check_rule(rule: str) -> None:
    """Raise ``ValueError`` unless ``rule`` is one of :data:`SELECTION_RULES`."""
    check_choice("selection", rule, SELECTION_RULES)


def top(ranked: Sequence[T], size: int, *, keep: T | None = None) -> list[T]:
    """The first ``size`` of ``ranked``, with ``keep`` (a solver) in place of the last if it is not among them."""
    chosen = list(ranked[:size])
    if keep is not None and all(c is not keep for c in chosen):
        chosen = [*chosen[:-1], keep]
    return chosen


def select(previous: Sequence[Candidate], newborn: Sequence[Candidate], *, size: int, rule: str = "paper",
           clone_tolerance: float = CLONE_TOLERANCE, first: Candidate | None = None) -> list[Candidate]:
    """The next population, best first (see the module notes); ``first`` (a solver) always stays."""
    check_rule(rule)
    ranked = sorted([*previous, *newborn], key=lambda m: (-m.fitness, m.id))
    if rule == "legacy":
        return top(ranked, size, keep=first)
    if first is not None:
        ranked = [first, *(m for m in ranked if m.id != first.id)]
    before = Counter(structure_key(m.genome) for m in previous)
    admitted: list[Candidate] = []
    by_structure: dict[Hashable, list[Candidate]] = {}
    for candidate in ranked:
        if len(admitted) == size:
            break
        key = structure_key(candidate.genome)
        same = by_structure.setdefault(key, [])
        if len(same) >= 2 * max(before[key], 1):
            continue
        if any(_equal_fitness(m, candidate, clone_tolerance) for m in same):
            continue
        same.append(candidate)
        admitted.append(candidate)
    return sorted(admitted, key=lambda m: (-m.fitness, m.id))
