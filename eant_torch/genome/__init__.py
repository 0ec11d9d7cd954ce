"""The genome layer: the linear genome and its JSON form, the structural operators, the initial
structures and the compiler from a genome to a batched torch module.

Everything above this layer (tasks, exploitation, search, run) imports from here; nothing here
imports from above.
"""

from eant_torch.genome.compiler import CompiledNetwork, compile_genome
from eant_torch.genome.linear import (
    ACTIVATIONS,
    INPUT,
    JUMPER_FORWARD,
    JUMPER_RECURRENT,
    NEURON,
    Genome,
    GenomeError,
)

__all__ = ["ACTIVATIONS", "INPUT", "JUMPER_FORWARD", "JUMPER_RECURRENT", "NEURON", "CompiledNetwork", "Genome",
           "GenomeError", "compile_genome"]
