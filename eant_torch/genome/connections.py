"""Where structure may change: neuron dependencies and the allowed new or removable connections.

The queries :class:`~eant_torch.genome.mutation.StructuralMutation` draws from:
which forward jumpers keep the network acyclic, which recurrent jumpers and
input connections are new, which input genes may go (never a neuron's last
child). Candidate sets come as ``(genes, columns, allowed)`` arrays so an
operator can pick a parent uniformly and then one of its allowed sources.
"""

from __future__ import annotations

import numpy as np

from eant_torch.genome.linear import INPUT, JUMPER_FORWARD, JUMPER_RECURRENT, NEURON, Genome


def dependency_matrix(genome: Genome) -> tuple[np.ndarray, np.ndarray]:
    """Neuron ids in gene order and ``D[s, p]``: neuron ``s`` depends on neuron ``p``.

    Dependence follows tree edges and forward jumpers, transitively (a neuron
    does not depend on itself; the genome is acyclic).
    """
    return genome.neuron_ids(), genome.dependency_closure()


def forward_jumper_candidates(genome: Genome) -> list[tuple[int, int]]:
    """All ``(parent_gene, source_id)`` where a new forward jumper is allowed.

    The source must not be the parent, must not depend on the parent (no
    cycle), and must not already feed the parent directly (as a tree child or
    through a forward jumper). Sorted by parent gene, then source id.
    """
    return _pairs(*candidate_matrix(genome, forward=True))


def recurrent_jumper_candidates(genome: Genome) -> list[tuple[int, int]]:
    """All ``(parent_gene, source_id)`` where a new recurrent jumper is allowed.

    Any source is allowed (the parent itself included) unless the parent
    already has a recurrent jumper from it. Sorted by parent gene, then source id.
    """
    return _pairs(*candidate_matrix(genome, forward=False))


def candidate_matrix(genome: Genome, *, forward: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neuron genes (rows), source ids ascending (columns) and ``allowed[row, column]``."""
    genes = np.flatnonzero(genome.kind == NEURON)
    if forward:
        ids, depends = dependency_matrix(genome)
        allowed = ~depends.T & ~np.eye(len(ids), dtype=bool)  # allowed[p, s]: s does not depend on p
    else:
        ids = genome.ref[genes]
        allowed = np.ones((len(ids), len(ids)), dtype=bool)
    kinds = (NEURON, JUMPER_FORWARD) if forward else (JUMPER_RECURRENT,)
    row = {int(g): k for k, g in enumerate(genes)}
    column = {int(nid): k for k, nid in enumerate(ids)}
    parent = genome.parents()
    for i in np.flatnonzero(np.isin(genome.kind, kinds) & (parent >= 0)):  # already a direct input
        allowed[row[int(parent[i])], column[int(genome.ref[i])]] = False
    order = np.argsort(ids, kind="stable")
    return genes, ids[order], allowed[:, order]


def input_candidates(genome: Genome) -> list[tuple[int, int]]:
    """All ``(neuron_gene, input_index)`` where a new input connection is allowed.

    The neuron must not already read that input directly. Sorted by neuron
    gene, then input index.
    """
    return _pairs(*input_candidate_matrix(genome))


def removable_inputs(genome: Genome) -> np.ndarray:
    """Indices of the input genes whose neuron has at least one other child."""
    parent = genome.parents()
    inputs = np.flatnonzero(genome.kind == INPUT)
    return inputs[genome.arity[parent[inputs]] >= 2]


def input_candidate_matrix(genome: Genome) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neuron genes (rows), input indices (columns) and ``allowed[row, column]``."""
    genes = np.flatnonzero(genome.kind == NEURON)
    allowed = np.ones((len(genes), genome.n_inputs), dtype=bool)
    row = {int(g): k for k, g in enumerate(genes)}
    parent = genome.parents()
    for i in np.flatnonzero(genome.kind == INPUT):
        allowed[row[int(parent[i])], int(genome.ref[i])] = False
    return genes, np.arange(genome.n_inputs), allowed


def _pairs(genes: np.ndarray, ids: np.ndarray, allowed: np.ndarray) -> list[tuple[int, int]]:
    rows, cols = np.nonzero(allowed)
    return list(zip(genes[rows].tolist(), ids[cols].tolist()))


def pick(genes: np.ndarray, ids: np.ndarray, allowed: np.ndarray, rng: np.random.Generator) -> tuple[int, int]:
    """A parent uniformly among those with candidates, then one of its sources uniformly."""
    rows = np.flatnonzero(allowed.any(axis=1))
    r = int(rows[rng.integers(len(rows))])
    sources = np.flatnonzero(allowed[r])
    return int(genes[r]), int(ids[sources[rng.integers(len(sources))]])
