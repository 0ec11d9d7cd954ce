"""eant-torch: EANT neuroevolution (structure and weights, CMA-ES exploitation) in PyTorch.

The layers, each importing only from those below it::

    run          training, run directory, checkpoints, reporters, typed config
    search       exploration, selection, halving, pruning (EANT); controls/ (NEAT) beside it
    exploitation CMA-ES (eigen and Cholesky strategies, pycma as reference), the original ES
    tasks        visual servoing (scene, sensing, kernel, baselines), pole balancing, Gymnasium, functions
    genome       the linear genome, its operators and initial structures, the compiler

The public names are importable from here (``eant_torch.Genome``, ``eant_torch.compile_genome``,
``eant_torch.make_task``, ``eant_torch.closed_loop``, ...); they are loaded on first use, so that
``import eant_torch`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

from eant_torch import _moved

__version__ = "0.1.0"

_PUBLIC = {
    "Genome": "eant_torch.genome.linear",
    "GenomeError": "eant_torch.genome.linear",
    "compile_genome": "eant_torch.genome.compiler",
    "CompiledNetwork": "eant_torch.genome.compiler",
    "make_task": "eant_torch.tasks.registry",
    "task_names": "eant_torch.tasks.registry",
    "Task": "eant_torch.tasks.base",
    "closed_loop": "eant_torch.tasks.baselines",
    "ClosedLoopResult": "eant_torch.tasks.baselines",
    "InteractionController": "eant_torch.tasks.baselines",
    "ImageJacobianController": "eant_torch.tasks.baselines",
    "NetworkController": "eant_torch.tasks.baselines",
    "evolve": "eant_torch.run.evolve",
    "Result": "eant_torch.run.evolve",
    "ConfigError": "eant_torch.run.config",
    "FunctionTask": "eant_torch.tasks.function",
    "GymTask": "eant_torch.tasks.gym",
    "CMAES": "eant_torch.exploitation.cmaes",
    "EvolutionStrategy": "eant_torch.exploitation.es",
}

__all__ = sorted(_PUBLIC)

_moved.install()


def __getattr__(name: str) -> Any:
    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'eant_torch' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
