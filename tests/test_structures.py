"""Initial structures: minimal, full, grow, layered; every one validates, compiles and outputs 0."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from eant_torch.genome.linear import INPUT, JUMPER_FORWARD, JUMPER_RECURRENT, NEURON, Genome, minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.genome.initial import Full, Grow, Layered, Minimal


def depths(genome: Genome) -> list[int]:
    """Hidden levels below the output of every leaf neuron (a neuron with no neuron children)."""
    parent = genome.parents()
    level = np.zeros(len(genome), dtype=int)
    for i in range(len(genome)):
        if parent[i] >= 0:
            level[i] = level[parent[i]] + 1
    neurons = np.flatnonzero(genome.kind == NEURON)
    inner = {int(parent[i]) for i in neurons if parent[i] >= 0}
    return sorted(int(level[g]) for g in neurons if int(g) not in inner)


def check_closed(genome: Genome, n_inputs: int, n_outputs: int) -> None:
    again = Genome.from_dict(genome.to_dict())
    assert again == genome
    assert (genome.n_inputs, genome.n_outputs) == (n_inputs, n_outputs)
    assert genome.output_genes().tolist() == [genome.neuron_index()[j] for j in range(n_outputs)]
    net = compile_genome(genome)
    x = torch.randn(4, n_inputs)
    with torch.inference_mode():
        assert torch.equal(net(x), torch.zeros(4, n_outputs))  # zero weights below the outputs


sizes = st.tuples(st.integers(1, 6), st.integers(1, 3))


@given(sizes=sizes, depth=st.integers(1, 3), width=st.integers(1, 3), fraction=st.sampled_from([0.3, 0.5, 1.0]),
       seed=st.integers(0, 2**16))
def test_full_and_grow_are_valid_and_respect_the_depth(sizes, depth, width, fraction, seed) -> None:
    n_in, n_out = sizes
    full = Full(depth=depth, width=width, input_fraction=fraction).build(
        n_inputs=n_in, n_outputs=n_out, rng=np.random.default_rng(seed))
    check_closed(full, n_in, n_out)
    assert depths(full) == [depth] * (n_out * width**depth)
    assert full.n_hidden == n_out * sum(width**d for d in range(1, depth + 1))
    grown = Grow(depth=depth, width=width, input_fraction=fraction).build(
        n_inputs=n_in, n_outputs=n_out, rng=np.random.default_rng(seed))
    check_closed(grown, n_in, n_out)
    assert max(depths(grown)) <= depth
    leaves = np.flatnonzero(grown.kind == INPUT)
    assert len(leaves) % min(n_in, max(1, math.floor(fraction * n_in + 0.5))) == 0


def test_grow_varies_the_depth() -> None:
    shapes = {tuple(depths(Grow(depth=3).build(n_inputs=4, n_outputs=2, rng=np.random.default_rng(s))))
              for s in range(20)}
    assert len(shapes) > 3
    assert min(min(s) for s in shapes) < 3 and max(max(s) for s in shapes) == 3
    assert Minimal().build(n_inputs=4, n_outputs=2, output_activation="tanh") == minimal(4, 2, activation="tanh")


@pytest.mark.parametrize(("hidden", "weights"), [(5, 98), (10, 163)])
def test_layered_is_the_fully_connected_network(hidden, weights) -> None:
    genome = Layered(hidden=hidden).build(n_inputs=10, n_outputs=3)
    check_closed(genome, 10, 3)
    assert len(genome) == weights and genome.n_hidden == hidden and genome.n_jumpers == 2 * hidden
    # every output reads every hidden neuron (output 0 as its children, the others by forward jumpers)
    w = genome.weights.copy()
    w[:] = 0.0
    hidden_genes = [genome.neuron_index()[i] for i in range(3, 3 + hidden)]
    w[hidden_genes] = 1.0
    w[np.flatnonzero(genome.kind == JUMPER_FORWARD)] = 1.0
    w[genome.output_genes()] = 1.0
    w[np.flatnonzero(genome.kind == INPUT)[: 10]] = 1.0  # first hidden neuron sums the inputs
    net = compile_genome(genome.with_weights(w))
    x = torch.rand(2, 10, dtype=torch.float32)
    with torch.inference_mode():
        y = net(x)
    expected = torch.tanh(x.sum(dim=1, keepdim=True)).expand(2, 3)
    torch.testing.assert_close(y, expected)


def test_layered_recurrent_and_without_direct_connections() -> None:
    genome = Layered(hidden=3, recurrent=True, direct=False).build(n_inputs=4, n_outputs=1)
    check_closed(genome, 4, 1)
    assert (genome.kind == JUMPER_RECURRENT).sum() == 9 and genome.has_recurrence
    assert len(genome) == 1 + 3 * (1 + 4 + 3)


@pytest.mark.parametrize(("build", "message"), [
    (lambda: Full(depth=-1), r"depth must be an integer in \[1, 10\]"),
    (lambda: Full(depth=0), r"depth must be an integer in \[1, 10\] \(depth 0 is initial_structure=minimal\), got 0"),
    (lambda: Grow(depth=0), r"depth must be an integer in \[1, 10\]"),
    (lambda: Full(depth=11), r"depth must be an integer in \[1, 10\]"),
    (lambda: Grow(width=0), r"width must be an integer in \[1, 64\]"),
    (lambda: Full(width=4, depth=6), r"width \*\* depth must be at most 1,024 .*got '4 \*\* 6 = 4,096'"),
    (lambda: Grow(p_leaf=1.5), "p_leaf must be a number in"),
    (lambda: Grow(p_leaf=1.0), r"p_leaf must be a number in \[0, 1\), got 1.0"),
    (lambda: Full(input_fraction=0.0), "input_fraction must be a number in"),
    (lambda: Layered(hidden=0), r"hidden must be an integer in \[1, 4,096\]"),
    (lambda: Layered(recurrent="no"), "recurrent must be a bool"),
    (lambda: Layered(hidden_activation="relu"), "hidden_activation must be one of"),
])
def test_bad_parameters_are_refused(build, message) -> None:
    with pytest.raises(ValueError, match=message):
        build()


def test_the_exploration_starts_from_the_configured_structure() -> None:
    from eant_torch.executors import SerialExecutor
    from eant_torch.exploitation.cmaes import CMAES
    from eant_torch.search.exploration import Exploration
    from eant_torch.genome.mutation import StructuralMutation
    from eant_torch.tasks.regression import RegressionTask

    task = RegressionTask.tanh_target(n_samples=32, n_inputs=3, n_outputs=2, seed=0)
    grow = Grow(depth=2, width=2)
    exploration = Exploration(
        task=task, exploiter=CMAES(max_generations=5), executor=SerialExecutor(), seed=4, population=4,
        mutation=StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0),
        initial_structure=grow,
    )
    state = exploration.run(0)
    rng = np.random.default_rng(np.random.SeedSequence(4, spawn_key=(0, 0, 2)))  # (generation, slot, STRUCTURE)
    expected = grow.build(n_inputs=3, n_outputs=2, rng=rng)
    assert state.lineage[0]["origin"] == "grow"
    assert all(m.genome.replace(weights=expected.weights, step_sizes=None) == expected for m in state.population)
    assert state.next_neuron_id == expected.max_neuron_id() + 1
