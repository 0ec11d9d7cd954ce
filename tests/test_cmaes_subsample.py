"""CMA-ES on a subsample of the training cases: deterministic per run, results scored on the full set."""

from __future__ import annotations

import numpy as np
import pytest

from eant_torch.exploitation import CMAES
from eant_torch.search.exploration import evaluate_genome
from eant_torch.genome.linear import minimal
from eant_torch.tasks.servo import ServoTask

TASK = ServoTask(dof=3, split="train", seed=0, compiled=False)
GENOME = minimal(TASK.n_inputs, TASK.n_outputs)


def seeds(n: int, entropy: int = 4) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(entropy).spawn(n)


def same(a, b) -> bool:
    return np.array_equal(a.genome.weights, b.genome.weights) and a.fitness == b.fitness


@pytest.mark.parametrize("backend", ["cholesky", "pycma"])
def test_a_subsample_of_the_whole_set_is_the_full_fitness(backend):
    full = CMAES(max_generations=6, backend=backend).run_batch(GENOME, TASK, seeds(2))
    whole = CMAES(max_generations=6, backend=backend, subsample=TASK.n_tasks).run_batch(GENOME, TASK, seeds(2))
    assert all(same(a, b) for a, b in zip(full, whole))
    assert whole[0].stats["subsample"] is None


@pytest.mark.float_bits
def test_subsampled_runs_are_deterministic_per_run_and_keep_full_set_fitness():
    cma = CMAES(max_generations=12, subsample=128)
    batch = cma.run_batch(GENOME, TASK, seeds(3))
    for seed, result in zip(seeds(3), batch):
        (alone,) = cma.run_batch(GENOME, TASK, [seed])  # the same run in other company
        assert same(alone, result)
        assert result.stats["subsample"] == 128
        assert result.fitness == pytest.approx(evaluate_genome(TASK, result.genome), abs=1e-6)  # full set
        assert result.fevals == 1 + result.stats["generations"] * (result.stats["popsize"] + 1)
    other = cma.run_batch(GENOME, TASK, seeds(3, entropy=5))
    assert not np.array_equal(other[0].genome.weights, batch[0].genome.weights)


def test_subsamples_are_fresh_each_generation_and_differ_between_runs():
    cma = CMAES(subsample=64)
    first, second = cma.subsamplers(TASK, seeds(2))
    draws = [first.draw(), first.draw(), second.draw()]
    assert all(len(d) == 64 and len(np.unique(d)) == 64 and d.max() < TASK.n_tasks for d in draws)
    assert not np.array_equal(draws[0], draws[1]) and not np.array_equal(draws[0], draws[2])
    again, _ = cma.subsamplers(TASK, seeds(2))
    assert np.array_equal(again.draw(), draws[0])


@pytest.mark.slow  # a statistical check over long runs
def test_subsampling_improves_the_network_much_like_the_full_set():
    full = max(r.fitness for r in CMAES(max_generations=60).run_batch(GENOME, TASK, seeds(1)))
    sub = max(r.fitness for r in CMAES(max_generations=60, subsample=256).run_batch(GENOME, TASK, seeds(1)))
    start = evaluate_genome(TASK, GENOME)
    assert sub > start + 0.5 * (full - start)


def test_a_bad_subsample_is_named():
    with pytest.raises(ValueError, match="subsample"):
        CMAES(subsample=0)
