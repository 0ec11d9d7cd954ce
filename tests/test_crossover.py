"""Crossover: alignment on neuron ids, inheritance, cycle dropping; closure of all operators together."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import random_genome

from eant_torch.genome.crossover import crossover
from eant_torch.genome.linear import JUMPER_FORWARD, NEURON, Genome, minimal
from eant_torch.genome.mutation import (
    StructuralMutation,
    add_forward_jumper,
    add_recurrent_jumper,
    add_subnetwork,
    remove_jumper,
)

EVERYTHING = StructuralMutation(
    p_add_subnetwork=0.4, p_add_forward=0.3, p_remove_forward=0.1, p_add_recurrent=0.1, p_remove_recurrent=0.1,
    p_add_input=0.1, p_remove_input=0.1, input_fraction=0.5,
)


def structure(g: Genome) -> tuple[list, ...]:
    return g.kind.tolist(), g.ref.tolist(), g.arity.tolist(), g.activation.tolist()


def placement(g: Genome) -> dict[int, int]:
    """Neuron id -> id of the neuron it feeds (-1 for outputs)."""
    parents = g.parents()
    return {nid: (-1 if parents[i] < 0 else int(g.ref[parents[i]])) for nid, i in g.neuron_index().items()}


def gene_keys(g: Genome) -> list[tuple[int, int, int]]:
    """(parent neuron id, kind, ref) per gene: what crossover aligns on."""
    parents = g.parents()
    return [(-1 if parents[i] < 0 else int(g.ref[parents[i]]), int(g.kind[i]), int(g.ref[i])) for i in range(len(g))]


def two_lineages() -> tuple[Genome, Genome]:
    """A common ancestor (2 inputs, 2 outputs, random weights) grown two ways."""
    ancestor = minimal(2, 2).with_weights(np.linspace(0.5, 1.2, 6))
    a = add_subnetwork(ancestor, parent_gene=0, inputs=[0, 1], new_id=2)  # N0 N2 I0 I1 I0 I1 N1 I0 I1
    a = add_forward_jumper(a, parent_gene=6, source_id=2)
    a = a.with_weights(a.weights + 1.0)
    b = add_subnetwork(ancestor, parent_gene=3, inputs=[1], new_id=3)  # N0 I0 I1 N1 N3 I1 I0 I1
    b = add_recurrent_jumper(b, parent_gene=4, source_id=0)
    b = b.with_weights(b.weights - 1.0)
    return a, b


def test_child_holds_common_and_disjoint_parts() -> None:
    a, b = two_lineages()
    child = crossover(a, b, np.random.default_rng(0))
    assert child.render() == "N0 N2 I0 I1 I0 I1 N1 JF2 N3 JR0 I1 I0 I1"
    assert sorted(gene_keys(child)) == sorted(set(gene_keys(a)) | set(gene_keys(b)))
    other = crossover(b, a, np.random.default_rng(0))
    assert other.render() == "N0 N2 I0 I1 I0 I1 N1 N3 JR0 I1 JF2 I0 I1"  # the first parent's order first
    assert sorted(gene_keys(other)) == sorted(gene_keys(child))
    # genes of one parent only keep their weights; shared genes come from either parent
    for i, key in enumerate(gene_keys(child)):
        in_a, in_b = key in gene_keys(a), key in gene_keys(b)
        wa = a.weights[gene_keys(a).index(key)] if in_a else None
        wb = b.weights[gene_keys(b).index(key)] if in_b else None
        assert child.weights[i] in {w for w in (wa, wb) if w is not None}


def test_shared_weights_are_inherited_at_random() -> None:
    base = add_subnetwork(minimal(3, 2), parent_gene=0, inputs=[0, 2], new_id=2)
    a, b = base.with_weights(np.full(len(base), 1.0)), base.with_weights(np.full(len(base), 2.0))
    taken = np.array([crossover(a, b, np.random.default_rng(seed)).weights for seed in range(200)])
    assert set(np.unique(taken)) == {1.0, 2.0}
    share = (taken == 2.0).mean(axis=0)
    assert np.all((share > 0.3) & (share < 0.7)), share  # each gene: a fair coin


def test_crossover_with_itself_or_a_descendant() -> None:
    rng = np.random.default_rng(3)
    a, next_id = minimal(3, 2), 2
    for _ in range(8):
        a, next_id, _, _ = EVERYTHING.mutate(a, rng, next_id=next_id)
    assert crossover(a, a, rng) == a
    b = a
    growth = StructuralMutation(p_add_subnetwork=0.5, p_add_forward=0.3, p_remove_forward=0.0, p_add_recurrent=0.2)
    for _ in range(6):
        b, next_id, _, _ = growth.mutate(b, rng, next_id=next_id)
    assert structure(crossover(a, b, rng)) == structure(b)  # b contains all of a: the union is b, in b's order
    assert structure(crossover(b, a, rng)) == structure(b)


def test_removed_jumper_survives_from_the_other_parent() -> None:
    a, _ = two_lineages()
    b = remove_jumper(a, gene=7)
    assert structure(crossover(b, a, np.random.default_rng(0))) == structure(a)


def test_forward_jumpers_that_would_close_a_cycle_are_dropped() -> None:
    g = add_subnetwork(minimal(2, 1), parent_gene=0, inputs=[0, 1], new_id=1)
    g = add_subnetwork(g, parent_gene=0, inputs=[0, 1], new_id=2)  # N0 N2 I0 I1 N1 I0 I1 I0 I1
    a = add_forward_jumper(g, parent_gene=4, source_id=2)  # N1 reads N2
    b = add_forward_jumper(g, parent_gene=1, source_id=1)  # N2 reads N1
    ab, ba = crossover(a, b, np.random.default_rng(0)), crossover(b, a, np.random.default_rng(0))
    assert structure(ab) == structure(a) and structure(ba) == structure(b)  # the first parent's jumper wins
    c = add_recurrent_jumper(b, parent_gene=1, source_id=1)
    assert crossover(a, c, np.random.default_rng(0)).render() == "N0 N2 JR1 I0 I1 N1 JF2 I0 I1 I0 I1"


def test_step_sizes_travel_with_their_genes() -> None:
    a, b = two_lineages()
    a = a.replace(step_sizes=np.arange(1.0, len(a) + 1))
    child = crossover(a, b, np.random.default_rng(0))
    assert child.step_sizes is not None
    for i, key in enumerate(gene_keys(child)):
        if key not in gene_keys(a):  # from b, which has no step sizes
            assert np.isnan(child.step_sizes[i])
        elif key not in gene_keys(b):
            assert child.step_sizes[i] == a.step_sizes[gene_keys(a).index(key)]
    assert crossover(*two_lineages(), np.random.default_rng(0)).step_sizes is None


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="b has 3 inputs"):
        crossover(minimal(2, 1), minimal(3, 1), np.random.default_rng(0))
    with pytest.raises(ValueError, match="outputs"):
        crossover(minimal(2, 1), minimal(2, 2), np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        crossover(minimal(2, 1), minimal(2, 1), 0)  # type: ignore[arg-type]


def test_same_seed_same_child() -> None:
    rng = np.random.default_rng(5)
    a, b, next_id = minimal(4, 3), minimal(4, 3), 3
    for _ in range(10):
        a, next_id, _, _ = EVERYTHING.mutate(a, rng, next_id=next_id)
        b, next_id, _, _ = EVERYTHING.mutate(b, rng, next_id=next_id)
    a, b = a.with_weights(rng.normal(size=len(a))), b.with_weights(rng.normal(size=len(b)))
    first, second = crossover(a, b, np.random.default_rng(1)), crossover(a, b, np.random.default_rng(1))
    assert first == second
    assert any(crossover(a, b, np.random.default_rng(s)) != first for s in range(2, 12))


def test_unrelated_genomes_still_give_valid_children() -> None:
    """Ids not from one counter (conflicting placements): the first parent wins, the child validates."""
    rng = np.random.default_rng(0)
    crossed = 0
    for _ in range(400):
        a = random_genome(rng, max_inputs=2, max_outputs=2)
        b = random_genome(rng, max_inputs=2, max_outputs=2)
        if (a.n_inputs, a.n_outputs) != (b.n_inputs, b.n_outputs):
            continue
        child = crossover(a, b, rng)  # the Genome constructor validates
        crossed += 1
        assert set(a.neuron_ids().tolist()) <= set(child.neuron_ids().tolist())
        assert set(child.neuron_ids().tolist()) <= set(a.neuron_ids().tolist()) | set(b.neuron_ids().tolist())
        where = placement(child)
        assert all(where[nid] == p for nid, p in placement(a).items())  # the first parent's placement wins
        forward = {k for k in gene_keys(child) if k[1] == JUMPER_FORWARD}
        assert {k for k in gene_keys(a) if k[1] == JUMPER_FORWARD} <= forward  # a's jumpers are never dropped
    assert crossed > 50


# -------------------------------------------------------------------- closure
operations = st.lists(
    st.one_of(
        st.tuples(st.just("mutate"), st.integers(0, 3)),
        st.tuples(st.just("crossover"), st.integers(0, 3), st.integers(0, 3)),
    ),
    min_size=5,
    max_size=30,
)


@settings(max_examples=200)
@given(st.integers(0, 4), st.integers(1, 3), operations, st.integers(0, 2**32 - 1))
def test_operators_are_closed(n_inputs: int, n_outputs: int, ops: list[tuple], seed: int) -> None:
    """Random mutation/crossover sequences in a small population always give valid genomes."""
    rng = np.random.default_rng(seed)
    population = [minimal(n_inputs, n_outputs)] * 4
    next_id = n_outputs
    where: dict[int, int] = {}  # a neuron's parent is fixed for life: alignment relies on it
    for op in ops:
        if op[0] == "mutate":
            result = EVERYTHING.mutate(population[op[1]], rng, next_id=next_id)
            assert result.next_id == next_id + (result.operator == "add_subnetwork")
            child, next_id = result.genome, result.next_id
        else:
            a, b = population[op[1]], population[op[2]]
            child = crossover(a, b, rng)
            assert set(child.neuron_ids().tolist()) == set(a.neuron_ids().tolist()) | set(b.neuron_ids().tolist())
            assert set(gene_keys(child)) == (set(gene_keys(a)) | set(gene_keys(b))) - _cyclic(a, b, child)
        assert isinstance(child, Genome) and child.max_neuron_id() < next_id
        assert child.kind[child.output_genes()].tolist() == [NEURON] * n_outputs
        assert child.ref[child.output_genes()].tolist() == list(range(n_outputs))
        for nid, parent in placement(child).items():
            assert where.setdefault(nid, parent) == parent
        population[op[1]] = child


@pytest.mark.parametrize("seed", range(4))
def test_long_evolution_stays_closed(seed: int) -> None:
    """A longer run (deeper, jumper-rich genomes than hypothesis reaches): every genome validates."""
    rng = np.random.default_rng(seed)
    population, next_id = [minimal(3, 2)] * 6, 2
    for _ in range(150):
        i, j = rng.integers(len(population), size=2)
        if rng.random() < 0.2:
            population[i] = crossover(population[i], population[j], rng)
        else:
            population[i], next_id, _, _ = EVERYTHING.mutate(population[i], rng, next_id=next_id)
        population[i] = population[i].with_weights(rng.normal(size=len(population[i])))
    assert max(g.n_jumpers for g in population) > 5 and max(g.n_hidden for g in population) > 10


def _cyclic(a: Genome, b: Genome, child: Genome) -> set[tuple[int, int, int]]:
    """Forward jumpers of ``b`` missing from the child: each must have closed a cycle."""
    missing = set(gene_keys(b)) - set(gene_keys(a)) - set(gene_keys(child))
    for parent, kind, source in missing:
        assert kind == JUMPER_FORWARD
        with pytest.raises(ValueError, match="cycle"):
            add_forward_jumper(child, parent_gene=child.neuron_index()[parent], source_id=source)
    return missing
