"""EANT's self-adaptive ES: improvement, fixed outputs, persistent step sizes, boost, config; the task."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from eant_torch.exploitation import EvolutionStrategy, Exploiter, trainable_genes
from eant_torch.exploitation.base import relative_improvement
from eant_torch.genome.linear import Genome, minimal
from eant_torch.tasks.base import Task
from eant_torch.tasks.regression import RegressionTask


@pytest.fixture(scope="module")
def task() -> RegressionTask:
    return RegressionTask.tanh_target(n_samples=48, n_inputs=3, n_outputs=2, scale=2.0, seed=1)


@pytest.fixture(scope="module")
def genome():
    return minimal(3, 2, activation="tanh")


def seeds(n: int, entropy: int = 5) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(entropy).spawn(n)


def same(a, b) -> bool:
    return (np.array_equal(a.genome.weights, b.genome.weights) and a.fitness == b.fitness
            and np.array_equal(a.genome.step_sizes, b.genome.step_sizes, equal_nan=True))


def test_is_an_exploiter():
    es = EvolutionStrategy()
    assert isinstance(es, Exploiter)
    assert (es.n_runs(), es.n_runs(boost=True)) == (3, 6)


def test_improves_minimal_network_well_beyond_start(task, genome):
    (result,) = EvolutionStrategy(runs=1).run_batch(genome, task, seeds(1))
    start = result.stats["start_fitness"]
    assert start < -0.3
    assert result.fitness > 0.5 * start  # at least half of the error removed in 15 generations
    assert result.stats["improvement"] == pytest.approx(relative_improvement(start, result.fitness))
    assert result.stats["generations"] == 15 and result.stats["stop"] == "generations"
    assert (result.stats["parents"], result.stats["offspring"]) == (8, 56)  # mu = n, lambda = 7n, n = 8 genes
    assert result.fevals == 1 + 15 * 56
    json.dumps(dict(result.stats))


def test_output_weights_stay_fixed(task, genome):
    start = genome.replace(weights=np.where(np.arange(len(genome)) % 4 == 0, 0.7, 0.0))
    (result,) = EvolutionStrategy(runs=1, generations=5).run_batch(start, task, seeds(1))
    outputs = genome.output_genes()
    assert np.array_equal(result.genome.weights[outputs], start.weights[outputs])
    assert not np.array_equal(result.genome.weights, start.weights)
    assert np.isnan(result.genome.step_sizes[outputs]).all()


def test_step_sizes_are_stored_and_reused(task, genome):
    es = EvolutionStrategy(runs=1, generations=10, initial_step_size=0.3)
    assert np.array_equal(es.initial_step_sizes(genome), np.full(len(genome), 0.3))
    (first,) = es.run_batch(genome, task, seeds(1))
    trained = first.genome.step_sizes[trainable_genes(genome, outputs=False)]
    assert np.isfinite(trained).all() and not np.allclose(trained, 0.3)  # adapted, and saved with the genome
    assert np.array_equal(es.initial_step_sizes(first.genome)[trainable_genes(genome, outputs=False)], trained)
    assert first.genome.to_dict()["genes"][1]["step_size"] == trained[0]
    # a NaN (new) gene starts at initial_step_size, the others keep theirs
    steps = np.array(first.genome.step_sizes)
    steps[2] = np.nan
    assert es.initial_step_sizes(first.genome.replace(step_sizes=steps))[2] == 0.3


def test_cascaded_learning_moves_new_genes_most(task, genome):
    """Old genes with tiny step sizes barely move; the new (NaN) gene does the searching."""
    steps = np.full(len(genome), 1e-5)
    steps[genome.output_genes()] = np.nan
    steps[2] = np.nan  # a "new" connection
    start = genome.replace(step_sizes=steps)
    (result,) = EvolutionStrategy(runs=1, initial_step_size=0.5).run_batch(start, task, seeds(1))
    moved = np.abs(result.genome.weights - start.weights)
    assert moved[2] > 0.05
    assert np.delete(moved, 2).max() < 1e-3


def test_boost_uses_more_runs_population_and_generations(task, genome):
    es = EvolutionStrategy(keep=10)
    assert es.population(genome) == (8, 56) and es.population(genome, boost=True) == (16, 112)
    assert es.n_generations() == 15 and es.n_generations(boost=True) == 30
    assert es.n_runs() == 3 and es.n_runs(boost=True) == 6
    results = EvolutionStrategy(generations=2, boost_generations=3).run_batch(genome, task, seeds(2), boost=True)
    assert [(r.stats["generations"], r.stats["offspring"], r.stats["boost"]) for r in results] == [(3, 112, True)] * 2
    assert es.needs_boost({"improvement": 0.01}) and not es.needs_boost({"improvement": 0.2})
    assert EvolutionStrategy(max_generations=4).n_generations(boost=True) == 4


def test_every_offspring_mutates_at_least_one_weight(task, genome):
    es = EvolutionStrategy(runs=1, generations=1, mutation_probability=1e-9)
    calls = []
    es.run_batch(genome, _Recording(task, calls), seeds(1))
    start, offspring = calls[0][0], calls[1]
    changed = (offspring != start).sum(axis=1)
    assert (changed == 1).all()
    assert (offspring[:, genome.output_genes()] == start[genome.output_genes()]).all()


class _Recording:
    """A task that records every weight matrix it evaluates."""

    def __init__(self, task: Task, calls: list):
        self.task, self.calls = task, calls
        self.n_inputs, self.n_outputs = task.n_inputs, task.n_outputs

    def evaluate(self, net, weights):
        self.calls.append(weights.numpy().copy())
        return self.task.evaluate(net, weights)


def test_all_runs_of_a_generation_share_one_evaluation(task, genome):
    calls = []
    EvolutionStrategy(generations=3).run_batch(genome, _Recording(task, calls), seeds(3))
    assert [len(c) for c in calls] == [1, 3 * 56, 3 * 56, 3 * 56]


def test_same_seed_same_result_lockstep_equals_alone_global_rng_untouched(task, genome):
    np.random.seed(4321)
    state = np.random.get_state()
    es = EvolutionStrategy(generations=4)
    batch = es.run_batch(genome, task, seeds(3))
    again = es.run_batch(genome, task, seeds(3))
    assert all(same(a, b) for a, b in zip(batch, again))
    for seed, result in zip(seeds(3), batch):
        assert same(es.run_batch(genome, task, [seed])[0], result)
    after = np.random.get_state()
    assert state[0] == after[0] and np.array_equal(state[1], after[1]) and state[2:] == after[2:]
    assert not same(batch[0], batch[1])

def test_progress_reports(task, genome):
    calls = []
    EvolutionStrategy(generations=5, progress_every=2).run_batch(genome, task, seeds(2), progress=calls.append)
    assert [c["generation"] for c in calls] == [2, 4, 5]
    assert calls[-1]["fevals"] == 2 * (1 + 5 * 56)


def test_no_trainable_weights_returns_start():
    task = RegressionTask(inputs=torch.zeros(4, 1), targets=torch.ones(4, 1))
    g = Genome.from_genes([{"kind": "neuron", "id": 0, "inputs": 0, "weight": 1.0, "activation": "linear"}], n_inputs=1, n_outputs=1)
    (result,) = EvolutionStrategy(runs=1).run_batch(g, task, seeds(1))
    assert result.stats["stop"] == "no_trainable_weights" and result.fevals == 1
    assert np.array_equal(result.genome.weights, g.weights)


@pytest.mark.parametrize("key, value", [
    ("population_factor", 0), ("boost_population_factor", 2.5), ("generations", 0), ("boost_generations", -1),
    ("runs", 0), ("boost_runs", True), ("selection_ratio", 0), ("mutation_probability", 0.0),
    ("mutation_probability", 1.5), ("initial_step_size", -0.1), ("min_step_size", 0.0), ("min_step_size", 1.0),
    ("improvement_threshold", -0.05), ("keep", 0), ("max_generations", 0), ("progress_every", 0),
])
def test_config_errors_name_the_key(key, value):
    with pytest.raises(ValueError, match=key):
        EvolutionStrategy(**{key: value})


# ------------------------------------------------------------ regression task
def test_regression_task_fitness_is_minus_rmse(genome):
    task = RegressionTask.tanh_target(n_samples=10, n_inputs=3, n_outputs=2, seed=3)
    assert isinstance(task, Task) and (task.n_inputs, task.n_outputs) == (3, 2)
    from eant_torch.genome.compiler import compile_genome

    net = compile_genome(genome)
    w = torch.zeros(2, len(genome))  # zero input weights: the tanh network outputs 0
    w[1] = torch.from_numpy(genome.weights.copy()).float()
    f = task.evaluate(net, w)
    expected = -task.targets.square().mean().sqrt()
    assert f.shape == (2,) and torch.allclose(f, expected.expand(2))
    assert math.isclose(float(f[0]), float(expected), rel_tol=1e-6)


def test_regression_task_is_seeded_and_validated():
    a = RegressionTask.tanh_target(seed=4)
    b = RegressionTask.tanh_target(seed=4)
    assert torch.equal(a.inputs, b.inputs) and torch.equal(a.targets, b.targets)
    assert not torch.equal(a.inputs, RegressionTask.tanh_target(seed=5).inputs)
    with pytest.raises(ValueError, match="targets"):
        RegressionTask(inputs=torch.zeros(4, 2), targets=torch.zeros(3, 1))
    with pytest.raises(ValueError, match="inputs"):
        RegressionTask(inputs=torch.zeros(4), targets=torch.zeros(4, 1))
    with pytest.raises(ValueError, match="n_samples"):
        RegressionTask.tanh_target(n_samples=0)
