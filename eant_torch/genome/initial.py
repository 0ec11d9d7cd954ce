"""Initial structures (paper 3.2): minimal, full, grow, and a fixed layered network.

Each class builds the genome that generation 0 exploits, through
``build(n_inputs=..., n_outputs=..., output_activation=..., rng=...)``;
output neuron ``j`` has id ``j`` and weight 1, every other weight is 0 (so
every initial network outputs 0, as the minimal one does, and the exploiter
starts from the same point for every seed). Neuron ids are ``0, 1, 2, ...``
in the order the neurons are made, so the run's id counter continues after
the largest.

- :class:`Minimal` (the default and the paper's experiments): one neuron per
  output, each fed by all inputs.
- :class:`Full` and :class:`Grow`, genetic programming's two methods with a
  maximum depth ``depth`` (the number of hidden levels below an output
  neuron). A neuron is either a *leaf*, fed by network inputs
  (``input_fraction`` of them, chosen at random as structural mutation does),
  or an *inner* neuron fed by ``width`` new hidden neurons. Neurons at depth
  ``depth`` are leaves. ``Full``: every neuron above that depth is inner, so
  every branch has exactly ``depth`` hidden levels. ``Grow``: each neuron above
  that depth (the outputs included) is a leaf with probability ``p_leaf``, so
  branches end at random depths up to ``depth`` (at least 1: depth 0, or
  ``p_leaf=1``, would be the minimal structure, refused rather than built
  under another name; ``width ** depth`` is at most :data:`MAX_LEAVES`).
- :class:`Layered`: the minimal structure plus one hidden layer of ``hidden``
  neurons fed by all inputs and feeding every output: the hidden neurons are
  sub-networks of output 0, the other outputs read them through forward
  jumpers. For 10 inputs, 5 hidden and 3 outputs that is 98 weights (50 into
  the hidden layer, 5 + 10 out of it, 30 direct, 3 output neuron genes). It is
  the fixed fully connected network of the ``cmaes_fixed*`` experiments.
  ``recurrent=True`` also feeds every hidden neuron the previous step's
  activations of all hidden neurons (recurrent jumpers, itself included: a
  fully recurrent hidden layer, for tasks that need memory such as double
  pole balancing without velocities).
"""

from __future__ import annotations


import numpy as np

from eant_torch.checks import check, check_bool, check_choice, check_in_range, check_rng, is_int
from eant_torch.genome.linear import (
    ACTIVATION_CODES,
    ACTIVATIONS,
    INPUT,
    JUMPER_FORWARD,
    JUMPER_RECURRENT,
    NEURON,
    Genome,
    GenomeError,
    minimal,
)
from eant_torch.genome.mutation import new_input_count

Gene = tuple[int, int, int, int, float]  # kind, ref, arity, activation code, weight
MAX_DEPTH, MAX_WIDTH = 10, 64  # Full and Grow: hidden levels and hidden neurons per inner neuron
MAX_LEAVES = 1024  # width ** depth: the leaf neurons of one output's full tree (each fed by the inputs)
MAX_HIDDEN = 4096  # Layered: hidden neurons (a fully recurrent layer has hidden ** 2 weights)


def _genome(n_inputs: int, n_outputs: int, genes: list[Gene]) -> Genome:
    kind, ref, arity, act, weights = (list(column) for column in zip(*genes))
    return Genome.from_arrays(n_inputs=n_inputs, n_outputs=n_outputs, kind=kind, ref=ref, arity=arity,
                              activation=act, weights=weights)


def _check_sizes(n_inputs: int, n_outputs: int) -> None:
    if n_inputs < 0 or n_outputs < 1:
        raise GenomeError(f"need n_inputs >= 0 and n_outputs >= 1, got {n_inputs} and {n_outputs}")


class Minimal:
    """The paper's initial structure: one output neuron per output, fed by all inputs."""

    name = "minimal"

    def build(self, *, n_inputs: int, n_outputs: int, output_activation: str = "linear",
              rng: np.random.Generator | None = None) -> Genome:
        return minimal(n_inputs, n_outputs, activation=output_activation)

    def __repr__(self) -> str:
        return "Minimal()"


class Grow:
    """Genetic programming's grow method: branches end at random depths up to ``depth``."""

    name = "grow"

    def __init__(self, *, depth: int = 2, width: int = 2, p_leaf: float = 0.5, input_fraction: float = 1.0,
                 hidden_activation: str = "tanh"):
        # depth 0 or p_leaf 1 would be the minimal structure under another name: refused, not silently minimal
        check("depth", is_int(depth) and 1 <= depth <= MAX_DEPTH,
              f"an integer in [1, {MAX_DEPTH}] (depth 0 is initial_structure=minimal)", depth)
        check("width", is_int(width) and 1 <= width <= MAX_WIDTH, f"an integer in [1, {MAX_WIDTH}]", width)
        check("width ** depth", width**depth <= MAX_LEAVES,
              f"at most {MAX_LEAVES:,} (the leaves of one output's full tree)", f"{width} ** {depth} = {width**depth:,}")
        check_in_range("p_leaf", p_leaf, 0.0, 1.0, high_open=True)
        check_in_range("input_fraction", input_fraction, 0.0, 1.0, low_open=True)
        check_choice("hidden_activation", hidden_activation, ACTIVATIONS)
        self.depth, self.width, self.p_leaf = int(depth), int(width), float(p_leaf)
        self.input_fraction, self.hidden_activation = float(input_fraction), hidden_activation

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(depth={self.depth}, width={self.width}, p_leaf={self.p_leaf}, "
                f"input_fraction={self.input_fraction}, hidden_activation={self.hidden_activation!r})")

    def _is_leaf(self, depth: int, rng: np.random.Generator) -> bool:
        return depth >= self.depth or rng.random() < self.p_leaf

    def build(self, *, n_inputs: int, n_outputs: int, output_activation: str = "linear",
              rng: np.random.Generator | None = None) -> Genome:
        """The genome, outputs first (ids 0..n_outputs-1), hidden neurons numbered as they are made."""
        _check_sizes(n_inputs, n_outputs)
        check_choice("output_activation", output_activation, ACTIVATIONS)
        check_rng(rng)
        k = new_input_count(n_inputs, self.input_fraction)
        genes: list[Gene] = []
        next_id = n_outputs

        def neuron(nid: int, depth: int, activation: str, weight: float) -> None:
            nonlocal next_id
            at = len(genes)
            genes.append((NEURON, nid, 0, ACTIVATION_CODES[activation], weight))
            if self._is_leaf(depth, rng):
                chosen = range(n_inputs) if k == n_inputs else np.sort(rng.choice(n_inputs, k, replace=False))
                genes.extend((INPUT, int(i), 0, 0, 0.0) for i in chosen)
                arity = k
            else:
                arity = self.width
                for _ in range(self.width):
                    child, next_id = next_id, next_id + 1
                    neuron(child, depth + 1, self.hidden_activation, 0.0)
            genes[at] = (NEURON, nid, arity, ACTIVATION_CODES[activation], weight)

        for j in range(n_outputs):
            neuron(j, 0, output_activation, 1.0)
        return _genome(n_inputs, n_outputs, genes)


class Full(Grow):
    """Genetic programming's full method: every branch has exactly ``depth`` hidden levels."""

    name = "full"

    def __init__(self, *, depth: int = 2, width: int = 2, input_fraction: float = 1.0,
                 hidden_activation: str = "tanh"):
        super().__init__(depth=depth, width=width, p_leaf=0.0, input_fraction=input_fraction,
                         hidden_activation=hidden_activation)

    def __repr__(self) -> str:
        return (f"Full(depth={self.depth}, width={self.width}, input_fraction={self.input_fraction}, "
                f"hidden_activation={self.hidden_activation!r})")


class Layered:
    """Fully connected: all inputs -> ``hidden`` neurons -> every output, plus inputs -> outputs."""

    name = "layered"

    def __init__(self, *, hidden: int = 5, hidden_activation: str = "tanh", direct: bool = True,
                 recurrent: bool = False):
        check("hidden", is_int(hidden) and 1 <= hidden <= MAX_HIDDEN, f"an integer in [1, {MAX_HIDDEN:,}]", hidden)
        check_choice("hidden_activation", hidden_activation, ACTIVATIONS)
        check_bool("direct", direct)
        check_bool("recurrent", recurrent)
        self.hidden, self.hidden_activation = int(hidden), hidden_activation
        self.direct, self.recurrent = bool(direct), bool(recurrent)

    def __repr__(self) -> str:
        return (f"Layered(hidden={self.hidden}, hidden_activation={self.hidden_activation!r}, "
                f"direct={self.direct}, recurrent={self.recurrent})")

    def build(self, *, n_inputs: int, n_outputs: int, output_activation: str = "linear",
              rng: np.random.Generator | None = None) -> Genome:
        """Hidden neurons ids ``n_outputs ..``, under output 0; ``direct``: outputs also read the inputs."""
        _check_sizes(n_inputs, n_outputs)
        check_choice("output_activation", output_activation, ACTIVATIONS)
        out, act = ACTIVATION_CODES[output_activation], ACTIVATION_CODES[self.hidden_activation]
        hidden_ids = range(n_outputs, n_outputs + self.hidden)
        direct = [(INPUT, i, 0, 0, 0.0) for i in range(n_inputs)] if self.direct else []
        genes: list[Gene] = [(NEURON, 0, self.hidden + len(direct), out, 1.0)]
        memory = [(JUMPER_RECURRENT, nid, 0, 0, 0.0) for nid in hidden_ids] if self.recurrent else []
        for nid in hidden_ids:
            genes.append((NEURON, nid, n_inputs + len(memory), act, 0.0))
            genes.extend((INPUT, i, 0, 0, 0.0) for i in range(n_inputs))
            genes.extend(memory)
        genes.extend(direct)
        for j in range(1, n_outputs):
            genes.append((NEURON, j, self.hidden + len(direct), out, 1.0))
            genes.extend((JUMPER_FORWARD, nid, 0, 0, 0.0) for nid in hidden_ids)
            genes.extend(direct)
        return _genome(n_inputs, n_outputs, genes)
