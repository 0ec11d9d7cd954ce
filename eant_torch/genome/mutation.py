"""Structural mutation of linear genomes (paper section 3.3, Fig. 5).

A structural mutation picks a neuron gene and changes its sub-network: it adds
a new sub-network (a hidden neuron fed by network inputs), adds or removes a
forward jumper, adds or removes a recurrent jumper, or adds or removes an
input connection (an input gene; Fig. 5 shows a neuron losing one). A neuron
never loses its last child this way (it would compute a constant), and a new
input connection is one the neuron does not have yet. Sub-networks are never
removed. Every new gene gets weight 0, so the network computes exactly what it
computed before the mutation; new genes get step size NaN ("not set yet")
while copied genes keep theirs. Every operator returns a validated
:class:`~eant_torch.genome.linear.Genome`.

New neuron ids come from a caller-supplied ``next_id`` (one counter for the
whole population, so that an id means the same neuron in every lineage, which
:func:`eant_torch.genome.crossover.crossover` relies on).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from eant_torch.genome.connections import (  # noqa: F401 (re-exported: part of this module's interface)
    candidate_matrix,
    dependency_matrix,
    forward_jumper_candidates,
    input_candidate_matrix,
    input_candidates,
    pick,
    recurrent_jumper_candidates,
    removable_inputs,
)
from eant_torch.checks import check, check_choice, check_in_range, check_probability, check_rng, is_int
from eant_torch.genome.linear import (
    ACTIVATION_CODES,
    ACTIVATIONS,
    INPUT,
    JUMPER_FORWARD,
    JUMPER_RECURRENT,
    NEURON,
    Genome,
)

def new_input_count(n_inputs: int, fraction: float) -> int:
    """How many of ``n_inputs`` network inputs a new hidden neuron reads: ``fraction`` of them, rounded, at least 1."""
    if n_inputs == 0:
        return 0
    return min(n_inputs, max(1, math.floor(fraction * n_inputs + 0.5)))


OPERATORS = ("add_subnetwork", "add_forward", "remove_forward", "add_recurrent", "remove_recurrent",
             "add_input", "remove_input")


class MutationResult(NamedTuple):
    """What :meth:`StructuralMutation.mutate` did.

    ``next_id`` is the next free neuron id (``next_id + new_neurons`` after adding
    sub-networks, unchanged otherwise); ``operator`` is one of
    :data:`OPERATORS`; ``description`` is a one-line note for lineage logs,
    e.g. ``"add subnetwork N7 into N2 (5 inputs)"``.
    """

    genome: Genome
    next_id: int
    operator: str
    description: str


# ---------------------------------------------------------------- operators
def add_subnetwork(
    genome: Genome, *, parent_gene: int, inputs: Sequence[int], new_id: int, activation: str = "tanh"
) -> Genome:
    """Insert neuron ``new_id`` fed by the network ``inputs`` as a new input of ``parent_gene``.

    The new neuron's gene goes right after the parent's gene (the parent's
    arity grows by one), followed by one input gene per entry of ``inputs``;
    all new weights are 0.
    """
    _check_neuron_gene(genome, parent_gene)
    check_choice("activation", activation, ACTIVATIONS)
    check("new_id", is_int(new_id) and new_id >= 0 and int(new_id) not in genome.neuron_index(),
          "an unused non-negative neuron id", new_id)
    inputs = [int(i) for i in inputs]
    bad = [i for i in inputs if not 0 <= i < genome.n_inputs]
    if bad:
        raise ValueError(f"inputs must be indices in [0, {genome.n_inputs}), got {bad[0]}")
    genes = [(NEURON, int(new_id), len(inputs), ACTIVATION_CODES[activation])]
    genes += [(INPUT, i, 0, 0) for i in inputs]
    return _insert_child(genome, parent_gene, genes)


def add_forward_jumper(genome: Genome, *, parent_gene: int, source_id: int) -> Genome:
    """Add a forward jumper from neuron ``source_id`` as a new input of ``parent_gene`` (weight 0).

    Raises ValueError if the source is the parent or depends on it (a cycle).
    """
    _check_neuron_gene(genome, parent_gene)
    index = _check_source(genome, source_id)
    ids, depends = dependency_matrix(genome)
    row = {int(nid): k for k, nid in enumerate(ids)}
    parent_id = int(genome.ref[parent_gene])
    if index == parent_gene or depends[row[int(source_id)], row[parent_id]]:
        raise ValueError(
            f"source_id {source_id} would make a cycle: neuron {source_id} depends on neuron {parent_id}"
            if index != parent_gene
            else f"source_id {source_id} would make a cycle: a forward jumper from a neuron to itself"
        )
    return _insert_child(genome, parent_gene, [(JUMPER_FORWARD, int(source_id), 0, 0)])


def feed_outputs(genome: Genome, *, source_id: int) -> Genome:
    """Add a forward jumper from neuron ``source_id`` into every output neuron that does not read it yet.

    ``source_id`` must not depend on any output neuron (a new sub-network never does).
    """
    for output in range(genome.n_outputs):
        gene = int(genome.output_genes()[output])
        if int(genome.ref[gene]) == source_id or source_id in _direct_sources(genome, gene):
            continue
        genome = add_forward_jumper(genome, parent_gene=gene, source_id=source_id)
    return genome


def _direct_sources(genome: Genome, parent_gene: int) -> set[int]:
    """Neuron ids that ``parent_gene`` reads directly (child neurons and forward jumpers)."""
    end = genome.subnetwork(parent_gene).stop
    sources, position = set(), parent_gene + 1
    while position < end:
        if genome.kind[position] in (NEURON, JUMPER_FORWARD):
            sources.add(int(genome.ref[position]))
        position = genome.subnetwork(position).stop if genome.kind[position] == NEURON else position + 1
    return sources


def add_recurrent_jumper(genome: Genome, *, parent_gene: int, source_id: int) -> Genome:
    """Add a recurrent jumper from neuron ``source_id`` (itself allowed) into ``parent_gene`` (weight 0)."""
    _check_neuron_gene(genome, parent_gene)
    _check_source(genome, source_id)
    return _insert_child(genome, parent_gene, [(JUMPER_RECURRENT, int(source_id), 0, 0)])


def add_input(genome: Genome, *, parent_gene: int, input_index: int) -> Genome:
    """Add an input gene reading network input ``input_index`` as a new input of ``parent_gene`` (weight 0)."""
    _check_neuron_gene(genome, parent_gene)
    check("input_index", is_int(input_index) and 0 <= input_index < genome.n_inputs,
          f"an index in [0, {genome.n_inputs})", input_index)
    return _insert_child(genome, parent_gene, [(INPUT, int(input_index), 0, 0)])


def remove_input(genome: Genome, *, gene: int) -> Genome:
    """Remove the input gene at ``gene``; its parent's arity shrinks by one."""
    _check_gene(genome, "gene", gene, (INPUT,), "an input gene")
    return _remove_child(genome, int(gene))


def remove_jumper(genome: Genome, *, gene: int) -> Genome:
    """Remove the forward or recurrent jumper at ``gene``; its parent's arity shrinks by one."""
    _check_gene(genome, "gene", gene, (JUMPER_FORWARD, JUMPER_RECURRENT), "a jumper gene")
    return _remove_child(genome, int(gene))


def _remove_child(genome: Genome, gene: int) -> Genome:
    """Delete the leaf gene ``gene`` (input or jumper); its parent's arity shrinks by one."""
    parent = int(genome.parents()[gene])
    arity = genome.arity.copy()
    arity[parent] -= 1
    return genome.replace(
        kind=np.delete(genome.kind, gene),
        ref=np.delete(genome.ref, gene),
        arity=np.delete(arity, gene),
        activation=np.delete(genome.activation, gene),
        weights=np.delete(genome.weights, gene),
        step_sizes=None if genome.step_sizes is None else np.delete(genome.step_sizes, gene),
    )


def _check_gene(genome: Genome, name: str, gene: object, kinds: tuple[int, ...], what: str) -> None:
    """``gene`` is the index of a gene of one of ``kinds``."""
    ok = is_int(gene) and 0 <= gene < len(genome) and int(genome.kind[gene]) in kinds
    check(name, ok, f"the index of {what}", gene)


def _check_neuron_gene(genome: Genome, parent_gene: object) -> None:
    _check_gene(genome, "parent_gene", parent_gene, (NEURON,), "a neuron gene")


def _check_source(genome: Genome, source_id: int) -> int:
    index = genome.neuron_index().get(int(source_id))
    if index is None:
        raise ValueError(f"source_id {source_id!r} is not a neuron id of this genome")
    return index


def _insert_child(genome: Genome, parent_gene: int, genes: list[tuple[int, int, int, int]]) -> Genome:
    """Insert ``genes`` (one sub-network) right after ``parent_gene``, weights 0, step sizes NaN."""
    at, n = parent_gene + 1, len(genes)
    kind, ref, arity, act = (np.array(column) for column in zip(*genes))
    parent_arity = genome.arity.copy()
    parent_arity[parent_gene] += 1
    return genome.replace(
        kind=np.insert(genome.kind, at, kind),
        ref=np.insert(genome.ref, at, ref),
        arity=np.insert(parent_arity, at, arity),
        activation=np.insert(genome.activation, at, act),
        weights=np.insert(genome.weights, at, np.zeros(n)),
        step_sizes=None if genome.step_sizes is None else np.insert(genome.step_sizes, at, np.full(n, np.nan)),
    )


# ------------------------------------------------------------- the operator
class StructuralMutation:
    """One random structural change per call, chosen by operator weights.

    ``p_*`` weigh the choice of operator (each in [0, 1], not all zero; they
    are normalised). An operator that cannot apply to the genome at hand (no
    jumper to remove, no allowed jumper to add) is left out of the draw, and
    the weights of the applicable ones are renormalised; when none of the
    positively weighted operators applies, a sub-network is added (always
    possible). New hidden neurons use ``hidden_activation`` and connect to
    ``max(1, round(input_fraction * n_inputs))`` distinct inputs chosen at
    random (all of them for ``input_fraction=1``, the original EANT; 0.5 for
    the CMA-ES variants). The parent neuron is drawn uniformly from the neuron
    genes that admit the operator, then the source (for jumpers) or the input
    (for a new input connection) uniformly; a removed jumper or input gene is
    drawn uniformly from those that may go. ``p_add_input`` and
    ``p_remove_input`` default to 0 (the paper's experiments do not use them).
    ``feed_all_outputs=True`` also connects a new hidden neuron to every
    output neuron it does not feed yet (forward jumpers of weight 0), as a
    neuron of a fully connected hidden layer is; the paper's EANT feeds only
    the chosen parent (the default, ``False``). ``new_neurons`` sub-networks
    are added per ``add_subnetwork`` mutation (the paper: 1), each into a
    parent drawn independently. ``into_outputs=True`` draws a new hidden
    neuron's parent among the output neurons only (with ``feed_all_outputs``
    and no forward-jumper operators the network stays one hidden layer, as a
    hand-picked fully connected one is); the paper draws it among all neurons
    (the default, ``False``). ``self_recurrent=True`` gives a new hidden
    neuron a recurrent jumper from itself (weight 0): a neuron with memory in
    one step, where the paper's operators need two (a sub-network, then a
    recurrent jumper), for tasks that need state (double pole, no velocities).
    """

    def __init__(
        self,
        *,
        p_add_subnetwork: float = 1.0,
        p_add_forward: float = 1.0,
        p_remove_forward: float = 0.5,
        p_add_recurrent: float = 0.0,
        p_remove_recurrent: float = 0.0,
        p_add_input: float = 0.0,
        p_remove_input: float = 0.0,
        input_fraction: float = 1.0,
        hidden_activation: str = "tanh",
        feed_all_outputs: bool = False,
        new_neurons: int = 1,
        into_outputs: bool = False,
        self_recurrent: bool = False,
    ):
        weights = dict(
            p_add_subnetwork=p_add_subnetwork, p_add_forward=p_add_forward, p_remove_forward=p_remove_forward,
            p_add_recurrent=p_add_recurrent, p_remove_recurrent=p_remove_recurrent,
            p_add_input=p_add_input, p_remove_input=p_remove_input,
        )
        for name, value in weights.items():
            check_probability(name, value)
        if not any(weights.values()):
            raise ValueError(f"{', '.join(weights)} are all zero; at least one must be positive")
        check_in_range("input_fraction", input_fraction, 0.0, 1.0, low_open=True)
        check_choice("hidden_activation", hidden_activation, ACTIVATIONS)
        check("feed_all_outputs", isinstance(feed_all_outputs, bool), "a bool", feed_all_outputs)
        self.feed_all_outputs = feed_all_outputs
        check("new_neurons", is_int(new_neurons) and new_neurons >= 1, "an integer >= 1", new_neurons)
        self.new_neurons = int(new_neurons)
        check("into_outputs", isinstance(into_outputs, bool), "a bool", into_outputs)
        self.into_outputs = into_outputs
        check("self_recurrent", isinstance(self_recurrent, bool), "a bool", self_recurrent)
        self.self_recurrent = self_recurrent
        self.p_add_subnetwork = float(p_add_subnetwork)
        self.p_add_forward = float(p_add_forward)
        self.p_remove_forward = float(p_remove_forward)
        self.p_add_recurrent = float(p_add_recurrent)
        self.p_remove_recurrent = float(p_remove_recurrent)
        self.p_add_input = float(p_add_input)
        self.p_remove_input = float(p_remove_input)
        self.input_fraction = float(input_fraction)
        self.hidden_activation = hidden_activation
        self._weights = np.array(list(weights.values()), dtype=np.float64)

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name)!r}" for name in (
            "p_add_subnetwork", "p_add_forward", "p_remove_forward", "p_add_recurrent",
            "p_remove_recurrent", "p_add_input", "p_remove_input", "input_fraction", "hidden_activation",
            "feed_all_outputs", "new_neurons", "into_outputs", "self_recurrent"))
        return f"StructuralMutation({fields})"

    def n_new_inputs(self, n_inputs: int) -> int:
        """How many inputs a new hidden neuron gets."""
        return new_input_count(n_inputs, self.input_fraction)

    def _add_subnetwork(self, genome: Genome, rng: np.random.Generator, new_id: int) -> tuple[Genome, str]:
        """One new hidden neuron ``new_id`` on random inputs, into a random neuron (and every output)."""
        neurons = genome.output_genes() if self.into_outputs else np.flatnonzero(genome.kind == NEURON)
        parent = int(neurons[rng.integers(len(neurons))])
        k = self.n_new_inputs(genome.n_inputs)
        if k == genome.n_inputs:
            inputs = list(range(k))
        else:
            inputs = np.sort(rng.choice(genome.n_inputs, size=k, replace=False)).tolist()
        child = add_subnetwork(genome, parent_gene=parent, inputs=inputs, new_id=new_id,
                               activation=self.hidden_activation)
        note = f"add subnetwork N{new_id} into N{genome.ref[parent]} ({k} inputs)"
        if self.self_recurrent:
            gene = int(np.flatnonzero((child.kind == NEURON) & (child.ref == new_id))[0])
            child = add_recurrent_jumper(child, parent_gene=gene, source_id=new_id)
            note += ", reading itself"
        if self.feed_all_outputs:
            child = feed_outputs(child, source_id=new_id)
            note += ", feeding every output"
        return child, note

    def mutate(self, genome: Genome, rng: np.random.Generator, *, next_id: int) -> MutationResult:
        """Apply one structural change; ``next_id`` must exceed every neuron id in ``genome``."""
        check_rng(rng)
        top = genome.max_neuron_id()
        check("next_id", is_int(next_id) and next_id > top,
              f"an integer above the genome's largest neuron id {top}", next_id)
        next_id = int(next_id)
        forward = candidate_matrix(genome, forward=True) if self.p_add_forward > 0 else None
        recurrent = candidate_matrix(genome, forward=False) if self.p_add_recurrent > 0 else None
        jf = np.flatnonzero(genome.kind == JUMPER_FORWARD)
        jr = np.flatnonzero(genome.kind == JUMPER_RECURRENT)
        new_inputs = input_candidate_matrix(genome) if self.p_add_input > 0 else None
        old_inputs = removable_inputs(genome) if self.p_remove_input > 0 else np.zeros(0, dtype=np.int64)
        applicable = self._weights * np.array(
            [True, forward is not None and forward[2].any(), jf.size > 0,
             recurrent is not None and recurrent[2].any(), jr.size > 0,
             new_inputs is not None and new_inputs[2].any(), old_inputs.size > 0])
        total = applicable.sum()
        choice = 0 if total == 0 else int(rng.choice(len(OPERATORS), p=applicable / total))
        operator = OPERATORS[choice]
        if operator == "add_subnetwork":
            notes, child = [], genome
            for _ in range(self.new_neurons):
                child, note = self._add_subnetwork(child, rng, next_id)
                notes.append(note)
                next_id += 1
            return MutationResult(child, next_id, operator, "; ".join(notes))
        if operator in ("add_forward", "add_recurrent"):
            candidates = forward if operator == "add_forward" else recurrent
            assert candidates is not None  # drawn only when computed and non-empty
            parent, source = pick(*candidates, rng)
            add = add_forward_jumper if operator == "add_forward" else add_recurrent_jumper
            child = add(genome, parent_gene=parent, source_id=source)
            symbol, what = ("JF", "forward") if operator == "add_forward" else ("JR", "recurrent")
            note = f"add {what} jumper {symbol}{source} into N{genome.ref[parent]}"
            return MutationResult(child, next_id, operator, note)
        if operator == "add_input":
            assert new_inputs is not None  # drawn only when computed and non-empty
            parent, index = pick(*new_inputs, rng)
            child = add_input(genome, parent_gene=parent, input_index=index)
            return MutationResult(child, next_id, operator, f"add input I{index} into N{genome.ref[parent]}")
        if operator == "remove_input":
            gene = int(old_inputs[rng.integers(len(old_inputs))])
            parent = int(genome.parents()[gene])
            note = f"remove input I{genome.ref[gene]} from N{genome.ref[parent]}"
            return MutationResult(remove_input(genome, gene=gene), next_id, operator, note)
        genes, symbol, what = (jf, "JF", "forward") if operator == "remove_forward" else (jr, "JR", "recurrent")
        gene = int(genes[rng.integers(len(genes))])
        parent = int(genome.parents()[gene])
        child = remove_jumper(genome, gene=gene)
        note = f"remove {what} jumper {symbol}{genome.ref[gene]} from N{genome.ref[parent]}"
        return MutationResult(child, next_id, operator, note)

