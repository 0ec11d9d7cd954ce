"""Successive halving: paused CMA-ES runs continue exactly, the rung rule, the loop and its counts."""

from __future__ import annotations

import pickle
from dataclasses import dataclass

import numpy as np
import pytest

from eant_torch.executors import ProcessExecutor, SerialExecutor
from eant_torch.exploitation.cmaes import CMAES
from eant_torch.exploitation.es import EvolutionStrategy
from eant_torch.search.exploration import Exploration
from eant_torch.genome.linear import minimal
from eant_torch.search.halving import HALVED, Halving, Pausable
from eant_torch.genome.mutation import StructuralMutation
from eant_torch.exploitation.result import RunResult
from eant_torch.tasks.regression import RegressionTask

TASK = RegressionTask.tanh_target(n_samples=64, n_inputs=3, n_outputs=2, seed=1)


def seeds(n: int) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(5).spawn(n)


def summary(results):
    return [(r.fitness, r.fevals, r.genome.weights.tolist(), r.stats["generations"], r.stats["stop"])
            for r in results]


@pytest.mark.parametrize("backend", ["cholesky", "eigen", "pycma"])
def test_a_paused_batch_continues_as_if_it_never_paused(backend: str) -> None:
    cma = CMAES(backend=backend, max_generations=40, window=8, tol_improvement=1e-3, runs=3)
    genome = minimal(3, 2, activation="tanh")
    whole = cma.run_batch(genome, TASK, seeds(3))
    batch = cma.begin(genome, TASK, seeds(3))
    for pause_at in (1, 6, 6, 15):
        batch = pickle.loads(pickle.dumps(cma.advance(batch, TASK, pause_at=pause_at)))  # as a worker hands it back
        assert batch.generation == pause_at and not batch.done
    batch = cma.advance(batch, TASK)
    assert batch.done
    assert summary(cma.results(batch)) == summary(whole)


def test_a_paused_run_ends_with_the_stop_it_is_given() -> None:
    cma = CMAES(max_generations=100, runs=2)
    batch = cma.advance(cma.begin(minimal(3, 2), TASK, seeds(2)), TASK, pause_at=4)
    results = cma.results(batch, stop=HALVED)
    assert [r.stats["stop"] for r in results] == [HALVED, HALVED]
    assert [r.stats["generations"] for r in results] == [4, 4]
    assert batch.fevals == sum(r.fevals for r in results) - 1  # the start point is evaluated once for the batch
    assert batch.own_best <= max(r.fitness for r in results) == batch.best  # best: the start point counted


@dataclass
class Paused:
    done: bool
    own_best: float
    best: float = -1.0
    solved: bool = False
    fevals: int = 0
    count_start: bool = False

    @property
    def progress(self) -> float:
        return self.best if self.count_start else self.own_best


def test_a_rung_promotes_the_offspring_whose_own_candidates_did_best() -> None:
    halving = Halving(rung=10, eta=2)
    batches = {0: Paused(False, -0.5), 1: Paused(False, -0.1), 2: Paused(True, 0.0), 3: Paused(False, -0.3),
               4: Paused(False, -0.3)}
    assert halving.promote(batches) == [1, 3]  # 4 still going, ceil(4 / 2) = 2; the done one is not counted; ties by slot
    assert Halving(rung=10, eta=4).promote(batches) == [1]
    assert [halving.pause_at(r) for r in range(4)] == [10, 20, 40, 80]
    assert Halving(rung=30, eta=1.5).pause_at(2) == 68


def test_counting_the_start_point_ranks_by_the_best_so_far() -> None:
    # slot 0: a good parent's offspring whose own candidates are still far off; slot 1: a poor parent's, improving
    own = {0: Paused(False, own_best=-0.3, best=-0.064), 1: Paused(False, own_best=-0.1, best=-0.1)}
    counted = {slot: Paused(False, own_best=b.own_best, best=b.best, count_start=True) for slot, b in own.items()}
    assert Halving(rung=10, eta=2).promote(own) == [1]
    assert Halving(rung=10, eta=2).promote(counted) == [0]


@pytest.mark.parametrize(("rung", "eta", "message"), [(0, 2, "rung"), (2.5, 2, "rung"), (True, 2, "rung"),
                                                      (5, 1, "eta"), (5, "2", "eta")])
def test_bad_halving_values_are_named(rung, eta, message) -> None:
    with pytest.raises(ValueError, match=f"halving.{message}"):
        Halving(rung=rung, eta=eta)


def exploration(**overrides) -> Exploration:
    options = dict(
        task=TASK, exploiter=CMAES(max_generations=60, window=10, tol_improvement=1e-4, runs=1, keep=1),
        executor=SerialExecutor(), seed=3, population=4, structural_mutation_probability=1.0,
        mutation=StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.5, p_remove_forward=0.2, input_fraction=1.0),
    )
    options.update(overrides)
    return Exploration(**options)


def stable(history):
    return [{k: v for k, v in row.items() if k not in ("wall_seconds", "fevals_per_second")} for row in history]


def untimed(lineage):
    return [{**r, "stats": {k: v for k, v in r["stats"].items() if not k.endswith("_seconds")}} for r in lineage]


def test_halving_spends_less_and_every_offspring_is_still_a_member() -> None:
    plain = exploration().run(3)
    halved = exploration(halving=Halving(rung=5, eta=2)).run(3)
    assert halved.fevals < plain.fevals
    assert [r["born"] for r in halved.lineage] == [r["born"] for r in plain.lineage]  # one member per offspring
    last = [r["stats"] for r in halved.lineage if r["born"] == 3]
    assert len(last) == 4
    assert sum(s["stop"] == HALVED for s in last) >= 2  # 4 offspring: at most 2 continue past the first rung
    assert all(s["generations"] in (5, 10) for s in last if s["stop"] == HALVED)
    assert [s["generations"] for s in last if s["stop"] != HALVED]  # the last one left ran to its own stop
    assert halved.history[-1]["fevals"] == halved.fevals


def test_halving_that_never_pauses_changes_nothing() -> None:
    plain = exploration().run(2)
    never = exploration(halving=Halving(rung=1000)).run(2)  # every run stops before its first pause
    assert stable(never.history) == stable(plain.history)
    assert untimed(never.lineage) == untimed(plain.lineage)


def test_halving_gives_the_same_run_on_every_executor() -> None:
    serial = exploration(halving=Halving(rung=4, eta=2), max_fevals=2500).run(3)  # the budget's shares count too
    with ProcessExecutor(workers=2) as executor:
        pooled = exploration(halving=Halving(rung=4, eta=2), max_fevals=2500, executor=executor).run(3)
    assert stable(pooled.history) == stable(serial.history)
    assert pooled.best.genome == serial.best.genome


def test_halving_keeps_the_runs_budget() -> None:
    state = exploration(halving=Halving(rung=5), max_fevals=1500).run(50)
    assert 1500 <= state.fevals < 1500 + 4 * 30  # spent, then at most a generation of each job still going


def test_halving_needs_an_exploiter_that_can_pause() -> None:
    assert isinstance(CMAES(), Pausable) and not isinstance(EvolutionStrategy(), Pausable)
    with pytest.raises(ValueError, match="halving needs an exploiter whose runs can pause"):
        exploration(exploiter=EvolutionStrategy(), halving=Halving(rung=5))


@dataclass
class Scripted:
    """A paused batch of :class:`ScriptedExploiter`: ``popsize`` evaluations a generation."""

    genome: object
    slot: int
    solve_at: int | None
    stop_at: int
    fevals: int = 1
    generation: int = 0
    solved: bool = False
    fevals_at_solve: int | None = None

    @property
    def done(self) -> bool:
        return self.solved or self.generation >= self.stop_at

    @property
    def own_best(self) -> float:
        return 0.001 * self.generation + {0: 0.0, 1: 0.5, 2: 0.1, 3: 0.4}[self.slot]

    @property
    def best(self) -> float:
        return self.own_best

    @property
    def progress(self) -> float:
        return self.own_best


class ScriptedExploiter:
    """An exploiter whose runs follow a script keyed by (generation, slot): the counts are known."""

    name, keep, popsize = "scripted", 1, 10

    def n_runs(self, *, boost: bool = False) -> int:
        return 1

    def needs_boost(self, stats) -> bool:
        return False

    def planned_generations(self) -> None:
        return None

    def check_task(self, task) -> None:
        pass

    def run_batch(self, genome, task, seeds, *, boost=False, progress=None, max_fevals=None):
        raise AssertionError("halving runs the exploitation through begin/advance/results")

    def begin(self, genome, task, seeds):
        generation, slot = seeds[0].spawn_key[:2]
        return Scripted(genome=genome, slot=slot, solve_at=23 if (generation, slot) == (3, 1) else None,
                        stop_at=15 + 10 * slot)

    def advance(self, batch, task, *, pause_at=None, max_fevals=None, progress=None):
        while not batch.done and (pause_at is None or batch.generation < pause_at):
            batch.generation += 1
            batch.fevals += self.popsize
            if batch.generation == batch.solve_at:
                batch.solved, batch.fevals_at_solve = True, batch.fevals
        return batch

    def results(self, batch, *, stop="paused"):
        return [RunResult(genome=batch.genome, fitness=batch.own_best, fevals=batch.fevals,
                          stats={"generations": batch.generation, "stop": "solved" if batch.solved else stop},
                          solved=batch.solved, fevals_at_solve=batch.fevals_at_solve)]


def test_the_solve_is_counted_as_a_serial_run_spends_it_rung_by_rung() -> None:
    # in process, where the batches advance in place (a pool returns copies; the executors agree: above)
    state = exploration(exploiter=ScriptedExploiter(), halving=Halving(rung=10, eta=2)).run(5)
    assert state.generation == 3 and state.solved_by is not None
    before = state.history[2]["fevals"]
    # generation 3, 4 jobs: rung 0 all to generation 10 (4 x 101), rung 1 slots 1 and 3 (the best own
    # candidates) to 20 (2 x 100), then slot 1 alone, solving at its generation 23 (231 of its own evaluations,
    # 201 of them before this segment)
    assert state.fevals_at_solve == before + 4 * 101 + 2 * 100 + (231 - 201)
    last = [r for r in state.lineage if r["born"] == 3]
    assert [r["stats"]["generations"] for r in last] == [10, 23, 10, 20]
    assert [r["stats"]["stop"] for r in last] == [HALVED, "solved", HALVED, HALVED]
