"""The module paths of the flat layout, importable for one release as aliases of their new homes.

``import eant_torch.network`` gives the module ``eant_torch.genome.compiler`` itself (one module
object, so classes compare equal) with a :class:`DeprecationWarning`; ``python -m eant_torch.evaluate``
runs ``eant_torch.cli.evaluate``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from types import CodeType, ModuleType

MOVED = {
    "eant_torch.network": "eant_torch.genome.compiler",
    "eant_torch.network_batch": "eant_torch.genome.mixed",
    "eant_torch.mutation": "eant_torch.genome.mutation",
    "eant_torch.connections": "eant_torch.genome.connections",
    "eant_torch.crossover": "eant_torch.genome.crossover",
    "eant_torch.structures": "eant_torch.genome.initial",
    "eant_torch.plotting": "eant_torch.genome.drawing",
    "eant_torch.run_result": "eant_torch.exploitation.result",
    "eant_torch.baselines": "eant_torch.tasks.baselines",
    "eant_torch.exploration": "eant_torch.search.exploration",
    "eant_torch.selection": "eant_torch.search.selection",
    "eant_torch.halving": "eant_torch.search.halving",
    "eant_torch.prune": "eant_torch.search.pruning",
    "eant_torch.executor": "eant_torch.executors",
    "eant_torch.checkpoint": "eant_torch.run.checkpoint",
    "eant_torch.config": "eant_torch.run.config",
    "eant_torch.training": "eant_torch.run.training",
    "eant_torch.reporters": "eant_torch.run.reporters",
    "eant_torch.run_dir": "eant_torch.run.directory",
    "eant_torch.evaluate": "eant_torch.cli.evaluate",
    "eant_torch.report": "eant_torch.cli.report",
    "eant_torch.reoptimise": "eant_torch.cli.reoptimise",
    "eant_torch.neat_genome": "eant_torch.controls.neat_genome",
    "eant_torch.neat_control": "eant_torch.controls.neat_search",
}
"""Old module path -> its new home."""

RUNNABLE = {"eant_torch.prune": "eant_torch.cli.prune", "eant_torch.baselines": "eant_torch.cli.baselines"}
"""Old paths whose ``python -m`` entry point moved to another module than their library part."""


class _Alias(importlib.abc.Loader):
    def __init__(self, old: str, new: str):
        self.old, self.new = old, new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(f"{self.old} moved to {self.new}; the old path goes in the next release",
                      DeprecationWarning, stacklevel=3)
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:
        pass  # the module is the new one, already executed

    def get_code(self, fullname: str) -> CodeType | None:
        """The code ``python -m <old path>`` runs: the new module's (or its CLI's)."""
        target = RUNNABLE.get(self.old, self.new)
        return importlib.util.find_spec(target).loader.get_code(target)


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: object = None, target: object = None):
        new = MOVED.get(fullname)
        return None if new is None else importlib.machinery.ModuleSpec(fullname, _Alias(fullname, new))


def install() -> None:
    """Make the old paths importable (idempotent)."""
    if not any(isinstance(finder, _MovedFinder) for finder in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
