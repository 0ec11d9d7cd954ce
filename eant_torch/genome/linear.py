"""EANT's linear genome: genes, integer values, sub-networks, the dependency graph, validation and JSON.

A genome is a sequence of genes, each carrying exactly one weight. Read right
to left it is a stack program (docs/design.md):

==================  ============  =========================================
kind                integer value pushes
==================  ============  =========================================
``neuron``          ``1 - k``     pops k values, ``a = act(sum)``, pushes ``w * a``
``input``           ``1``         ``w * x[input]``
``jumper_forward``  ``1``         ``w * a_source(t)``
``jumper_recurrent`` ``1``        ``w * a_source(t - 1)`` (zero at the first step)
==================  ============  =========================================

The genome is stored as parallel numpy arrays (``kind``, ``ref``, ``arity``,
``activation``, ``weights``) so the compiler and the mutation operators can
work on it without a Python object per gene. ``ref`` holds the neuron id for
a neuron gene, the input index for an input gene and the source neuron id for
a jumper. Every constructor validates; an invalid genome raises
:class:`GenomeError` naming the gene index.

:meth:`Genome.dependencies` is the one place that says which neuron reads
which at a time step (tree edges and forward jumpers); the levels the
compiler evaluates in, the cycle check and the closure that mutation
consults all follow from it.
"""

from __future__ import annotations

import difflib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from eant_torch.checks import is_int, is_real, short_repr

FORMAT = "eant-genome/1"

NEURON, INPUT, JUMPER_FORWARD, JUMPER_RECURRENT = 0, 1, 2, 3
KIND_NAMES = ("neuron", "input", "jumper_forward", "jumper_recurrent")
KIND_CODES = {name: code for code, name in enumerate(KIND_NAMES)}
ACTIVATIONS = ("linear", "tanh", "sigmoid")
ACTIVATION_CODES = {name: code for code, name in enumerate(ACTIVATIONS)}
_SYMBOLS = {NEURON: "N", INPUT: "I", JUMPER_FORWARD: "JF", JUMPER_RECURRENT: "JR"}
GENE_KEYS = {"neuron": ("id", "inputs", "activation", "weight"), "input": ("input", "weight"),
             "jumper_forward": ("source", "weight"), "jumper_recurrent": ("source", "weight")}
MAX_ID = 2**62  # neuron ids and jumper sources are below this (int64 with room for new ids)
MAX_INPUTS = 2**24  # the compiled network holds an n_neurons x n_inputs weight block
FLOAT32_MAX = float(np.finfo(np.float32).max)  # the default network's dtype: larger weights would be inf


class GenomeError(ValueError):
    """An invalid genome; the message names the gene index and the problem."""

    def __init__(self, message: str, *, gene: int | None = None):
        self.gene = gene
        super().__init__(message if gene is None else f"gene {gene}: {message}")


class Dependencies(NamedTuple):
    """The edges "neuron ``reader`` reads neuron ``read`` at this step", as gene indices.

    An edge is a tree edge (the read neuron is a child of the reader; ``via``
    is the read neuron's own gene) or a forward jumper (``via`` is the
    jumper's gene). Recurrent jumpers read the previous step and are not edges.
    """

    reader: np.ndarray  # int64 [E]
    read: np.ndarray  # int64 [E]
    via: np.ndarray  # int64 [E]


@dataclass(frozen=True, eq=False)
class Genome:
    """A validated linear genome (immutable: operators return new genomes).

    Use :meth:`from_genes`, :meth:`from_dict`, :meth:`load` or :func:`minimal`
    rather than the raw constructor. ``step_sizes`` is optional per-gene
    evolution-strategy state (NaN means "not set yet"); it travels with the
    genes through mutation and JSON but plays no part in the network.
    """

    n_inputs: int
    n_outputs: int
    kind: np.ndarray  # int8 [L]
    ref: np.ndarray  # int64 [L]
    arity: np.ndarray  # int64 [L], 0 for non-neurons
    activation: np.ndarray  # int8 [L], 0 for non-neurons
    weights: np.ndarray  # float64 [L]
    step_sizes: np.ndarray | None = None  # float64 [L] or None

    def __post_init__(self) -> None:
        n = len(self.kind)
        for name in ("ref", "arity", "activation", "weights"):
            if len(getattr(self, name)) != n:
                raise GenomeError(f"array {name!r} has length {len(getattr(self, name))}, expected {n}")
        if self.step_sizes is not None and len(self.step_sizes) != n:
            raise GenomeError(f"array 'step_sizes' has length {len(self.step_sizes)}, expected {n}")
        for name in ("kind", "ref", "arity", "activation", "weights", "step_sizes"):
            array = getattr(self, name)
            if array is not None:
                array.flags.writeable = False
        validate(self)

    # ------------------------------------------------------------------ build
    @classmethod
    def from_arrays(
        cls,
        *,
        n_inputs: int,
        n_outputs: int,
        kind: Sequence[int] | np.ndarray,
        ref: Sequence[int] | np.ndarray,
        arity: Sequence[int] | np.ndarray,
        activation: Sequence[int] | np.ndarray,
        weights: Sequence[float] | np.ndarray,
        step_sizes: Sequence[float] | np.ndarray | None = None,
    ) -> Genome:
        """Build from parallel arrays (copied), validating the result."""
        arrays = {}
        for name, values, dtype in (("kind", kind, np.int8), ("ref", ref, np.int64), ("arity", arity, np.int64),
                                    ("activation", activation, np.int8), ("weights", weights, np.float64),
                                    ("step_sizes", step_sizes, np.float64)):
            try:
                arrays[name] = None if values is None else np.array(values, dtype=dtype)
            except (OverflowError, TypeError, ValueError) as error:
                raise GenomeError(f"array {name!r} does not fit {np.dtype(dtype).name} ({error})") from None
            if arrays[name] is not None and arrays[name].ndim != 1:
                raise GenomeError(f"array {name!r} must be one-dimensional, got shape {arrays[name].shape}")
        return cls(n_inputs=int(n_inputs), n_outputs=int(n_outputs), **arrays)

    @classmethod
    def from_genes(
        cls, genes: Sequence[Mapping[str, Any]], *, n_inputs: int, n_outputs: int
    ) -> Genome:
        """Build from gene dictionaries in the JSON form (see :meth:`to_dict`)."""
        columns: dict[str, list] = {k: [] for k in ("kind", "ref", "arity", "activation", "weights", "step_sizes")}
        any_step = False
        for index, gene in enumerate(genes):
            kind, ref, arity, act, weight = _parse_gene(gene, index)
            columns["kind"].append(kind)
            columns["ref"].append(ref)
            columns["arity"].append(arity)
            columns["activation"].append(act)
            columns["weights"].append(weight)
            step = gene.get("step_size")
            any_step = any_step or step is not None
            columns["step_sizes"].append(math.nan if step is None else _number(step, index, "step_size"))
        step_column = columns.pop("step_sizes")
        step_sizes = step_column if any_step else None
        return cls.from_arrays(n_inputs=n_inputs, n_outputs=n_outputs, step_sizes=step_sizes, **columns)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Genome:
        """Read the ``eant-genome/1`` JSON object; unknown keys are ignored."""
        if not isinstance(data, Mapping):
            raise GenomeError(f"a genome must be a JSON object, got {type(data).__name__}")
        if data.get("format") != FORMAT:
            raise GenomeError(f"format must be {FORMAT!r}, got {data.get('format')!r}")
        for key in ("n_inputs", "n_outputs", "genes"):
            if key not in data:
                raise GenomeError(f"missing key {key!r}")
        n_inputs, n_outputs = data["n_inputs"], data["n_outputs"]
        genes = data["genes"]
        if not isinstance(genes, list):
            raise GenomeError("'genes' must be a list")
        for key, value, high in (("n_inputs", n_inputs, MAX_INPUTS), ("n_outputs", n_outputs, max(1, len(genes)))):
            if not is_int(value):
                raise GenomeError(f"{key} must be an integer, got {safe_repr(value)}")
            if not 0 <= value <= high:
                raise GenomeError(f"{key} must be between 0 and {high:,} (the genome has {len(genes)} genes), "
                                  f"got {safe_repr(value)}")
        return cls.from_genes(genes, n_inputs=n_inputs, n_outputs=n_outputs)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Genome:
        """Load a genome from a JSON file; a damaged file raises :class:`GenomeError`."""
        try:
            data = load_json(Path(path).read_text())
        except OSError as error:  # missing, a directory, unreadable
            raise GenomeError(f"{path}: cannot read it ({error.strerror or error})") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise GenomeError(f"{path}: not valid JSON ({error})") from None
        except RecursionError:
            raise GenomeError(f"{path}: not valid JSON (nested too deeply)") from None
        try:
            return cls.from_dict(data)
        except GenomeError as error:
            raise GenomeError(f"{path}: {error}") from None

    def to_dict(self, **extra: Any) -> dict[str, Any]:
        """The ``eant-genome/1`` JSON object; ``extra`` keys are added at the top level."""
        genes = []
        for i in range(len(self)):
            k = int(self.kind[i])
            gene: dict[str, Any] = {"kind": KIND_NAMES[k]}
            if k == NEURON:
                gene.update(id=int(self.ref[i]), inputs=int(self.arity[i]))
            elif k == INPUT:
                gene["input"] = int(self.ref[i])
            else:
                gene["source"] = int(self.ref[i])
            gene["weight"] = float(self.weights[i])
            if k == NEURON:
                gene["activation"] = ACTIVATIONS[int(self.activation[i])]
            if self.step_sizes is not None and math.isfinite(self.step_sizes[i]):
                gene["step_size"] = float(self.step_sizes[i])
            genes.append(gene)
        return {"format": FORMAT, "n_inputs": self.n_inputs, "n_outputs": self.n_outputs, "genes": genes, **extra}

    def save(self, path: str | os.PathLike, **extra: Any) -> None:
        """Write the JSON form atomically (a temporary file renamed into place)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(self.to_dict(**extra), indent=1) + "\n")
            os.replace(tmp, path)
        except BaseException:  # a full disk, an interrupt: no partial temporary file stays behind
            tmp.unlink(missing_ok=True)
            raise

    def replace(self, **changes: Any) -> Genome:
        """A copy with some arrays replaced (e.g. ``weights=``), validated."""
        fields = dict(
            n_inputs=self.n_inputs, n_outputs=self.n_outputs, kind=self.kind, ref=self.ref,
            arity=self.arity, activation=self.activation, weights=self.weights, step_sizes=self.step_sizes,
        )
        fields.update(changes)
        return Genome.from_arrays(**fields)

    def with_weights(self, weights: Sequence[float] | np.ndarray) -> Genome:
        """The same structure with new weights."""
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (len(self),):
            raise GenomeError(f"weights must have shape ({len(self)},), got {weights.shape}")
        return self.replace(weights=weights)

    # ---------------------------------------------------------------- queries
    def __len__(self) -> int:
        return len(self.kind)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Genome):
            return NotImplemented
        same_steps = (self.step_sizes is None) == (other.step_sizes is None) and (
            self.step_sizes is None or np.array_equal(self.step_sizes, other.step_sizes, equal_nan=True)
        )
        return (
            self.n_inputs == other.n_inputs
            and self.n_outputs == other.n_outputs
            and all(np.array_equal(getattr(self, n), getattr(other, n)) for n in ("kind", "ref", "arity", "activation", "weights"))
            and same_steps
        )

    __hash__ = None  # type: ignore[assignment]

    def integer_values(self) -> np.ndarray:
        """Per gene: ``1 - inputs`` for a neuron, ``1`` otherwise."""
        return np.where(self.kind == NEURON, 1 - self.arity, 1).astype(np.int64)

    def subnetwork(self, i: int) -> slice:
        """The sub-network starting at neuron gene ``i``: genes whose values first sum to 1."""
        if not 0 <= i < len(self):
            raise IndexError(f"gene index {i} out of range for a genome of {len(self)} genes")
        if self.kind[i] != NEURON:
            raise GenomeError("a sub-network starts at a neuron gene", gene=i)
        end = _subnetwork_end(self.integer_values(), i)
        return slice(i, end)

    def output_genes(self) -> np.ndarray:
        """Indices of the top-level neuron genes, output 0 first."""
        starts, position = [], 0
        values = self.integer_values()
        while position < len(self):
            starts.append(position)
            position = _subnetwork_end(values, position)
        return np.array(starts, dtype=np.int64)

    def neuron_ids(self) -> np.ndarray:
        """Neuron ids in gene order."""
        return self.ref[self.kind == NEURON].copy()

    def neuron_index(self) -> dict[int, int]:
        """Map neuron id -> gene index."""
        positions = np.flatnonzero(self.kind == NEURON)
        return {int(self.ref[p]): int(p) for p in positions}

    def parents(self) -> np.ndarray:
        """Per gene, the gene index of the neuron it feeds (-1 for top-level neurons)."""
        parent = np.full(len(self), -1, dtype=np.int64)
        stack: list[int] = []  # right-to-left: stack of gene indices whose values are pending
        for i in range(len(self) - 1, -1, -1):
            if self.kind[i] == NEURON:
                for _ in range(int(self.arity[i])):
                    parent[stack.pop()] = i
            stack.append(i)
        return parent

    def dependencies(self) -> Dependencies:
        """The dependency graph of the neurons at one time step (see :class:`Dependencies`)."""
        parent = self.parents()
        via = np.flatnonzero((parent >= 0) & ((self.kind == NEURON) | (self.kind == JUMPER_FORWARD)))
        read = via.copy()
        jumper = self.kind[via] == JUMPER_FORWARD
        neurons = np.flatnonzero(self.kind == NEURON)
        by_id = np.argsort(self.ref[neurons], kind="stable")
        read[jumper] = neurons[by_id[np.searchsorted(self.ref[neurons][by_id], self.ref[via[jumper]])]]
        return Dependencies(reader=parent[via], read=read, via=via)

    @cached_property
    def levels(self) -> np.ndarray:
        """Per gene, the neuron's level in :meth:`dependencies` (-1 for genes that are not neurons).

        0 for a neuron that reads no neuron at this step, else 1 + the highest
        level it reads. A cycle raises :class:`GenomeError`. Computed once.
        """
        reader, read, via = (a.tolist() for a in self.dependencies())
        n = len(self)
        level = np.where(self.kind == NEURON, 0, -1).tolist()
        pending = np.bincount(np.asarray(reader, dtype=np.int64), minlength=n).tolist()
        readers: list[list[int]] = [[] for _ in range(n)]
        for r, d in zip(reader, read):
            readers[d].append(r)
        ready = [g for g in np.flatnonzero(self.kind == NEURON).tolist() if pending[g] == 0]
        while ready:  # Kahn's algorithm: a neuron is levelled once every neuron it reads is
            node = ready.pop()
            for r in readers[node]:
                level[r] = max(level[r], level[node] + 1)
                pending[r] -= 1
                if pending[r] == 0:
                    ready.append(r)
        if any(pending):
            raise _cycle_error(self, reader, read, via, pending)
        result = np.array(level, dtype=np.int64)
        result.flags.writeable = False
        return result

    def dependency_closure(self) -> np.ndarray:
        """``D[s, p]``, neurons in gene order: neuron ``s`` depends on neuron ``p`` (transitively)."""
        reader, read, _ = self.dependencies()
        position = np.cumsum(self.kind == NEURON) - 1  # gene index -> row of D
        closure = np.zeros((self.n_neurons, self.n_neurons), dtype=bool)
        for e in np.argsort(self.levels[reader], kind="stable"):  # what a neuron reads is complete before it
            r, d = position[reader[e]], position[read[e]]
            closure[r, d] = True
            closure[r] |= closure[d]
        return closure

    @property
    def n_neurons(self) -> int:
        """Neuron genes, outputs included."""
        return int(np.count_nonzero(self.kind == NEURON))

    @property
    def n_hidden(self) -> int:
        """Neurons that are not outputs."""
        return int(np.count_nonzero(self.kind == NEURON)) - self.n_outputs

    @property
    def n_jumpers(self) -> int:
        return int(np.count_nonzero((self.kind == JUMPER_FORWARD) | (self.kind == JUMPER_RECURRENT)))

    @property
    def has_recurrence(self) -> bool:
        return bool(np.any(self.kind == JUMPER_RECURRENT))

    def max_neuron_id(self) -> int:
        return int(self.neuron_ids().max())

    def render(self, input_names: Sequence[str] | None = None, *, weights: bool = False) -> str:
        """One line in the paper's notation, e.g. ``N0 N1 N3 Ix Iy Iy N2 JF3 Ix Iy JR0``.

        Inputs are written by index (``I0``) unless ``input_names`` is given;
        ``weights=True`` appends each gene's weight (``N0:0.6``).
        """
        tokens = []
        for i in range(len(self)):
            k, r = int(self.kind[i]), int(self.ref[i])
            label = input_names[r] if (k == INPUT and input_names is not None) else str(r)
            token = f"{_SYMBOLS[k]}{label}"
            if weights:
                token += f":{self.weights[i]:.4g}"
            tokens.append(token)
        return " ".join(tokens)

    def __repr__(self) -> str:
        text = self.render()
        if len(text) > 80:
            text = text[:77] + "..."
        return f"Genome({self.n_inputs}->{self.n_outputs}, {len(self)} genes: {text})"


def minimal(
    n_inputs: int, n_outputs: int, *, activation: str = "linear", weight: float = 0.0
) -> Genome:
    """The paper's initial structure: one output neuron per output, each fed by all inputs.

    Output neuron ``j`` has id ``j`` and weight 1 (so the output is the neuron's
    activation); the input weights are ``weight`` (0: the network outputs 0).
    """
    if not isinstance(activation, str) or activation not in ACTIVATION_CODES:
        raise GenomeError(f"unknown activation {activation!r}; choose one of {ACTIVATIONS}")
    for key, value, low in (("n_inputs", n_inputs, 0), ("n_outputs", n_outputs, 1)):  # before building lists
        if not (is_int(value) and low <= value <= MAX_INPUTS):
            raise GenomeError(f"{key} must be an integer between {low} and {MAX_INPUTS:,}, got {safe_repr(value)}")
    kind, ref, arity, act, weights = [], [], [], [], []
    for j in range(n_outputs):
        kind.append(NEURON); ref.append(j); arity.append(n_inputs)
        act.append(ACTIVATION_CODES[activation]); weights.append(1.0)
        for i in range(n_inputs):
            kind.append(INPUT); ref.append(i); arity.append(0); act.append(0); weights.append(weight)
    return Genome.from_arrays(
        n_inputs=n_inputs, n_outputs=n_outputs, kind=kind, ref=ref, arity=arity, activation=act, weights=weights
    )


# ---------------------------------------------------------------- validation
def validate(genome: Genome) -> None:
    """Raise :class:`GenomeError` naming the first invalid gene, or return None."""
    if not 0 <= genome.n_inputs <= MAX_INPUTS:
        raise GenomeError(f"n_inputs must be between 0 and {MAX_INPUTS:,}, got {safe_repr(genome.n_inputs)}")
    if genome.n_outputs < 1:
        raise GenomeError(f"n_outputs must be >= 1, got {safe_repr(genome.n_outputs)}")
    kind, ref, arity = genome.kind, genome.ref, genome.arity
    n = len(kind)
    if n == 0:
        raise GenomeError("a genome needs at least one gene")
    for i in np.flatnonzero((kind < 0) | (kind >= len(KIND_NAMES))):
        raise GenomeError(f"unknown gene kind code {int(kind[i])}", gene=int(i))
    for i in np.flatnonzero(~np.isfinite(genome.weights)):
        raise GenomeError(f"weight is not finite ({genome.weights[i]})", gene=int(i))
    for i in np.flatnonzero(np.abs(genome.weights) > FLOAT32_MAX):
        raise GenomeError(f"weight {genome.weights[i]:.4g} is beyond the float32 range (+-{FLOAT32_MAX:.4g}) "
                          "of the default network, where it would be inf", gene=int(i))
    is_neuron = kind == NEURON
    for i in np.flatnonzero(is_neuron & (arity < 0)):
        raise GenomeError(f"a neuron needs inputs >= 0, got {int(arity[i])}", gene=int(i))
    following = n - 1 - np.arange(n)  # each input of a neuron is a gene after it: bounds every sum below
    for i in np.flatnonzero(is_neuron & (arity > following)):
        raise GenomeError(f"a neuron with {int(arity[i])} inputs, but only {int(following[i])} genes follow it "
                          "(sub-network incomplete)", gene=int(i))
    for i in np.flatnonzero(~is_neuron & (arity != 0)):
        raise GenomeError(f"only neuron genes have inputs, got {int(arity[i])}", gene=int(i))
    act = genome.activation
    for i in np.flatnonzero(is_neuron & ((act < 0) | (act >= len(ACTIVATIONS)))):
        raise GenomeError(f"unknown activation code {int(act[i])}", gene=int(i))
    for i in np.flatnonzero((kind == INPUT) & ((ref < 0) | (ref >= genome.n_inputs))):
        raise GenomeError(f"input index {int(ref[i])} out of range for {genome.n_inputs} inputs", gene=int(i))
    ids: dict[int, int] = {}
    for i in np.flatnonzero(is_neuron):
        nid = int(ref[i])
        if not 0 <= nid < MAX_ID:
            raise GenomeError(f"neuron id must be in [0, 2**62), got {nid}", gene=int(i))
        if nid in ids:
            raise GenomeError(f"neuron id {nid} already used by gene {ids[nid]}", gene=int(i))
        ids[nid] = int(i)
    for i in np.flatnonzero((kind == JUMPER_FORWARD) | (kind == JUMPER_RECURRENT)):
        if int(ref[i]) not in ids:
            raise GenomeError(f"{KIND_NAMES[kind[i]]} to missing neuron {int(ref[i])}", gene=int(i))
    _validate_structure(genome)
    _validate_acyclic(genome)


def _validate_structure(genome: Genome) -> None:
    values = genome.integer_values()
    total = int(values.sum())
    mismatch = f"integer values sum to {total}, but the genome declares {genome.n_outputs} outputs"
    position, outputs = 0, 0
    while position < len(values):
        if outputs == genome.n_outputs:
            raise GenomeError(f"{mismatch}: this gene is outside every output's sub-network", gene=position)
        if genome.kind[position] != NEURON:
            raise GenomeError(
                f"top-level gene is a {KIND_NAMES[genome.kind[position]]}; every output must be a neuron",
                gene=position,
            )
        position = _subnetwork_end(values, position)
        outputs += 1
    if outputs != genome.n_outputs:
        raise GenomeError(f"{mismatch}: the genome ends after {outputs} sub-networks", gene=len(values) - 1)


def _subnetwork_end(values: np.ndarray, start: int) -> int:
    """One past the last gene of the sub-network starting at ``start``."""
    running = np.cumsum(values[start:])
    hits = np.flatnonzero(running == 1)
    if len(hits) == 0:
        raise GenomeError("sub-network is incomplete: its neuron lacks inputs (stack underflow)", gene=start)
    return start + int(hits[0]) + 1


def _cycle_error(genome: Genome, reader: list[int], read: list[int], via: list[int],
                 pending: list[int]) -> GenomeError:
    """The error naming a forward jumper on a cycle among the neurons left ``pending`` by Kahn's algorithm."""
    reads: dict[int, int] = {}  # a pending neuron -> one of its edges to a pending neuron
    for e, (r, d) in enumerate(zip(reader, read)):
        if pending[r] and pending[d]:
            reads.setdefault(r, e)
    node, seen, path = next(iter(reads)), {}, []
    while node not in seen:  # every pending neuron reads a pending one: walking on must close a cycle
        seen[node] = len(path)
        path.append(reads[node])
        node = read[reads[node]]
    jumper = next(via[e] for e in path[seen[node]:] if genome.kind[via[e]] == JUMPER_FORWARD)
    return GenomeError(f"forward jumper to neuron {int(genome.ref[jumper])} makes a cycle "
                       "(a neuron would depend on itself)", gene=jumper)


def _validate_acyclic(genome: Genome) -> None:
    """The graph of tree edges and forward jumpers must have no cycle: its levels exist only then."""
    _ = genome.levels  # raises on a cycle; the compiler reuses the cached result


# -------------------------------------------------------------- JSON parsing
INT_DIGITS = 4300  # Python's default limit for int <-> str; a longer literal is a HugeInt, never an int


class HugeInt:
    """An integer literal of a JSON file too long to convert (more than :data:`INT_DIGITS` digits).

    :func:`load_json` keeps it as its length, so the readers' field checks name
    the field (``is_int`` and ``is_real`` refuse it) instead of Python raising a
    ``ValueError`` in the parser.
    """

    __slots__ = ("digits",)

    def __init__(self, digits: int):
        self.digits = digits

    def __repr__(self) -> str:
        return f"<an integer of {self.digits:,} digits>"


def _parse_int(text: str) -> int | HugeInt:
    digits = len(text) - text.startswith("-")
    return HugeInt(digits) if digits > INT_DIGITS else int(text)


def load_json(text: str) -> Any:
    """``json.loads`` where an integer literal of more than :data:`INT_DIGITS` digits is a :class:`HugeInt`."""
    return json.loads(text, parse_int=_parse_int)


def safe_repr(value: Any) -> str:
    """:func:`~eant_torch.checks.short_repr`, also of an integer too long for ``repr``."""
    if is_int(value) and abs(value).bit_length() > 128:
        return f"<an integer of about {int(abs(value).bit_length() * math.log10(2)) + 1:,} digits>"
    return short_repr(value)


def _number(value: Any, index: int, key: str) -> float:
    if not is_real(value):
        raise GenomeError(f"{key!r} must be a number, got {safe_repr(value)}", gene=index)
    try:
        return float(value)
    except OverflowError:
        raise GenomeError(f"{key!r} is too large for a float64, got {safe_repr(value)}", gene=index) from None


def _parse_gene(gene: Mapping[str, Any], index: int) -> tuple[int, int, int, int, float]:
    if not isinstance(gene, Mapping):
        raise GenomeError(f"a gene must be an object, got {type(gene).__name__}", gene=index)
    name = gene.get("kind")
    if not isinstance(name, str) or name not in KIND_CODES:
        raise GenomeError(f"unknown gene kind {safe_repr(name)}; expected one of {KIND_NAMES}", gene=index)
    kind = KIND_CODES[name]
    for key in GENE_KEYS[name]:
        if key not in gene:
            near = difflib.get_close_matches(key, [k for k in gene if isinstance(k, str)], n=1)
            hint = f" (is {near[0]!r} a misspelling?)" if near else ""
            raise GenomeError(f"{name} gene lacks {key!r}{hint}", gene=index)
    integers = {"id": MAX_ID, "inputs": MAX_ID, "input": MAX_INPUTS, "source": MAX_ID}
    for key in GENE_KEYS[name]:
        if key in integers:
            value = gene[key]
            if not is_int(value):
                raise GenomeError(f"{key!r} must be an integer, got {safe_repr(value)}", gene=index)
            if not -integers[key] <= value <= integers[key]:
                raise GenomeError(f"{key!r} is out of range, got {safe_repr(value)}", gene=index)
    weight = _number(gene["weight"], index, "weight")
    if kind == NEURON:
        act_name = gene["activation"]
        if not isinstance(act_name, str) or act_name not in ACTIVATION_CODES:
            raise GenomeError(f"unknown activation {safe_repr(act_name)}; expected one of {ACTIVATIONS}", gene=index)
        return kind, int(gene["id"]), int(gene["inputs"]), ACTIVATION_CODES[act_name], weight
    return kind, int(gene[GENE_KEYS[name][0]]), 0, 0, weight
