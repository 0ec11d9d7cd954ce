"""Pruning a trained network (after Siebel, Bötel & Sommer 2009, EANT2 with pruning).

``python -m eant_torch.cli.prune best.json --task servo3dof --tolerance 0.005``
writes ``best_pruned.json`` beside the input (``--output`` to choose; an
existing file, the input included, is overwritten only with ``--overwrite``).

What may go: every input gene, every jumper and every hidden neuron (with its
sub-network and the jumpers that read any neuron of it); output neurons stay.
Removing a gene computes exactly what setting its weight to 0 computes (a
removed neuron's weight and those of the jumpers reading it), so one batched
evaluation scores every candidate removal of a round with the remaining
weights as they are. The rounds are greedy:

1. score every candidate, best remaining fitness first;
2. take the first candidate whose network still reaches the bound
   ``f0 - tolerance * |f0|`` (``f0``: the input's fitness; ``absolute=True``:
   ``f0 - tolerance``, for fitness near 0); if none does,
   re-optimise the weights of the best ``reoptimise`` candidates' networks
   with a short CMA-ES (``generations`` generations, ``sigma0``, starting from
   the remaining weights; the result is never worse than its start) and take
   the first that reaches the bound;
3. repeat until no candidate reaches it.

The bound is measured against the input's fitness, not the last round's, so
the pruned network is at most ``tolerance`` (relative) worse than the input
however many genes go. As a run option (``pruning: <tolerance>`` in the run
config) the run's champion is pruned at the end and saved as
``best_pruned.json`` with its train and test fitness.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from eant_torch.checks import check_bool, check_in_range, check_int
from eant_torch.exploitation.cmaes import CMAES
from eant_torch.genome.linear import INPUT, JUMPER_FORWARD, JUMPER_RECURRENT, NEURON, Genome
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks.base import Task

_SYMBOL = {INPUT: "I", JUMPER_FORWARD: "JF", JUMPER_RECURRENT: "JR", NEURON: "N"}


@dataclass(frozen=True)
class Removal:
    """One candidate: the gene it names and every gene that goes with it."""

    gene: int
    genes: np.ndarray  # indices removed (the gene, a neuron's sub-network, jumpers reading removed neurons)

    def describe(self, genome: Genome) -> str:
        kind = int(genome.kind[self.gene])
        parent = int(genome.parents()[self.gene])
        what = f"{_SYMBOL[kind]}{genome.ref[self.gene]}"
        where = "" if parent < 0 else f" from N{genome.ref[parent]}"
        extra = "" if len(self.genes) == 1 else f" ({len(self.genes)} genes)"
        return f"remove {what}{where}{extra}"


@dataclass
class PruneResult:
    """The pruned genome, its fitness against the input's, and what went."""

    genome: Genome
    fitness: float
    start_fitness: float
    bound: float
    removed: list[str] = field(default_factory=list)
    fevals: int = 0

    def record(self, start: Genome) -> dict[str, Any]:
        return {"start_fitness": self.start_fitness, "fitness": self.fitness, "bound": self.bound,
                "fevals": self.fevals, "removed": self.removed,
                "weights": [len(start), len(self.genome)], "hidden": [start.n_hidden, self.genome.n_hidden],
                "jumpers": [start.n_jumpers, self.genome.n_jumpers]}


def subtree(genome: Genome, gene: int) -> slice:
    """The genes of the sub-network that starts at ``gene``."""
    values = genome.integer_values()
    total, end = 0, gene
    while True:
        total += int(values[end])
        end += 1
        if total == 1:
            return slice(gene, end)


def removals(genome: Genome) -> list[Removal]:
    """Every input gene, jumper and hidden neuron that may go, in gene order."""
    outputs = set(genome.output_genes().tolist())
    found = []
    for gene in range(len(genome)):
        if gene in outputs:
            continue
        if genome.kind[gene] != NEURON:
            found.append(Removal(gene, np.array([gene])))
            continue
        block = np.arange(len(genome))[subtree(genome, gene)]
        gone = set(genome.ref[block[genome.kind[block] == NEURON]].tolist())
        readers = np.flatnonzero(np.isin(genome.kind, (JUMPER_FORWARD, JUMPER_RECURRENT))
                                 & np.isin(genome.ref, list(gone)))
        found.append(Removal(gene, np.union1d(block, readers)))
    return found


def remove(genome: Genome, genes: np.ndarray) -> Genome:
    """Delete ``genes`` (closed: a neuron's sub-network and its readers included); parents lose arity."""
    keep = np.ones(len(genome), dtype=bool)
    keep[genes] = False
    arity = genome.arity.copy()
    parent = genome.parents()
    for gene in genes:
        if parent[gene] >= 0 and keep[parent[gene]]:
            arity[parent[gene]] -= 1
    return genome.replace(
        kind=genome.kind[keep], ref=genome.ref[keep], arity=arity[keep], activation=genome.activation[keep],
        weights=genome.weights[keep], step_sizes=None if genome.step_sizes is None else genome.step_sizes[keep],
    )


def fitness_of(task: Task, genome: Genome, weights: np.ndarray | None = None) -> np.ndarray:
    """Fitness of weight rows ``[P, len(genome)]`` (default: the genome's own) in one batched call."""
    rows = np.array(genome.weights[None] if weights is None else weights, dtype=np.float32)
    with torch.inference_mode():
        values = task.evaluate(compile_genome(genome), torch.from_numpy(rows))
    return values.to(torch.float64).numpy()


class Pruner:
    """Greedy pruning within a relative fitness tolerance (keyword-only configuration)."""

    def __init__(self, *, tolerance: float = 0.005, absolute: bool = False, reoptimise: int = 4,
                 generations: int = 50, sigma0: float = 0.05, seed: int = 0):
        self.tolerance = check_in_range("tolerance", tolerance, 0.0, 1.0, high_open=True)
        self.absolute = check_bool("absolute", absolute)
        self.reoptimise = check_int("reoptimise", reoptimise, 0)
        check_int("generations", generations, 1)
        self.seed = check_int("seed", seed, 0)
        self.optimiser = CMAES(sigma0=sigma0, window=generations, tol_improvement=0.0, tol_std=1e-6,
                               max_generations=generations, runs=1, keep=1)

    def prune(self, genome: Genome, task: Task) -> PruneResult:
        """Remove what the tolerance allows (see the module notes)."""
        if (genome.n_inputs, genome.n_outputs) != (task.n_inputs, task.n_outputs):
            raise ValueError(f"the genome has {genome.n_inputs} inputs and {genome.n_outputs} outputs; the task "
                             f"needs {task.n_inputs} and {task.n_outputs}")
        start = float(fitness_of(task, genome)[0])
        bound = start - self.tolerance * (1.0 if self.absolute else abs(start))
        result = PruneResult(genome=genome, fitness=start, start_fitness=start, bound=bound, fevals=1)
        step = 0
        while True:
            chosen = self._round(result, task, step)
            if chosen is None:
                return result
            step += 1

    def _round(self, result: PruneResult, task: Task, step: int) -> Genome | None:
        genome = result.genome
        candidates = removals(genome)
        if not candidates:
            return None
        rows = np.repeat(genome.weights[None], len(candidates), axis=0)
        for row, candidate in zip(rows, candidates):
            row[candidate.genes] = 0.0
        scores = fitness_of(task, genome, rows)
        scores = np.where(np.isfinite(scores), scores, -np.inf)
        result.fevals += len(candidates)
        order = np.argsort(-scores, kind="stable")
        tries: list[tuple[Removal, Genome]] = []
        for index in order:
            candidate = candidates[int(index)]
            if scores[index] >= result.bound:
                child = remove(genome, candidate.genes)
                if self._accept(result, genome, candidate, child, task):
                    return child
            elif len(tries) < self.reoptimise:
                tries.append((candidate, remove(genome, candidate.genes)))
            else:
                break
        for k, (candidate, child) in enumerate(tries):
            seed = np.random.SeedSequence(self.seed, spawn_key=(step, k))
            improved = self.optimiser.run_batch(child, task, [seed])[0]
            result.fevals += improved.fevals
            if improved.fitness >= result.bound and self._accept(result, genome, candidate, improved.genome, task):
                return improved.genome
        return None

    def _accept(self, result: PruneResult, genome: Genome, candidate: Removal, child: Genome, task: Task) -> bool:
        """Take ``child`` if its fitness, evaluated as the bound's was, reaches the bound."""
        fitness = float(fitness_of(task, child)[0])
        result.fevals += 1
        if fitness < result.bound:
            return False
        result.removed.append(candidate.describe(genome))
        result.genome, result.fitness = child, fitness
        return True


def prune_and_save(genome: Genome, task: Task, test_task: Task | None, path: Path, *,
                   pruner: Pruner) -> dict[str, Any]:
    """Prune ``genome`` on ``task`` and save it to ``path`` with its record (and test fitness)."""
    result = pruner.prune(genome, task)
    record = result.record(genome)
    if test_task is not None:
        record["test_fitness"] = [float(fitness_of(test_task, g)[0]) for g in (genome, result.genome)]
    result.genome.save(path, fitness=result.fitness, pruning=record)
    return record
