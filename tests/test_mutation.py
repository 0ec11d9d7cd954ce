"""Structural mutation: each operator, the cycle rule, behaviour preservation, ids, determinism."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import rollout
from strategies import genomes

from eant_torch.genome.linear import (
    ACTIVATION_CODES,
    INPUT,
    JUMPER_FORWARD,
    JUMPER_RECURRENT,
    NEURON,
    Genome,
    minimal,
)
from eant_torch.genome.mutation import (
    OPERATORS,
    StructuralMutation,
    add_forward_jumper,
    add_recurrent_jumper,
    add_input,
    add_subnetwork,
    dependency_matrix,
    feed_outputs,
    forward_jumper_candidates,
    input_candidates,
    recurrent_jumper_candidates,
    remove_input,
    remove_jumper,
    removable_inputs,
)
from eant_torch.genome.compiler import compile_genome

ALL = dict(
    p_add_subnetwork=0.4, p_add_forward=0.2, p_remove_forward=0.2, p_add_recurrent=0.1, p_remove_recurrent=0.1
)
ONLY = {  # one operator each (falling back to add_subnetwork where it cannot apply)
    op: StructuralMutation(**{f"p_{o}": float(o == op) for o in OPERATORS}) for op in OPERATORS
}


def fig4(step_sizes: bool = False) -> Genome:
    """The paper's Figure 4 genome: N0 N1 N3 Ix Iy Iy N2 JF3 Ix Iy JR0."""
    genes = [
        dict(kind="neuron", id=0, inputs=2, weight=0.6, activation="linear"),
        dict(kind="neuron", id=1, inputs=2, weight=0.8, activation="linear"),
        dict(kind="neuron", id=3, inputs=2, weight=0.9, activation="linear"), dict(kind="input", input=0, weight=0.1),
        dict(kind="input", input=1, weight=0.4), dict(kind="input", input=1, weight=0.5),
        dict(kind="neuron", id=2, inputs=4, weight=0.2, activation="linear"), dict(kind="jumper_forward", source=3, weight=0.3),
        dict(kind="input", input=0, weight=0.7), dict(kind="input", input=1, weight=0.8),
        dict(kind="jumper_recurrent", source=0, weight=0.2),
    ]
    if step_sizes:
        for i, gene in enumerate(genes):
            gene["step_size"] = 0.01 * (i + 1)
    return Genome.from_genes(genes, n_inputs=2, n_outputs=1)


def outputs(genome: Genome, seed: int = 0, steps: int = 3) -> np.ndarray:
    xs = np.random.default_rng(seed).normal(size=(steps, 5, genome.n_inputs))
    return rollout(genome, xs)


# ------------------------------------------------------------- the operators
def test_add_subnetwork_on_figure_4() -> None:
    g = fig4(step_sizes=True)
    child = add_subnetwork(g, parent_gene=6, inputs=[1], new_id=4, activation="sigmoid")
    assert child.render() == "N0 N1 N3 I0 I1 I1 N2 N4 I1 JF3 I0 I1 JR0"
    assert child.arity[6] == 5 and child.arity[7] == 1
    assert child.activation[7] == ACTIVATION_CODES["sigmoid"]
    assert child.weights[7] == 0.0 and child.weights[8] == 0.0
    np.testing.assert_array_equal(np.delete(child.weights, [7, 8]), g.weights)
    assert np.isnan(child.step_sizes[7]) and np.isnan(child.step_sizes[8])
    np.testing.assert_array_equal(np.delete(child.step_sizes, [7, 8]), g.step_sizes)
    assert add_subnetwork(fig4(), parent_gene=0, inputs=[0, 1], new_id=9).step_sizes is None


@pytest.mark.parametrize(
    ("changes", "name"),
    [(dict(parent_gene=3), "parent_gene"), (dict(parent_gene=11), "parent_gene"), (dict(new_id=2), "new_id"),
     (dict(new_id=-1), "new_id"),
     (dict(new_id=True), "new_id"), (dict(new_id=1.5), "new_id"), (dict(inputs=[2]), "inputs"), (dict(activation="relu"), "activation")],
)
def test_add_subnetwork_rejects_bad_arguments(changes: dict, name: str) -> None:
    args = dict(parent_gene=0, inputs=[0], new_id=7, activation="tanh") | changes
    with pytest.raises(ValueError, match=name):
        add_subnetwork(fig4(), **args)


def test_dependency_matrix_of_figure_4() -> None:
    ids, depends = dependency_matrix(fig4())
    assert ids.tolist() == [0, 1, 3, 2]
    pairs = {(int(ids[s]), int(ids[p])) for s, p in zip(*np.nonzero(depends))}
    assert pairs == {(0, 1), (0, 3), (0, 2), (1, 3), (2, 3)}  # N2 depends on N3 through JF3


def test_forward_jumper_candidates_of_figure_4() -> None:
    # N0 may read N3 (not a direct input); N1 may read N2; N2 may read N1; N3 may read nothing.
    assert forward_jumper_candidates(fig4()) == [(0, 3), (1, 2), (6, 1)]
    child = add_forward_jumper(fig4(), parent_gene=1, source_id=2)
    assert child.render() == "N0 N1 JF2 N3 I0 I1 I1 N2 JF3 I0 I1 JR0"
    assert child.arity[1] == 3 and child.weights[2] == 0.0


@pytest.mark.parametrize(("parent_gene", "source_id"), [(2, 3), (0, 0), (1, 0), (2, 1), (2, 2), (6, 0)])
def test_forward_jumper_that_would_make_a_cycle_is_refused(parent_gene: int, source_id: int) -> None:
    with pytest.raises(ValueError, match="cycle"):
        add_forward_jumper(fig4(), parent_gene=parent_gene, source_id=source_id)


def test_jumper_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="source_id"):
        add_forward_jumper(fig4(), parent_gene=0, source_id=9)
    with pytest.raises(ValueError, match="source_id"):
        add_recurrent_jumper(fig4(), parent_gene=0, source_id=9)
    with pytest.raises(ValueError, match="parent_gene"):
        add_recurrent_jumper(fig4(), parent_gene=4, source_id=0)
    for gene in (0, 3, 11, -1):
        with pytest.raises(ValueError, match="gene"):
            remove_jumper(fig4(), gene=gene)


def test_recurrent_jumper_candidates_and_self_loop() -> None:
    pairs = recurrent_jumper_candidates(fig4())
    assert len(pairs) == 4 * 4 - 1 and (6, 0) not in pairs  # N2 already reads JR0
    child = add_recurrent_jumper(fig4(), parent_gene=1, source_id=1)
    assert child.render() == "N0 N1 JR1 N3 I0 I1 I1 N2 JF3 I0 I1 JR0"
    assert (1, 1) not in recurrent_jumper_candidates(child)


def test_remove_jumper_really_removes() -> None:
    g = fig4(step_sizes=True)
    child = remove_jumper(g, gene=7)
    assert child.render() == "N0 N1 N3 I0 I1 I1 N2 I0 I1 JR0"
    assert child.arity[6] == 3
    np.testing.assert_array_equal(child.weights, np.delete(g.weights, 7))
    np.testing.assert_array_equal(child.step_sizes, np.delete(g.step_sizes, 7))
    assert remove_jumper(child, gene=9).render() == "N0 N1 N3 I0 I1 I1 N2 I0 I1"


# --------------------------------------------------------- StructuralMutation
@pytest.mark.parametrize("name", list(ALL))
@pytest.mark.parametrize("value", [-0.1, 1.5, math.nan, "0.5", True, None])
def test_operator_weights_are_validated(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=name):
        StructuralMutation(**(ALL | {name: value}))


def test_other_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="all zero"):
        StructuralMutation(**dict.fromkeys(ALL, 0.0))
    for fraction in (0.0, 1.5, -1.0, math.nan):
        with pytest.raises(ValueError, match="input_fraction"):
            StructuralMutation(**ALL, input_fraction=fraction)
    with pytest.raises(ValueError, match="hidden_activation"):
        StructuralMutation(**ALL, hidden_activation="relu")
    with pytest.raises(TypeError):
        StructuralMutation(0.5, 0.2, 0.1)  # keyword-only
    mutation = StructuralMutation(**ALL)
    with pytest.raises(ValueError, match="rng"):
        mutation.mutate(minimal(2, 1), np.random.RandomState(0), next_id=1)  # type: ignore[arg-type]
    for bad in (0, -3, 1.5, True):
        with pytest.raises(ValueError, match="next_id"):
            mutation.mutate(minimal(2, 2), np.random.default_rng(0), next_id=bad)  # type: ignore[arg-type]


def test_new_ids_come_from_next_id() -> None:
    rng = np.random.default_rng(1)
    result = ONLY["add_subnetwork"].mutate(minimal(3, 2), rng, next_id=10)
    assert result.operator == "add_subnetwork" and result.next_id == 11
    assert set(result.genome.neuron_ids().tolist()) == {0, 1, 10}
    again = ONLY["add_subnetwork"].mutate(result.genome, rng, next_id=result.next_id)
    assert again.next_id == 12 and 11 in again.genome.neuron_ids()
    jumper = ONLY["add_forward"].mutate(again.genome, rng, next_id=again.next_id)
    assert jumper.operator == "add_forward" and jumper.next_id == 12


def test_descriptions() -> None:
    rng = np.random.default_rng(0)
    g = minimal(4, 2)
    added = ONLY["add_subnetwork"].mutate(g, rng, next_id=5)
    assert added.description in ("add subnetwork N5 into N0 (4 inputs)", "add subnetwork N5 into N1 (4 inputs)")
    forward = ONLY["add_forward"].mutate(minimal(1, 2), rng, next_id=2)
    assert forward.description in ("add forward jumper JF1 into N0", "add forward jumper JF0 into N1")
    removed = ONLY["remove_forward"].mutate(forward.genome, rng, next_id=2)
    assert removed.description == forward.description.replace("add", "remove").replace("into", "from")
    assert removed.genome == minimal(1, 2)
    recurrent = ONLY["add_recurrent"].mutate(minimal(1, 1), rng, next_id=1)
    assert recurrent.description == "add recurrent jumper JR0 into N0"
    gone = ONLY["remove_recurrent"].mutate(recurrent.genome, rng, next_id=1)
    assert gone.description == "remove recurrent jumper JR0 from N0" and gone.genome == minimal(1, 1)


def test_impossible_operator_falls_back() -> None:
    rng = np.random.default_rng(0)
    for op in ("remove_forward", "remove_recurrent", "add_forward"):  # minimal(2, 1): nothing to remove or jump
        result = ONLY[op].mutate(minimal(2, 1), rng, next_id=1)
        assert result.operator == "add_subnetwork" and result.next_id == 2
    # an applicable positively weighted operator is preferred to the fallback
    mixed = StructuralMutation(p_add_subnetwork=0.0, p_add_forward=0.5, p_remove_forward=0.5)
    for seed in range(20):
        assert mixed.mutate(minimal(2, 2), np.random.default_rng(seed), next_id=2).operator == "add_forward"


def test_input_fraction_picks_a_random_subset() -> None:
    half = StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0, input_fraction=0.5)
    assert [half.n_new_inputs(n) for n in range(6)] == [0, 1, 1, 2, 2, 3]
    subsets = set()
    for seed in range(30):
        child = half.mutate(minimal(10, 1), np.random.default_rng(seed), next_id=1).genome
        block = child.subnetwork(int(child.neuron_index()[1]))
        inputs = child.ref[block][1:].tolist()
        assert len(inputs) == 5 and inputs == sorted(set(inputs)) and all(child.kind[block][1:] == INPUT)
        subsets.add(tuple(inputs))
    assert len(subsets) > 10
    full = ONLY["add_subnetwork"].mutate(minimal(10, 1), np.random.default_rng(0), next_id=1).genome
    assert full.render().startswith("N0 N1 I0 I1 I2 I3 I4 I5 I6 I7 I8 I9 I0")
    empty = ONLY["add_subnetwork"].mutate(minimal(0, 1), np.random.default_rng(0), next_id=1).genome
    assert empty.render() == "N0 N1" and empty.arity.tolist() == [1, 0]


def test_operator_frequencies_follow_the_weights() -> None:
    g = add_forward_jumper(add_recurrent_jumper(
        add_subnetwork(minimal(2, 2), parent_gene=0, inputs=[0, 1], new_id=2), parent_gene=0, source_id=0,
    ), parent_gene=0, source_id=1)  # every operator applies
    mutation = StructuralMutation(**ALL)
    rng = np.random.default_rng(0)
    n = 2000
    counts = dict.fromkeys(OPERATORS, 0)
    for _ in range(n):
        counts[mutation.mutate(g, rng, next_id=3).operator] += 1
    for op, weight in zip(OPERATORS, ALL.values()):
        assert abs(counts[op] / n - weight) < 5 * math.sqrt(weight * (1 - weight) / n), counts


def test_same_seed_same_result() -> None:
    def run(seed: int) -> list[Genome]:
        rng, g, next_id, trail = np.random.default_rng(seed), minimal(3, 2), 2, []
        mutation = StructuralMutation(**ALL, input_fraction=0.5)
        for _ in range(25):
            g, next_id, _, _ = mutation.mutate(g, rng, next_id=next_id)
            trail.append(g)
        return trail

    first, second, other = run(7), run(7), run(8)
    assert all(a == b for a, b in zip(first, second))
    assert any(a != b for a, b in zip(first, other))


# ------------------------------------------------------------------ properties
@settings(max_examples=80)
@given(genomes(), st.integers(0, 2**32 - 1))
def test_adding_structure_leaves_the_behaviour_unchanged(genome: Genome, seed: int) -> None:
    rng = np.random.default_rng(seed)
    genome = genome.replace(step_sizes=rng.uniform(0.1, 1.0, size=len(genome)))
    before = outputs(genome, seed)
    next_id = genome.max_neuron_id() + 1
    for op in ("add_subnetwork", "add_forward", "add_recurrent"):
        child = ONLY[op].mutate(genome, rng, next_id=next_id).genome
        np.testing.assert_allclose(outputs(child, seed), before, rtol=0, atol=1e-12)
        new = np.isnan(child.step_sizes)
        assert new.sum() == len(child) - len(genome) > 0
        assert np.all(child.weights[new] == 0.0)
        np.testing.assert_array_equal(child.step_sizes[~new], genome.step_sizes)  # copied genes keep theirs
        np.testing.assert_array_equal(child.weights[~new], genome.weights)


@settings(max_examples=60)
@given(genomes(), st.integers(0, 2**32 - 1))
def test_removal_undoes_an_added_jumper_and_drops_exactly_one(genome: Genome, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for kind, op in ((JUMPER_FORWARD, "add_forward"), (JUMPER_RECURRENT, "add_recurrent")):
        result = ONLY[op].mutate(genome, rng, next_id=genome.max_neuron_id() + 1)
        if result.operator != op:
            continue
        added = _new_gene(genome, result.genome)
        assert result.genome.kind[added] == kind and result.genome.weights[added] == 0.0
        assert remove_jumper(result.genome, gene=added) == genome
    for kind, op in ((JUMPER_FORWARD, "remove_forward"), (JUMPER_RECURRENT, "remove_recurrent")):
        result = ONLY[op].mutate(genome, rng, next_id=genome.max_neuron_id() + 1)
        if result.operator != op:
            assert not np.any(genome.kind == kind)
            continue
        assert len(result.genome) == len(genome) - 1
        assert np.count_nonzero(result.genome.kind == kind) == np.count_nonzero(genome.kind == kind) - 1
        assert np.array_equal(result.genome.neuron_ids(), genome.neuron_ids())  # no neuron removed


def _new_gene(old: Genome, new: Genome) -> int:
    """Index of the single gene inserted into ``old`` to give ``new``.

    Arity is compared too: a jumper inserted right after its parent next to an
    identical gene is told apart by the parent's grown arity.
    """
    for i in range(len(old)):
        if (old.kind[i], old.ref[i], old.arity[i]) != (new.kind[i], new.ref[i], new.arity[i]):
            return i + 1 if old.arity[i] != new.arity[i] else i
    return len(old)


@settings(max_examples=60)
@given(genomes())
def test_forward_jumper_candidates_are_exactly_the_acyclic_new_edges(genome: Genome) -> None:
    candidates = set(forward_jumper_candidates(genome))
    parents = genome.parents()
    for p in np.flatnonzero(genome.kind == NEURON):
        feeding = np.flatnonzero(parents == p)
        direct = {int(genome.ref[i]) for i in feeding if genome.kind[i] in (NEURON, JUMPER_FORWARD)}
        for source in genome.neuron_ids().tolist():
            if (int(p), source) in candidates:
                assert source not in direct
                child = add_forward_jumper(genome, parent_gene=int(p), source_id=source)  # validates: acyclic
                assert child.kind[p + 1] == JUMPER_FORWARD and child.ref[p + 1] == source
            elif source not in direct:
                with pytest.raises(ValueError, match="cycle"):
                    add_forward_jumper(genome, parent_gene=int(p), source_id=source)



# ------------------------------------------------------- input connections
def test_input_candidates_and_removable_inputs_of_figure_4() -> None:
    g = fig4()  # N0 N1 N3 Ix Iy Iy N2 JF3 Ix Iy JR0
    assert input_candidates(g) == [(0, 0), (0, 1), (1, 0)]  # N3 and N2 read both inputs already
    assert removable_inputs(g).tolist() == [3, 4, 5, 8, 9]
    assert removable_inputs(minimal(1, 2)).tolist() == []  # a neuron never loses its last child


def test_add_and_remove_an_input_connection() -> None:
    g = fig4(step_sizes=True)
    added = add_input(g, parent_gene=1, input_index=0)
    assert added.render() == "N0 N1 I0 N3 I0 I1 I1 N2 JF3 I0 I1 JR0"
    assert added.arity[1] == 3 and added.weights[2] == 0.0 and np.isnan(added.step_sizes[2])
    np.testing.assert_allclose(outputs(added), outputs(g), rtol=0, atol=1e-12)
    assert remove_input(added, gene=2) == g
    removed = remove_input(g, gene=5)  # Fig. 5: N1 loses its input Iy
    assert removed.render() == "N0 N1 N3 I0 I1 N2 JF3 I0 I1 JR0" and removed.arity[1] == 1
    assert removable_inputs(removed).tolist() == [3, 4, 7, 8]


@pytest.mark.parametrize(("call", "message"), [
    (lambda g: add_input(g, parent_gene=3, input_index=0), "parent_gene must be the index of a neuron gene"),
    (lambda g: add_input(g, parent_gene=0, input_index=2), r"input_index must be an index in \[0, 2\)"),
    (lambda g: add_input(g, parent_gene=0, input_index=True), "input_index"),
    (lambda g: remove_input(g, gene=7), "gene must be the index of an input gene"),
    (lambda g: remove_input(g, gene=11), "gene must be the index of an input gene"),
])
def test_input_connection_arguments_are_checked(call, message) -> None:
    with pytest.raises(ValueError, match=message):
        call(fig4())


def test_input_operator_descriptions_and_fallback() -> None:
    rng = np.random.default_rng(0)
    added = ONLY["add_input"].mutate(fig4(), rng, next_id=4)
    assert added.operator == "add_input" and added.next_id == 4
    assert added.description in ("add input I0 into N0", "add input I1 into N0", "add input I0 into N1")
    removed = ONLY["remove_input"].mutate(fig4(), rng, next_id=4)
    assert removed.operator == "remove_input" and len(removed.genome) == len(fig4()) - 1
    assert re.fullmatch(r"remove input I[01] from N[123]", removed.description), removed.description
    assert ONLY["remove_input"].mutate(minimal(2, 1), rng, next_id=1).operator == "remove_input"
    for g in (minimal(1, 1), minimal(0, 2)):  # nothing to remove (last children) or to add (no inputs)
        assert ONLY["remove_input"].mutate(g, rng, next_id=2).operator == "add_subnetwork"
    assert ONLY["add_input"].mutate(minimal(2, 1), rng, next_id=1).operator == "add_subnetwork"


EVERY = StructuralMutation(**{f"p_{o}": 0.5 for o in OPERATORS}, input_fraction=0.5)


@settings(max_examples=60)
@given(genomes(), st.integers(0, 2**32 - 1))
def test_every_operator_keeps_the_genome_valid_and_compilable(genome: Genome, seed: int) -> None:
    rng = np.random.default_rng(seed)
    next_id = genome.max_neuron_id() + 1
    for op in OPERATORS:
        result = ONLY[op].mutate(genome, rng, next_id=next_id)
        child = result.genome
        assert Genome.from_dict(child.to_dict()) == child  # validates again from its JSON form
        xs = np.random.default_rng(seed).normal(size=(1, 3, child.n_inputs))
        with torch.inference_mode():
            y = compile_genome(child, dtype=torch.float64)(torch.from_numpy(xs[0]))
        np.testing.assert_allclose(y.numpy(), rollout(child, xs)[0], rtol=0, atol=1e-10)  # compiles, as specified
        if result.operator == "add_input":
            np.testing.assert_allclose(outputs(child, seed), outputs(genome, seed), rtol=0, atol=1e-12)
        if result.operator == "remove_input":
            assert len(child) == len(genome) - 1
            assert np.count_nonzero(child.kind == INPUT) == np.count_nonzero(genome.kind == INPUT) - 1
            assert np.all(child.arity[child.kind == NEURON] >= np.minimum(1, genome.arity[genome.kind == NEURON]))


@pytest.mark.parametrize("seed", range(3))
def test_long_mutation_chains_with_every_operator_stay_valid(seed: int) -> None:
    rng, g, next_id = np.random.default_rng(seed), minimal(4, 2), 2
    seen = set()
    for _ in range(200):
        g, next_id, op, _ = EVERY.mutate(g, rng, next_id=next_id)
        seen.add(op)
    assert seen == set(OPERATORS)
    assert Genome.from_dict(g.to_dict()) == g
    y = compile_genome(g.with_weights(rng.normal(size=len(g))))(torch.randn(3, 4))
    assert y.shape == (3, 2) and torch.isfinite(y).all()


@pytest.mark.parametrize("name", ["p_add_input", "p_remove_input"])
def test_input_operator_weights_are_validated(name: str) -> None:
    for value in (-0.1, 1.5, "0.5", True):
        with pytest.raises(ValueError, match=name):
            StructuralMutation(**ALL, **{name: value})
    assert getattr(StructuralMutation(p_add_subnetwork=0.0, p_add_forward=0.0, p_remove_forward=0.0,
                                      **{name: 1.0}), name) == 1.0


@settings(max_examples=60)
@given(genomes(), st.integers(0, 2**32 - 1))
def test_feed_all_outputs_connects_the_new_neuron_to_every_output_and_changes_nothing(genome: Genome,
                                                                                       seed: int) -> None:
    rng = np.random.default_rng(seed)
    mutation = StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0,
                                  input_fraction=0.5, feed_all_outputs=True)
    result = mutation.mutate(genome, rng, next_id=genome.max_neuron_id() + 1)
    child, new_id = result.genome, result.next_id - 1
    np.testing.assert_allclose(outputs(child, seed), outputs(genome, seed), rtol=0, atol=1e-12)
    ids, depends = dependency_matrix(child)
    row = {int(n): k for k, n in enumerate(ids)}
    for gene in child.output_genes():
        assert depends[row[int(child.ref[gene])], row[new_id]]  # every output reads the new neuron
    assert result.description.endswith("feeding every output")
    assert feed_outputs(child, source_id=new_id) == child  # already fed: nothing added twice


def test_feed_outputs_on_a_minimal_network_adds_one_jumper_per_other_output() -> None:
    parent = minimal(4, 3)
    child = add_subnetwork(parent, parent_gene=0, inputs=[0, 1], new_id=3)
    fed = feed_outputs(child, source_id=3)
    assert len(fed) == len(child) + 2 and (fed.kind == JUMPER_FORWARD).sum() == 2
    with pytest.raises(ValueError, match="feed_all_outputs"):
        StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0, feed_all_outputs=1)


def test_new_neurons_adds_several_subnetworks_in_one_step() -> None:
    parent = minimal(4, 2)
    mutation = StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0,
                                  input_fraction=0.5, new_neurons=3)
    result = mutation.mutate(parent, np.random.default_rng(0), next_id=2)
    assert result.genome.n_hidden == 3 and result.next_id == 5
    assert result.description.count("add subnetwork") == 3
    np.testing.assert_allclose(outputs(result.genome), outputs(parent), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="new_neurons"):
        StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0, new_neurons=0)


def test_into_outputs_grows_one_hidden_layer() -> None:
    mutation = StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0,
                                  feed_all_outputs=True, new_neurons=4, into_outputs=True)
    genome, next_id, rng = minimal(5, 3), 3, np.random.default_rng(0)
    for _ in range(3):
        result = mutation.mutate(genome, rng, next_id=next_id)
        genome, next_id = result.genome, result.next_id
        assert set(re.findall(r" into N(\d+)", result.description)) <= {"0", "1", "2"}  # output neurons only
    assert genome.n_hidden == 12 and compile_genome(genome).n_levels == 2  # one hidden layer, then the outputs
    with pytest.raises(ValueError, match="into_outputs"):
        StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0, into_outputs=1)


@settings(max_examples=40)
@given(genomes(), st.integers(0, 2**32 - 1))
def test_self_recurrent_gives_the_new_neuron_memory_and_changes_nothing(genome: Genome, seed: int) -> None:
    mutation = StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0,
                                  input_fraction=0.5, self_recurrent=True)
    result = mutation.mutate(genome, np.random.default_rng(seed), next_id=genome.max_neuron_id() + 1)
    child, new_id = result.genome, result.next_id - 1
    (gene,) = np.flatnonzero((child.kind == NEURON) & (child.ref == new_id))
    reads = range(gene + 1, child.subnetwork(int(gene)).stop)
    assert [int(child.ref[g]) for g in reads if child.kind[g] == JUMPER_RECURRENT] == [new_id]
    assert (child.kind == JUMPER_RECURRENT).sum() == (genome.kind == JUMPER_RECURRENT).sum() + 1
    np.testing.assert_allclose(outputs(child, seed), outputs(genome, seed), rtol=0, atol=1e-12)  # weight 0
    assert result.description.endswith("reading itself")
    with pytest.raises(ValueError, match="self_recurrent"):
        StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0, self_recurrent="yes")
