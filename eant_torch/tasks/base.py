"""The interface every task provides (a structural protocol, no base class needed)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import nn


@runtime_checkable
class Task(Protocol):
    """A fitness function over a population of weight vectors for one structure.

    ``evaluate(net, W)`` takes a compiled network (``eant_torch.network``) and
    weights ``W [P, len(genome)]`` and returns fitness ``[P]`` (higher is
    better; float64 or float32), evaluating all P candidates on all of the
    task's cases in batched tensor passes.
    """

    n_inputs: int
    n_outputs: int

    def evaluate(self, net: nn.Module, weights: torch.Tensor) -> torch.Tensor: ...
