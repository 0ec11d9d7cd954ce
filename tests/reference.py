"""Reference interpreter: the paper's right-to-left stack machine, in float64 numpy.

Written from the gene table in docs/design.md alone, independently of
``eant_torch.genome.compiler``, so the compiler can be checked against it. It is
vectorised over samples only (every value is a ``[B]`` array) and is slow by
design: one Python step per gene.

- ``input`` pushes ``w * x[input]``;
- ``neuron`` pops ``k`` values, ``a = act(sum)``, records ``a``, pushes ``w * a``;
- ``jumper_forward`` pushes ``w * a_source(t)``; if the source has not been
  evaluated yet in the scan, its sub-network is evaluated first (recursively);
- ``jumper_recurrent`` pushes ``w * a_source(t - 1)`` (zero at the first step).

Output ``j`` is the value pushed by the ``j``-th top-level neuron from the left.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from eant_torch.genome.linear import INPUT, JUMPER_FORWARD, JUMPER_RECURRENT, NEURON, Genome

_ACTIVATIONS = (
    lambda s: s,
    np.tanh,
    lambda s: 1.0 / (1.0 + np.exp(-s)),
)

Activations = dict[int, np.ndarray]  # neuron id -> activation per sample [B]


def step(
    genome: Genome,
    x: np.ndarray,
    previous: Mapping[int, np.ndarray] | None = None,
    *,
    weights: Sequence[float] | np.ndarray | None = None,
) -> tuple[np.ndarray, Activations]:
    """One time step: ``x [B, n_inputs]`` -> (outputs ``[B, n_outputs]``, activations by neuron id).

    ``previous`` holds the previous step's activations (``None``: the first
    step, every recurrent jumper reads zero). ``weights`` overrides the genome's.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != genome.n_inputs:
        raise ValueError(f"x must have shape [B, {genome.n_inputs}], got {x.shape}")
    w = np.asarray(genome.weights if weights is None else weights, dtype=np.float64)
    if w.shape != (len(genome),):
        raise ValueError(f"weights must have shape ({len(genome)},), got {w.shape}")
    previous = {} if previous is None else previous
    batch = x.shape[0]
    zero = np.zeros(batch)
    gene_of = genome.neuron_index()
    values = genome.integer_values()
    current: Activations = {}

    def subnetwork_end(start: int) -> int:
        return start + int(np.flatnonzero(np.cumsum(values[start:]) == 1)[0]) + 1

    def run(start: int, end: int) -> list[np.ndarray]:
        """Scan genes ``end - 1`` down to ``start``; return the stack, leftmost value first."""
        stack: list[np.ndarray] = []
        for i in range(end - 1, start - 1, -1):
            kind, ref = int(genome.kind[i]), int(genome.ref[i])
            if kind == INPUT:
                stack.append(w[i] * x[:, ref])
            elif kind == JUMPER_RECURRENT:
                stack.append(w[i] * previous.get(ref, zero))
            elif kind == JUMPER_FORWARD:
                if ref not in current:
                    source = gene_of[ref]
                    run(source, subnetwork_end(source))
                stack.append(w[i] * current[ref])
            elif kind == NEURON:
                total = zero.copy()
                for _ in range(int(genome.arity[i])):
                    total = total + stack.pop()
                activation = _ACTIVATIONS[int(genome.activation[i])](total)
                current[ref] = activation
                stack.append(w[i] * activation)
            else:
                raise ValueError(f"gene {i}: unknown kind {kind}")
        return stack[::-1]

    outputs = run(0, len(genome))
    if len(outputs) != genome.n_outputs:
        raise ValueError(f"the scan left {len(outputs)} values, expected {genome.n_outputs}")
    return np.stack(outputs, axis=1), current


def rollout(
    genome: Genome,
    xs: np.ndarray,
    *,
    weights: Sequence[float] | np.ndarray | None = None,
) -> np.ndarray:
    """Run ``xs [T, B, n_inputs]`` step by step from zero state; outputs ``[T, B, n_outputs]``."""
    previous: Activations | None = None
    ys = []
    for x in np.asarray(xs, dtype=np.float64):
        y, previous = step(genome, x, previous, weights=weights)
        ys.append(y)
    return np.stack(ys)
