"""Compile a linear genome into a population-batched ``torch.nn.Module``.

``net = compile_genome(genome)`` is built once per structure and then run many
times: ``net(x)`` uses the genome's own weights, ``net(x, weights=W)`` runs
``P`` weight vectors (one row of ``W`` per candidate) on ``B`` samples in one
pass, and ``net.step`` carries recurrent state between time steps.

Kernel. Each neuron is evaluated once per step, in the levels of the DAG of
tree edges and forward jumpers (a neuron's level is one more than the highest
level it reads; recurrent jumpers read the previous step and do not count).
All activations live in one tensor ``N [P, n_neurons, B]`` whose columns are
sorted by (level, activation), so a level is a contiguous slice and each
activation group inside it is a contiguous sub-slice. Every gene's weight has
a precomputed slot in a flat per-candidate buffer ``F [P, n_slots]`` filled by
one ``index_add_`` (genes that share a slot, e.g. two input genes of one neuron
reading the same input, add up); slices of ``F`` viewed as dense matrices give

- the input weights ``[P, n_neurons, n_inputs]``: one matmul with ``x``
  gives every neuron's input contribution (a single ``[P * n_neurons, n_inputs]
  @ [n_inputs, B]`` GEMM when ``x`` is shared by all candidates);
- the recurrent weights: one batched matmul with the previous state;
- per level, the weights from lower-level neurons: one batched matmul
  ``[P, m, k] @ N[:, lo:start]`` added into the level's slice, then the
  activations in place.

Python work per pass is therefore proportional to the number of levels, not
to the genome's size, and there is no loop over ``P`` or ``B``. Slices are
taken with ``narrow`` (cheaper per call than ``tensor[:, a:b]``). For the
networks EANT grows this dense form is faster than per-edge gathers
(measurements: ``docs/measurements.md``).

tanh. A tanh neuron computes ``tanh(a) = 2 sigmoid(2 a) - 1``: the weights
feeding it are doubled (exactly) as ``F`` is filled, then one in-place
sigmoid and one fused ``2 s - 1``. On CPU that is much cheaper than
``torch.tanh`` (Sleef's 1-ulp tanh), which costs more than the servo kernel
itself for a network of 10 hidden neurons (``docs/measurements.md``); the
result is within 2e-7 of ``torch.tanh`` in float32 (4e-16 in float64).

Non-finite inputs: a NaN or infinite input value makes the outputs that depend
on it NaN (or inf), and may make every output of that sample NaN, because the
dense kernel multiplies it by zero weights; other samples (and, for a NaN
weight, other candidates) are never affected. Keep inputs finite for exact
agreement with the stack machine.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from eant_torch.checks import check_instance
from eant_torch.genome.linear import INPUT, JUMPER_RECURRENT, NEURON, Genome

__all__ = ["CompiledNetwork", "NetworkLayout", "compile_genome", "export_network"]

_LINEAR, _TANH, _SIGMOID = 0, 1, 2


class _Level(NamedTuple):
    """One level of the DAG, as the plain ints the forward pass reads.

    Neuron columns ``[start, start + m)``: linear first, then ``n_tanh`` tanh
    neurons from column ``tanh_start``, then ``n_sigmoid`` sigmoid neurons from
    column ``sigmoid_start``.
    Inputs from lower-level neurons: the weight block ``F[:, offset:offset + m * k]``
    viewed ``[m, k]`` times neuron columns ``[lo, lo + k)`` (``k == 0``: none).
    """

    start: int
    m: int
    tanh_start: int
    n_tanh: int
    sigmoid_start: int
    n_sigmoid: int
    lo: int
    k: int
    offset: int


@dataclass(frozen=True)
class NetworkLayout:
    """The compiled kernel's layout as plain arrays (:meth:`CompiledNetwork.layout`), for other kernels to run.

    A pass, for one candidate ``w [L]`` and one sample ``x [n_inputs]``:
    ``F = zeros(n_slots)``, then ``F[slots[i]] += w[i] * weight_scale[i]`` in
    gene order; every neuron column ``c`` starts at
    ``sum_j F[c * n_inputs + j] * x[j]``; with a previous state ``s [n_state]``
    (none at the first step) columns ``rec_lo + r`` for ``r < rec_rows`` add
    ``sum_j F[rec_offset + r * n_state + j] * s[j]``; then each level row
    ``(start, m, tanh_start, n_tanh, sigmoid_start, n_sigmoid, lo, k, offset)``
    adds ``sum_c F[offset + r * k + c] * N[lo + c]`` to column ``start + r``
    and applies its activations (tanh as ``2 sigmoid(.) - 1``: the doubled
    weights already carry the 2). Output ``j`` is
    ``N[output_columns[j]] * F[output_offset + j]``, the new state
    ``N[state_columns]``. Each sum runs from 0 in index order, dense zeros
    included: the order the forward pass's small matrix products add in.
    """

    n_inputs: int
    n_outputs: int
    n_neurons: int
    n_slots: int
    slots: np.ndarray  # [L] int64
    weight_scale: np.ndarray  # [L] float64, 2.0 where the gene feeds a tanh neuron, else 1.0
    levels: np.ndarray  # [n_levels, 9] int64, the fields of _Level
    rec_lo: int
    rec_rows: int
    rec_offset: int
    state_columns: np.ndarray  # [n_state] int64
    output_columns: np.ndarray  # [n_outputs] int64
    output_offset: int


@dataclass(frozen=True)
class _Plan:
    """Everything the forward pass needs, computed once from the genome."""

    n_inputs: int
    n_outputs: int
    n_neurons: int
    slots: np.ndarray  # [L] slot in F of each gene's weight
    n_slots: int
    levels: tuple[_Level, ...]
    state_columns: np.ndarray  # [R] neuron columns read by recurrent jumpers
    state_ids: tuple[int, ...]  # their neuron ids
    rec_lo: int  # neuron columns [rec_lo, rec_hi) have recurrent inputs
    rec_hi: int
    rec_offset: int
    output_columns: np.ndarray  # [n_outputs]
    output_offset: int  # output weights are F[:, output_offset:output_offset + n_outputs]
    tanh_inputs: np.ndarray  # [L] bool: the gene's weight feeds a tanh neuron


def _plan(genome: Genome) -> _Plan:
    kind, ref, n_in = genome.kind, genome.ref, genome.n_inputs
    parent = genome.parents()
    gene_of = genome.neuron_index()
    neurons = np.flatnonzero(kind == NEURON)
    level = dict(zip(neurons.tolist(), genome.levels[neurons].tolist()))
    order = neurons[np.lexsort((neurons, genome.activation[neurons], genome.levels[neurons]))].tolist()
    column = {g: c for c, g in enumerate(order)}
    n_neurons = len(order)

    def source_column(i: int) -> int:
        return column[i] if kind[i] == NEURON else column[gene_of[int(ref[i])]]

    state_genes = sorted({gene_of[int(ref[i])] for i in np.flatnonzero(kind == JUMPER_RECURRENT)})
    state_index = {g: s for s, g in enumerate(state_genes)}
    slots = np.zeros(len(genome), dtype=np.int64)
    offset = n_neurons * n_in  # F starts with the input block [n_neurons, n_in]
    rec_targets = [column[int(parent[i])] for i in np.flatnonzero(kind == JUMPER_RECURRENT)]
    rec_lo, rec_hi = (min(rec_targets), max(rec_targets) + 1) if rec_targets else (0, 0)
    rec_offset = offset
    offset += (rec_hi - rec_lo) * len(state_genes)
    n_levels = max(level.values()) + 1
    members_of: list[list[int]] = [[] for _ in range(n_levels)]  # neuron genes of each level, in column order
    for g in order:
        members_of[level[g]].append(g)
    groups: list[list[int]] = [[] for _ in range(n_levels)]  # genes feeding each level from a neuron
    for i, p in enumerate(parent):
        if p < 0:
            continue
        target = column[int(p)]
        if kind[i] == INPUT:
            slots[i] = target * n_in + int(ref[i])
        elif kind[i] == JUMPER_RECURRENT:
            slots[i] = rec_offset + (target - rec_lo) * len(state_genes) + state_index[gene_of[int(ref[i])]]
        else:
            groups[level[int(p)]].append(i)
    levels = []
    for lv in range(n_levels):
        members = members_of[lv]
        start, m = column[members[0]], len(members)
        acts = [int(genome.activation[g]) for g in members]
        tanh_start = start + acts.count(_LINEAR)
        sigmoid_start = tanh_start + acts.count(_TANH)
        lo = min((source_column(i) for i in groups[lv]), default=start)
        k = start - lo
        for i in groups[lv]:
            slots[i] = offset + (column[int(parent[i])] - start) * k + source_column(i) - lo
        levels.append(_Level(start, m, tanh_start, sigmoid_start - tanh_start, sigmoid_start,
                             start + m - sigmoid_start, lo, k, offset))
        offset += m * k
    outputs = genome.output_genes()
    slots[outputs] = offset + np.arange(len(outputs))
    return _Plan(
        n_inputs=n_in,
        n_outputs=genome.n_outputs,
        n_neurons=n_neurons,
        slots=slots,
        n_slots=offset + len(outputs),
        levels=tuple(levels),
        state_columns=np.array([column[g] for g in state_genes], dtype=np.int64),
        state_ids=tuple(int(ref[g]) for g in state_genes),
        rec_lo=rec_lo,
        rec_hi=rec_hi,
        rec_offset=rec_offset,
        output_columns=np.array([column[int(g)] for g in outputs], dtype=np.int64),
        output_offset=offset,
        tanh_inputs=(parent >= 0) & (genome.activation[np.maximum(parent, 0)] == _TANH),
    )


class CompiledNetwork(nn.Module):
    """A genome compiled for batched evaluation; build it with :func:`compile_genome`.

    Shapes (``P`` candidates, ``B`` samples, ``L = n_weights``):

    - ``net(x)``: ``x [B, n_inputs]`` -> ``[B, n_outputs]`` with the genome's
      weights and zero recurrent state;
    - ``net(x, weights=W)``: ``W [P, L]``, ``x [B, n_inputs]`` (shared by all
      candidates) or ``[P, B, n_inputs]`` -> ``[P, B, n_outputs]``;
    - ``net.step(x, state=None, weights=None) -> (y, state)``: one time step;
      ``state`` holds the activations of the ``n_state`` neurons that
      recurrent jumpers read (ids in :attr:`state_ids`), shaped
      ``[P, n_state, B]`` with weights and ``[n_state, B]`` without; ``None``
      means zeros. A network without recurrent jumpers returns ``state=None``.

    Outputs may be non-contiguous views (the kernel works in ``[P, n_outputs, B]``);
    call ``.contiguous()`` before ``.view``. ``x``, ``W`` and ``state`` must have
    the network's dtype (:attr:`dtype`); ``.double()`` / ``.to(dtype)`` round the
    genome's own float64 weights afresh, so a converted network equals one
    compiled in that dtype. The kernel works in place and is not
    differentiable (EANT needs no gradients); run it under ``torch.inference_mode()``.
    """

    genome_weights: torch.Tensor

    def __init__(self, *, genome: Genome, dtype: torch.dtype = torch.float32):
        super().__init__()
        check_instance("genome", genome, Genome, "an eant_torch.genome.linear.Genome")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise ValueError(f"dtype must be a floating torch dtype, got {dtype!r}")
        plan = _plan(genome)
        self.n_inputs = plan.n_inputs
        self.n_outputs = plan.n_outputs
        self.n_weights = len(genome)
        self.n_neurons = plan.n_neurons
        self.n_levels = len(plan.levels)
        self.n_state = len(plan.state_ids)
        self.state_ids = plan.state_ids
        self.has_recurrence = genome.has_recurrence
        self._levels = plan.levels
        self._n_slots = plan.n_slots
        self._rec = (plan.rec_lo, plan.rec_hi - plan.rec_lo, plan.rec_offset)
        self._out_offset = plan.output_offset
        # The genome's float64 weights stay the source: a dtype conversion (.double(), .to(...)) re-rounds from
        # them instead of from the compiled dtype (see _apply). torch.tensor copies: buffers made by
        # torch.from_numpy broke torch.export.save.
        self._weights64 = torch.tensor(genome.weights, dtype=torch.float64)
        self.register_buffer("genome_weights", self._weights64.to(dtype))
        columns = plan.output_columns  # a contiguous block of neuron columns is read with narrow()
        self._output_start = int(columns[0]) if bool((np.diff(columns) == 1).all()) else None
        for name in ("slots", "state_columns", "output_columns"):
            self.register_buffer(f"_{name}", torch.tensor(getattr(plan, name), dtype=torch.long), persistent=False)
        # tanh(a) = 2 sigmoid(2 a) - 1: the weights feeding a tanh neuron are doubled (exact) as the slots are
        # filled, and the neuron takes a sigmoid and one fused 2 s - 1 (module docstring)
        self._has_tanh = bool(plan.tanh_inputs.any())
        self.register_buffer("_weight_scale", torch.tensor(np.where(plan.tanh_inputs, 2.0, 1.0), dtype=dtype),
                             persistent=False)
        self.register_buffer("_minus_one", torch.tensor(-1.0, dtype=dtype), persistent=False)
        self._layout = NetworkLayout(
            n_inputs=plan.n_inputs, n_outputs=plan.n_outputs, n_neurons=plan.n_neurons, n_slots=plan.n_slots,
            slots=plan.slots.copy(), weight_scale=np.where(plan.tanh_inputs, 2.0, 1.0),
            levels=np.array(plan.levels, dtype=np.int64).reshape(len(plan.levels), len(_Level._fields)),
            rec_lo=plan.rec_lo, rec_rows=plan.rec_hi - plan.rec_lo, rec_offset=plan.rec_offset,
            state_columns=plan.state_columns.copy(), output_columns=plan.output_columns.copy(),
            output_offset=plan.output_offset)
        for array in (self._layout.slots, self._layout.weight_scale, self._layout.levels,
                      self._layout.state_columns, self._layout.output_columns):
            array.flags.writeable = False

    @property
    def dtype(self) -> torch.dtype:
        return self.genome_weights.dtype

    def _apply(self, fn: Callable[[torch.Tensor], torch.Tensor], recurse: bool = True) -> CompiledNetwork:
        """As ``nn.Module._apply``; a new floating dtype takes the genome's weights from float64."""
        before = self.genome_weights.dtype
        super()._apply(fn, recurse)
        after = self.genome_weights
        if after.dtype != before and after.dtype.is_floating_point:
            self.genome_weights = self._weights64.to(device=after.device, dtype=after.dtype)
        return self

    def layout(self) -> NetworkLayout:
        """The levels, slots and recurrent block this network runs, as read-only arrays (see :class:`NetworkLayout`)."""
        return self._layout

    def extra_repr(self) -> str:
        return (f"n_inputs={self.n_inputs}, n_outputs={self.n_outputs}, n_weights={self.n_weights}, "
                f"n_neurons={self.n_neurons}, n_levels={self.n_levels}, n_state={self.n_state}, dtype={self.dtype}")

    def forward(self, x: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        """Outputs from zero recurrent state (see the class docstring for shapes)."""
        return self.step(x, None, weights)[0]

    def step(
        self, x: torch.Tensor, state: torch.Tensor | None = None, weights: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One time step: ``(y, new_state)``; ``state=None`` is the zero state."""
        single = weights is None
        if single:
            self._check_x(x, shared_only=True)
            weights = self.genome_weights.unsqueeze(0)
            if state is not None:
                self._check_state(state, (self.n_state, x.shape[0]), "[n_state, B]")
                state = state.unsqueeze(0)
        else:
            population = self._check_weights(weights)
            self._check_x(x, population=population)
            if state is not None:
                self._check_state(state, (population, self.n_state, x.shape[-2]), "[P, n_state, B]")
        y, new_state = self._run(x, state, weights)
        if single:
            return y[0], None if new_state is None else new_state[0]
        return y, new_state

    # ----------------------------------------------------------------- kernel
    def _run(
        self, x: torch.Tensor, state: torch.Tensor | None, weights: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        # narrow() rather than [:, a:b]: tensor indexing costs several microseconds a call.
        population, batch = weights.shape[0], x.shape[-2]
        n, n_in = self.n_neurons, self.n_inputs
        if self._has_tanh:
            weights = weights * self._weight_scale
        slots = weights.new_zeros(population, self._n_slots).index_add_(1, self._slots, weights)
        w_in = slots.narrow(1, 0, n * n_in)
        if x.dim() == 2:  # one GEMM for all candidates: [P * n, n_in] @ [n_in, B]
            acts = torch.mm(w_in.reshape(population * n, n_in), x.t()).view(population, n, batch)
        else:
            acts = torch.bmm(w_in.view(population, n, n_in), x.transpose(1, 2))
        if state is not None and self.n_state:
            lo, rows, offset = self._rec
            w_rec = slots.narrow(1, offset, rows * self.n_state).view(population, rows, self.n_state)
            acts.narrow(1, lo, rows).add_(torch.bmm(w_rec, state))
        for start, m, tanh_start, n_tanh, sigmoid_start, n_sigmoid, lo, k, offset in self._levels:
            if k:
                w = slots.narrow(1, offset, m * k).view(population, m, k)
                acts.narrow(1, start, m).add_(torch.bmm(w, acts.narrow(1, lo, k)))
            if n_tanh:  # 2 sigmoid(2 a) - 1, the 2 a from the doubled weights
                tanh = acts.narrow(1, tanh_start, n_tanh).sigmoid_()
                torch.add(self._minus_one, tanh, alpha=2, out=tanh)
            if n_sigmoid:
                acts.narrow(1, sigmoid_start, n_sigmoid).sigmoid_()
        out_w = slots.narrow(1, self._out_offset, self.n_outputs).unsqueeze(-1)
        if self._output_start is not None:  # one op instead of a gather (index_select is slow along dim 1)
            y = acts.narrow(1, self._output_start, self.n_outputs) * out_w
        else:
            y = acts.index_select(1, self._output_columns).mul_(out_w)
        new_state = acts.index_select(1, self._state_columns) if self.has_recurrence else None
        return y.transpose(1, 2), new_state

    # ----------------------------------------------------------------- checks
    def _check_weights(self, weights: torch.Tensor) -> int:
        check_instance("weights", weights, torch.Tensor, f"a torch.Tensor of shape [P, {self.n_weights}]")
        if weights.dim() != 2 or weights.shape[1] != self.n_weights:
            raise ValueError(
                f"weights must have shape [P, {self.n_weights}] (one weight per gene), got {list(weights.shape)}"
            )
        self._check_dtype("weights", weights)
        return weights.shape[0]

    def _check_x(self, x: torch.Tensor, *, population: int = 1, shared_only: bool = False) -> None:
        expected = f"[B, {self.n_inputs}]" if shared_only else f"[B, {self.n_inputs}] or [{population}, B, {self.n_inputs}]"
        check_instance("x", x, torch.Tensor, f"a torch.Tensor of shape {expected}")
        ok = x.dim() == 2 or (x.dim() == 3 and not shared_only and x.shape[0] == population)
        if not ok or x.shape[-1] != self.n_inputs:
            raise ValueError(f"x must have shape {expected}, got {list(x.shape)}")
        self._check_dtype("x", x)

    def _check_state(self, state: torch.Tensor, shape: tuple[int, ...], names: str) -> None:
        if not isinstance(state, torch.Tensor) or tuple(state.shape) != shape:
            got = list(state.shape) if isinstance(state, torch.Tensor) else type(state).__name__
            raise ValueError(f"state must have shape {names} = {list(shape)}, got {got}")
        self._check_dtype("state", state)

    def _check_dtype(self, name: str, tensor: torch.Tensor) -> None:
        if tensor.dtype != self.dtype:
            raise ValueError(f"{name} must have dtype {self.dtype} (the network's dtype), got {tensor.dtype}")


def compile_genome(genome: Genome, *, dtype: torch.dtype = torch.float32) -> CompiledNetwork:
    """Compile ``genome``; all index tensors are precomputed here, none per pass."""
    return CompiledNetwork(genome=genome, dtype=dtype)


class _Controller(nn.Module):
    """The trained controller as a plain module: the genome's own weights, ``x -> y``."""

    def __init__(self, net: CompiledNetwork):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).contiguous()


class _RecurrentController(_Controller):
    """The trained controller with recurrent state: ``(x, state) -> (y, state)``."""

    def forward(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # type: ignore[override]
        y, new_state = self.net.step(x, state)
        return y.contiguous(), new_state.contiguous()


def export_network(net: CompiledNetwork, path: str | os.PathLike | io.BytesIO) -> None:
    """Save ``net`` with its own weights as a ``torch.export`` program (batch size dynamic) to a file or buffer.

    The file needs only torch to run::

        import torch
        controller = torch.export.load("controller.pt2").module()
        y = controller(x)                        # x [B, n_inputs] -> [B, n_outputs]
        y, state = controller(x, state)          # with recurrent jumpers: state [n_state, B],
                                                 # zeros at the first step

    A network with recurrent jumpers is exported with the ``(x, state)``
    signature; pass ``torch.zeros(n_state, B)`` at the first step.
    """
    check_instance("net", net, CompiledNetwork, "a CompiledNetwork")
    batch = torch.export.Dim("batch")
    x = torch.zeros(3, net.n_inputs, dtype=net.dtype, device=net.genome_weights.device)
    if net.has_recurrence:
        state = torch.zeros(net.n_state, 3, dtype=net.dtype, device=x.device)
        program = torch.export.export(
            _RecurrentController(net).eval(), (x, state), dynamic_shapes={"x": {0: batch}, "state": {1: batch}}
        )
    else:
        program = torch.export.export(_Controller(net).eval(), (x,), dynamic_shapes={"x": {0: batch}})
    torch.export.save(program, path if isinstance(path, io.BytesIO) else os.fspath(path))
