"""Networks of different structures as one population: each genome scored as if it were alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from strategies import random_genome

from eant_torch.search.exploration import evaluate_genome
from eant_torch.genome.linear import minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.controls.neat_search import evaluate_genomes
from eant_torch.genome.mixed import NetworkBatch, structure_key
from eant_torch.tasks.servo import ServoTask


@pytest.mark.float_bits
@pytest.mark.parametrize("objective", ["one_step", "closed_loop"])
def test_a_network_batch_scores_each_genome_as_alone(objective: str) -> None:
    task = ServoTask(dof=3, compiled=False, objective=objective, steps=2)
    rng = np.random.default_rng(3)
    genomes = [minimal(10, 3, weight=0.05), minimal(10, 3, weight=-0.02)]
    while len(genomes) < 8:
        genome = random_genome(rng, max_inputs=10, max_outputs=3, max_genes=30)
        if (genome.n_inputs, genome.n_outputs) == (10, 3) and not genome.has_recurrence:
            genomes.append(genome)
    batched = evaluate_genomes(task, genomes, compiled={})
    alone = np.array([evaluate_genome(task, genome) for genome in genomes])
    np.testing.assert_array_equal(batched, alone)
    assert len(NetworkBatch.of(genomes).nets) == len(genomes) - 1  # the two minimal genomes share a network


def test_a_network_batch_runs_each_row_through_its_own_network() -> None:
    rng = np.random.default_rng(5)
    genomes = [random_genome(rng, max_inputs=3, max_outputs=2, max_genes=25) for _ in range(40)]
    genomes = [g for g in genomes if (g.n_inputs, g.n_outputs) == (3, 2) and not g.has_recurrence][:6]
    assert len(genomes) >= 3
    batch = NetworkBatch.of(genomes, dtype=torch.float64)
    x = torch.tensor(rng.normal(size=(5, 3)))
    per_candidate = x.expand(len(genomes), 5, 3)
    with torch.inference_mode():
        for y in (batch(x, weights=batch.weights), batch.step(per_candidate, None, batch.weights)[0]):
            for row, genome in enumerate(genomes):
                torch.testing.assert_close(y[row], compile_genome(genome, dtype=torch.float64)(x), rtol=0, atol=0)
    assert structure_key(genomes[0]) == structure_key(genomes[0].with_weights(genomes[0].weights * 2))


def test_a_network_batch_refuses_what_it_cannot_run() -> None:
    with pytest.raises(ValueError, match="at least one genome"):
        NetworkBatch.of([])
    with pytest.raises(ValueError, match="genome 1 has 4 inputs and 3 outputs, genome 0 10 and 3"):
        NetworkBatch.of([minimal(10, 3), minimal(4, 3)])
    batch = NetworkBatch.of([minimal(2, 1), minimal(2, 1)])
    with pytest.raises(ValueError, match=r"weights must have shape \[2, 3\]"):
        batch(torch.zeros(4, 2), weights=torch.zeros(3, 3))
    with pytest.raises(ValueError, match="no recurrent state"):
        batch.step(torch.zeros(4, 2), torch.zeros(2, 0, 4), batch.weights)
