"""The interface every search method offers the run layer: EANT's exploration and the controls.

A run (:func:`eant_torch.run.training.train`) claims its directory, then hands the checked config to
a :class:`Search`; Ctrl-C and a failed job are reported from what the search says it saved. EANT is
:class:`eant_torch.run.training.EANT`; the NEAT control is
:class:`eant_torch.controls.neat_search.NeatSearch`. The run layer never imports a control: the
entry point (``train.py``) picks the search.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from omegaconf import DictConfig


class RunState(Protocol):
    """What a finished or interrupted search reports (``training.summary`` reads it)."""

    generation: int
    fevals: int
    wall_seconds: float
    champion: Any  # an eant_torch.search.exploration.Member
    solved_by: int | None
    fevals_at_solve: int | None


class Search(Protocol):
    """A search method that runs (or resumes) in a run directory that the caller holds."""

    name: str  # "eant", "neat": the summary's title

    def train(self, cfg: DictConfig, run_dir: Path, *, task_name: str | None = None) -> RunState:
        """Check everything, then run or resume the search described by ``cfg`` in ``run_dir``."""
        ...

    def saved_generation(self, run_dir: Path) -> int | None:
        """The last complete generation saved in ``run_dir`` (None if there is none)."""
        ...
