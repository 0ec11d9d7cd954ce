"""Pruning: removal equals zeroed weights, every result validates, the fitness stays within the tolerance."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import rollout
from runs import train_py
from strategies import genomes

from eant_torch.exploitation.cmaes import CMAES
from eant_torch.genome.linear import NEURON, Genome, minimal
from eant_torch.genome.mutation import add_forward_jumper, add_subnetwork
from eant_torch.cli.prune import main
from eant_torch.search.pruning import Pruner, fitness_of, remove, removals
from eant_torch.tasks.regression import RegressionTask


def noisy_task(n_inputs: int, n_outputs: int = 1, seed: int = 0) -> RegressionTask:
    """A target that uses the first two inputs only, with noise (fitness about -0.1, not near 0)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (64, n_inputs))
    y = np.tanh(x[:, [0]] - 0.5 * x[:, [min(1, n_inputs - 1)]]) + 0.1 * rng.normal(size=(64, 1))
    return RegressionTask(inputs=torch.from_numpy(x), targets=torch.from_numpy(np.repeat(y, n_outputs, axis=1)))


@settings(max_examples=50)
@given(genomes())
def test_each_removal_validates_and_computes_what_zeroed_weights_compute(genome: Genome) -> None:
    xs = np.random.default_rng(0).normal(size=(3, 4, genome.n_inputs))
    outputs = set(genome.output_genes().tolist())
    candidates = removals(genome)
    assert {c.gene for c in candidates} == set(range(len(genome))) - outputs
    for candidate in candidates:
        child = remove(genome, candidate.genes)
        assert Genome.from_dict(child.to_dict()) == child
        assert len(child) == len(genome) - len(candidate.genes)
        assert child.ref[child.output_genes()].tolist() == genome.ref[genome.output_genes()].tolist()
        zeroed = genome.weights.copy()
        zeroed[candidate.genes] = 0.0
        np.testing.assert_allclose(rollout(child, xs), rollout(genome.with_weights(zeroed), xs), rtol=0, atol=1e-12)
        if genome.kind[candidate.gene] == NEURON:  # its readers went with it: no jumper names a removed neuron
            ids = set(child.neuron_ids().tolist())
            assert all(int(r) in ids for r in child.ref[child.kind >= 2])


@settings(max_examples=25)
@given(genomes(max_outputs=2), st.sampled_from([0.0, 0.01, 0.1, 0.5]), st.integers(0, 3))
def test_pruning_never_loses_more_than_the_tolerance_and_stays_valid(genome: Genome, tolerance: float,
                                                                     seed: int) -> None:
    task = noisy_task(genome.n_inputs, genome.n_outputs, seed)
    result = Pruner(tolerance=tolerance, reoptimise=0).prune(genome, task)
    start = float(fitness_of(task, genome)[0])
    assert result.start_fitness == start
    fitness = float(fitness_of(task, result.genome)[0])
    assert fitness == result.fitness >= start - tolerance * abs(start)
    assert Genome.from_dict(result.genome.to_dict()) == result.genome
    assert (len(result.genome) < len(genome)) == bool(result.removed) and len(result.genome) <= len(genome)


def trained() -> tuple[Genome, RegressionTask]:
    """A grown, trained network for a target that needs two of its four inputs."""
    task = noisy_task(4)
    g = add_subnetwork(minimal(4, 1, activation="tanh"), parent_gene=0, inputs=[0, 1, 2, 3], new_id=1)
    g = add_forward_jumper(g, parent_gene=0, source_id=1)
    run = CMAES(max_generations=200, runs=1, keep=1, tol_std=1e-4).run_batch(g, task, [np.random.SeedSequence(2)])
    return run[0].genome, task


def test_pruning_with_reoptimisation_shrinks_a_trained_network_within_the_tolerance() -> None:
    genome, task = trained()
    result = Pruner(tolerance=0.01, seed=0).prune(genome, task)
    assert result.fitness >= result.start_fitness - 0.01 * abs(result.start_fitness)
    assert len(result.genome) <= len(genome) - 2 and len(result.removed) >= 2
    assert result.fevals > len(removals(genome))
    again = Pruner(tolerance=0.01, seed=0).prune(genome, task)
    assert again.genome == result.genome  # deterministic for one seed
    tight = Pruner(tolerance=0.0, reoptimise=0).prune(genome, task)
    assert tight.fitness >= tight.start_fitness


def test_the_command_writes_a_new_file_and_never_overwrites_unasked(tmp_path, capsys) -> None:
    source = tmp_path / "best.json"
    minimal(10, 3).with_weights(np.random.default_rng(0).normal(0, 0.1, 33)).save(source)
    before = source.read_text()
    args = [str(source), "--task", "servo3dof", "--tolerance", "0.05", "--reoptimise", "0"]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    pruned = Genome.load(tmp_path / "best_pruned.json")
    saved = json.loads((tmp_path / "best_pruned.json").read_text())
    assert report["weights"] == [33, len(pruned)] and len(pruned) < 33
    assert saved["pruning"]["fitness"] >= saved["pruning"]["bound"] and len(saved["pruning"]["test_fitness"]) == 2
    assert source.read_text() == before
    assert main(args) == 2 and "exists; pass --overwrite" in capsys.readouterr().err
    assert main([*args, "--output", str(source)]) == 2 and source.read_text() == before
    assert main([str(tmp_path / "missing.json"), "--task", "servo3dof", "--output", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize(("options", "message"), [
    ({"tolerance": 1.5}, "tolerance must be a number in"), ({"reoptimise": -1}, "reoptimise must be"),
    ({"generations": 0}, "generations must be"), ({"absolute": 1}, "absolute must be a bool"),
])
def test_bad_pruner_settings_are_refused(options, message) -> None:
    with pytest.raises(ValueError, match=message):
        Pruner(**options)


def test_a_genome_of_another_task_is_refused() -> None:
    with pytest.raises(ValueError, match="the genome has 3 inputs"):
        Pruner().prune(minimal(3, 1), noisy_task(4))


@pytest.mark.slow  # a whole train.py run, then pruning
def test_a_run_with_pruning_saves_the_pruned_champion(tmp_path) -> None:
    run_dir = tmp_path / "run"
    result = train_py(f"hydra.run.dir={run_dir}", "+experiment=cmaes_few", "generations=1", "population=2",
                      "exploitation.max_generations=15", "progress=false", "export=false", "pruning=0.02")
    assert result.returncode == 0, result.stderr
    best, pruned = Genome.load(run_dir / "best.json"), Genome.load(run_dir / "best_pruned.json")
    record = json.loads((run_dir / "best_pruned.json").read_text())["pruning"]
    assert record["weights"] == [len(best), len(pruned)] and len(pruned) < len(best)
    assert record["fitness"] >= record["start_fitness"] - 0.02 * abs(record["start_fitness"])
    assert len(record["test_fitness"]) == 2
