"""A run's budget in fitness evaluations (``max_fevals``): where it stops, what it keeps, resuming."""

from __future__ import annotations

import numpy as np
import pytest

from eant_torch.executors import ProcessExecutor, SerialExecutor
from eant_torch.exploitation.cmaes import CMAES
from eant_torch.exploitation.es import EvolutionStrategy
from eant_torch.search.exploration import Exploration
from eant_torch.genome.linear import minimal
from eant_torch.genome.mutation import StructuralMutation
from eant_torch.tasks.regression import RegressionTask

TASK = RegressionTask.tanh_target(n_samples=64, n_inputs=3, n_outputs=2, seed=1)
CMA = CMAES(max_generations=200, tol_std=0.0, window=500)


def exploration(max_fevals: int | None, executor=None, exploiter=CMA) -> Exploration:
    return Exploration(task=TASK, exploiter=exploiter, executor=executor or SerialExecutor(), seed=3,
                       population=4, max_fevals=max_fevals,
                       mutation=StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.5, p_remove_forward=0.2,
                                                  input_fraction=1.0))


@pytest.mark.parametrize("exploiter", [CMA, CMAES(max_generations=200, tol_std=0.0, window=500, backend="pycma"),
                                       EvolutionStrategy(generations=50)])
def test_an_exploitation_stops_at_the_generation_that_reaches_its_budget(exploiter):
    genome = minimal(3, 2, activation="tanh")
    results = exploiter.run_batch(genome, TASK, np.random.SeedSequence(0).spawn(3), max_fevals=500)
    spent = sum(r.fevals for r in results) - (len(results) - 1)  # the start point is evaluated once per batch
    stats = results[0].stats
    generation = 3 * (stats["popsize"] if "popsize" in stats else stats["offspring"])
    assert 500 <= spent < 500 + generation
    assert {r.stats["stop"] for r in results} == {"max_fevals"}


def test_a_run_ends_once_its_budget_is_spent_and_can_be_extended():
    budget = 6_000
    state = exploration(budget).run(50)
    assert budget <= state.fevals < budget + 4 * 3 * 200  # at most one more CMA-ES generation per run
    assert 0 < state.generation < 50
    again = exploration(budget).run(50, state)
    assert again.generation == state.generation  # nothing left to spend: the run is complete
    longer = exploration(2 * budget).run(50, state)
    assert longer.generation > state.generation and longer.fevals >= 2 * budget
    assert longer.best.fitness >= state.best.fitness


def test_the_budget_is_shared_the_same_way_on_every_executor():
    serial = exploration(5_000).run(50)
    with ProcessExecutor(workers=2) as executor:
        pooled = exploration(5_000, executor).run(50)
    assert [r["fevals"] for r in pooled.history] == [r["fevals"] for r in serial.history]
    assert pooled.best.genome == serial.best.genome


@pytest.mark.parametrize("value", [0, -5, 1.5, True, "many"])
def test_a_bad_budget_is_named(value):
    with pytest.raises(ValueError, match="max_fevals"):
        exploration(value)
