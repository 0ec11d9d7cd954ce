"""CMA-ES exploitation: improvement, stop criteria, determinism, lockstep batching, config."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from eant_torch.exploitation import CMAES, Exploiter, Fitness, draw_seeds, trainable_genes
from eant_torch.exploitation.base import relative_improvement
from eant_torch.search.exploration import JobResult, Offspring, exploit_job
from eant_torch.genome.linear import Genome, minimal
from eant_torch.tasks.regression import RegressionTask


@pytest.fixture(scope="module")
def task() -> RegressionTask:
    return RegressionTask.tanh_target(n_samples=48, n_inputs=3, n_outputs=2, scale=2.0, seed=1)


@pytest.fixture(scope="module")
def genome():
    return minimal(3, 2, activation="tanh")


def seeds(n: int, entropy: int = 7) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(entropy).spawn(n)


def same(a, b) -> bool:
    return np.array_equal(a.genome.weights, b.genome.weights) and a.fitness == b.fitness and a.fevals == b.fevals


def test_is_an_exploiter():
    assert isinstance(CMAES(), Exploiter)
    assert CMAES().n_runs() == CMAES().n_runs(boost=True) == 3


@pytest.mark.float_bits
def test_improves_minimal_network_well_beyond_start(task, genome):
    (result,) = CMAES(runs=1, max_generations=400).run_batch(genome, task, seeds(1))
    start = result.stats["start_fitness"]
    assert start < -0.3
    assert result.fitness > 0.05 * start  # at least 95 % of the error removed
    assert result.stats["improvement"] == pytest.approx(relative_improvement(start, result.fitness))
    assert result.fevals == 1 + result.stats["generations"] * result.stats["popsize"]
    json.dumps(dict(result.stats))
    # the returned genome really has the reported fitness
    net_fitness = Fitness(result.genome, task, trainable_genes(result.genome, outputs=True))
    assert net_fitness(result.genome.weights[None])[0] == result.fitness


def test_popsize_is_pycma_default(task, genome):
    (result,) = CMAES(runs=1, max_generations=1).run_batch(genome, task, seeds(1))
    n = len(trainable_genes(genome, outputs=False))
    assert result.stats["n_trainable"] == n == 6
    assert result.stats["popsize"] == 4 + int(3 * np.log(n))


def test_stop_tol_std(task, genome):
    (result,) = CMAES(runs=1, tol_std=2e-2).run_batch(genome, task, seeds(1))
    assert result.stats["stop"] == "tol_std"
    assert result.stats["max_std"] < 2e-2
    assert 1 < result.stats["generations"] < 1000


def test_stop_max_generations(task, genome):
    (result,) = CMAES(runs=1, max_generations=7).run_batch(genome, task, seeds(1))
    assert result.stats["stop"] == "max_generations"
    assert result.stats["generations"] == 7


def test_stop_improvement_window(task, genome):
    # an improvement threshold no run can meet: stops exactly when the window first fills
    (result,) = CMAES(runs=1, window=6, tol_improvement=10.0).run_batch(genome, task, seeds(1))
    assert result.stats["stop"] == "tol_improvement"
    assert result.stats["generations"] == 6
    # a zero threshold never fires (best-so-far never decreases): another criterion ends the run
    (result,) = CMAES(runs=1, window=2, tol_improvement=0.0, max_generations=12).run_batch(genome, task, seeds(1))
    assert result.stats["stop"] == "max_generations"


@pytest.mark.float_bits
def test_count_start_or_only_the_runs_own_candidates(task, genome):
    # started at an optimum no candidate beats: counting the start, the run stops when the window first fills;
    # following its own candidates, it goes on while they still improve (here: until the generation cap)
    (optimum,) = CMAES(runs=1, sigma0=0.5, max_generations=400).run_batch(genome, task, seeds(1))
    start = optimum.genome
    kwargs = dict(runs=1, sigma0=2.0, window=5, tol_improvement=1e-9, max_generations=40)
    (counting,) = CMAES(**kwargs).run_batch(start, task, seeds(1, 3))
    (own,) = CMAES(count_start=False, **kwargs).run_batch(start, task, seeds(1, 3))
    assert counting.stats["stop"] == "tol_improvement" and counting.stats["generations"] == 5
    assert own.stats["generations"] > 5
    assert counting.fitness == own.fitness == optimum.fitness  # neither beat the start: the start is the result


def test_without_inherited_weights_the_runs_start_from_zero(task, genome):
    # an offspring of a trained parent: inheriting, its runs start at the parent's optimum; otherwise at
    # zero weights, the same point whatever the parent learned (only the structure is passed on)
    (trained,) = CMAES(runs=1, sigma0=0.5, max_generations=60).run_batch(genome, task, seeds(1))
    kwargs = dict(runs=1, sigma0=0.5, max_generations=3)
    (inherited,) = CMAES(**kwargs).run_batch(trained.genome, task, seeds(1, 3))
    (fresh,) = CMAES(inherit_weights=False, **kwargs).run_batch(trained.genome, task, seeds(1, 3))
    (from_zero,) = CMAES(**kwargs).run_batch(genome, task, seeds(1, 3))  # the untrained minimal net: 0 weights
    assert inherited.stats["start_fitness"] == pytest.approx(trained.fitness, rel=1e-5)  # one row, not a batch
    assert fresh.stats["start_fitness"] == from_zero.stats["start_fitness"] < trained.fitness
    assert same(fresh, from_zero)  # the same draws from the same point: the same run
    outputs = genome.output_genes()
    assert np.array_equal(fresh.genome.weights[outputs], trained.genome.weights[outputs])  # not optimised


def test_optimises_output_weights_only_when_asked(task, genome):
    outputs = genome.output_genes()
    (fixed,) = CMAES(runs=1, max_generations=5).run_batch(genome, task, seeds(1))
    (free,) = CMAES(runs=1, max_generations=5, outputs=True).run_batch(genome, task, seeds(1))
    assert np.array_equal(fixed.genome.weights[outputs], genome.weights[outputs])
    assert not np.array_equal(free.genome.weights[outputs], genome.weights[outputs])
    assert free.stats["n_trainable"] == len(genome)


def test_same_seed_same_result_and_global_rng_untouched(task, genome):
    np.random.seed(12345)
    state = np.random.get_state()
    cma = CMAES(runs=2, max_generations=15)
    first = cma.run_batch(genome, task, seeds(2))
    second = cma.run_batch(genome, task, seeds(2))
    after = np.random.get_state()
    assert all(same(a, b) for a, b in zip(first, second))
    assert state[0] == after[0] and np.array_equal(state[1], after[1]) and state[2:] == after[2:]
    other = cma.run_batch(genome, task, seeds(2, entropy=8))
    assert not np.array_equal(other[0].genome.weights, first[0].genome.weights)


def test_lockstep_runs_equal_runs_alone(task, genome):
    cma = CMAES(tol_std=1e-2, max_generations=300)
    batch = cma.run_batch(genome, task, seeds(3))
    assert len(batch) == 3
    assert len({r.stats["generations"] for r in batch}) > 1  # runs stopped at different times and dropped out
    for seed, result in zip(seeds(3), batch):
        (alone,) = cma.run_batch(genome, task, [seed])
        assert same(alone, result)
    # the same seed in other company, same batch size
    mixed = cma.run_batch(genome, task, [seeds(3)[0], *seeds(2, entropy=99)])
    assert same(mixed[0], batch[0])


def test_a_job_keeps_its_best_results_first(task, genome):
    def job(keep: int) -> JobResult:
        offspring = Offspring(slot=0, parent=None, genome=genome, origin="minimal", boost=False, seeds=tuple(seeds(3)))
        return exploit_job(CMAES(max_generations=10, keep=keep), task, offspring)

    results = job(2)
    assert len(results.kept) == 2 and results.kept[0].fitness >= results.kept[1].fitness
    assert results.fevals == 3 * results.kept[0].fevals
    assert len(job(1).kept) == 1
    assert all(same(a, b) for a, b in zip(results.kept, job(2).kept))

def test_progress_reports(task, genome):
    calls = []
    CMAES(runs=2, max_generations=10, progress_every=4).run_batch(genome, task, seeds(2), progress=calls.append)
    assert [c["generation"] for c in calls] == [4, 8, 10]
    assert calls[-1]["fevals"] == 1 + 2 * 10 * 9
    assert all(set(c) >= {"generation", "fevals", "best"} for c in calls)


class _NaNTask(RegressionTask):
    """Fitness NaN whenever the first input weight is positive."""

    def evaluate(self, net, weights):
        f = super().evaluate(net, weights)
        return torch.where(weights[:, 1] > 0, torch.nan, f)


def test_non_finite_fitness_is_worst(genome):
    base = RegressionTask.tanh_target(n_samples=16, n_inputs=3, n_outputs=2, seed=1)
    task = _NaNTask(inputs=base.inputs, targets=base.targets)
    (result,) = CMAES(runs=1, max_generations=30).run_batch(genome, task, seeds(1))
    assert np.isfinite(result.fitness) and result.fitness > result.stats["start_fitness"]
    assert result.genome.weights[1] <= 0


def test_no_trainable_weights_returns_start():
    task = RegressionTask(inputs=torch.zeros(4, 1), targets=torch.ones(4, 1))
    g = Genome.from_genes([{"kind": "neuron", "id": 0, "inputs": 0, "weight": 1.0, "activation": "linear"}], n_inputs=1, n_outputs=1)
    results = CMAES().run_batch(g, task, seeds(3))
    assert [r.stats["stop"] for r in results] == ["no_trainable_weights"] * 3
    assert all(np.array_equal(r.genome.weights, g.weights) and r.fevals == 1 for r in results)


def test_genome_task_mismatch(task):
    with pytest.raises(ValueError, match="genome"):
        CMAES().run_batch(minimal(4, 2), task, seeds(1))


@pytest.mark.parametrize("key, value", [
    ("sigma0", 0.0), ("sigma0", float("nan")), ("popsize", 1), ("window", 0), ("tol_improvement", -1.0),
    ("tol_std", -1e-3), ("max_generations", 0), ("runs", 0), ("keep", 0), ("keep", 1.5), ("outputs", "yes"),
    ("count_start", 1), ("inherit_weights", 0), ("keep", 4), ("backend", "native"),
    ("progress_every", 0),
])
def test_config_errors_name_the_key(key, value):
    with pytest.raises(ValueError, match=key):
        CMAES(**{key: value})


def test_draw_seeds_is_deterministic():
    a = draw_seeds(np.random.default_rng(3), 4)
    b = draw_seeds(np.random.default_rng(3), 4)
    assert [s.generate_state(2).tolist() for s in a] == [s.generate_state(2).tolist() for s in b]
    assert len({tuple(s.generate_state(2)) for s in a}) == 4
