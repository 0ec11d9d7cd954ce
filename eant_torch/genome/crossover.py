"""NEAT-style crossover of linear genomes (paper section 3.3, Fig. 6).

Genomes that descend from one minimal structure, with neuron ids drawn from
one global counter, agree on what a neuron id means: a neuron keeps its
parent and activation for life (structural mutation never moves or removes a
neuron; it may add or remove its input and jumper genes). Crossover aligns
the two parents on their neuron ids and builds a child holding the common and
the disjoint parts of both:

- each neuron of either parent appears once, under the same parent neuron;
- a neuron's inputs are the union of its inputs in both parents, matched by
  ``(kind, input index or source id, occurrence)``; the order is the first
  parent's, with the second parent's extra genes placed before the next gene
  they share (so the result is deterministic);
- a gene present in both parents is inherited whole (weight, step size and,
  for a neuron, activation) from a parent chosen at random: one fair coin per
  shared gene, drawn in a fixed order (neurons breadth-first from the outputs),
  so one seed gives one child;
- forward jumpers that would close a cycle are dropped, the second parent's
  first (the first parent's jumpers are always compatible with the merged
  tree), as are jumpers whose source neuron is not in the child.

Where the parents disagree on an id (ids not drawn from one counter: a neuron
under different parents, or different output neurons), the first parent's
placement wins and the second parent's conflicting part is left out. The
child always validates.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from eant_torch.checks import check_rng
from eant_torch.genome.linear import JUMPER_FORWARD, JUMPER_RECURRENT, NEURON, Genome

Key = tuple[int, int, int]  # (kind, ref, occurrence among the siblings)
Child = tuple[Key, tuple[int, int], bool]  # (key, (parent, gene) to copy, present in the first parent)


@dataclass
class _Node:
    """A neuron of the child: which parent's gene it copies, and its merged inputs."""

    source: tuple[int, int]  # (parent 0 or 1, gene index)
    children: list[Child] = field(default_factory=list)


class _Tree:
    """One parent as neuron id -> (gene index, parent id, keyed children)."""

    def __init__(self, genome: Genome):
        self.genome = genome
        self.index = genome.neuron_index()
        parent = genome.parents()
        self.parent_id = {
            nid: (None if parent[g] < 0 else int(genome.ref[parent[g]])) for nid, g in self.index.items()
        }
        children: dict[int, list[int]] = {g: [] for g in self.index.values()}
        for i in np.flatnonzero(parent >= 0):
            children[int(parent[i])].append(int(i))
        self.children: dict[int, list[tuple[Key, int]]] = {}
        for nid, g in self.index.items():
            seen: dict[tuple[int, int], int] = {}
            keyed = []
            for c in children[g]:
                kr = (int(genome.kind[c]), int(genome.ref[c]))
                keyed.append(((*kr, seen.get(kr, 0)), c))
                seen[kr] = seen.get(kr, 0) + 1
            self.children[nid] = keyed
        self.outputs = [int(genome.ref[g]) for g in genome.output_genes()]


def crossover(a: Genome, b: Genome, rng: np.random.Generator) -> Genome:
    """A child with the common and disjoint parts of ``a`` and ``b`` (see the module notes)."""
    check_rng(rng)
    if (a.n_inputs, a.n_outputs) != (b.n_inputs, b.n_outputs):
        raise ValueError(f"b has {b.n_inputs} inputs and {b.n_outputs} outputs, but a has "
                         f"{a.n_inputs} and {a.n_outputs}; crossover needs parents of one task")
    trees = (_Tree(a), _Tree(b))
    nodes = _merge(trees, rng)
    _drop_bad_jumpers(nodes)
    return _linearise(trees, nodes)


def _coin(rng: np.random.Generator) -> int:
    return int(rng.random() < 0.5)


def _merge(trees: tuple[_Tree, _Tree], rng: np.random.Generator) -> dict[int, _Node]:
    """Place every neuron once (first parent wins conflicts) and merge each neuron's inputs."""
    ta, tb = trees
    nodes: dict[int, _Node] = {}
    queue = deque(ta.outputs)
    while queue:
        nid = queue.popleft()
        in_a, in_b = nid in ta.index, nid in tb.index
        side = _coin(rng) if in_a and in_b else int(not in_a)
        node = nodes[nid] = _Node((side, trees[side].index[nid]))
        a_children = dict(ta.children[nid]) if in_a else {}
        b_children = dict(
            (k, g) for k, g in tb.children.get(nid, [])  # the first parent's neurons stay where it puts them
            if not (k[0] == NEURON and k[1] in ta.index and ta.parent_id[k[1]] != nid)
        )
        node.children = _merge_children(a_children, b_children, rng)
        queue.extend(key[1] for key, _, _ in node.children if key[0] == NEURON)
    return nodes


def _merge_children(
    a_children: dict[Key, int], b_children: dict[Key, int], rng: np.random.Generator
) -> list[Child]:
    """The union in the first parent's order, the second's extras before their next shared gene."""
    order = list(a_children)
    pending: list[Key] = []
    for key in b_children:
        if key in a_children:
            at = order.index(key)
            order[at:at] = pending
            pending = []
        else:
            pending.append(key)
    order += pending
    merged: list[Child] = []
    for key in order:
        in_a = key in a_children
        if in_a and key in b_children and key[0] != NEURON:  # a neuron's own gene is drawn when it is placed
            side = _coin(rng)
        else:
            side = int(not in_a)
        merged.append((key, (side, (a_children, b_children)[side][key]), in_a))
    return merged


def _drop_bad_jumpers(nodes: dict[int, _Node]) -> None:
    """Remove jumpers to neurons not in the child, then forward jumpers that close a cycle."""
    jumper = (JUMPER_FORWARD, JUMPER_RECURRENT)
    for node in nodes.values():
        node.children = [c for c in node.children if c[0][0] not in jumper or c[0][1] in nodes]
    depends = {nid: [c[0][1] for c in node.children if c[0][0] == NEURON] for nid, node in nodes.items()}
    forward = [(not in_a, nid, key) for nid, node in nodes.items() for key, _, in_a in node.children
               if key[0] == JUMPER_FORWARD]
    forward.sort(key=lambda item: item[0])  # the first parent's jumpers first, otherwise in placement order
    dropped: set[tuple[int, Key]] = set()
    for _, nid, key in forward:
        if _reaches(depends, key[1], nid):
            dropped.add((nid, key))
        else:
            depends[nid].append(key[1])
    for nid, node in nodes.items():
        node.children = [c for c in node.children if (nid, c[0]) not in dropped]


def _reaches(depends: dict[int, list[int]], start: int, target: int) -> bool:
    """Whether ``start`` is ``target`` or depends on it."""
    seen, stack = {start}, [start]
    while stack:
        node = stack.pop()
        if node == target:
            return True
        for dep in depends[node]:
            if dep not in seen:
                seen.add(dep)
                stack.append(dep)
    return False


def _linearise(trees: tuple[_Tree, _Tree], nodes: dict[int, _Node]) -> Genome:
    """Write the child's genes in prefix order, output 0 first."""
    genomes = (trees[0].genome, trees[1].genome)
    with_steps = any(g.step_sizes is not None for g in genomes)
    columns: dict[str, list] = {k: [] for k in ("kind", "ref", "arity", "activation", "weights", "step_sizes")}

    def emit(side: int, gene: int, arity: int) -> None:
        genome = genomes[side]
        columns["kind"].append(int(genome.kind[gene]))
        columns["ref"].append(int(genome.ref[gene]))
        columns["arity"].append(arity)
        columns["activation"].append(int(genome.activation[gene]))
        columns["weights"].append(float(genome.weights[gene]))
        columns["step_sizes"].append(np.nan if genome.step_sizes is None else float(genome.step_sizes[gene]))

    stack: list[Child] = [((NEURON, nid, 0), (0, -1), True) for nid in reversed(trees[0].outputs)]
    while stack:
        key, source, _ = stack.pop()
        if key[0] == NEURON:
            node = nodes[key[1]]
            emit(*node.source, len(node.children))
            stack.extend(reversed(node.children))
        else:
            emit(*source, 0)
    if not with_steps:
        columns["step_sizes"] = None  # type: ignore[assignment]
    a = genomes[0]
    return Genome.from_arrays(n_inputs=a.n_inputs, n_outputs=a.n_outputs, **columns)
