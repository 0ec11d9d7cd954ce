"""A neat-python genome as an EANT linear genome: the same network function, in our model class.

:func:`to_genome` converts a feed-forward ``neat.DefaultGenome`` (its enabled
connections only, and only the nodes that reach an output, exactly the
network ``neat.nn.FeedForwardNetwork.create`` builds) into a
:class:`~eant_torch.genome.linear.Genome`:

- each output node is a top-level neuron (id = its key, gene weight 1);
- each hidden node is a neuron whose sub-network sits under the first node
  that reads it (in genome order); every other reader reads it through a
  forward jumper, so a hidden node with several readers appears once;
- an input key ``-k`` is network input ``k - 1``; a connection's weight is
  the gene's weight, times the node's ``response`` and the slope that
  neat-python builds into its activations (``tanh(2.5 z)``, ``sigmoid(5 z)``).

Our neurons have no bias, so a node with a bias other than 0 has no
equivalent and is refused: the NEAT control runs with bias fixed at 0
(``conf/neat/default.ini``). Only the ``sum`` aggregation and the
activations in :data:`NEAT_ACTIVATIONS` exist here.
:class:`LinearOutputGenome` is neat-python's ``DefaultGenome`` with identity
(linear) output nodes, as EANT's outputs are.
"""

from __future__ import annotations

from typing import Any

import neat
from neat.graphs import required_for_output

from eant_torch.genome.linear import ACTIVATION_CODES, INPUT, JUMPER_FORWARD, NEURON, Genome

# neat-python activation -> (our activation, the factor neat applies to the sum before it)
NEAT_ACTIVATIONS = {"identity": ("linear", 1.0), "tanh": ("tanh", 2.5), "sigmoid": ("sigmoid", 5.0)}


class ConversionError(ValueError):
    """A neat-python genome with no equivalent EANT genome; the message names the node."""


class LinearOutputGenome(neat.DefaultGenome):
    """neat-python's ``DefaultGenome`` whose output nodes are identity (linear), hidden ones the default.

    neat-python gives every new node ``activation_default``; EANT's outputs
    are linear and its hidden neurons tanh, so the output nodes are set to
    ``identity`` when a genome is made from scratch (crossover copies them;
    with ``activation_mutate_rate = 0`` they never change). Its config
    section is ``[LinearOutputGenome]``, with ``DefaultGenome``'s parameters.
    """

    def configure_new(self, config: Any) -> None:
        super().configure_new(config)
        for key in config.output_keys:
            self.nodes[key].activation = "identity"


def network_links(genome: Any, genome_config: Any) -> dict[int, list[tuple[int, float]]]:
    """Per node that reaches an output, its incoming ``(source key, weight)`` links, as neat-python's network has them.

    Enabled connections only; sources are input keys or other such nodes.
    Links are sorted by source (inputs in index order, then nodes by key), so
    genomes of one topology give one gene order.
    """
    inputs = genome_config.input_keys
    enabled = [key for key, gene in genome.connections.items() if gene.enabled]
    required = required_for_output(inputs, genome_config.output_keys, enabled)
    sources = required | set(inputs)
    links: dict[int, list[tuple[int, float]]] = {node: [] for node in required}
    for key in enabled:
        source, target = key
        if target in required and source in sources:
            links[target].append((source, float(genome.connections[key].weight)))
    for node_links in links.values():
        node_links.sort(key=lambda link: (link[0] >= 0, abs(link[0])))
    return links


def to_genome(genome: Any, genome_config: Any) -> Genome:
    """The EANT genome computing what ``neat.nn.FeedForwardNetwork.create(genome, config)`` computes.

    Raises :class:`ConversionError` for a node with a bias, another
    aggregation than ``sum`` or an activation outside :data:`NEAT_ACTIVATIONS`.
    """
    links = network_links(genome, genome_config)
    outputs = genome_config.output_keys
    slope: dict[int, float] = {}
    activation: dict[int, int] = {}
    for node in links:
        gene = genome.nodes[node]
        if gene.bias != 0.0:
            raise ConversionError(f"node {node} of genome {genome.key} has bias {gene.bias}; EANT neurons have "
                                  "none (set bias_init_mean, bias_init_stdev, bias_mutate_rate and "
                                  "bias_replace_rate to 0)")
        if gene.aggregation != "sum":
            raise ConversionError(f"node {node} of genome {genome.key} aggregates with {gene.aggregation!r}; "
                                  "EANT neurons sum their inputs (aggregation_options = sum)")
        if gene.activation not in NEAT_ACTIVATIONS:
            raise ConversionError(f"node {node} of genome {genome.key} has activation {gene.activation!r}; "
                                  f"EANT has equivalents of {', '.join(NEAT_ACTIVATIONS)} only")
        name, factor = NEAT_ACTIVATIONS[gene.activation]
        activation[node], slope[node] = ACTIVATION_CODES[name], factor * float(gene.response)
    genes: list[tuple[int, int, int, int, float]] = []  # (kind, ref, arity, activation, weight)
    placed = set(outputs)  # a link to an output (neat-python makes none) would be a jumper
    # Genes in genome order: a stack of (source, weight, is an output) still to write, the next one on top.
    pending: list[tuple[int, float, bool]] = [(node, 1.0, True) for node in reversed(outputs)]
    while pending:
        source, weight, root = pending.pop()
        if source < 0:
            genes.append((INPUT, -source - 1, 0, 0, weight))
        elif source in placed and not root:
            genes.append((JUMPER_FORWARD, source, 0, 0, weight))
        else:
            placed.add(source)
            genes.append((NEURON, source, len(links[source]), activation[source], weight))
            pending.extend((s, w * slope[source], False) for s, w in reversed(links[source]))
    kind, ref, arity, act, weights = zip(*genes)
    return Genome.from_arrays(n_inputs=genome_config.num_inputs, n_outputs=genome_config.num_outputs, kind=kind,
                              ref=ref, arity=arity, activation=act, weights=weights)
