"""Networks of different structures as one population, so that a task scores them all in one call.

A task scores the candidates of one structure: ``task.evaluate(net, W)``
runs ``net(x, weights=W)`` (or ``net.step``) on all of them at once. A
population of different structures (NEAT's) would need one call per
structure, and each call pays the task's fixed cost (for visual servoing,
the simulation kernel's launch: most of a small network's evaluation).
:class:`NetworkBatch` is one module over several compiled networks: row
``r`` of ``W`` holds the weights of genome ``r``, padded to the longest, and
each structure's compiled network runs on its own rows. Genomes that share
a structure share one compiled network. :func:`eant_torch.controls.neat_search.evaluate_genomes` scores a
list of genomes with their own weights in one ``task.evaluate`` call.
Feed-forward networks only (no recurrent state).
"""

from __future__ import annotations

from collections.abc import MutableMapping, Sequence

import numpy as np
import torch
from torch import nn

from eant_torch.genome.linear import Genome
from eant_torch.genome.compiler import CompiledNetwork, compile_genome


def structure_key(genome: Genome) -> bytes:
    """What two genomes share if they differ in their weights only."""
    return b"|".join(a.tobytes() for a in (np.array([genome.n_inputs, genome.n_outputs]), genome.kind, genome.ref,
                                            genome.arity, genome.activation))


class NetworkBatch(nn.Module):
    """Genomes of any structures as one population ``W [P, n_weights]``, P the genomes (build it with :meth:`of`).

    ``forward(x, weights=W)`` and ``step(x, None, W)`` give ``[P, B, n_outputs]``
    as a :class:`~eant_torch.genome.compiler.CompiledNetwork` does for one structure:
    row ``r`` of ``W`` is genome ``r``'s weights (its first ``len(genome)``
    entries; :attr:`weights` holds the genomes' own, zero-padded). ``x`` is
    ``[B, n_inputs]`` (shared) or ``[P, B, n_inputs]``.
    """

    def __init__(self, *, nets: Sequence[CompiledNetwork], rows: Sequence[Sequence[int]], weights: torch.Tensor):
        super().__init__()
        if not nets or len(nets) != len(rows):
            raise ValueError(f"need one row list per network, got {len(nets)} networks and {len(rows)} row lists")
        first = nets[0]
        self.nets = nn.ModuleList(nets)
        self.n_inputs, self.n_outputs, self.n_weights = first.n_inputs, first.n_outputs, weights.shape[1]
        self.has_recurrence, self.n_state, self.state_ids = False, 0, ()
        self.weights, self.population = weights, sum(len(r) for r in rows)
        self._rows = [torch.tensor(list(r), dtype=torch.long) for r in rows]

    @classmethod
    def of(cls, genomes: Sequence[Genome], *, dtype: torch.dtype = torch.float32,
           compiled: MutableMapping[bytes, CompiledNetwork] | None = None) -> NetworkBatch:
        """The batch of ``genomes`` (same inputs and outputs, no recurrent jumpers), in their order.

        ``compiled``: networks compiled before, by :func:`structure_key`; they
        are reused, and the mapping is left holding this batch's networks only.
        """
        if not genomes:
            raise ValueError("a network batch needs at least one genome")
        groups: dict[bytes, list[int]] = {}
        for index, genome in enumerate(genomes):
            if (genome.n_inputs, genome.n_outputs) != (genomes[0].n_inputs, genomes[0].n_outputs):
                raise ValueError(f"genome {index} has {genome.n_inputs} inputs and {genome.n_outputs} outputs, "
                                 f"genome 0 {genomes[0].n_inputs} and {genomes[0].n_outputs}")
            if genome.has_recurrence:
                raise ValueError(f"genome {index} has recurrent jumpers; a network batch is feed-forward only")
            groups.setdefault(structure_key(genome), []).append(index)
        weights = torch.zeros(len(genomes), max(len(g) for g in genomes), dtype=dtype)
        for index, genome in enumerate(genomes):
            weights[index, :len(genome)] = torch.tensor(genome.weights, dtype=dtype)
        known = {} if compiled is None else compiled
        nets = [net if (net := known.get(key)) is not None and net.dtype == dtype
                else compile_genome(genomes[rows[0]], dtype=dtype) for key, rows in groups.items()]
        if compiled is not None:
            compiled.clear()
            compiled.update(zip(groups, nets))
        return cls(nets=nets, rows=list(groups.values()), weights=weights)

    @property
    def dtype(self) -> torch.dtype:
        return self.weights.dtype

    def forward(self, x: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        return self.step(x, None, weights)[0]

    def step(self, x: torch.Tensor, state: torch.Tensor | None = None,
             weights: torch.Tensor | None = None) -> tuple[torch.Tensor, None]:
        """One time step of every row: ``(y [P, B, n_outputs], None)``."""
        if state is not None:
            raise ValueError("a network batch has no recurrent state; pass state=None")
        weights = self.weights if weights is None else weights
        if weights.dim() != 2 or tuple(weights.shape) != (self.population, self.n_weights):
            raise ValueError(f"weights must have shape [{self.population}, {self.n_weights}] (one row per genome), "
                             f"got {list(weights.shape)}")
        y = weights.new_empty(weights.shape[0], x.shape[-2], self.n_outputs)
        for net, rows in zip(self.nets, self._rows):
            w = weights.index_select(0, rows).narrow(1, 0, net.n_weights)
            y[rows] = net(x if x.dim() == 2 else x.index_select(0, rows), weights=w)
        return y, None
