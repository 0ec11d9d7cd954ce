"""EANT's outer loop, structural exploration: population, offspring, selection.

Generation 0 exploits the initial structure (``initial_structure``, by default
the minimal one; see :mod:`eant_torch.genome.initial`). Every later generation, each
member of the population makes one offspring (or, with ``offspring``, that many
offspring are made, the members in rank order as parents, cycled): a structural mutation with
probability ``structural_mutation_probability`` (otherwise an unchanged copy,
whose weights the exploitation then refines further), optionally a crossover
with another member first. Every offspring is exploited (``n_runs``
independent optimisations, of which the best ``keep`` survive), and parents and
offspring compete for the next generation's ``population`` places under the
``selection`` rule (:mod:`eant_torch.search.selection`: by default the best first,
with a structure's number of members at most doubling per generation and
near-clones kept once; ``"legacy"``: simply the best). Parents are kept with
their fitness, so the best train fitness never gets worse. For tasks that can be
solved (pole balancing), the run stops after the generation in which an
exploitation first solved it (``solved_by``; ``fevals_at_solve`` counts the
evaluations up to the solving one, as the literature does).

Randomness: one ``SeedSequence`` from the run's seed; every mutation and every
exploitation run draws from a child keyed by its place in the run
``(generation, slot, purpose, run)``, so the result is the same on any
executor and after a resume.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
import torch

from eant_torch.executors import Executor, JobError
from eant_torch.exploitation.base import Exploiter, best_first
from eant_torch.genome.linear import Genome
from eant_torch.search.halving import HALVED, Halving, Pausable, PausedBatch
from eant_torch.exploitation.result import RunResult
from eant_torch.genome.compiler import compile_genome
from eant_torch.search.selection import CLONE_TOLERANCE, check_rule, select, top
from eant_torch.genome.initial import Minimal
from eant_torch.tasks.base import Task

MUTATION, EXPLOITATION, STRUCTURE = 0, 1, 2


class ExplorationError(RuntimeError):
    """An exploitation job failed; the message names the generation and the individual."""


@dataclass(frozen=True)
class Member:
    """One individual of the exploration population, with its record."""

    id: int
    genome: Genome
    fitness: float
    test_fitness: float | None
    parent: int | None
    born: int
    origin: str
    fevals: int = 0
    stats: dict[str, Any] = field(default_factory=dict)
    validation_fitness: float | None = None  # on the task's validation split (champion=validation)

    @property
    def size(self) -> dict[str, int]:
        return {"weights": len(self.genome), "hidden": self.genome.n_hidden, "jumpers": self.genome.n_jumpers}

    def record(self) -> dict[str, Any]:
        """Everything but the genome: the line of ``members.jsonl``."""
        return {
            "id": self.id, "fitness": self.fitness, "test_fitness": self.test_fitness,
            "validation_fitness": self.validation_fitness, "parent": self.parent, "born": self.born,
            "origin": self.origin, "fevals": self.fevals, "stats": self.stats, **self.size,
        }

    def to_dict(self) -> dict[str, Any]:
        return {**self.record(), "genome": self.genome.to_dict()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Member:
        return cls(
            id=data["id"], genome=Genome.from_dict(data["genome"]), fitness=data["fitness"],
            test_fitness=data["test_fitness"], parent=data["parent"], born=data["born"],
            origin=data["origin"], fevals=data["fevals"], stats=data["stats"],
            validation_fitness=data.get("validation_fitness"),
        )


@dataclass
class ExplorationState:
    """Everything needed to continue a run after its last complete generation."""

    generation: int  # index of the last complete generation (0: the initial exploitation)
    population: list[Member]
    next_member_id: int
    next_neuron_id: int
    fevals: int
    wall_seconds: float
    history: list[dict[str, Any]]
    lineage: list[dict[str, Any]] = field(default_factory=list)  # a record of every member ever made
    solved_by: int | None = None  # id of the first member that solved the task (tasks that can be solved)
    # Evaluations up to and including the solving one, as a serial run would count them: all earlier
    # generations, this generation's jobs before the solver's (slot order), and the solver's job up to
    # its solving candidate (the literature's count; ``fevals`` also counts the jobs run beside it).
    fevals_at_solve: int | None = None

    @property
    def best(self) -> Member:
        """The member with the best train fitness."""
        return self.population[0]

    @property
    def champion(self) -> Member:
        """The member that solved the task, if one did; otherwise the best on the validation split
        where members were scored on one (champion=validation, ties in train rank), else the best."""
        solver = next((m for m in self.population if m.id == self.solved_by), None)
        if solver is not None:
            return solver
        validated = [m for m in self.population if m.validation_fitness is not None]
        return max(validated, key=lambda m: m.validation_fitness) if validated else self.best

    def to_dict(self) -> dict[str, Any]:
        return {
            "generation": self.generation, "population": [m.to_dict() for m in self.population],
            "next_member_id": self.next_member_id, "next_neuron_id": self.next_neuron_id,
            "fevals": self.fevals, "wall_seconds": self.wall_seconds, "history": self.history,
            "lineage": self.lineage, "solved_by": self.solved_by, "fevals_at_solve": self.fevals_at_solve,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ExplorationState:
        return cls(
            generation=data["generation"], population=[Member.from_dict(m) for m in data["population"]],
            next_member_id=data["next_member_id"], next_neuron_id=data["next_neuron_id"],
            fevals=data["fevals"], wall_seconds=data["wall_seconds"], history=data["history"],
            lineage=data.get("lineage", []), solved_by=data.get("solved_by"),
            fevals_at_solve=data.get("fevals_at_solve"),
        )


class InitialStructure(Protocol):
    """``build`` returns generation 0's genome; ``name`` is its origin in the lineage."""

    name: str

    def build(self, *, n_inputs: int, n_outputs: int, output_activation: str,
              rng: np.random.Generator) -> Genome: ...


class Mutator(Protocol):
    """``mutate`` returns an object with ``genome``, ``next_id`` and ``description``."""

    def mutate(self, genome: Genome, rng: np.random.Generator, *, next_id: int) -> Any: ...


@dataclass(frozen=True)
class Offspring:
    """One exploitation job: a genome to optimise, where it came from, its seeds."""

    slot: int
    parent: int | None
    genome: Genome
    origin: str
    boost: bool
    seeds: tuple[np.random.SeedSequence, ...]
    max_fevals: int | None = None  # this job's share of what is left of the run's budget
    expected_fevals: int = 0  # its parent's last exploitation: the executor starts long jobs first


@dataclass(frozen=True)
class JobResult:
    """The results of one offspring's optimisations that may stay, and the fevals of all of them.

    ``solve_offset``: what a serial run spends in this generation before this job's solving
    candidate, less the job's own evaluations up to it (set by the loop; see ``_newborn``).
    """

    kept: list[RunResult]
    fevals: int
    solve_offset: int = 0


def exploit_job(exploiter: Exploiter, task: Task, offspring: Offspring,
                progress: Callable[[Mapping[str, float]], None] | None = None) -> JobResult:
    """Run one offspring's optimisations; keep the best ``exploiter.keep`` results, best first.

    A run that solved the task is always kept (the earliest solver if several did).
    """
    results = exploiter.run_batch(offspring.genome, task, list(offspring.seeds), boost=offspring.boost,
                                  progress=progress, max_fevals=offspring.max_fevals)
    return JobResult(kept=kept_results(exploiter, results), fevals=sum(r.fevals for r in results))


def kept_results(exploiter: Exploiter, results: Sequence[RunResult]) -> list[RunResult]:
    """The best ``exploiter.keep`` of one offspring's results, best first; a solver always stays
    (the earliest if several solved)."""
    solver = min((r for r in results if r.solved), key=lambda r: r.fevals_at_solve, default=None)
    return top(best_first(results, len(results)), exploiter.keep, keep=solver)


def advance_job(exploiter: Pausable, task: Task, offspring: Offspring, batch: PausedBatch | None,
                pause_at: int | None, max_fevals: int | None,
                progress: Callable[[Mapping[str, float]], None] | None = None) -> PausedBatch:
    """One rung of an offspring's exploitation under halving: start it (``batch`` None) or continue it,
    until ``pause_at`` generations or its stop criteria, spending at most about ``max_fevals`` more."""
    spent = 0 if batch is None else batch.fevals
    if batch is None:
        batch = exploiter.begin(offspring.genome, task, list(offspring.seeds))
    limit = None if max_fevals is None else spent + max_fevals
    return exploiter.advance(batch, task, pause_at=pause_at, max_fevals=limit, progress=progress)


def evaluate_genome(task: Task, genome: Genome) -> float:
    """Fitness of a genome's own weights on ``task``."""
    net = compile_genome(genome)
    weights = torch.tensor(genome.weights, dtype=torch.float32)[None]
    with torch.inference_mode():
        return float(task.evaluate(net, weights)[0])


class Reporter:
    """Hooks the loop calls at its events (neat-python style); each does nothing unless overridden."""

    def on_start(self, state: ExplorationState | None) -> None:
        """The run starts (``state``: the checkpoint it resumes, if any)."""

    def on_generation_start(self, generation: int, n_jobs: int) -> None:
        """A generation's ``n_jobs`` exploitation jobs are about to run."""

    def on_exploitation_progress(self, generation: int, offspring: Offspring, info: Mapping[str, float]) -> None:
        """An in-process exploitation reports ``generation``, ``fevals`` and ``best`` every few generations."""

    def on_job_done(self, generation: int, offspring: Offspring, results: Sequence[RunResult]) -> None:
        """One offspring's exploitation finished; ``results`` are the ones kept."""

    def on_generation_end(self, state: ExplorationState, newborn: Sequence[Member]) -> None:
        """A generation is complete: ``state`` is what a checkpoint holds, ``newborn`` its new members."""

    def on_end(self, state: ExplorationState) -> None:
        """The run ends (its last generation is complete)."""


class Exploration:
    """The structural exploration loop (keyword-only configuration)."""

    def __init__(
        self,
        *,
        task: Task,
        exploiter: Exploiter,
        mutation: Mutator,
        executor: Executor,
        seed: int,
        population: int = 20,
        offspring: int | None = None,
        structural_mutation_probability: float = 0.5,
        crossover_probability: float = 0.0,
        crossover: Callable[[Genome, Genome, np.random.Generator], Genome] | None = None,
        test_task: Task | None = None,
        validation_task: Task | None = None,
        output_activation: str = "linear",
        initial_structure: InitialStructure | None = None,
        selection: str = "paper",
        clone_tolerance: float = CLONE_TOLERANCE,
        max_fevals: int | None = None,
        halving: Halving | None = None,
        reporters: Sequence[Reporter] = (),
    ):
        if population < 1:
            raise ValueError(f"population must be >= 1, got {population}")
        if offspring is not None and (isinstance(offspring, bool) or not isinstance(offspring, int) or offspring < 1):
            raise ValueError(f"offspring must be null or an integer >= 1, got {offspring!r}")
        for name, p in (("structural_mutation_probability", structural_mutation_probability),
                        ("crossover_probability", crossover_probability)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {p}")
        if crossover_probability > 0 and crossover is None:
            raise ValueError("crossover_probability > 0 needs a crossover operator")
        check_rule(selection)
        if max_fevals is not None and (isinstance(max_fevals, bool) or not isinstance(max_fevals, int)
                                       or max_fevals < 1):
            raise ValueError(f"max_fevals must be null or an integer >= 1, got {max_fevals!r}")
        if isinstance(clone_tolerance, bool) or not isinstance(clone_tolerance, (int, float)) or not (
            0.0 <= clone_tolerance < 1.0
        ):
            raise ValueError(f"clone_tolerance must be a number in [0, 1), got {clone_tolerance!r}")
        self.task, self.test_task, self.validation_task = task, test_task, validation_task
        self.exploiter, self.mutation, self.executor = exploiter, mutation, executor
        self.seed = seed
        self.population, self.offspring = population, offspring
        self.p_structural = structural_mutation_probability
        self.p_crossover = crossover_probability
        self.crossover = crossover
        self.output_activation = output_activation
        self.initial_structure = Minimal() if initial_structure is None else initial_structure
        self.selection, self.clone_tolerance = selection, float(clone_tolerance)
        if halving is not None and not isinstance(exploiter, Pausable):
            raise ValueError(f"halving needs an exploiter whose runs can pause (CMA-ES), not {type(exploiter).__name__}")
        self.max_fevals, self.halving = max_fevals, halving
        self.reporters = list(reporters)

    # ------------------------------------------------------------ randomness
    def _seed(self, *key: int) -> np.random.SeedSequence:
        return np.random.SeedSequence(self.seed, spawn_key=key)

    def _rng(self, *key: int) -> np.random.Generator:
        return np.random.default_rng(self._seed(*key))

    def _seeds(self, generation: int, slot: int, boost: bool) -> tuple[np.random.SeedSequence, ...]:
        n = self.exploiter.n_runs(boost=boost)
        return tuple(self._seed(generation, slot, EXPLOITATION, r) for r in range(n))

    # ------------------------------------------------------------------ loop
    def run(self, generations: int, state: ExplorationState | None = None) -> ExplorationState:
        """Run until ``generations`` exploration generations are complete (resuming ``state``)."""
        for reporter in self.reporters:
            reporter.on_start(state)
        if state is None:
            state = self._initial()
        while state.generation < generations and state.solved_by is None and not self.budget_spent(state):
            state = self.next_generation(state)
        for reporter in self.reporters:
            reporter.on_end(state)
        return state

    def budget_spent(self, state: ExplorationState) -> bool:
        """Whether the run's ``max_fevals`` are used up (never, without a budget)."""
        return self.max_fevals is not None and state.fevals >= self.max_fevals

    def _share(self, state_fevals: int, n_jobs: int) -> int | None:
        """Each of ``n_jobs`` jobs' share of the budget left (equal shares: independent of the executor)."""
        if self.max_fevals is None:
            return None
        return max(1, (self.max_fevals - state_fevals) // n_jobs)

    def _initial(self) -> ExplorationState:
        genome = self.initial_structure.build(n_inputs=self.task.n_inputs, n_outputs=self.task.n_outputs,
                                              output_activation=self.output_activation,
                                              rng=self._rng(0, 0, STRUCTURE))
        jobs = [Offspring(slot=0, parent=None, genome=genome, origin=self.initial_structure.name, boost=False,
                          seeds=self._seeds(0, 0, False), max_fevals=self._share(0, 1))]
        empty = ExplorationState(generation=-1, population=[], next_member_id=0,
                                 next_neuron_id=genome.max_neuron_id() + 1, fevals=0, wall_seconds=0.0,
                                 history=[], lineage=[])
        return self._exploit_and_select(empty, 0, jobs, empty.next_neuron_id)

    def next_generation(self, state: ExplorationState) -> ExplorationState:
        """One exploration generation after ``state``: offspring, exploitation, selection."""
        generation = state.generation + 1
        next_id = state.next_neuron_id
        jobs = []
        parents = self.parents(state.population)
        share = self._share(state.fevals, len(parents))
        for slot, parent in enumerate(parents):
            genome, origin = parent.genome, "copy"
            rng = self._rng(generation, slot, MUTATION)
            if self.p_crossover and rng.random() < self.p_crossover and len(state.population) > 1:
                others = [m for m in state.population if m.id != parent.id]
                mate = others[int(rng.integers(len(others)))]
                genome, origin = self.crossover(genome, mate.genome, rng), f"crossover with {mate.id}"
            if rng.random() < self.p_structural:
                mutated = self.mutation.mutate(genome, rng, next_id=next_id)
                genome, next_id = mutated.genome, mutated.next_id
                origin = mutated.description if origin == "copy" else f"{origin} + {mutated.description}"
            boost = self.exploiter.needs_boost(parent.stats)
            jobs.append(Offspring(slot=slot, parent=parent.id, genome=genome, origin=origin, boost=boost,
                                  seeds=self._seeds(generation, slot, boost),
                                  max_fevals=share,
                                  expected_fevals=parent.fevals))
        return self._exploit_and_select(state, generation, jobs, next_id)

    def parents(self, population: Sequence[Member]) -> list[Member]:
        """Each offspring's parent, slot by slot: every member once (the paper), or with ``offspring``
        that many, the members in rank order, cycled (a small population early on still makes a full
        generation: several offspring of the minimal network, each with its own mutation and seeds)."""
        count = len(population) if self.offspring is None else self.offspring
        return [population[slot % len(population)] for slot in range(count)]

    def _exploit_and_select(self, state: ExplorationState, generation: int, jobs: list[Offspring],
                            next_neuron_id: int) -> ExplorationState:
        """Exploit ``jobs``, make their kept results members, select, and record the generation."""
        start = time.perf_counter()
        for reporter in self.reporters:
            reporter.on_generation_start(generation, len(jobs))
        results = self._run_jobs(generation, jobs, state.fevals)
        newborn, solver, fevals_at_solve = self._newborn(state, generation, jobs, results)
        validated = sum(m.validation_fitness is not None for m in newborn)  # one evaluation each, counted
        survivors = select(state.population, newborn, size=self.population, rule=self.selection,
                           clone_tolerance=self.clone_tolerance, first=solver)  # the solver stays
        new_state = ExplorationState(
            generation=generation, population=survivors, next_member_id=state.next_member_id + len(newborn),
            next_neuron_id=next_neuron_id,
            fevals=state.fevals + sum(r.fevals for r in results) + validated,
            wall_seconds=state.wall_seconds + (time.perf_counter() - start), history=list(state.history),
            lineage=state.lineage + [m.record() for m in newborn],
            solved_by=None if solver is None else solver.id, fevals_at_solve=fevals_at_solve,
        )
        new_state.history.append(history_row(new_state, newborn, time.perf_counter() - start))
        for reporter in self.reporters:
            reporter.on_generation_end(new_state, newborn)
        return new_state

    def _run_jobs(self, generation: int, jobs: list[Offspring], spent: int) -> list[JobResult]:
        """Every job's result, in job order (``spent``: the run's evaluations before this generation)."""
        if self.halving is not None:
            return self._run_halved(generation, jobs, spent)
        results: list[JobResult | None] = [None] * len(jobs)
        for index, result in self._execute(generation, exploit_job, jobs, lambda job, progress: (progress,)):
            results[index] = result
            for reporter in self.reporters:
                reporter.on_job_done(generation, jobs[index], result.kept)
        offsets = np.cumsum([0] + [r.fevals for r in results[:-1]])  # a serial run's evaluations before each job
        return [replace(r, solve_offset=int(offset)) for r, offset in zip(results, offsets)]

    def _run_halved(self, generation: int, jobs: list[Offspring], spent: int) -> list[JobResult]:
        """Every job's result under successive halving (:mod:`eant_torch.search.halving`), rung by rung."""
        halving, exploiter = self.halving, self.exploiter
        batches: dict[int, PausedBatch] = {}
        offsets = [0] * len(jobs)  # solve offsets: see JobResult
        results: list[JobResult | None] = [None] * len(jobs)
        serial = 0  # this generation's evaluations so far, rung by rung in slot order (a serial run's count)
        going, rung = list(range(len(jobs))), 0

        def finish(index: int, stop: str) -> None:
            runs = exploiter.results(batches[index], stop=stop)
            results[index] = JobResult(kept=kept_results(exploiter, runs), fevals=sum(r.fevals for r in runs),
                                       solve_offset=offsets[index])
            for reporter in self.reporters:
                reporter.on_job_done(generation, jobs[index], results[index].kept)

        while going:
            pause_at = None if len(going) == 1 else halving.pause_at(rung)  # the last one runs to its stop
            share = self._share(spent + serial, len(going))
            # read before the rung: an in-process executor advances the batches in place
            before = {i: batches[i].fevals if i in batches else 0 for i in going}
            finished = dict(self._execute(generation, advance_job, [jobs[i] for i in going],
                                          lambda job, progress: (batches.get(job.slot), pause_at, share, progress)))
            for k, index in enumerate(going):  # slot order
                offsets[index] = serial - before[index]
                batches[index] = finished[k]
                serial += batches[index].fevals - before[index]
            if any(batches[i].solved for i in going):
                stop, promoted = "solved_by_other_job", []
            elif self.max_fevals is not None and spent + serial >= self.max_fevals:
                stop, promoted = "max_fevals", []
            else:
                stop, promoted = HALVED, halving.promote({i: batches[i] for i in going})
            for index in going:
                if index not in promoted:
                    finish(index, stop)
            going, rung = promoted, rung + 1
        return results  # type: ignore[return-value]

    def _execute(self, generation: int, fn: Callable[..., Any], jobs: list[Offspring],
                 extra: Callable[[Offspring, Any], tuple]) -> Iterator[tuple[int, Any]]:
        """``fn(exploiter, task, job, *extra(job, progress))`` for every job on the executor, as
        ``(index in jobs, result)`` pairs in completion order; a failing job becomes an
        :class:`ExplorationError` naming it."""
        in_process = self.executor.in_process
        # longest expected first, so that with several workers a long job does not start last
        order = (list(range(len(jobs))) if in_process
                 else sorted(range(len(jobs)), key=lambda i: -jobs[i].expected_fevals))
        arguments = [(self.exploiter, self.task, jobs[i],
                      *extra(jobs[i], self._progress(generation, jobs[i]) if in_process else None)) for i in order]
        try:
            for submitted, result in self.executor.run(fn, arguments):
                yield order[submitted], result
        except JobError as error:
            job = jobs[order[error.index]]
            who = f"the {job.origin} network" if job.parent is None else f"the offspring of member {job.parent}"
            raise ExplorationError(
                f"generation {generation}: exploitation of {who} (slot {job.slot}, {job.origin}) failed: "
                f"{type(error.error).__name__}: {error.error}"
            ) from error.error

    def _newborn(self, state: ExplorationState, generation: int, jobs: list[Offspring],
                 results: list[JobResult]) -> tuple[list[Member], Member | None, int | None]:
        """The kept results as members (ids in job order, then rank), the first solver and its fevals count.

        ``fevals_at_solve`` is what a serial run spends up to the solve: all earlier
        generations, this generation's jobs before the solver's (slot order), and the
        solver's job up to its solving candidate (the literature's count).
        """
        newborn: list[Member] = []
        solver, fevals_at_solve = None, None
        for job, result in zip(jobs, results):
            for run in result.kept:
                test = evaluate_genome(self.test_task, run.genome) if self.test_task else None
                validation = evaluate_genome(self.validation_task, run.genome) if self.validation_task else None
                member = Member(
                    id=state.next_member_id + len(newborn), genome=run.genome, fitness=float(run.fitness),
                    test_fitness=test, parent=job.parent, born=generation, origin=job.origin,
                    fevals=run.fevals, stats=dict(run.stats), validation_fitness=validation,
                )
                newborn.append(member)
                if solver is None and run.solved:
                    solver, fevals_at_solve = member, state.fevals + result.solve_offset + run.fevals_at_solve
        return newborn, solver, fevals_at_solve

    def _progress(self, generation: int, job: Offspring) -> Callable[[Mapping[str, float]], None]:
        """A callback for in-process exploitations: reporters' ``on_exploitation_progress``."""
        def report(info: Mapping[str, float]) -> None:
            for reporter in self.reporters:
                reporter.on_exploitation_progress(generation, job, info)

        return report


def history_row(state: ExplorationState, newborn: Sequence[Member], seconds: float) -> dict[str, Any]:
    """The ``history.jsonl`` line of a complete generation."""
    best, champion = state.best, state.champion
    fitness = np.array([m.fitness for m in state.population])
    tests = [m.test_fitness for m in state.population if m.test_fitness is not None]
    new_fevals = sum(m.fevals for m in newborn)
    return {
        "generation": state.generation,
        "best_train": best.fitness,
        "mean_train": float(fitness.mean()),
        "best_test": best.test_fitness,
        "max_test": max(tests) if tests else None,
        "best_id": best.id,
        **{f"best_{k}": v for k, v in best.size.items()},
        "population": len(state.population),
        "offspring": len(newborn),
        "fevals": state.fevals,
        "wall_seconds": round(state.wall_seconds, 3),
        "fevals_per_second": round(new_fevals / seconds, 1) if seconds > 0 else None,
        "solved_by": state.solved_by,
        "fevals_at_solve": state.fevals_at_solve,
        # the run's result (best.json): the solver, the best on the validation split, or the best
        "champion_id": champion.id,
        "champion_train": champion.fitness,
        "champion_validation": champion.validation_fitness,
        "champion_test": champion.test_fitness,
    }

