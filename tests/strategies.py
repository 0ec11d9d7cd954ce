"""Random valid genomes, built constructively: a hypothesis strategy and a plain function.

Construction: grow one random tree per output (neurons of every activation,
including neurons with no inputs, input genes and jumper slots), give the
neurons distinct random ids, then turn each jumper slot into a forward jumper
to a neuron that does not depend on the slot's neuron (so the graph stays
acyclic), or into a recurrent jumper to any neuron (self-loops included).
Every genome is valid by construction; :class:`~eant_torch.genome.linear.Genome`
validates it once more.

``genomes()`` draws every choice from hypothesis, so failures shrink to small
genomes; ``random_genome(rng)`` makes the same distribution from a
``numpy.random.Generator`` for tests and benchmarks elsewhere. ``FIGURE4`` is
the paper's Figure 4 genome in JSON form (activations are our choice: the
paper does not give them).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from hypothesis import strategies as st

from eant_torch.genome.linear import ACTIVATIONS, INPUT, JUMPER_FORWARD, JUMPER_RECURRENT, NEURON, Genome

FIGURE4 = {
    "format": "eant-genome/1",
    "n_inputs": 2,
    "n_outputs": 1,
    "genes": [
        {"kind": "neuron", "id": 0, "inputs": 2, "weight": 0.6, "activation": "linear"},
        {"kind": "neuron", "id": 1, "inputs": 2, "weight": 0.8, "activation": "tanh"},
        {"kind": "neuron", "id": 3, "inputs": 2, "weight": 0.9, "activation": "sigmoid"},
        {"kind": "input", "input": 0, "weight": 0.1},
        {"kind": "input", "input": 1, "weight": 0.4},
        {"kind": "input", "input": 1, "weight": 0.5},
        {"kind": "neuron", "id": 2, "inputs": 4, "weight": 0.2, "activation": "tanh"},
        {"kind": "jumper_forward", "source": 3, "weight": 0.3},
        {"kind": "input", "input": 0, "weight": 0.7},
        {"kind": "input", "input": 1, "weight": 0.8},
        {"kind": "jumper_recurrent", "source": 0, "weight": 0.2},
    ],
}
FIGURE4_RENDER = "N0 N1 N3 Ix Iy Iy N2 JF3 Ix Iy JR0"

_SLOT = -1  # placeholder kind for a jumper slot, resolved after the trees are grown

IntChoice = Callable[[int, int], int]  # (low, high) -> an integer in [low, high]
FloatChoice = Callable[[], float]


def build_genome(
    choose: IntChoice,
    weight: FloatChoice,
    *,
    max_inputs: int = 4,
    max_outputs: int = 3,
    max_genes: int = 40,
    max_depth: int = 4,
    max_arity: int = 4,
) -> Genome:
    """A random valid genome from an integer chooser and a weight source.

    ``choose(lo, hi)`` returns an integer in ``[lo, hi]``; small values give
    small genomes (hypothesis shrinks towards them).
    """
    n_inputs = choose(1, max_inputs)
    n_outputs = choose(1, max_outputs)
    kind: list[int] = []
    arity: list[int] = []
    act: list[int] = []
    ref: list[int] = []  # input index for inputs, neuron number (renamed to ids later) for neurons
    parent: list[int] = []  # gene index of the neuron this gene feeds, -1 at the top
    neurons: list[int] = []  # gene index of neuron number n

    def grow(depth: int, up: int) -> None:
        gene = len(kind)
        kind.append(NEURON); arity.append(0); act.append(choose(0, len(ACTIVATIONS) - 1))
        ref.append(len(neurons)); parent.append(up)
        neurons.append(gene)
        budget = max(0, max_genes - gene - 1)
        k = choose(0, min(max_arity, budget)) if budget else 0
        arity[gene] = k
        for _ in range(k):
            # 0: input, 1: jumper slot, 2-3: hidden neuron (about one new neuron per neuron: sizes vary widely)
            child = choose(0, 3) if depth < max_depth and len(kind) < max_genes else choose(0, 1)
            if child >= 2:
                grow(depth + 1, gene)
            else:
                kind.append(INPUT if child == 0 else _SLOT)
                ref.append(choose(0, n_inputs - 1) if child == 0 else 0)
                arity.append(0); act.append(0); parent.append(gene)

    for _ in range(n_outputs):
        grow(0, -1)

    # Dependencies between neuron numbers (tree edges, then accepted forward jumpers).
    number_of = {gene: n for n, gene in enumerate(neurons)}
    depends: list[set[int]] = [set() for _ in neurons]
    for gene, up in enumerate(parent):
        if up >= 0 and kind[gene] == NEURON:
            depends[number_of[up]].add(number_of[gene])

    def reaches(start: int, target: int) -> bool:
        seen, todo = {start}, [start]
        while todo:
            node = todo.pop()
            if node == target:
                return True
            for dep in depends[node] - seen:
                seen.add(dep)
                todo.append(dep)
        return False

    for gene in range(len(kind)):
        if kind[gene] != _SLOT:
            continue
        owner = number_of[parent[gene]]
        if choose(0, 1) == 0:
            kind[gene], ref[gene] = JUMPER_RECURRENT, choose(0, len(neurons) - 1)
            continue
        allowed = [n for n in range(len(neurons)) if not reaches(n, owner)]
        if allowed:
            source = allowed[choose(0, len(allowed) - 1)]
            kind[gene], ref[gene] = JUMPER_FORWARD, source
            depends[owner].add(source)
        else:
            kind[gene], ref[gene] = JUMPER_RECURRENT, choose(0, len(neurons) - 1)

    # Distinct, non-contiguous ids: id of neuron number n is ids[n].
    # (n + N*c is injective in n because n = id mod N.)
    ids = [n + choose(0, 2) * len(neurons) for n in range(len(neurons))]
    genome_ref = [ids[r] if kind[g] in (NEURON, JUMPER_FORWARD, JUMPER_RECURRENT) else r for g, r in enumerate(ref)]
    return Genome.from_arrays(
        n_inputs=n_inputs,
        n_outputs=n_outputs,
        kind=kind,
        ref=genome_ref,
        arity=arity,
        activation=act,
        weights=[weight() for _ in kind],
    )


def random_genome(
    rng: np.random.Generator,
    *,
    max_inputs: int = 4,
    max_outputs: int = 3,
    max_genes: int = 40,
    max_depth: int = 4,
    max_arity: int = 4,
    weight_scale: float = 1.5,
) -> Genome:
    """A random valid genome of random size with every gene kind; weights uniform in ``±weight_scale``."""
    return build_genome(
        lambda lo, hi: int(rng.integers(lo, hi + 1)),
        lambda: float(rng.uniform(-weight_scale, weight_scale)),
        max_inputs=max_inputs,
        max_outputs=max_outputs,
        max_genes=max_genes,
        max_depth=max_depth,
        max_arity=max_arity,
    )


@st.composite
def genomes(
    draw: st.DrawFn,
    *,
    max_inputs: int = 4,
    max_outputs: int = 3,
    max_genes: int = 40,
    max_depth: int = 4,
    max_arity: int = 4,
    weight_scale: float = 1.5,
) -> Genome:
    """Hypothesis strategy: random valid genomes (shrinking towards few, small genes)."""
    weights = st.floats(-weight_scale, weight_scale, allow_nan=False, allow_infinity=False)
    return build_genome(
        lambda lo, hi: draw(st.integers(lo, hi)),
        lambda: draw(weights),
        max_inputs=max_inputs,
        max_outputs=max_outputs,
        max_genes=max_genes,
        max_depth=max_depth,
        max_arity=max_arity,
    )
